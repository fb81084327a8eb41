"""Mutation operators: every one-edit mutant of a spec document."""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable, Iterator, Mapping
from fractions import Fraction
from typing import Any

from medvla_safety.analysis.mutate.classify import guard_text
from medvla_safety.analysis.mutate.records import Mutant
from medvla_safety.errors import SpecError
from medvla_safety.runtime.expr.nodes import And, Cmp, Expr, Name, children, walk
from medvla_safety.runtime.expr.parse import parse
from medvla_safety.runtime.expr.text import format_value, to_text
from medvla_safety.runtime.spec.document import delete_at, exact_at, set_number

_FLIP = {"<": ">=", "<=": ">", ">": "<=", ">=": "<", "==": "!=", "!=": "=="}
_BOUNDARY = {"<": "<=", ">": ">=", "<=": "<", ">=": ">"}


def _replace(node: Expr, target: Expr, new: Expr) -> Expr:
    """``node`` with the sub-tree ``target`` (found by identity) replaced by ``new``."""
    if node is target:
        return new
    if not children(node):
        return node
    changes: dict[str, Any] = {}
    for f in dataclasses.fields(node):
        value = getattr(node, f.name)
        if isinstance(value, tuple) and any(is_node(v) for v in value):
            swapped = tuple(_replace(v, target, new) for v in value)
            if any(a is not b for a, b in zip(value, swapped, strict=True)):
                changes[f.name] = swapped
        elif is_node(value):
            swapped_one = _replace(value, target, new)
            if swapped_one is not value:
                changes[f.name] = swapped_one
    return dataclasses.replace(node, **changes) if changes else node


def is_node(value: object) -> bool:
    """True for expression nodes."""
    return dataclasses.is_dataclass(value) and hasattr(value, "pos")


def expression_mutations(text: str) -> Iterator[tuple[str, str, str]]:
    """(operator, description, mutated text) for each small change to one expression."""
    try:
        tree = parse(text)
    except SpecError:
        return
    nodes = walk(tree)
    for node in nodes:
        if isinstance(node, And) and len(node.args) > 1:
            for i, arg in enumerate(node.args):
                rest = tuple(a for j, a in enumerate(node.args) if j != i)
                new: Expr = rest[0] if len(rest) == 1 else And(rest, pos=node.pos)
                yield (
                    "drop-conjunct",
                    f"drop '{to_text(arg)}'",
                    to_text(_replace(tree, node, new)),
                )
        if isinstance(node, Cmp):
            flipped = Cmp(_FLIP[node.op], node.left, node.right, pos=node.pos)  # type: ignore[arg-type]
            yield (
                "flip-comparison",
                f"'{to_text(node)}' becomes '{to_text(flipped)}'",
                to_text(_replace(tree, node, flipped)),
            )
            if node.op in _BOUNDARY:
                moved = Cmp(_BOUNDARY[node.op], node.left, node.right, pos=node.pos)  # type: ignore[arg-type]
                yield (
                    "move-boundary",
                    f"'{to_text(node)}' becomes '{to_text(moved)}'",
                    to_text(_replace(tree, node, moved)),
                )


# ---- document mutations ---------------------------------------------------------------------


def _expr_sites(
    doc: dict[str, Any],
) -> Iterator[tuple[str, Callable[[dict[str, Any], str], None], str]]:
    """(label, setter, text) for every guard clause, definition and shield ``requires``."""
    for fname, f in doc.get("functions", {}).items():
        req = f.get("requires")
        if isinstance(req, str):
            yield (f"{fname}.requires", _setter(("functions", fname, "requires")), req)
        elif isinstance(req, list):
            for i, item in enumerate(req):
                text = item if isinstance(item, str) else item.get("expr", "")
                path: tuple[Any, ...] = ("functions", fname, "requires", i)
                if not isinstance(item, str):
                    path = (*path, "expr")
                yield (f"{fname}.requires[{i}]", _setter(path), text)
    for dname, d in doc.get("definitions", {}).items():
        if isinstance(d, str):
            yield (f"definitions.{dname}", _setter(("definitions", dname)), d)
        else:
            yield (f"definitions.{dname}", _setter(("definitions", dname, "expr")), d["expr"])
    shield = doc.get("shield")
    rules = shield.get("rules", []) if isinstance(shield, dict) else []
    for i, rule in enumerate(rules):
        if isinstance(rule, dict) and isinstance(rule.get("requires"), str):
            path = ("shield", "rules", i, "requires")
            yield (f"shield.rules[{i}].requires", _setter(path), rule["requires"])


def _setter(path: tuple[Any, ...]) -> Callable[[dict[str, Any], str], None]:
    def set_(doc: dict[str, Any], value: str) -> None:
        node: Any = doc
        for p in path[:-1]:
            node = node[p]
        node[path[-1]] = value

    return set_


def _constant_value(raw: Any) -> Any:
    return raw["value"] if isinstance(raw, dict) else raw


def mutants(doc: dict[str, Any]) -> list[Mutant]:
    """Every mutant of a spec document, in a stable order.

    ``doc`` is a :func:`~medvla_safety.runtime.spec.document.spec_document` (or a YAML mapping);
    constants are shifted from their exact numerals and edits keep those numerals in step.
    """
    out: list[Mutant] = []

    def add(mid: str, op: str, desc: str, change: Callable[[dict[str, Any]], None]) -> None:
        d = copy.deepcopy(doc)
        change(d)
        out.append(Mutant(mid, op, desc, d))

    for family in _FAMILIES:
        family(doc, add)
    return out


Add = Callable[[str, str, str, Callable[[dict[str, Any]], None]], None]
"""How an operator family adds a mutant: its id, operator, description and the edit."""


def _guard_mutants(doc: dict[str, Any], add: Add) -> None:
    """Guard clauses dropped, and every expression-level change."""
    # guard clauses dropped
    for fname, f in doc.get("functions", {}).items():
        req = f.get("requires")
        if isinstance(req, list) and len(req) > 1:
            for i, item in enumerate(req):
                text = item if isinstance(item, str) else item.get("expr", "")

                def drop(d: dict[str, Any], fname: str = fname, i: int = i) -> None:
                    delete_at(d, ("functions", fname, "requires", i))

                add(
                    f"drop-clause:{fname}.requires[{i}]",
                    "drop-clause",
                    f"{fname} no longer requires '{text}'",
                    drop,
                )
    # expression-level changes
    for label, setter, text in _expr_sites(doc):
        seen: dict[str, int] = {}
        for op, desc, new_text in expression_mutations(text):
            n = seen[op] = seen.get(op, 0) + 1

            def change(d: dict[str, Any], setter: Any = setter, new_text: str = new_text) -> None:
                setter(d, new_text)

            add(f"{op}:{label}#{n}", op, f"{label}: {desc}", change)


def _constant_mutants(doc: dict[str, Any], add: Add) -> None:
    """Constants shifted: integers by one, the others halved and scaled by 1.5."""
    # constants shifted
    for cname, raw in doc.get("constants", {}).items():
        where: tuple[str, ...] = ("constants", cname, "value")
        if not isinstance(raw, dict):
            where = ("constants", cname)
        value = exact_at(doc, where)  # the exact numeral, not the float nearest it
        if value is None or isinstance(_constant_value(raw), bool):
            continue
        shifts: list[tuple[str, int | Fraction]]
        if isinstance(value, int):
            shifts = [("+1", value + 1), ("-1", value - 1)]
        else:
            shifts = [("x0.5", value / 2), ("x1.5", value * 3 / 2)]
        for tag, new in shifts:

            def shift(d: dict[str, Any], where: Any = where, new: Any = new) -> None:
                set_number(d, where, new)

            add(
                f"shift-constant:{cname}{tag}",
                "shift-constant",
                f"constant {cname} = {format_value(value)} becomes {format_value(new)}",
                shift,
            )


def _time_and_shield_mutants(doc: dict[str, Any], add: Add) -> None:
    """The time base scaled up, the shield's thresholds scaled and its rules dropped."""
    # the time base scaled up: every figure of the time section bounds the execution window
    # or a drift from above (a state's age, the clock skew, a duration, a drift rate), so a
    # larger one is weaker
    for site, raw in _figures(doc, doc.get("time"), ("time",)):
        for tag, factor in TIME_FACTORS:
            _scale(add, doc, "scale-time", site, raw, tag, factor)
    # the shield's thresholds scaled both ways (heights, deadbands, the event threshold: the
    # structure does not say which way is weaker), and each of its rules dropped
    shield = doc.get("shield")
    if isinstance(shield, dict):
        thresholds = {k: v for k, v in shield.items() if k != "rules"}
        for site, raw in _figures(doc, thresholds, ("shield",)):
            for tag, factor in SHIELD_FACTORS:
                _scale(add, doc, "scale-shield", site, raw, tag, factor)
        for i in range(len(shield.get("rules", []))):

            def drop_shield_rule(d: dict[str, Any], i: int = i) -> None:
                delete_at(d, ("shield", "rules", i))

            add(
                f"drop-shield-rule:{i}",
                "drop-shield-rule",
                _dropped_rule_text(shield.get("rules", []), i),
                drop_shield_rule,
            )


def _world_mutants(doc: dict[str, Any], add: Add) -> None:
    """Environment rules and effects dropped."""
    # environment rules dropped
    for i, rule in enumerate(doc.get("environment", [])):

        def drop_rule(d: dict[str, Any], i: int = i) -> None:
            delete_at(d, ("environment", i))

        add(
            f"drop-rule:{rule.get('id', i)}",
            "drop-rule",
            f"environment rule {rule.get('id')} ('{rule.get('rule')}') dropped",
            drop_rule,
        )
    # effects dropped
    for fname, f in doc.get("functions", {}).items():
        for var in list(f.get("effect", {})):

            def drop_effect(d: dict[str, Any], fname: str = fname, var: str = var) -> None:
                delete_at(d, ("functions", fname, "effect", var))

            add(
                f"drop-effect:{fname}.{var}",
                "drop-effect",
                f"{fname} no longer sets {var}",
                drop_effect,
            )


def _enabling_mutants(doc: dict[str, Any], add: Add) -> None:
    """Functions made dead, and functions allowed to clear a latch."""
    # functions made dead (their guard never holds): only existential properties object
    for fname in doc.get("functions", {}):

        def kill(d: dict[str, Any], fname: str = fname) -> None:
            d["functions"][fname]["requires"] = "false"

        add(f"dead-guard:{fname}", "dead-guard", f"{fname} is never enabled", kill)
    # functions that clear latches (those not allowed while latched are also let run then)
    for latch in (p for p in doc.get("properties", []) if p.get("kind") == "latch"):
        flag = latch["flag"]
        for fname in doc.get("functions", {}):
            allowed = fname in latch.get("allowed", [])

            def clear(
                d: dict[str, Any], fname: str = fname, flag: str = flag, allowed: bool = allowed
            ) -> None:
                fn = d["functions"][fname]
                fn.setdefault("effect", {})[flag] = False
                if not allowed:
                    fn["requires"] = f"{flag} or ({guard_text(fn['requires'])})"

            how = "clears" if allowed else "may run while it is set and clears"
            add(f"clear-latch:{fname}.{flag}", "clear-latch", f"{fname} {how} {flag}", clear)


_FAMILIES: tuple[Callable[[dict[str, Any], Add], None], ...] = (
    _guard_mutants,
    _constant_mutants,
    _time_and_shield_mutants,
    _world_mutants,
    _enabling_mutants,
)
"""The operator families, in the order their mutants are listed."""


TIME_FACTORS: tuple[tuple[str, Fraction], ...] = (("x1.5", Fraction(3, 2)), ("x2", Fraction(2)))
"""How ``scale-time`` scales each figure of the time section (each is an upper bound)."""
SHIELD_FACTORS: tuple[tuple[str, Fraction], ...] = (("x0.5", Fraction(1, 2)), ("x2", Fraction(2)))
"""How ``scale-shield`` scales each threshold of the shield (both ways)."""


def _figures(
    doc: Mapping[str, Any], node: Any, path: tuple[str | int, ...]
) -> Iterator[tuple[tuple[str | int, ...], Any]]:
    """(path, raw) for every figure under ``node``: a number, or an expression over constants.

    Mappings are walked in order; lists (command components, rules) and other text (names)
    hold no figure. Zero is skipped: scaled, it stays the same.
    """
    if isinstance(node, Mapping):
        for key, value in node.items():
            yield from _figures(doc, value, (*path, key))
        return
    if isinstance(node, bool):
        return
    if isinstance(node, int | float):
        if node != 0:
            yield path, node
        return
    if isinstance(node, str):
        try:
            tree = parse(node)
        except SpecError:
            return
        names = {n.ident for n in walk(tree) if isinstance(n, Name)}
        if names and names <= set(doc.get("constants", {})):
            yield path, node


def _dropped_rule_text(rules: list[Any], i: int) -> str:
    """What dropping shield rule ``i`` leaves: the later rules that may claim its components."""

    def name(rule: Mapping[str, Any]) -> str:
        return str(rule.get("function") or "refusal")

    mine = set(rules[i].get("components", []))
    later = [
        f"{j} ({name(r)})"
        for j, r in enumerate(rules)
        if j > i and mine & set(r.get("components", []))
    ]
    rest = (
        f"later rules may claim them: {', '.join(later)}" if later else "no later rule claims them"
    )
    return f"shield rule {i} ({name(rules[i])} on {', '.join(sorted(mine))}) dropped; {rest}"


def _scale(
    add: Add,
    doc: Mapping[str, Any],
    operator: str,
    where: tuple[str | int, ...],
    raw: Any,
    tag: str,
    factor: Fraction,
) -> None:
    """Add the mutant with the figure at ``where`` (``raw`` in ``doc``) scaled by ``factor``."""
    label = ".".join(str(p) for p in where[1:])
    if isinstance(raw, str):
        text = f"({raw}) * {format_value(factor)}"

        def write(d: dict[str, Any]) -> None:
            _setter(where)(d, text)

        desc = f"{where[0]}.{label} = {raw} becomes {text}"
    else:
        value = exact_at(doc, where)
        assert value is not None  # a number: _figures read it there
        new = value * factor
        exact: int | Fraction = int(new) if isinstance(value, int) and new.denominator == 1 else new

        def write(d: dict[str, Any]) -> None:
            set_number(d, where, exact)

        desc = f"{where[0]}.{label} = {format_value(value)} becomes {format_value(exact)}"
    add(f"{operator}:{label}{tag}", operator, desc, write)
