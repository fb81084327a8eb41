"""Spec strength: mutate a spec, prove every mutant, and score how many the properties catch.

A mutant is the spec with one small change of the kind a careless edit makes: a guard clause
or conjunct dropped, a comparison flipped or loosened, a constant shifted, an environment rule
or an effect dropped, a function allowed to clear a latch, a figure of the time base scaled
up, a shield threshold scaled or a shield rule dropped. A mutant is *killed* when some
property is REFUTED for it; a *surviving* mutant is a change the properties would not catch,
which a reviewer should look at (it may be harmless, or a property may be missing).

A mutant is *equivalent* when Z3 proves it the same transition system as the original on the
reachable states (:mod:`medvla_safety.prove.equivalence`), or the same on every state the gate
judges (floats); no property can kill it, so it is excluded from the score, with its proof.
Mutants of the time base and the shield, which the transition system does not contain, are
never cleared that way: they are proved in full (see :func:`_judge_beyond`).

Each mutant is also sorted by what it changes: the *design* (guards, effects on gate-visible
variables, the constants they read, the time base, the shield), the *requirement* (constants
only properties read) or the *assumptions* about the world (environment rules, assumptions,
domains of observed and hidden variables, effects on hidden variables). The score is over
non-equivalent design mutants; the other two are reported apart.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, Literal

from pydantic import Field, model_validator

from medvla_safety.artefact import Artefact
from medvla_safety.errors import SpecError
from medvla_safety.expr.nodes import And, Cmp, Expr, Kind, Name, children, walk
from medvla_safety.expr.parse import parse
from medvla_safety.expr.text import format_value, to_text
from medvla_safety.spec.document import delete_at, exact_at, set_number
from medvla_safety.spec.ref import SpecRef

__all__ = [
    "Mutant",
    "MutantEntry",
    "MutantResult",
    "MutationArtefact",
    "MutationReport",
    "mutants",
    "run_mutation",
]

Status = Literal["killed", "survived", "unknown", "invalid", "equivalent"]
STATUSES: tuple[Status, ...] = ("killed", "survived", "unknown", "invalid", "equivalent")
JUDGED: tuple[Status, ...] = ("killed", "survived", "unknown")
"""The statuses that count towards the score (invalid and equivalent mutants do not)."""
Category = Literal["design", "requirement", "assumption", "identical"]
CATEGORIES: tuple[Category, ...] = ("design", "requirement", "assumption", "identical")


def score_of(counts: Mapping[str, int]) -> float | None:
    """Killed / (killed + survived + unknown); None when no mutant was judged."""
    judged = sum(counts.get(s, 0) for s in JUDGED)
    return counts.get("killed", 0) / judged if judged else None


_FLIP = {"<": ">=", "<=": ">", ">": "<=", ">=": "<", "==": "!=", "!=": "=="}
_BOUNDARY = {"<": "<=", ">": ">=", "<=": "<", ">=": ">"}


@dataclass(frozen=True)
class Mutant:
    """One mutated spec document.

    Attributes:
        id: A stable id, e.g. ``drop-clause:INSERT.requires[3]``.
        operator: The kind of change.
        description: What changed, for people.
        doc: The mutated document.
    """

    id: str
    operator: str
    description: str
    doc: dict[str, Any]


@dataclass(frozen=True)
class MutantResult:
    """How one mutant fared."""

    id: str
    operator: str
    description: str
    status: Status
    killed_by: tuple[str, ...] = ()
    detail: str = ""
    seconds: float = 0.0
    category: Category = "design"
    change: str = ""
    equivalence: dict[str, Any] | None = None
    cpu_seconds: float = 0.0

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready form."""
        return dataclasses.asdict(self)


@dataclass(frozen=True, kw_only=True)
class MutationReport:
    """Every mutant's fate and the mutation score."""

    spec: SpecRef
    results: tuple[MutantResult, ...]
    seconds: float
    seed: int = 0
    original: dict[str, Any] = dataclasses.field(default_factory=dict)
    """How the original spec proved: its verdict and the lemmas equivalence proofs used."""
    killers: str = "all"
    """``all``: ``killed_by`` lists every property a shallow search refutes; ``first``: one."""

    def count(self, status: Status, category: Category | None = "design") -> int:
        """How many mutants (of ``category``; None: all) ended with ``status``."""
        return sum(
            r.status == status and (category is None or r.category == category)
            for r in self.results
        )

    def category_counts(self) -> dict[str, dict[str, int]]:
        """Each category's count of each status."""
        return {c: {s: self.count(s, c) for s in STATUSES} for c in CATEGORIES}

    @property
    def score(self) -> float:
        """Killed / (killed + survived + unknown) over the non-equivalent design mutants."""
        score = score_of({s: self.count(s) for s in STATUSES})
        return 1.0 if score is None else score

    @property
    def raw_score(self) -> float:
        """Killed / every mutant that loads (the score before equivalence and categories)."""
        loaded = [r for r in self.results if r.status != "invalid"]
        return sum(r.status == "killed" for r in loaded) / len(loaded) if loaded else 1.0

    @property
    def restrictive(self) -> int:
        """Surviving design mutants that only make guards stricter (tighter guards)."""
        return sum(
            r.status == "survived" and r.category == "design" and r.change == "tighter guard"
            for r in self.results
        )

    @property
    def adjusted_score(self) -> float:
        """The score without the design survivors that only make guards stricter."""
        judged = self.count("killed") + self.count("survived") + self.count("unknown")
        judged -= self.restrictive
        return self.count("killed") / judged if judged else 1.0

    @property
    def survivors(self) -> list[MutantResult]:
        """The mutants no property caught."""
        return [r for r in self.results if r.status == "survived"]

    def to_json(self) -> dict[str, Any]:
        """The ``mutation.json`` document (checked against :class:`MutationArtefact`)."""
        return self.artefact().model_dump(mode="json")

    def artefact(self) -> MutationArtefact:
        """This report as the typed ``mutation.json`` artefact."""
        categories = self.category_counts()
        return MutationArtefact.model_validate(
            {
                "spec": self.spec.to_json(),
                "score": round(self.score, 4),
                "adjusted_score": round(self.adjusted_score, 4),
                "stricter_survivors": self.restrictive,
                "counts": {s: self.count(s, None) for s in STATUSES},
                "seconds": round(self.seconds, 3),
                "results": [r.to_json() for r in self.results],
                "raw_score": round(self.raw_score, 4),
                "seed": self.seed,
                "categories": categories,
                "equivalent": self.count("equivalent", None),
                "non_equivalent": sum(
                    categories["design"][s] for s in ("killed", "survived", "unknown")
                ),
                "requirement_only": sum(
                    categories["requirement"][s] for s in ("killed", "survived", "unknown")
                ),
                "assumption_only": sum(
                    categories["assumption"][s] for s in ("killed", "survived", "unknown")
                ),
                "original": self.original,
                "cpu_seconds": round(sum(r.cpu_seconds for r in self.results), 3),
                "killers": self.killers,
            }
        )


class MutantEntry(Artefact):
    """One mutant's fate (``results[i]`` in ``mutation.json``)."""

    id: str = ""
    operator: str = "?"
    description: str = ""
    status: str = ""
    killed_by: list[str] = Field(default_factory=list)
    detail: str = ""
    seconds: float = 0.0
    category: str = "design"
    """``design``, ``requirement``, ``assumption`` or ``identical`` (older files: design)."""
    change: str = ""
    """What the mutant changes: ``looser guard``, ``dropped effect``, ``weakened requirement``…"""
    equivalence: dict[str, Any] | None = None
    """The equivalence proof (queries and verdict) when one was attempted."""
    cpu_seconds: float = 0.0
    """CPU time the worker spent on this mutant (``seconds`` is wall time, which load inflates)."""

    @property
    def review(self) -> bool:
        """True when the analysis flags this mutant for a person to review."""
        return "review" in self.detail.lower()


class MutationArtefact(Artefact):
    """A mutation analysis as written to ``mutation.json``; the CLI and the report read it.

    ``counts`` is recomputed from the results when a file lacks it, so every reader sees the
    same figures.

    Example:
        >>> art = MutationArtefact.model_validate(
        ...     {"spec": {"id": "x-v1", "version": "1.0.0", "sha256": "0" * 64},
        ...      "results": [{"operator": "flip", "status": "killed"}]})
        >>> art.counts["killed"], art.by_operator()["flip"]["score"]
        (1, 1.0)
    """

    spec: SpecRef
    score: float | None = None
    adjusted_score: float | None = None
    stricter_survivors: int | None = None
    counts: dict[str, int] = Field(default_factory=dict)
    seconds: float = 0.0
    results: list[MutantEntry] = Field(default_factory=list)
    raw_score: float | None = None
    """Killed / every mutant that loads, before equivalence and categories (issue 12)."""
    seed: int | None = None
    """The solver seed of every proof and equivalence query (None: an older file)."""
    categories: dict[str, dict[str, int]] = Field(default_factory=dict)
    """Each category's (design, requirement, assumption, identical) count of each status."""
    equivalent: int | None = None
    """Mutants proved equivalent (excluded from the score, each with its proof)."""
    non_equivalent: int | None = None
    """Non-equivalent design mutants judged: the score's denominator."""
    requirement_only: int | None = None
    """Mutants that change only constants the properties read (reported apart)."""
    assumption_only: int | None = None
    """Mutants that change only the world assumptions (reported apart)."""
    original: dict[str, Any] = Field(default_factory=dict)
    """The original spec's proof verdict and the lemmas the equivalence proofs used."""
    cpu_seconds: float | None = None
    """CPU time of all the workers' judging (the original's proof in the parent aside)."""
    killers: str | None = None
    """``all`` (each killed mutant lists every property a shallow search refutes), ``first``
    (only the first: per-property kills are not counted) or None (an older file: all)."""

    @model_validator(mode="before")
    @classmethod
    def _counted(cls, data: Any) -> Any:
        if isinstance(data, dict) and not data.get("counts"):
            statuses = [r.get("status") for r in data.get("results") or [] if isinstance(r, dict)]
            data = {**data, "counts": {s: statuses.count(s) for s in STATUSES}}
        return data

    def with_status(self, *statuses: str) -> list[MutantEntry]:
        """The mutants that ended with one of ``statuses``, in order."""
        return [r for r in self.results if r.status in statuses]

    def by_operator(self) -> dict[str, dict[str, Any]]:
        """Per operator (in order of appearance): each status's count, the total and the score."""
        table: dict[str, dict[str, int]] = {}
        for r in self.results:
            row = table.setdefault(r.operator, dict.fromkeys(STATUSES, 0))
            row[r.status] = row.get(r.status, 0) + 1
        return {
            op: {**row, "total": sum(row.values()), "score": score_of(row)}
            for op, row in table.items()
        }


# ---- expression mutations -------------------------------------------------------------------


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

    ``doc`` is a :func:`~medvla_safety.spec.document.spec_document` (or a YAML mapping);
    constants are shifted from their exact numerals and edits keep those numerals in step.
    """
    out: list[Mutant] = []

    def add(mid: str, op: str, desc: str, change: Callable[[dict[str, Any]], None]) -> None:
        d = copy.deepcopy(doc)
        change(d)
        out.append(Mutant(mid, op, desc, d))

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
                    fn["requires"] = f"{flag} or ({_guard_text(fn['requires'])})"

            how = "clears" if allowed else "may run while it is set and clears"
            add(f"clear-latch:{fname}.{flag}", "clear-latch", f"{fname} {how} {flag}", clear)
    return out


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
    add: Callable[[str, str, str, Callable[[dict[str, Any]], None]], None],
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


def _guard_text(requires: Any) -> str:
    items = requires if isinstance(requires, list) else [requires]
    texts = [i if isinstance(i, str) else i.get("expr", "true") for i in items]
    return " and ".join(f"({t})" for t in texts)


def guard_direction(original: Any, mutant: Any) -> str:
    """How a mutant's guards relate to the original's, over every state in the domains.

    Returns ``stricter`` (every mutated guard implies the original: the mutant only removes
    behaviour, which no safety property can object to), ``looser`` (some mutated guard allows
    a state the original forbids), ``changed`` (both), ``same`` (the guards are equivalent) or
    ``unknown`` (the solver could not tell).
    """
    from medvla_safety._z3 import z3
    from medvla_safety.prove.encoding import Encoding
    from medvla_safety.prove.solver import SolverOptions, make_solver

    def texts(spec: Any) -> dict[str, str]:
        return {
            n: to_text(a.guard, expand=True, constants_as_values=True)
            for n, a in spec.functions.items()
        }

    if texts(original) == texts(mutant):
        return "same"  # the same guards, written out in full: no solver needed
    enc_o, enc_m = Encoding(original), Encoding(mutant)
    # one context: translate the mutant's terms over the original's variables
    ctx = enc_o.ctx
    s = enc_o.vars("g")
    facts = [c for _, c in enc_o.state_facts(s)]
    looser = stricter = False
    for name in original.function_names:
        if name not in mutant.functions:
            continue
        g_o = enc_o.guard(original.functions[name], s)
        m_terms = enc_m.vars("g")
        g_m = enc_m.guard(mutant.functions[name], m_terms)
        g_m = z3.substitute(
            g_m.translate(ctx), *[(m_terms[n].translate(ctx), s[n]) for n in s if n in m_terms]
        )
        for claim, flag in (
            (z3.And(g_m, z3.Not(g_o)), "looser"),
            (z3.And(g_o, z3.Not(g_m)), "stricter"),
        ):
            solver = make_solver(SolverOptions(timeout_ms=2000), ctx)
            solver.add(*facts, claim)
            res = solver.check()
            if res == z3.unknown:
                return "unknown"
            if res == z3.sat:
                if flag == "looser":
                    looser = True
                else:
                    stricter = True
    if looser and stricter:
        return "changed"
    return "looser" if looser else ("stricter" if stricter else "same")


def _parts(spec: Any) -> dict[str, str]:
    """The spec's design, assumptions and requirement as text (constants written as values)."""

    def t(e: Expr | None) -> str:
        return "" if e is None else to_text(e, expand=True, constants_as_values=True)

    design: list[Any] = [t(c.expr) for c in spec.init]
    assumption: list[Any] = [(r.id, t(r.expr)) for r in spec.environment]
    assumption += [(a.id, t(a.expr)) for a in spec.assumptions]
    for n, v in spec.variables.items():
        (design if v.kind == "controlled" else assumption).append((n, v.lo, v.hi))
    for a in spec.actions:
        design.append((a.label, t(a.guard)))
        for e in a.effects:
            part = assumption if spec.variables[e.var].kind == "hidden" else design
            part.append((a.label, e.var, e.kind, tuple(t(x) for x in e.exprs)))
    requirement = [
        (
            p.id,
            p.kind,
            t(p.condition),
            t(p.measure),
            t(p.restores),
            p.within,
            p.function,
            p.functions,
            p.allowed,
            p.cleared_by,
            p.flag,
            p.depth,
            getattr(p, "during_execution", False),
        )
        for p in spec.properties
    ]
    # the time base and the shield are not in the transition system: what reads them (the
    # during_execution proofs, the shield's derived properties, the gate) is proved apart
    beyond = {part: repr(getattr(spec, attr, None)) for part, attr in BEYOND.items()}
    shield = getattr(spec, "shield", None)
    if shield is not None:  # a continues rule's condition is its derived property's too
        rules = tuple(dataclasses.replace(r, requires=None, requires_text="") for r in shield.rules)
        shield = dataclasses.replace(shield, rules=rules)
    return {
        "core": repr(design),
        "shield_mapping": repr(shield),
        "design": repr((design, tuple(beyond.values()))),
        "assumption": repr(assumption),
        "requirement": repr(requirement),
        **beyond,
        **{f"property:{r[0]}": repr(r) for r in requirement},
    }


BEYOND = {"time": "timing", "shield": "shield"}
"""The compiled spec's parts outside the transition system the equivalence proofs compare
(part -> attribute of the spec). A mutant of them counts as a design mutant."""


def category_of(original: Any, mutant: Any) -> Category:
    """What a mutant changes: the design, only the assumptions, only the requirement, nothing.

    The design is the guards, the initial condition, controlled domains and the effects on
    gate-visible variables; the assumptions are the environment rules, the assumptions
    (perception bounds), the domains of observed and hidden variables and the effects on
    hidden variables (the world's response); the requirement is the properties. Each is
    compared as text with constants and definitions written out.
    """
    return _category(_parts(original), _parts(mutant))


def _category(a: Mapping[str, str], b: Mapping[str, str]) -> Category:
    """:func:`category_of` from the two specs' :func:`_parts`."""
    for part in ("design", "assumption", "requirement"):
        if a[part] != b[part]:
            return part
    return "identical"


def _change(
    original: Any, mutant: Any, operator: str, description: str, category: str, status: str
) -> tuple[str, str]:
    """(what the mutant changes, a note for the reviewer)."""
    if category == "requirement":
        if status == "killed":
            return "stricter requirement", "the design no longer meets the changed requirement"
        return (
            "weakened requirement constant",
            "the requirement changed and the design still meets it (weaker, or not binding)",
        )
    if category == "assumption":
        what = {
            "drop-rule": "dropped environment rule",
            "drop-effect": "dropped effect on a hidden variable (the world's response)",
        }.get(operator, "changed world assumption")
        if status == "killed":
            return what, "a proof relies on this assumption"
        return what, "no property relies on this assumption about the world"
    if operator == "drop-effect":
        return "dropped effect", f"{description}: REVIEW, no property depends on this effect"
    if operator == "clear-latch":
        return "latch cleared by a function", "REVIEW: no property catches it"
    if status == "killed":
        # a killed mutant needs no review: its guard direction is not worth the queries
        return {
            "drop-clause": "looser guard",
            "drop-conjunct": "changed guard",
            "dead-guard": "function never enabled",
        }.get(operator, "changed guard or constant"), ""
    try:
        direction = guard_direction(original, mutant)
    except Exception as exc:  # a label is advice; it never fails the analysis
        return "not classified", f"not classified ({type(exc).__name__})"
    label = {
        "stricter": "tighter guard",
        "looser": "looser guard",
        "changed": "changed guard (looser and tighter)",
        "same": "changed effect (guards unchanged)",
    }.get(direction, "guard change not classified")
    if direction == "stricter":
        note = "stricter guards only: it removes behaviour no safety property objects to; REVIEW"
    elif direction == "looser":
        note = "LOOSER guards that no property catches: REVIEW the properties"
    else:
        note = f"{label}: REVIEW"
    return label, note


EXISTENTIAL = ("live", "reachable", "recovery")
"""Property kinds that can fail when behaviour is removed (they need some run to exist)."""

_ORIGINALS: dict[str, tuple[Any, list[tuple[str, Expr]], Any, dict[str, str]]] = {}
"""Per worker process: the original spec and its lemmas, by its document's hash (loaded once)."""


def _original(job: Mapping[str, Any]) -> tuple[Any, list[tuple[str, Expr]], Any, dict[str, str]]:
    """The original spec, its lemmas, an equivalence checker and its parts (built once)."""
    from medvla_safety.prove import SolverOptions
    from medvla_safety.prove.checks import lemma_of
    from medvla_safety.prove.equivalence import EquivalenceChecker
    from medvla_safety.spec import load_spec

    key = job["original_key"]
    if key not in _ORIGINALS:
        spec = load_spec(job["original"])
        proved = set(job["lemmas"])
        lemmas = [
            (p.id, lemma)
            for p in spec.properties
            if p.id in proved and (lemma := lemma_of(spec, p)) is not None
        ]
        options = SolverOptions(**job["options"])
        options = dataclasses.replace(options, timeout_ms=min(options.timeout_ms, 5000))
        _ORIGINALS.clear()
        checker = EquivalenceChecker(spec, lemmas, options)
        _ORIGINALS[key] = (spec, lemmas, checker, _parts(spec))
    return _ORIGINALS[key]


_WORKER_MODULES = (
    "medvla_safety.mutate",
    "medvla_safety.prove",
    "medvla_safety.prove.checks",
    "medvla_safety.prove.equivalence",
    "medvla_safety.spec",
)
"""What a worker judging mutants imports: loaded while the parent proves the original."""


def _judge(args: tuple[dict[str, Any], dict[str, Any]]) -> dict[str, Any]:
    """Judge one mutant in a worker process, with the CPU time it took."""
    import time

    cpu = time.process_time()
    out = _judge_one(args)
    return {**out, "cpu_seconds": time.process_time() - cpu}


def _judge_one(args: tuple[dict[str, Any], dict[str, Any]]) -> dict[str, Any]:
    """Judge one mutant (runs in a worker process).

    Design and assumption mutants are first checked for equivalence over the rationals: an
    equivalent one cannot be killed and is not proved. The rest are proved, stopping at the
    first refutation; a survivor (or a mutant killed over the rationals only) is then checked
    for equivalence on floats, the states the gate judges.
    """
    import time

    from medvla_safety.prove import SolverOptions, prove
    from medvla_safety.spec import load_spec

    doc, job = args
    start = time.perf_counter()
    out: dict[str, Any] = {"killed_by": [], "detail": "", "equivalence": None, "change": ""}
    try:
        mutant = load_spec(doc)
    except SpecError as exc:
        return {**out, "status": "invalid", "detail": str(exc.first), "seconds": 0.0}
    original, lemmas, checker, parts_o = _original(job)
    options = SolverOptions(**job["options"])
    parts_m = _parts(mutant)
    category = _category(parts_o, parts_m)
    out["category"] = category
    if category == "identical":
        proof = {
            "verdict": "equivalent",
            "over": "rationals",
            "method": "the same compiled spec (constants and definitions written out)",
            "queries": [],
        }
        return {
            **out,
            "status": "equivalent",
            "equivalence": proof,
            "change": "no change to the compiled spec",
            "detail": "proved equivalent: the compiled spec is unchanged",
            "seconds": time.perf_counter() - start,
        }
    if _beyond_transitions(parts_o, parts_m):
        fate = _judge_beyond(original, mutant, job, options, parts_o, parts_m)
        return {**out, **fate, "seconds": time.perf_counter() - start}
    # a change to a definition the properties read too changes the requirement as well:
    # the same transition system then does not settle the verdicts, so it is proved
    same_requirement = parts_o["requirement"] == parts_m["requirement"]
    if category != "requirement":
        eq = checker.check(mutant)
        out["equivalence"] = eq.to_json()
        if eq.verdict == "equivalent" and same_requirement:
            return {
                **out,
                "status": "equivalent",
                "change": "equivalent transition system",
                "detail": eq.summary(),
                "seconds": time.perf_counter() - start,
            }
    changed: set[str] | None = None
    if category == "requirement":
        # the design and the assumptions are the original's: the properties whose text did
        # not change keep the original's PROVED verdicts, so only the changed ones are proved
        changed = {
            p.id
            for p in mutant.properties
            if parts_o.get(f"property:{p.id}") != parts_m[f"property:{p.id}"]
        }
    seeded: list[tuple[str, Expr]] = []
    if category == "assumption":
        # a mutant that only removes behaviour (tighter assumptions, a world that does less)
        # keeps every property about all reachable states or steps — its guards are the
        # original's — so only the existential ones (witnesses, recovery) are proved, from
        # the original's invariants, which hold in every state it reaches
        inc = checker.check(mutant, included=True)
        out["equivalence"] = {**(out["equivalence"] or {}), "included": inc.to_json()}
        if inc.verdict == "equivalent":
            changed = {p.id for p in mutant.properties if p.kind in EXISTENTIAL}
            seeded = lemmas
    report = prove(
        mutant,
        options,
        only=changed,
        first_refutation=job.get("killers") == "first",
        until_refuted=job.get("killers") != "first",
        lemmas=seeded,
        float_models=False,  # the verdicts decide a mutant's fate; its traces are not kept
    )
    refuted = [r for r in report.results if r.verdict.value == "REFUTED"]
    unknown = [r.id for r in report.results if r.verdict.value == "UNKNOWN"]
    status = "killed" if refuted else ("unknown" if unknown else "survived")
    if out["equivalence"] is not None and out["equivalence"]["verdict"] == "equivalent":
        if status != "killed":  # the same transition system, and the changed properties hold
            return {
                **out,
                "status": "equivalent",
                "change": "equivalent transition system (its properties changed and hold)",
                "detail": "proved equivalent over the rationals; the changed properties hold",
                "seconds": time.perf_counter() - start,
            }
    elif category != "requirement" and (
        status != "killed" or _witness_off_floats(original, out["equivalence"])
    ):
        # the gate judges floats: equal there, the mutant is no change it could notice (and
        # then a refutation can only be one over the rationals)
        eqf = checker.check(mutant, floats=True)
        if eqf.verdict == "equivalent":
            return {
                **out,
                "status": "equivalent",
                "equivalence": eqf.to_json(),
                "killed_by": [r.id for r in refuted],
                "change": "equivalent on every float state",
                "detail": eqf.summary() + (" (refuted over the rationals only)" if refuted else ""),
                "seconds": time.perf_counter() - start,
            }
        out["equivalence"] = {**(out["equivalence"] or {}), "floats": eqf.to_json()}
    change, note = _change(original, mutant, job["operator"], job["description"], category, status)
    detail = note if status == "survived" else ""
    if status == "unknown":
        detail = f"undecided: {', '.join(unknown)}"
    return {
        **out,
        "status": status,
        "killed_by": [r.id for r in refuted],
        "change": change,
        "detail": detail,
        "seconds": time.perf_counter() - start,
    }


def _beyond_transitions(parts_o: Mapping[str, str], parts_m: Mapping[str, str]) -> bool:
    """True when a mutant must be judged by :func:`_judge_beyond`, not by equivalence.

    That is when it changes the time base, or the shield beyond its ``continues`` rules'
    conditions, or only the shield: a changed condition that comes with a change to the
    transition system (a definition both read) is judged as that change is, since the
    condition is also the derived ``shield-continues-*`` property's, in the requirement.
    """
    if parts_o["time"] != parts_m["time"] or parts_o["shield_mapping"] != parts_m["shield_mapping"]:
        return True
    return parts_o["shield"] != parts_m["shield"] and all(
        parts_o[p] == parts_m[p] for p in ("core", "assumption")
    )


SHIELD_FILTERS = ("deadband", "event_threshold")
"""The shield's fields that only decide whether a component is a command at all."""

FORWARDED_CHECK = "tests/policy/e2e/test_shield.py::test_the_shield_forwards_only_what_it_judged"
"""The test of the claim a filter-only shield mutant's equivalence rests on."""


def _judge_beyond(
    original: Any,
    mutant: Any,
    job: Mapping[str, Any],
    options: Any,
    parts_o: Mapping[str, str],
    parts_m: Mapping[str, str],
) -> dict[str, Any]:
    """Judge a mutant of the time base or the shield, parts the transition system lacks.

    The equivalence proofs compare transition systems, so they cannot clear such a mutant:
    it is proved in full (the ``during_execution`` properties read the time base, the
    shield's derived ``shield-continues-*`` invariants its ``continues`` rules) and killed
    or surviving as any other. Only one that changes nothing but the shield's deadbands or
    event threshold is *equivalent*, without a proof: the prover reads neither (the compiled
    spec is otherwise the original's), they decide only whether a component is a command at
    all, and the shielded controller forwards only the components the shield judged (the
    rest are zeroed: :data:`FORWARDED_CHECK`), so every command that reaches the plant went
    through the same rules and the same gate.
    """
    from medvla_safety.prove import prove

    beyond = [part for part in BEYOND if parts_o[part] != parts_m[part]]
    base: dict[str, Any] = {"category": "design", "killed_by": [], "equivalence": None}
    if _filters_only(original, mutant, parts_o, parts_m, beyond):
        proof: dict[str, Any] = {
            "verdict": "equivalent",
            "over": "forwarded commands",
            "method": (
                f"only the shield's {' / '.join(SHIELD_FILTERS)} changed: no property reads "
                "them (the rest of the compiled spec is the original's), and the shielded "
                "controller forwards only the components the shield judged, through the same "
                f"rules and gate ({FORWARDED_CHECK})"
            ),
            "queries": [],
            "check": FORWARDED_CHECK,
        }
        return {
            **base,
            "status": "equivalent",
            "equivalence": proof,
            "change": "shield deadband or event threshold (only judged components are forwarded)",
            "detail": "equivalent: " + proof["method"],
        }
    if "time" in beyond:
        change = "weaker time base (longer window or faster drift)"
        note = (
            "REVIEW: every property still holds with the longer window or faster drift: the "
            "margin absorbs it (state the margin as a property, or accept the slack)"
        )
    elif job["operator"] == "drop-shield-rule":
        change = "dropped shield rule"
        note = (
            "REVIEW: what a command amounts to is outside the proved model: no property reads "
            "the shield's rules but its continues rules' requires, and no shield requirement "
            "(shield.requirements) names a command the dropped rule decided"
        )
    elif job["operator"] == "scale-shield":
        change = "changed shield threshold"
        note = (
            "REVIEW: the shield's heights are outside the proved model: no property reads "
            "them, and no shield requirement (shield.requirements) names a command the change "
            "decides otherwise"
        )
    else:
        change = "changed shield condition"
        note = (
            "REVIEW: no property needs this part of the condition a continuing command is "
            "judged by (shield-continues-* reads the function's action properties)"
        )
    report = prove(
        mutant,
        options,
        first_refutation=job.get("killers") == "first",
        until_refuted=job.get("killers") != "first",
        float_models=False,  # the verdicts decide a mutant's fate; its traces are not kept
    )
    refuted = [r.id for r in report.results if r.verdict.value == "REFUTED"]
    unknown = [r.id for r in report.results if r.verdict.value == "UNKNOWN"]
    if refuted:
        return {**base, "status": "killed", "killed_by": refuted, "change": change, "detail": ""}
    if unknown:
        return {
            **base,
            "status": "unknown",
            "change": change,
            "detail": f"undecided: {', '.join(unknown)}",
        }
    return {**base, "status": "survived", "change": change, "detail": note}


def _filters_only(
    original: Any,
    mutant: Any,
    parts_o: Mapping[str, str],
    parts_m: Mapping[str, str],
    beyond: list[str],
) -> bool:
    """True when the mutant changes nothing but the shield's :data:`SHIELD_FILTERS`."""
    if beyond != ["shield"] or original.shield is None or mutant.shield is None:
        return False
    if any(parts_o[p] != parts_m[p] for p in ("core", "assumption", "requirement")):
        return False
    kept = {f: getattr(original.shield, f) for f in SHIELD_FILTERS}
    return bool(dataclasses.replace(mutant.shield, **kept) == original.shield)


def _witness_off_floats(spec: Any, proof: Mapping[str, Any] | None) -> bool:
    """True when the state where the mutant differs has a gate-visible real no float equals.

    Then the difference may exist over the rationals only, so the mutant is checked on
    floats too (a refutation at such a point — a boundary no float lies on — is no change the
    gate could notice). A witness of floats is a float state where the two differ.
    """
    witness = (proof or {}).get("witness") or {}
    reals = [
        n for n, v in spec.variables.items() if v.kind != "hidden" and v.type.kind is Kind.REAL
    ]
    for state in witness.values():
        if isinstance(state, Mapping) and any(isinstance(state.get(n), str) for n in reals):
            return True
    return False


def run_mutation(
    spec_doc: dict[str, Any],
    *,
    executor: Any = None,
    options: dict[str, Any] | None = None,
    progress: Callable[[int, int], None] | None = None,
    only: Callable[[Mutant], bool] | None = None,
    killers: Literal["all", "first"] = "all",
) -> MutationReport:
    """Generate, prove and score the mutants of a spec document.

    Args:
        spec_doc: The spec document: a
            :func:`~medvla_safety.spec.document.spec_document` (exact numerals kept) or a
            YAML mapping.
        executor: Where to judge the mutants (default: local processes).
        options: ``SolverOptions`` fields for every proof (``seed`` is recorded).
        progress: Called as ``progress(done, total)``.
        only: Keep just the mutants this returns True for.
        killers: ``all`` (every property a shallow search refutes is listed in
            ``killed_by``, so each property's kills count: the traceability matrix and the
            assurance case read them) or ``first`` (stop at the first refutation: faster,
            but ``killed_by`` then names one property, and per-property kills are not
            counted).
    """
    import time

    from medvla_safety.executor import LocalExecutor
    from medvla_safety.spec import load_spec

    start = time.perf_counter()
    original = load_spec(spec_doc)
    executor = executor or LocalExecutor()
    if isinstance(executor, LocalExecutor):
        # the workers start (and import the prover) while this process proves the original
        executor.start(_WORKER_MODULES)
    try:
        return _run_mutation(original, executor, options, progress, only, killers, start)
    finally:
        if isinstance(executor, LocalExecutor):
            executor.close()  # workers no map used (this raised first)


def _run_mutation(
    original: Any,
    executor: Any,
    options: dict[str, Any] | None,
    progress: Callable[[int, int], None] | None,
    only: Callable[[Mutant], bool] | None,
    killers: Literal["all", "first"],
    start: float,
) -> MutationReport:
    """:func:`run_mutation` once the spec has loaded and the executor is chosen."""
    import time

    from medvla_safety.prove import SolverOptions, prove
    from medvla_safety.prove.checks import lemma_of
    from medvla_safety.spec.document import spec_document

    doc = spec_document(original)
    todo = [m for m in mutants(doc) if only is None or only(m)]
    # deep enough to reach the end of a run's budget, so budget mutants are decided
    opts = {"bmc_depth": 16, **(options or {})}
    solver_options = SolverOptions(**opts)
    # the original's proved invariants: the equivalence proofs' reachable-state lemmas
    base = prove(original, solver_options)
    proved = [r.id for r in base.results if r.verdict.value == "PROVED"]
    lemma_ids = [p.id for p in original.properties if p.id in proved and lemma_of(original, p)]
    job = {
        "original": doc,
        # the cache key of the workers' copy: the document as written (the canonical sha256
        # ignores the order of variables and functions, which the encodings compared share)
        "original_key": hashlib.sha256(json.dumps(doc).encode()).hexdigest(),
        "lemmas": lemma_ids,
        "options": opts,
        "killers": killers,
    }
    jobs = [(m.doc, {**job, "operator": m.operator, "description": m.description}) for m in todo]
    raw = executor.map(_judge, jobs, progress)
    results = tuple(
        MutantResult(
            m.id,
            m.operator,
            m.description,
            r["status"],
            tuple(r["killed_by"]),
            r["detail"],
            r["seconds"],
            r.get("category", "design"),
            r.get("change", ""),
            r.get("equivalence"),
            r.get("cpu_seconds", 0.0),
        )
        for m, r in zip(todo, raw, strict=True)
    )
    return MutationReport(
        spec=original.ref,
        results=results,
        seconds=time.perf_counter() - start,
        seed=solver_options.seed,
        killers=killers,
        original={
            "verdict": base.verdict.value,
            "not_proved": [r.id for r in base.results if r.verdict.value != "PROVED"],
            "lemmas": lemma_ids,
        },
    )
