"""Spec strength: mutate a spec, prove every mutant, and score how many the properties catch.

A mutant is the spec with one small change of the kind a careless edit makes: a guard clause
or conjunct dropped, a comparison flipped or loosened, a constant shifted, an environment rule
or an effect dropped, a function allowed to clear a latch. A mutant is *killed* when some
property is REFUTED for it; a *surviving* mutant is a change the properties would not catch,
which a reviewer should look at (it may be harmless, or a property may be missing).
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, Literal

from medvla_safety.errors import SpecError
from medvla_safety.expr.nodes import And, Cmp, Expr, children, walk
from medvla_safety.expr.parse import parse
from medvla_safety.expr.text import to_text
from medvla_safety.spec.ref import SpecRef

__all__ = ["Mutant", "MutantResult", "MutationReport", "mutants", "run_mutation"]

Status = Literal["killed", "survived", "unknown", "invalid"]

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

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready form."""
        return dataclasses.asdict(self)


@dataclass(frozen=True, kw_only=True)
class MutationReport:
    """Every mutant's fate and the mutation score."""

    spec: SpecRef
    results: tuple[MutantResult, ...]
    seconds: float

    def count(self, status: Status) -> int:
        """How many mutants ended with ``status``."""
        return sum(r.status == status for r in self.results)

    @property
    def score(self) -> float:
        """Killed / (killed + survived + unknown); invalid mutants do not count."""
        judged = self.count("killed") + self.count("survived") + self.count("unknown")
        return self.count("killed") / judged if judged else 1.0

    @property
    def restrictive(self) -> int:
        """Surviving mutants that only make guards stricter (no safety property can kill)."""
        return sum(r.status == "survived" and r.detail.startswith("stricter") for r in self.results)

    @property
    def adjusted_score(self) -> float:
        """The score without the survivors that only make guards stricter."""
        judged = self.count("killed") + self.count("survived") + self.count("unknown")
        judged -= self.restrictive
        return self.count("killed") / judged if judged else 1.0

    @property
    def survivors(self) -> list[MutantResult]:
        """The mutants no property caught."""
        return [r for r in self.results if r.status == "survived"]

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready form."""
        return {
            "spec": self.spec.to_json(),
            "score": round(self.score, 4),
            "adjusted_score": round(self.adjusted_score, 4),
            "stricter_survivors": self.restrictive,
            "counts": {s: self.count(s) for s in ("killed", "survived", "unknown", "invalid")},
            "seconds": round(self.seconds, 3),
            "results": [r.to_json() for r in self.results],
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
    """(label, setter, text) for every guard clause and definition."""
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
    """Every mutant of a spec document, in a stable order."""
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
                    del d["functions"][fname]["requires"][i]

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
        value = _constant_value(raw)
        if isinstance(value, bool) or not isinstance(value, int | float):
            continue
        shifts: list[tuple[str, int | float]]
        if isinstance(value, int):
            shifts = [("+1", value + 1), ("-1", value - 1)]
        else:
            q = Fraction(repr(value))
            shifts = [("x0.5", float(q / 2)), ("x1.5", float(q * 3 / 2))]
        for tag, new in shifts:

            def shift(d: dict[str, Any], cname: str = cname, new: Any = new) -> None:
                if isinstance(d["constants"][cname], dict):
                    d["constants"][cname]["value"] = new
                else:
                    d["constants"][cname] = new

            add(
                f"shift-constant:{cname}{tag}",
                "shift-constant",
                f"constant {cname} = {value} becomes {new}",
                shift,
            )
    # environment rules dropped
    for i, rule in enumerate(doc.get("environment", [])):

        def drop_rule(d: dict[str, Any], i: int = i) -> None:
            del d["environment"][i]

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
                del d["functions"][fname]["effect"][var]

            add(
                f"drop-effect:{fname}.{var}",
                "drop-effect",
                f"{fname} no longer sets {var}",
                drop_effect,
            )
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


def _note(original_doc: dict[str, Any], mutant_doc: dict[str, Any], op: str) -> str:
    """Why a surviving mutant may be harmless, or why it deserves a look."""
    from medvla_safety.spec import load_spec

    if op == "drop-rule":
        return "no property relies on this environment rule"
    if op == "drop-effect":
        return "no property depends on this effect"
    try:
        direction = guard_direction(load_spec(original_doc), load_spec(mutant_doc))
    except Exception as exc:  # a note is advice; it never fails the analysis
        return f"not classified ({type(exc).__name__})"
    if direction == "stricter":
        return "stricter guards only: it removes behaviour, which no safety property objects to"
    if direction == "same":
        return "the guards are unchanged: no property depends on this change"
    if direction == "looser":
        return "LOOSER guards that no property catches: review the properties"
    return f"guards {direction}: review"


def _judge(args: tuple[dict[str, Any], dict[str, Any]]) -> dict[str, Any]:
    """Prove one mutant (runs in a worker process)."""
    import time

    from medvla_safety.prove import SolverOptions, prove
    from medvla_safety.spec import load_spec

    doc, opts = args
    original = opts.pop("_original", None)
    operator = opts.pop("_operator", "")
    start = time.perf_counter()
    try:
        spec = load_spec(doc)
    except SpecError as exc:
        return {"status": "invalid", "detail": str(exc.first), "seconds": 0.0, "killed_by": []}
    report = prove(spec, SolverOptions(**opts))
    refuted = [r.id for r in report.results if r.verdict.value == "REFUTED"]
    unknown = [r.id for r in report.results if r.verdict.value == "UNKNOWN"]
    status = "killed" if refuted else ("unknown" if unknown else "survived")
    detail = "" if not unknown or refuted else f"undecided: {', '.join(unknown)}"
    if status == "survived" and original is not None:
        detail = _note(original, doc, operator)
    return {
        "status": status,
        "killed_by": refuted,
        "detail": detail,
        "seconds": time.perf_counter() - start,
    }


def run_mutation(
    spec_doc: dict[str, Any],
    *,
    executor: Any = None,
    options: dict[str, Any] | None = None,
    progress: Callable[[int, int], None] | None = None,
    only: Callable[[Mutant], bool] | None = None,
) -> MutationReport:
    """Generate, prove and score the mutants of a spec document.

    Args:
        spec_doc: The spec document (as loaded from YAML).
        executor: Where to prove (default: local processes).
        options: ``SolverOptions`` fields for every proof.
        progress: Called as ``progress(done, total)``.
        only: Keep just the mutants this returns True for.
    """
    import time

    from medvla_safety.executor import LocalExecutor
    from medvla_safety.spec import load_spec

    start = time.perf_counter()
    original = load_spec(spec_doc)
    todo = [m for m in mutants(spec_doc) if only is None or only(m)]
    executor = executor or LocalExecutor()
    # deep enough to reach the end of a run's budget, so budget mutants are decided
    opts = {"bmc_depth": 16, **(options or {})}
    jobs = [(m.doc, {**opts, "_original": spec_doc, "_operator": m.operator}) for m in todo]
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
        )
        for m, r in zip(todo, raw, strict=True)
    )
    return MutationReport(spec=original.ref, results=results, seconds=time.perf_counter() - start)
