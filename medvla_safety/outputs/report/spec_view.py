"""The spec in readable form: the functions as the paper's Table I, state, constants, rules."""

from __future__ import annotations

from typing import Any

from medvla_safety.outputs.evidence.traceability import project_path
from medvla_safety.runtime.expr.nodes import Def
from medvla_safety.runtime.expr.text import format_value, to_text
from medvla_safety.runtime.spec.compiled import Function, Spec
from medvla_safety.runtime.spec.model import ConstantModel, DefinitionModel
from medvla_safety.runtime.spec.report import CATEGORY_SYMBOLS

__all__ = ["CATEGORY_LABELS", "spec_view"]

CATEGORY_LABELS = {
    "image_regulation": "image regulation",
    "state_management": "state management",
    "safety_control": "safety control",
    "action_execution": "action execution",
    "operator": "operator",
}


def _timing(spec: Spec) -> list[dict[str, str]]:
    """The ``time:`` section as rows (what, value): empty when the spec has none."""
    t = spec.timing
    if t is None:
        return []
    rows = [
        {
            "what": "the oldest state the gate accepts",
            "value": f"{format_value(t.max_state_age_s)} s",
        },
        {
            "what": "clock skew (timestamps accepted this far ahead)",
            "value": f"{format_value(t.max_clock_skew_s)} s",
        },
    ]
    rows += [
        {"what": f"drift of {name} on its own", "value": f"≤ {format_value(rate)} per s"}
        for name, rate in t.drift_per_s.items()
    ]
    rows += [
        {
            "what": f"execution of {name} (from measurement to its end: "
            f"{format_value(t.window_s(name))} s)",
            "value": f"≤ {format_value(d)} s",
        }
        for name, d in t.duration_s.items()
    ]
    return rows


def _action(a: Function) -> dict[str, Any]:
    return {
        "name": a.name,
        "label": a.label,
        "category": CATEGORY_LABELS.get(a.category, a.category),
        "symbol": CATEGORY_SYMBOLS.get(a.category, ""),
        "description": a.description or "",
        "clauses": [
            {
                "id": "" if c.id.startswith("requires[") else c.id,
                "text": c.text,
                "description": c.description or "",
                "means": to_text(c.expr.body) if isinstance(c.expr, Def) else "",
            }
            for c in a.clauses
        ]
        or [{"id": "", "text": "true", "description": "", "means": ""}],
        "effects": [{"var": e.var, "text": e.text} for e in a.effects],
    }


def spec_view(spec: Spec) -> dict[str, Any]:
    """Everything the spec section shows, as plain values for the templates.

    Example:
        >>> from medvla_safety.runtime.spec import load_spec
        >>> view = spec_view(load_spec("electrode-implantation-v1"))
        >>> [f["symbol"] + " " + f["name"] for f in view["functions"]][-1]
        '● INSERT'
    """
    constants = []
    for name, const in spec.constants.items():
        raw = spec.model.constants.get(name)
        model = raw if isinstance(raw, ConstantModel) else None
        constants.append(
            {
                "name": name,
                "value": format_value(const.value),
                "unit": (model.unit if model else None) or "",
                "description": (model.description if model else None) or "",
            }
        )
    definitions = []
    for name, dfn in spec.definitions.items():
        raw_def = spec.model.definitions.get(name)
        definitions.append(
            {
                "name": name,
                "text": to_text(dfn.body),
                "description": (
                    raw_def.description if isinstance(raw_def, DefinitionModel) else None
                )
                or "",
            }
        )
    variables = []
    for v in spec.variables.values():
        link = ""
        if v.measures is not None and v.error_bound is not None:
            link = f"measures {v.measures}, |error| ≤ {format_value(v.error_bound)}"
            if v.valid_when is not None:
                link += f" when {to_text(v.valid_when)}"
        variables.append(
            {
                "name": v.name,
                "kind": v.kind,
                "domain": v.domain_text(),
                "unit": v.unit or "",
                "description": v.description or "",
                "initial": "" if v.initial is None else format_value(v.initial),
                "measurement": link,
            }
        )
    return {
        "id": spec.id,
        "version": spec.version,
        "sha256": spec.sha256,
        "title": spec.title or "",
        "description": (spec.description or "").strip(),
        "file": project_path(spec.file) if spec.file else "",  # never a path of the machine
        "hazards": [{"id": k, "text": v} for k, v in spec.hazards.items()],
        "functions": [_action(a) for a in spec.functions.values()],
        "symbols": {n: CATEGORY_SYMBOLS.get(a.category, "") for n, a in spec.functions.items()},
        "operator": [_action(a) for a in spec.operator.values()],
        "categories": [
            {"symbol": CATEGORY_SYMBOLS[c], "label": CATEGORY_LABELS[c]}
            for c in ("image_regulation", "state_management", "safety_control", "action_execution")
        ],
        "variables": variables,
        "constants": constants,
        "definitions": definitions,
        "init": [{"id": c.id, "text": c.text} for c in spec.init],
        "environment": [
            {
                "id": r.id,
                "description": r.description or "",
                "text": r.text,
                "transition": r.transition,
            }
            for r in spec.environment
        ],
        "assumptions": [{"id": a.id, "text": a.text, "origin": a.origin} for a in spec.assumptions],
        "timing": _timing(spec),
        "properties": [
            {
                "id": p.id,
                "kind": p.kind,
                "hazards": list(p.hazards),
                "requirement": (p.requirement or p.description or "").strip(),
            }
            for p in spec.properties
        ],
    }
