"""One proof run: every property of a spec and the well-formedness checks, in order.

Example:
    >>> from medvla_safety.spec import load_spec
    >>> report = prove(load_spec("electrode-implantation-v1"))
    >>> report.verdict.value
    'PROVED'
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import replace
from datetime import UTC, datetime

from medvla_safety.prove.results import ProofReport, PropertyResult
from medvla_safety.prove.solver import SolverOptions, solver_name
from medvla_safety.spec.compiled import Spec

__all__ = ["prove"]


def prove(
    spec: Spec,
    options: SolverOptions | None = None,
    *,
    only: set[str] | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> ProofReport:
    """Prove every property of ``spec`` (and the built-in well-formedness checks).

    Args:
        spec: A loaded spec.
        options: Seed, timeout, k-induction and unrolling depths.
        only: Prove just these property ids (well-formedness checks always run).
        progress: Called as ``progress(property_id, done, total)`` before each check.

    Returns:
        A :class:`ProofReport`; its ``exit_code`` is 0 (all proved), 1 (any refuted) or
        2 (any unknown).
    """
    from medvla_safety import __version__
    from medvla_safety.prove.checks import check_property, well_formedness, well_formedness_after
    from medvla_safety.prove.engine import Prover

    options = options or SolverOptions()
    start = time.perf_counter()
    created = datetime.now(UTC).isoformat(timespec="seconds")
    pv = Prover(spec, options)
    props = [p for p in spec.properties if only is None or p.id in only]
    # state properties first, so they serve as lemmas for the rest
    order = {
        "invariant": 0,
        "always_enabled": 0,
        "action": 0,
        "latch": 1,
        "step": 2,
        "terminates": 2,
        "live": 3,
        "reachable": 3,
    }
    props.sort(key=lambda p: order.get(p.kind, 9))
    pre = well_formedness(pv)
    post = well_formedness_after(pv)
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

    first = [run("well-formedness", c) for c in pre]
    by_id: dict[str, PropertyResult] = {}
    for p in props:
        by_id[p.id] = run(p.id, functools.partial(check_property, pv, p))
    last = [run("well-formedness", c) for c in post]
    declared = [by_id[p.id] for p in spec.properties if p.id in by_id]
    results = first + declared + last
    return ProofReport(
        spec=spec.ref,
        results=tuple(results),
        solver=solver_name(),
        seed=options.seed,
        timeout_ms=options.timeout_ms,
        k_max=options.k_max,
        bmc_depth=options.bmc_depth,
        seconds=time.perf_counter() - start,
        created=created,
        tool_version=__version__,
    )
