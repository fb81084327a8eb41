"""The assurance case as the YAML that gsn2x reads, and the checks gsn2x makes of it.

The format is gsn2x's (https://github.com/jonasthewolf/gsn2x, version 4.3.2, ``doc/src/
yaml_syntax.md`` and ``src/gsn.rs``): a mapping from element ids to elements; the id's prefix
gives the type (``G`` goal, ``S`` strategy, ``Sn`` solution, ``C`` context, ``A`` assumption,
``J`` justification; ``CG``/``CSn`` are counter elements and not used here); each element has
``text``, optional ``supportedBy`` and ``inContextOf`` (lists of ids), ``undeveloped: true``
(only without ``supportedBy``), ``classes`` (CSS classes) and any further string attributes
(gsn2x shows them as layers with ``-l``: here ``status``, ``evidence`` and ``clause``). An
optional ``module`` entry names the argument.

A solution whose evidence does not count is not written as a solution (a GSN solution asserts
that the evidence exists and holds): the goal it would support is written ``undeveloped:
true``, with the reason in its text and the class ``undeveloped``. Render with
``gsn2x -l status -l evidence assurance.gsn.yaml``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import yaml

from medvla_safety.outputs.assurance.model import AssuranceCase, AssuranceError, Status, gsn_type

__all__ = [
    "GSN2X_VERSION",
    "RENDER_OPTIONS",
    "check_gsn2x",
    "check_gsn2x_text",
    "dump_gsn2x",
    "to_gsn2x",
]

GSN2X_VERSION = "4.3.2"
"""The gsn2x version whose YAML format this module follows."""


def to_gsn2x(case: AssuranceCase) -> dict[str, Any]:
    """The case as a gsn2x document (a plain mapping, in the case's node order)."""
    counts = case.counts()
    doc: dict[str, Any] = {
        "module": {
            "name": f"{case.spec.id}-assurance",
            "brief": f"Assurance case for {case.spec.id} {case.spec.version}",
            "spec_sha256": case.spec.sha256,
            "generated": case.generated,
            "top_goal": case.status(case.root).value,
            "statuses": ", ".join(f"{n} {s}" for s, n in counts.items()),
        }
    }
    written = {
        n.id for n in case.nodes if n.type != "Solution" or case.status(n.id) is Status.SUPPORTED
    }
    for n in case.nodes:
        if n.id not in written:
            continue
        entry: dict[str, Any] = {"text": n.text}
        if n.in_context_of:
            entry["inContextOf"] = list(n.in_context_of)
        if n.type in ("Goal", "Strategy", "Solution"):
            status = case.status(n.id)
            kept = [c for c in n.supported_by if c in written]
            dropped = [c for c in n.supported_by if c not in written]
            gap = ""
            if status is Status.UNDEVELOPED and n.type != "Solution":
                entry["text"] = f"{n.text}\n\nUNDEVELOPED: {case.why(n.id)}"
                entry["undeveloped"] = True
            elif kept:
                if dropped:  # some solutions do not count: say so with an undeveloped goal
                    gap = f"{n.id}-gap"
                    kept.append(gap)
                entry["supportedBy"] = kept
            entry["classes"] = [status.value]
            entry["status"] = status.value
            if n.evidence is not None:
                ev = n.evidence
                entry["evidence"] = f"{ev.kind}: {case.evidence_state(ev)} [{ev.source}]" + (
                    f" sha256 {ev.sha256}" if ev.sha256 else ""
                )
            if n.clause:
                entry["clause"] = n.clause
            doc[n.id] = entry
            if gap:
                doc[gap] = {
                    "text": "Evidence that does not count: "
                    + "; ".join(case.why(c) for c in dropped),
                    "undeveloped": True,
                    "classes": [Status.UNDEVELOPED.value],
                    "status": Status.UNDEVELOPED.value,
                }
            continue
        doc[n.id] = entry
    return doc


class _Dumper(yaml.SafeDumper):
    """PyYAML's safe dumper without anchors and aliases (every value written where it is)."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def dump_gsn2x(case: AssuranceCase) -> str:
    """The case as gsn2x YAML text, checked as gsn2x would check it first.

    Raises:
        AssuranceError: When the document would not pass gsn2x's checks (never written).
    """
    doc = to_gsn2x(case)
    header = (
        f"# Assurance case (GSN) for {case.spec.id} {case.spec.version}, "
        f"sha256 {case.spec.sha256}\n"
        f"# The YAML format of gsn2x {GSN2X_VERSION}: gsn2x {' '.join(RENDER_OPTIONS)} FILE\n"
    )
    text = header + yaml.dump(
        doc,
        Dumper=_Dumper,
        sort_keys=False,
        allow_unicode=True,
        width=100,
        default_flow_style=False,
    )
    problems = check_gsn2x_text(text)
    if problems:
        raise AssuranceError("the gsn2x document would be refused: " + "; ".join(problems))
    return text


RENDER_OPTIONS = ("-l", "status", "-l", "evidence")
"""The options the case is rendered with: the layers it shows (they must be used, and not
be attributes gsn2x reserves)."""

_RESERVED = frozenset(
    {
        "text",
        "inContextOf",
        "supportedBy",
        "challenges",
        "defeated",
        "defeatedRelation",
        "classes",
        "url",
        "undeveloped",
        "nodeType",
        "rankIncrement",
        "horizontalIndex",
        "charWrap",
        "acp",
    }
)
"""The attributes gsn2x 4.3.2 reads itself (``check_layers``: they cannot be layers)."""

_BOOL_KEYS = ("undeveloped", "defeated")
_UINT_KEYS = ("rankIncrement", "charWrap")


class _Loader(yaml.SafeLoader):
    """Refuses duplicate keys, as gsn2x does (``DuplicateKeyPolicy::Error``)."""


def _no_duplicates(loader: _Loader, node: yaml.MappingNode, deep: bool = False) -> Any:
    seen: set[Any] = set()
    for key, _value in node.value:
        k = loader.construct_object(key, deep=deep)
        if k in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {k!r}", key.start_mark
            )
        seen.add(k)
    return loader.construct_mapping(node, deep=deep)


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _no_duplicates)


def _indent_problems(text: str) -> list[str]:
    """Indentations gsn2x refuses (it reads with serde-saphyr's ``RequireIndent::Uniform``).

    Every indentation of a block collection must be a multiple of the first one not 0.
    """
    unit: int | None = None
    todo = [yaml.compose(text, Loader=_Loader)]
    while todo:
        node = todo.pop()
        if isinstance(node, yaml.MappingNode | yaml.SequenceNode):
            if node.flow_style is False or not node.flow_style:
                col = node.start_mark.column
                if col:
                    unit = unit or col
                    if col % unit:
                        return [
                            f"indentation {col} at line {node.start_mark.line + 1} is no "
                            f"multiple of {unit} (gsn2x requires uniform indentation)"
                        ]
            children = (
                [v for pair in node.value for v in pair]
                if isinstance(node, yaml.MappingNode)
                else list(node.value)
            )
            todo.extend(children)
    return []


def check_gsn2x_text(text: str, layers: tuple[str, ...] = ("status", "evidence")) -> list[str]:
    """The problems gsn2x 4.3.2 would report reading ``text`` (empty when it renders cleanly).

    The YAML as gsn2x's reader takes it (serde-saphyr: duplicate keys refused, uniform
    indentation), then :func:`check_gsn2x` on the document, then its layer check for
    ``layers`` (what ``gsn2x -l status -l evidence`` shows).
    """
    try:
        doc = yaml.load(text, Loader=_Loader)  # a SafeLoader
        problems = _indent_problems(text)
    except yaml.YAMLError as exc:
        return [f"Failed to parse YAML: {exc}"]
    if not isinstance(doc, Mapping):
        return ["Failed to parse YAML: the document is not a mapping of element ids"]
    problems += check_gsn2x(doc)
    for layer in layers:
        if layer in _RESERVED:
            problems.append(f"{layer} is a reserved attribute and cannot be used as layer")
        elif not any(
            isinstance(v, Mapping) and layer in v for k, v in doc.items() if k != "module"
        ):
            problems.append(f"Layer {layer} is not used in file (warning)")
    return problems


def _refs(entry: Mapping[str, Any], key: str, eid: str, problems: list[str]) -> list[str]:
    value = entry.get(key)
    if value is None:
        return []
    if isinstance(value, str):  # gsn2x reads one id as a list of one
        return [value]
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        problems.append(
            f"Failed to parse YAML: {eid}: {key} must be an id or a list of ids, not {value!r}"
        )
        return []
    return value


def _field_problems(eid: str, entry: Mapping[str, Any]) -> list[str]:
    """What gsn2x's reader (serde) refuses in one element: fields of the wrong type."""
    out = []
    for key in _BOOL_KEYS:
        if key in entry and not isinstance(entry[key], bool):
            out.append(f"Failed to parse YAML: {eid}: {key} must be true or false")
    for key in _UINT_KEYS:
        v = entry.get(key)
        if key in entry and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
            out.append(f"Failed to parse YAML: {eid}: {key} must be a non-negative integer")
    classes = entry.get("classes")
    if "classes" in entry and (
        not isinstance(classes, list) or not all(isinstance(c, str) for c in classes)
    ):
        out.append(f"Failed to parse YAML: {eid}: classes must be a list of strings")
    for key in ("text", "url"):
        if key in entry and not isinstance(entry[key], str):
            out.append(f"Failed to parse YAML: {eid}: {key} must be a string")
    return out


def check_gsn2x(doc: Mapping[Any, Any]) -> list[str]:
    """The problems gsn2x (4.3.2) would report about a document; empty when it renders cleanly.

    Checks, with gsn2x's numbers (``src/gsn/validation.rs``, ``src/gsn/check.rs``): V01 every
    id has a known type prefix; V02 a goal or strategy without support is marked undeveloped
    (a warning in gsn2x, refused here: an unmarked one would be drawn as developed); V03 an
    undeveloped one has no support; V04 references are of sensible types; V05 no duplicate
    references (a warning there, refused here); V06 no reference to itself; C01 one top-level
    element (two are a warning there, refused here; none an error); C02 it is a goal; C03
    every reference exists (C11: an unresolved one holding a comma was meant as a list); C04
    no cycle; C08 every element is reachable from the top; what its reader refuses (a field of
    the wrong type, an element with ``name``, which it reads as module information, an empty
    document); and, ours, every element has a ``text``.
    """
    problems: list[str] = []
    module = doc.get("module")
    if module is not None and (
        not isinstance(module, Mapping) or not isinstance(module.get("name"), str)
    ):
        problems.append("module: module information needs a name (a string)")
    nodes = {k: v for k, v in doc.items() if k != "module"}
    if not nodes:
        return [*problems, "No input elements are found."]
    types: dict[str, str | None] = {k: gsn_type(str(k)) for k in nodes}
    supported: dict[str, list[str]] = {}
    context: dict[str, list[str]] = {}
    for eid, entry in nodes.items():
        if not isinstance(eid, str):
            problems.append(f"Failed to parse YAML: element id {eid!r} is not a string")
            continue
        if not isinstance(entry, Mapping):
            problems.append(f"Failed to parse YAML: {eid}: not a mapping")
            continue
        kind = types[eid]
        if kind is None:
            problems.append(f"V01: element {eid} is of unknown type")
        problems += _field_problems(eid, entry)
        if not isinstance(entry.get("text"), str) or not entry["text"].strip():
            problems.append(f"{eid}: no text")
        if "name" in entry:
            problems.append(f"{eid}: a 'name' key makes gsn2x read it as module information")
        sup = _refs(entry, "supportedBy", eid, problems)
        ctx = _refs(entry, "inContextOf", eid, problems)
        supported[eid], context[eid] = sup, ctx
        undeveloped = entry.get("undeveloped", False) is True
        if kind in ("Goal", "Strategy"):
            if not sup and not undeveloped:
                problems.append(f"V02: element {eid} is undeveloped but not marked so")
            if sup and undeveloped:
                problems.append(f"V03: undeveloped element {eid} has supporting arguments")
        elif sup or ctx:
            problems.append(f"V04: {eid}, a {kind}, cannot have supportedBy or inContextOf")
        if sup and undeveloped and kind not in ("Goal", "Strategy"):
            problems.append(f"V03: undeveloped element {eid} has supporting arguments")
        for refs, allowed, what in (
            (sup, ("Goal", "Strategy", "Solution"), "supportedBy"),
            (ctx, ("Context", "Assumption", "Justification"), "inContextOf"),
        ):
            if len(set(refs)) != len(refs):
                problems.append(f"V05: element {eid} has a duplicate entry in {what}")
            for r in refs:
                if r == eid:
                    problems.append(f"V06: element {eid} references itself in {what}")
                elif r not in nodes:
                    problems.append(f"C03: element {eid} references {r}, which does not exist")
                    if "," in r:
                        problems.append(f"C11: {eid}: {r!r} may be a list: write [{r}]")
                elif types[r] not in allowed:
                    problems.append(f"V04: element {eid} has invalid type of reference {r}")
    referenced = {r for refs in (*supported.values(), *context.values()) for r in refs}
    tops = [eid for eid in nodes if eid not in referenced]
    if len(tops) != 1:
        problems.append(f"C01: there must be exactly one top-level element, found {tops}")
    for top in tops:
        if types.get(top) != "Goal":
            problems.append(f"C02: the top-level element {top} is not a goal")
    state: dict[str, int] = {}

    def cyclic(eid: str) -> bool:
        state[eid] = 1
        for r in supported.get(eid, []):
            if state.get(r) == 1 or (r in nodes and not state.get(r) and cyclic(r)):
                return True
        state[eid] = 2
        return False

    if any(not state.get(e) and cyclic(e) for e in supported):
        problems.append("C04: there is a circular supportedBy reference")
    if len(tops) == 1:
        seen = _reach(tops[0], supported, context)
        stray = [e for e in nodes if e not in seen]
        if stray:
            problems.append(f"C08: not reachable from {tops[0]}: {', '.join(map(str, stray))}")
    return problems


def _reach(
    top: str, supported: Mapping[str, list[str]], context: Mapping[str, list[str]]
) -> set[str]:
    seen, todo = {top}, [top]
    while todo:
        eid = todo.pop()
        for r in (*supported.get(eid, []), *context.get(eid, [])):
            if r not in seen:
                seen.add(r)
                todo.append(r)
    return seen
