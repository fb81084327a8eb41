"""The two built-in checks over runs the model alone does not make: re-asks and resets.

The gate's run takes two kinds of step that are no action of the model (``docs/prover.md``):

- ``wf:world-moved-keeps-invariants``: a rejection that executes nothing (a world-moved
  re-ask, or any rejection while latched). The controlled variables keep their values and
  the environment moves the others by its transition rules from the state as it is, to a
  decision state. The prover claims every proved safety property survives any number of them,
  at any state of the run.
- ``wf:reset-keeps-invariants``: ``Gate.reset``. The reset action's effects (``task.reset``;
  none: no effect) on the controlled variables, its guard not judged, then *any* decision
  state with those controlled values (the world moved while the operator worked; no
  transition rule). The prover claims every proved state property holds after it and
  from there on.

The oracle decides each the plain way: it explores the states reachable from the initial
ones with those steps added beside the model's (:meth:`Space.explore`'s ``extra``), then
judges every kept property there, with the formulas the prover keeps: the property's state
lemma (:meth:`_Checker.lemma_of`) in every state, a latch's flag across every judged step not
its clearer, a ``step`` relation across every judged step it speaks of. A re-ask is judged as
a step (a relation without a function, a latch's flag); a reset is not (the prover asks the
state after it to satisfy the lemmas, and the steps after it to keep them). A violation is a
path a person can replay, exact even on a grid; *holds* is exact only where the space is.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterable
from dataclasses import replace

from medvla_safety.analysis.oracle.check import _Checker
from medvla_safety.analysis.oracle.results import OracleResult, OracleStep, Outcome
from medvla_safety.analysis.oracle.space import Space, State, TooLarge
from medvla_safety.runtime.spec.compiled import Property

__all__ = [
    "EXTENDED_CHECKS",
    "REASK",
    "RESET",
    "broken_by_step",
    "is_extended_step",
    "judge_extended",
]

EXTENDED_CHECKS = ("wf:world-moved-keeps-invariants", "wf:reset-keeps-invariants")
"""The prover's ids of the two checks this module decides."""

REASK = "world moved (nothing executed)"
"""The label of a re-ask in the oracle's paths (the prover's own label for the step)."""

RESET = "reset"
"""The label of a reset in the oracle's paths, before the action it applies in brackets."""

_Extra = Callable[[State], Iterable[tuple[str, State]]]


def _controlled(sp: Space) -> list[int]:
    """The positions of the controlled variables in ``sp``'s states."""
    return [i for i, n in enumerate(sp.names) if sp.spec.variables[n].kind == "controlled"]


def _reask(sp: Space) -> tuple[str, _Extra]:
    """A re-ask's steps: the environment moving alone from the state as it is."""
    return REASK, lambda s: [(REASK, post) for post in sp.posts(s)]


def _reset(sp: Space) -> tuple[str, _Extra]:
    """A reset's steps: its effects on the controlled values, then any decision state."""
    spec = sp.spec
    action = None if spec.task.reset is None else spec.operator[spec.task.reset]
    label = f"{RESET} ({'no operator action' if action is None else action.label})"
    ctrl = _controlled(sp)
    by_ctrl: dict[tuple[object, ...], list[State]] = {}
    for s in sp.every_state():  # raises TooLarge first: the space is enumerated only once
        if sp.facts(s):
            by_ctrl.setdefault(tuple(s[i] for i in ctrl), []).append(s)

    def after(s: State) -> list[tuple[str, State]]:
        mids = [s] if action is None else sp.mids(action, s)
        keys = dict.fromkeys(tuple(m[i] for i in ctrl) for m in mids)
        return [(label, post) for key in keys for post in by_ctrl.get(key, ())]

    return label, after


def _first_broken(
    ck: _Checker, props: list[Property], unjudged: str | None
) -> tuple[str, tuple[OracleStep, ...]] | None:
    """What breaks the first kept property a state or a judged step of ``ck``'s space breaks.

    Returns (why, the path), or None when every property holds. Steps labelled ``unjudged``
    are not judged (their end states are).
    """
    sp = ck.sp
    for prop in props:
        lemma, breaks = ck.lemma_of(prop), ck.step_breaker(prop)
        if lemma is not None:
            for s in sp.reachable:
                if not sp.holds(lemma, s):
                    return f"{prop.id!r} ({prop.kind}) fails in a state", ck.to(s)
        if breaks is not None:
            for s, label, post in ck.reachable_edges():
                if label != unjudged and breaks(s, label, post):
                    why = f"the step {label} breaks {prop.id!r} ({prop.kind})"
                    return why, ck.to(s, (label, post))
    return None


def is_extended_step(sp: Space, check_id: str, s: State, post: State) -> bool:
    """``post`` follows ``s`` by a re-ask or a reset (``check_id`` says which), exactly.

    Both are decision states already (the caller checks the domains and assumptions).
    """
    if check_id == EXTENDED_CHECKS[0]:
        return sp.moves_to(s, post)  # nothing executed: the state as it is is the mid-state
    spec, ctrl = sp.spec, _controlled(sp)
    action = None if spec.task.reset is None else spec.operator[spec.task.reset]
    mids = [s] if action is None else sp.mids(action, s, sp.env(post))
    return any(all(m[i] == post[i] for i in ctrl) for m in mids)


def broken_by_step(sp: Space, check_id: str, s: State, label: str, post: State) -> list[str]:
    """The safety properties true in ``s`` that the re-ask or reset to ``post`` breaks."""
    ck = _Checker(sp)
    as_step = check_id == EXTENDED_CHECKS[0]  # a re-ask is a step; a reset is not judged as one
    out: list[str] = []
    for p in sp.spec.properties:
        lemma, breaks = ck.lemma_of(p), ck.step_breaker(p)  # None, None: not a safety kind
        if lemma is not None and not sp.holds(lemma, s):
            continue  # false before the step: not what the step broke
        if (lemma is not None and not sp.holds(lemma, post)) or (
            as_step and breaks is not None and breaks(s, label, post)
        ):
            out.append(p.id)
    return out


def judge_extended(
    space: Space, props: list[Property], kept: Collection[str] | None
) -> tuple[OracleResult, ...]:
    """Decide both checks on ``space``'s spec (``space``: the model's own, explored).

    Args:
        space: The model's space, explored (its domains are reused; it is not changed).
        props: The properties the checks judge: the safety properties that did not fail on
            the model's own runs.
        kept: Property ids to judge among ``props`` (the prover's PROVED ones, when comparing
            with it); None: every one.

    Returns:
        One result per check, in :data:`EXTENDED_CHECKS`' order: *holds*, *violated* with
        the path (its re-ask or reset steps labelled), or *unsupported* (too large).
    """
    judged = [p for p in props if kept is None or p.id in kept]
    out: list[OracleResult] = []
    if not judged:  # nothing to keep: no run needs exploring (the prover: PROVED, vacuously)
        why = "0 kept properties hold: there is none to judge, so no run is explored"
        return tuple(OracleResult(c, "well-formed", Outcome.HOLDS, why) for c in EXTENDED_CHECKS)
    for check_id, steps, judged_as_step, what in (
        (EXTENDED_CHECKS[0], _reask, True, "re-asks"),
        (EXTENDED_CHECKS[1], _reset, False, "resets"),
    ):
        try:
            sp = replace(space, reachable={}, edges={}, initial=[])
            label, extra = steps(sp)
            sp.explore(extra)
            ck = _Checker(sp)
            broken = _first_broken(ck, judged, None if judged_as_step else label)
        except TooLarge as e:
            out.append(OracleResult(check_id, "well-formed", Outcome.UNSUPPORTED, str(e)))
            continue
        if broken is not None:
            why, path = broken
            reason = f"in a run with {what}, {why}"
            out.append(ck.result(check_id, "well-formed", False, reason, path))
            continue
        held = (
            "1 kept property holds" if len(judged) == 1 else f"{len(judged)} kept properties hold"
        )
        steps_judged = "every step" if judged_as_step else "every step but the resets"
        reason = f"{held} in every state of a run with {what} ({label}) and across {steps_judged}"
        out.append(ck.result(check_id, "well-formed", True, reason))
    return tuple(out)
