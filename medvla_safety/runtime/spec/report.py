"""Readable views of a spec (the paper's Table I and more), for the console."""

from __future__ import annotations

from rich.console import Console
from rich.table import Table

from medvla_safety.runtime.expr.text import format_value, to_text
from medvla_safety.runtime.spec.compiled import Spec

__all__ = ["describe"]

CATEGORY_SYMBOLS = {
    "image_regulation": "▲",
    "state_management": "★",
    "safety_control": "■",
    "action_execution": "●",
    "operator": "◆",
}


def describe(spec: Spec, console: Console) -> None:
    """Print the functions, state variables and constants of ``spec``."""
    console.print(f"[bold]{spec.id}[/] {spec.version} — {spec.title or ''}")
    console.print(f"sha256 {spec.sha256}")
    t = Table(
        title="Functions (▲ image regulation, ★ state management, ■ safety control, "
        "● action execution, ◆ operator)"
    )
    for col in ("function", "requires", "effect", "description"):
        t.add_column(col, overflow="fold")
    for a in spec.actions:
        requires = (
            "\n".join(
                f"{c.id}: {c.text}" if not c.id.startswith("requires[") else c.text
                for c in a.clauses
            )
            or "true"
        )
        effects = "\n".join(f"{e.var} := {e.text}" for e in a.effects) or "—"
        t.add_row(
            f"{CATEGORY_SYMBOLS.get(a.category, '')} {a.label}",
            requires,
            effects,
            a.description or "",
        )
    console.print(t)
    v = Table(title="State")
    for col in ("variable", "kind", "domain", "unit", "description"):
        v.add_column(col, overflow="fold")
    for var in spec.variables.values():
        v.add_row(var.name, var.kind, var.domain_text(), var.unit or "", var.description or "")
    console.print(v)
    c = Table(title="Constants")
    for col in ("constant", "value"):
        c.add_column(col)
    for name, const in spec.constants.items():
        c.add_row(name, format_value(const.value))
    console.print(c)
    if spec.definitions:
        d = Table(title="Definitions")
        d.add_column("name")
        d.add_column("means", overflow="fold")
        for name, dfn in spec.definitions.items():
            d.add_row(name, to_text(dfn.body))
        console.print(d)
    e = Table(title="Environment and assumptions")
    e.add_column("rule")
    e.add_column("condition", overflow="fold")
    for rule in spec.environment:
        e.add_row(rule.id, rule.text)
    for assumption in spec.assumptions:
        if assumption.id.startswith("perception:"):
            e.add_row(assumption.id, assumption.text)
    console.print(e)
