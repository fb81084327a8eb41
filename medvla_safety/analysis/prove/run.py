"""One proof run: every property of a spec and the well-formedness checks, in order.

Example:
    >>> from medvla_safety.runtime.spec import load_spec
    >>> report = prove(load_spec("electrode-implantation-v1"))
    >>> report.verdict.value
    'PROVED'
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from datetime import UTC, datetime
from typing import TYPE_CHECKING

from medvla_safety.analysis.prove.results import ProofReport, ProofRun, PropertyResult
from medvla_safety.analysis.prove.solver import SolverOptions, solver_name
from medvla_safety.runtime.expr.nodes import Expr
from medvla_safety.runtime.spec.compiled import Spec

if TYPE_CHECKING:
    from medvla_safety.analysis.prove.engine import Prover

__all__ = ["prove"]


def prove(
    spec: Spec,
    options: SolverOptions | None = None,
    *,
    only: set[str] | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    first_refutation: bool = False,
    lemmas: Sequence[tuple[str, Expr]] = (),
    until_refuted: bool = False,
    float_models: bool = True,
    recheck: bool | None = None,
) -> ProofReport:
    """Prove every property of ``spec`` (and the built-in well-formedness checks).

    Args:
        spec: A loaded spec.
        options: Seed, timeout, k-induction and unrolling depths.
        only: Prove just these property ids (well-formedness checks always run).
        progress: Called as ``progress(property_id, done, total)`` before each check.
        first_refutation: Stop at the first REFUTED check (mutation analysis: one refutation
            kills a mutant); the report then holds the checks run so far.
        until_refuted: Mutation analysis' complete mode: a shallow pass over every check
            (after the first refutation, the rest at k = 0 and depth 1 only, to find the
            other shallow killers cheaply), then the deep searches only while nothing is
            refuted (a mutant is killed once; its shallow killers all count).
        lemmas: ``(name, expr)`` state invariants known to hold in every reachable state
            (mutation analysis: the original's, for a mutant proved to have no behaviour the
            original has not), assumed from the start as if proved first.
        float_models: Look for a counterexample of floats, one that replays on the gate,
            for each REFUTED check (and a float model for each witness). False (mutation
            analysis, which reads the verdicts only) keeps the solver's first model: the
            same verdicts, but traces whose values may be no floats, and ``rational_only``
            left False.
        recheck: Have cvc5 re-check every PROVED verdict of the run (the ``certify`` step,
            :mod:`medvla_safety.analysis.prove.recheck`): a verdict it does not confirm, and any
            that
            relies on it as a lemma, becomes UNKNOWN, so the run fails. None (the default):
            when cvc5 is installed, except in mutation analysis' modes (``first_refutation``,
            ``until_refuted``), which read refutations only; ``report.recheck`` says what was
            done. True: always (MedVLAError without cvc5). False: never.

    Returns:
        A :class:`ProofReport`; its ``exit_code`` is 0 (all proved), 1 (any refuted) or
        2 (any unknown).
    """
    from medvla_safety import __version__
    from medvla_safety.analysis.prove.checks import check_property
    from medvla_safety.analysis.prove.engine import Prover
    from medvla_safety.analysis.prove.reset import wf_reset
    from medvla_safety.analysis.prove.wellformed import well_formedness, well_formedness_after
    from medvla_safety.analysis.prove.world_moved import wf_world_moved

    options = options or SolverOptions()
    start = time.perf_counter()
    created = datetime.now(UTC).isoformat(timespec="seconds")
    pv = Prover(spec, options, float_models=float_models)
    for name, expr in lemmas:
        pv.lemma(name, expr)
    props = [p for p in spec.properties if only is None or p.id in only]
    # state properties first, so they serve as lemmas for the rest
    props.sort(key=lambda p: _ORDER.get(p.kind, 9))
    pre = well_formedness(pv)
    post: list[Callable[[], PropertyResult]] = [
        *well_formedness_after(pv),
        functools.partial(wf_reset, pv),
        functools.partial(wf_world_moved, pv),
    ]
    total = len(pre) + len(props) + len(post)
    done = 0

    def run(label: str, check: Callable[[], PropertyResult]) -> PropertyResult:
        nonlocal done
        if progress:
            progress(label, done, total)
        t0 = time.perf_counter()
        result = check()
        done += 1
        return result if result.seconds else replace(result, seconds=time.perf_counter() - t0)

    # (bucket, key, label, check) in proof order; results by (bucket, key)
    checks: list[tuple[str, str, str, Callable[[], PropertyResult]]] = [
        *(("first", str(i), "well-formedness", c) for i, c in enumerate(pre)),
        *(("prop", p.id, p.id, functools.partial(check_property, pv, p)) for p in props),
    ]
    two_pass = first_refutation or until_refuted
    if first_refutation:
        # wf:effects-in-domain (an induction of its own) after the properties: a mutant is
        # usually killed by a property first; the report lists results in the usual order
        checks = [*checks[:2], *checks[len(pre) :], *checks[2 : len(pre)]]
    done_checks = _run_checks(
        pv,
        options,
        checks,
        post,
        run,
        kinds={p.id: p.kind for p in props},
        first_refutation=first_refutation,
        until_refuted=until_refuted,
    )
    first = [
        done_checks["first", str(i)] for i in range(len(pre)) if ("first", str(i)) in done_checks
    ]
    declared = [done_checks["prop", p.id] for p in spec.properties if ("prop", p.id) in done_checks]
    last = [
        done_checks["last", str(i)] for i in range(len(post)) if ("last", str(i)) in done_checks
    ]
    results = first + declared + last
    run_record = ProofRun(
        spec=spec.ref,
        solver=solver_name(),
        seed=options.seed,
        timeout_ms=options.timeout_ms,
        k_max=options.k_max,
        bmc_depth=options.bmc_depth,
        seconds=time.perf_counter() - start,
        created=created,
        tool_version=__version__,
    )
    report = ProofReport(run=run_record, results=tuple(results))
    return _rechecked(report, spec, options, recheck, two_pass)


_ORDER = {
    "invariant": 0,
    "always_enabled": 0,
    "action": 0,
    "latch": 1,
    "step": 2,
    "terminates": 2,
    "live": 3,
    "reachable": 3,
    "recovery": 3,
}
"""The order property kinds are proved in: state properties first, so they serve as lemmas."""


def _run_checks(
    pv: Prover,
    options: SolverOptions,
    checks: list[tuple[str, str, str, Callable[[], PropertyResult]]],
    post: list[Callable[[], PropertyResult]],
    run: Callable[[str, Callable[[], PropertyResult]], PropertyResult],
    *,
    kinds: dict[str, str],
    first_refutation: bool,
    until_refuted: bool,
) -> dict[tuple[str, str], PropertyResult]:
    """Run the checks in proof order, by (bucket, key): in one pass, or two for mutation analysis.

    See :func:`prove` for ``first_refutation`` and ``until_refuted``.
    """
    two_pass = first_refutation or until_refuted
    done_checks: dict[tuple[str, str], PropertyResult] = {}

    def any_refuted() -> bool:
        return any(r.verdict.value == "REFUTED" for r in done_checks.values())

    def refuted() -> bool:
        return first_refutation and any_refuted()

    deferred = []
    shallow_k = min(options.k_max, 1)
    if two_pass:
        # a shallow pass first (no Spacer, no search beyond k_max): PROVED and REFUTED
        # there are final, so a mutant with a shallow counterexample is killed without the
        # deep searches a property before it may need; the undecided rest follow in full
        pv.options = replace(
            options, spacer=False, k_max=shallow_k, bmc_depth=min(options.bmc_depth, shallow_k)
        )
    for bucket, key, label, check in checks:
        if refuted():
            break
        if until_refuted and any_refuted():
            # killed already: the rest only looks for more shallow killers, cheaply (k = 0,
            # depth 1). A reachable or live check keeps the shallow pass's k: refuting it is
            # an induction (the goal's, or a guard's, negation is invariant), which k = 0 never
            # proves, so it would never be counted as a killer (issue 12: goal-reachable)
            k = shallow_k if kinds.get(key) in ("reachable", "live") else 0
            pv.options = replace(options, spacer=False, k_max=k, bmc_depth=1)
        r = run(label, check)
        if two_pass and r.verdict.value == "UNKNOWN":
            deferred.append((bucket, key, label, check))
        else:
            done_checks[bucket, key] = r
    pv.options = options
    for bucket, key, label, check in deferred:
        if until_refuted and any_refuted():
            break
        if not refuted():
            done_checks[bucket, key] = run(label, check)
    for i, c in enumerate(post):
        if not refuted() and not (until_refuted and any_refuted()):
            done_checks["last", str(i)] = run("well-formedness", c)
    return done_checks


def _rechecked(
    report: ProofReport, spec: Spec, options: SolverOptions, recheck: bool | None, two_pass: bool
) -> ProofReport:
    """``report`` after the cvc5 re-check ``recheck`` asks for (see :func:`prove`)."""
    from medvla_safety.analysis.prove.recheck import Recheck, cvc5_available
    from medvla_safety.analysis.prove.recheck import recheck as run_recheck

    if recheck is False:
        return report
    if recheck is None:
        if two_pass:
            return report
        if not cvc5_available():
            why = "cvc5 is not installed (pip install 'medvla-safety[certify]')"
            return replace(report, recheck=Recheck(skipped=why))
    start = time.perf_counter()
    checked = run_recheck(report, spec, options.timeout_ms)
    seconds = report.seconds + (time.perf_counter() - start)
    return replace(checked, run=checked.run.model_copy(update={"seconds": seconds}))
