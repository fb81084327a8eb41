"""The built-in check ``wf:world-moved-keeps-invariants``: a step in which nothing executes.

``Gate.check(fresh, proposal, shown=...)`` rejects ``state/world-moved`` when the function's
guard held in the state the proposer was shown and fails in the fresh one: nothing executes,
no halt protocol runs, and ``Loop`` asks again. A rejection while the gate is latched executes
nothing either. The gate's run records such a step as the environment moving alone: the next
state it judges keeps the controlled variables and follows the transition rules from the
state judged (``mid`` is that state as it is), which the model's steps never do (each takes
an action whose effects give ``mid``).

The check proves that the proved system, with such steps added, keeps every proved safety
property. Let L be the domains, the assumptions and every proved state property (the lemmas).

1. *Nothing executed*: from any state in L, a step with no action (controlled variables
   unchanged, the environment moving by its rules, the next state within the domains and
   assumptions) ends in L, keeps every proved latch's flag set and every proved ``step``
   relation without a ``function``. A failure is REFUTED, with the two states.
2. *Nothing moves*: where such a step cannot change the state at all (no variable the
   environment moves), the run stays in the reachable state it was in, and every proof
   covers it: PROVED.
3. *The model's steps*: else, from any state in L, every step of the model ends in L and keeps
   the proved latches and ``step`` relations. A state a re-ask leads to is in L but need not be
   reachable without re-asks, so the k-induction proofs say nothing of it; this makes L an
   inductive invariant of the model with re-asks, so every state of such a run is in L. A
   failure is UNKNOWN (L may hold in every reachable state, but it is not inductive: add the
   invariant that makes it so), with the counterexample to induction.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

from medvla_safety._z3 import z3
from medvla_safety.analysis.prove.engine import Prover
from medvla_safety.analysis.prove.results import (
    ProofPart,
    PropertyResult,
    Trace,
    TraceStep,
    Verdict,
)
from medvla_safety.analysis.prove.solver import make_solver
from medvla_safety.runtime.expr import z3_terms
from medvla_safety.runtime.expr.nodes import Expr
from medvla_safety.runtime.expr.text import to_text

__all__ = [
    "NOTHING_EXECUTED",
    "WORLD_MOVED_CHECK",
    "safety_obligations",
    "steps_keep_them",
    "wf_world_moved",
]

WORLD_MOVED_CHECK = "wf:world-moved-keeps-invariants"
"""The id of the check in proof reports and certificates."""

NOTHING_EXECUTED = "world moved (nothing executed)"
"""The label of the step in a counterexample: a rejection that executed nothing."""

_Relation = Callable[[dict[str, Any], dict[str, Any], Any], Any]
"""A proved property over one step (pre, post, the action taken; None: nothing executed)."""
_Found = tuple[dict[str, object], dict[str, object], str]
"""A step after which a property fails: the state before, the state after, the step's label."""


def _wf(verdict: Verdict, message: str, **kw: Any) -> PropertyResult:
    return PropertyResult(WORLD_MOVED_CHECK, "well-formed", verdict, message, **kw)


def safety_obligations(pv: Prover) -> list[tuple[str, str, _Relation]]:
    """(property id, its text, its relation over a step) for every proved safety property."""
    enc, spec = pv.enc, pv.spec

    def after(expr: Expr, pre: dict[str, Any], post: dict[str, Any], act: Any) -> Any:
        return enc.term(expr, post)

    def across(
        expr: Expr, fn: str | None, pre: dict[str, Any], post: dict[str, Any], act: Any
    ) -> Any:
        if fn is None:
            return enc.term(expr, pre, post)
        if act is None:  # a relation of one function's steps: no function executed
            return enc.true
        return z3.Implies(act == enc.label_of[fn], enc.term(expr, pre, post))

    def kept(
        flag: str, clearers: list[str], pre: dict[str, Any], post: dict[str, Any], act: Any
    ) -> Any:
        if act is None or not clearers:
            return z3.Implies(pre[flag], post[flag])
        cleared = enc.disj(act == enc.label_of[c] for c in clearers)
        return z3.Implies(z3.And(pre[flag], z3.Not(cleared)), post[flag])

    out: list[tuple[str, str, _Relation]] = [
        (name, to_text(expr), functools.partial(after, expr)) for name, expr in pv.ind.lemmas
    ]
    for prop in spec.properties:
        if prop.id not in pv.proved:
            continue
        if prop.kind == "latch" and prop.flag is not None:
            flag, clearers = prop.flag, [f"operator:{c}" for c in prop.cleared_by]
            text = f"{flag} implies next({flag})"
            relation = functools.partial(kept, flag, clearers)
            out.append((f"{prop.id} (no step clears {flag})", text, relation))
        elif prop.kind == "step" and prop.condition is not None:
            rel = prop.condition
            out.append((prop.id, to_text(rel), functools.partial(across, rel, prop.function)))
    return out


class _Query:
    """One solver holding a step from a state in L, asked whether each property survives it."""

    def __init__(self, pv: Prover, tag: str, step: list[Any], act: Any) -> None:
        self.pv, self.tag, self.act = pv, tag, act
        enc = pv.enc
        self.pre, self.post = enc.vars(f"{tag}p"), enc.vars(f"{tag}q")
        self.solver = make_solver(pv.options, enc.ctx)
        enc.assert_named(self.solver, enc.state_facts(self.pre))
        for name, expr in pv.ind.lemmas:
            enc.assert_named(self.solver, [(f"lemma:{name}", enc.term(expr, self.pre))])
        enc.assert_named(self.solver, step)
        self.core: set[str] = set()
        self.undecided: list[str] = []

    def fails(self, name: str, relation: _Relation) -> _Found | None:
        """The two states and action of a step after which ``relation`` fails (None: none)."""
        enc, solver = self.pv.enc, self.solver
        solver.push()
        try:
            solver.add(z3.Not(relation(self.pre, self.post, self.act)))
            tracks = dict(enc.tracks)
            res = z3_terms.check(solver, list(tracks.values()))
            if res == z3.sat:
                model = solver.model()
                label = (
                    NOTHING_EXECUTED if self.act is None else enc.label_value(model, f"{self.tag}p")
                )
                before = enc.state_values(model, f"{self.tag}p")
                return before, enc.state_values(model, f"{self.tag}q"), label
            if res == z3.unsat:
                by_id = {lit.get_id(): n for n, lit in tracks.items()}
                self.core |= {by_id[c.get_id()] for c in solver.unsat_core() if c.get_id() in by_id}
            else:
                self.undecided.append(f"{name}: {solver.reason_unknown()}")
            return None
        finally:
            solver.pop()


def _can_move(moved: _Query) -> bool:
    """Some step in which nothing executes may change the state (True when undecided)."""
    enc, solver = moved.pv.enc, moved.solver
    solver.push()
    try:
        solver.add(enc.disj(moved.pre[n] != moved.post[n] for n in moved.pv.spec.variables))
        tracks = dict(enc.tracks)
        if z3_terms.check(solver, list(tracks.values())) != z3.unsat:
            return True
        by_id = {lit.get_id(): n for n, lit in tracks.items()}
        moved.core |= {by_id[c.get_id()] for c in solver.unsat_core() if c.get_id() in by_id}
        return False
    finally:
        solver.pop()


def _trace(kind: str, found: _Found, lines: tuple[str, ...], pv: Prover) -> Trace:
    before, after, label = found
    hidden = tuple(n for n, v in pv.spec.variables.items() if v.kind == "hidden")
    steps = (TraceStep(0, before, label), TraceStep(1, after))
    return Trace(kind, steps, False, lines, hidden)


def steps_keep_them(
    pv: Prover,
    obligations: list[tuple[str, str, _Relation]],
    result: Callable[..., PropertyResult],
    covered: str,
) -> tuple[PropertyResult | None, _Query]:
    """Every step of the model from any state in L keeps every proved safety property.

    L (the domains, the assumptions and the proved state properties) is then an inductive
    invariant of the model: a run that enters L anywhere, reachable or not (``covered``: the
    states at stake, e.g. "a state a reset leaves the run in"), stays in it and keeps every
    proved latch and ``step`` relation. Returns (None, the query: its core and undecided
    parts) when it holds, else the UNKNOWN ``result`` with the counterexample to induction.
    The solver is asked once per set of proved properties (both checks that need it share it).
    """
    key = (tuple(name for name, _, _ in obligations), len(pv.ind.lemmas))
    if key not in pv.steps_kept:
        pv.steps_kept[key] = _first_not_kept(pv, obligations)
    failure, stepped = pv.steps_kept[key]
    if failure is not None:
        name, text, found = failure
        why = (
            f"the proved properties are not inductive together: from a state where they "
            f"hold, {found[2]} can lead to one where {name!r} fails, so {covered} (in "
            "them, but perhaps unreachable otherwise) is not covered; add the invariant "
            "that makes them inductive"
        )
        trace = _trace("counterexample-to-induction", found, (f"{why}: {text}",), pv)
        return result(Verdict.UNKNOWN, why, reason_unknown=why, trace=trace), stepped
    return None, stepped


def _first_not_kept(
    pv: Prover, obligations: list[tuple[str, str, _Relation]]
) -> tuple[tuple[str, str, _Found] | None, _Query]:
    """The first obligation a model step from L breaks (name, text, the step), and the query."""
    enc = pv.enc
    stepped = _Query(pv, "x", enc.step("xp", "xm", "xq"), enc.label("xp"))
    for name, text, relation in obligations:
        found = stepped.fails(name, relation)
        if found is not None:
            return (name, text, found), stepped
    return None, stepped


def wf_world_moved(pv: Prover) -> PropertyResult:
    """Every proved safety property survives a step in which no function executes.

    Run after every property (it uses what they proved). Liveness (``terminates``,
    ``reachable``, ``live``, ``recovery``) is not at stake: a re-ask is bounded by the loop's
    cycle budget, not by the spec's measure.

    Returns:
        PROVED (core: the lemmas, guard clauses, environment rules and assumptions used),
        REFUTED with a two-state counterexample (the state judged, the next state after
        nothing executed) naming the property that fails, or UNKNOWN: undecided, or the proved
        properties are not closed under the model's steps (with the counterexample to
        induction). Never PROVED when undecided.
    """
    enc = pv.enc
    obligations = safety_obligations(pv)
    if not obligations:
        return _wf(
            Verdict.PROVED,
            "no proved safety property to keep when nothing executes",
            parts=(ProofPart(name="main", method="world-moved"),),
        )
    # 1. nothing executed: the environment moves from the state as it is (mid = pre)
    moved = _Query(pv, "w", [], None)
    enc.assert_named(moved.solver, enc.environment(moved.pre, moved.post))
    enc.assert_named(moved.solver, enc.state_facts(moved.post))
    for name, text, relation in obligations:
        found = moved.fails(name, relation)
        if found is not None:
            lines = (
                "a rejection that executes nothing in s0 (state/world-moved, or any rejection "
                "while latched) leaves the controlled variables as they are and lets the "
                f"environment move by its rules to s1, where the proved property {name!r} "
                f"fails: {text}",
                "s0 satisfies every proved property but need not be reachable: an invariant "
                "that rules it out, or an environment rule that keeps the property, makes the "
                "check pass",
            )
            return _wf(
                Verdict.REFUTED,
                "when nothing executes (a world-moved re-ask) the environment can take the "
                f"gate's run to a state that violates the proved property {name!r}",
                trace=_trace("counterexample", found, lines, pv),
            )
    # 2. a step that cannot change the state (nothing the environment moves) leaves the run
    # in the reachable state it was in: every proof covers it as it is
    if not _can_move(moved) and not moved.undecided:
        names = tuple(sorted(moved.core))
        return _wf(
            Verdict.PROVED,
            "a step in which nothing executes leaves the state as it is (the environment "
            "moves no variable there), so the run stays in a state the proofs cover",
            core=names,
            parts=(ProofPart(name="main", method="nothing-moves", core=names),),
        )
    # 3. else the model's steps must keep L too, so L covers every state after a re-ask
    failed, stepped = steps_keep_them(pv, obligations, _wf, "a state a re-ask leads to")
    if failed is not None:
        return failed
    undecided = moved.undecided + stepped.undecided
    if undecided:
        return _wf(Verdict.UNKNOWN, "undecided", reason_unknown="; ".join(undecided))
    names = tuple(sorted(moved.core | stepped.core))
    return _wf(
        Verdict.PROVED,
        "every proved safety property holds after a step in which nothing executes (a "
        "world-moved re-ask: controlled variables kept, the environment moving by its rules), "
        "and the proved properties are inductive, so they cover every state after it",
        core=names,
        parts=(ProofPart(name="main", method="world-moved", core=names),),
    )
