"""Fuzzing: throughput against the gate, and time to first finding for planted policy bugs.

Run: python benchmarks/fuzz_speed.py [--decisions 400000] [--uniform-budget 200000]

Targets: >= 100,000 decisions/s with a cheap proposer (always-INSERT); the spec-guided
fuzzer finds each planted bug >= 10x faster than uniform random sampling of states.
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from typing import Any

from medvla_safety import Gate, load_spec
from medvla_safety.analysis.executor import LocalExecutor
from medvla_safety.analysis.fuzz import Budget, run_fuzz, run_state_campaign
from medvla_safety.analysis.testing import ScriptProposer
from medvla_safety.analysis.testing.planted import PLANTED


def triplet(f: str) -> str:
    return f"<think>t</think><answer>a</answer><function>{f}</function>"


BUGS = PLANTED


def first_finding(
    spec: Any, gate: Gate, bug: Any, key: str, *, guided: bool, budget: int, seed: int = 1
) -> tuple[float | None, int | None]:
    r = run_state_campaign(
        spec,
        gate,
        ScriptProposer([bug]),
        budget=Budget(decisions=budget),
        guided=guided,
        shrink_findings=False,
        seed=seed,
    )
    f = r.findings.get(key)
    if f is None:
        return None, None
    return f.first_seconds, f.first_index + 1


def median_first(
    spec: Any, gate: Gate, bug: Any, key: str, *, guided: bool, budget: int, seeds: int
) -> tuple[float | None, int | None, int]:
    """Median time and states to the first finding over ``seeds`` seeds (None: not found in
    at least half of them); and how many seeds found it."""
    runs = [
        first_finding(spec, gate, bug, key, guided=guided, budget=budget, seed=s)
        for s in range(seeds)
    ]
    found = sorted((t, n) for t, n in runs if t is not None and n is not None)
    if len(found) * 2 <= seeds:
        return None, None, len(found)
    times = sorted(t for t, _ in found) + [float("inf")] * (seeds - len(found))
    counts = sorted(n for _, n in found) + [10**12] * (seeds - len(found))
    return times[seeds // 2], counts[seeds // 2], len(found)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--decisions", type=int, default=400_000)
    ap.add_argument("--uniform-budget", type=int, default=200_000)
    ap.add_argument("--seeds", type=int, default=9, help="seeds for the uniform baseline")
    args = ap.parse_args()
    logging.disable(logging.CRITICAL)
    spec = load_spec("electrode-implantation-v1")
    gate = Gate.from_spec(spec, allow_unverified=True)

    print("state fuzzing throughput, always-INSERT proposer (steady state):")
    insert = ScriptProposer([triplet("INSERT")])
    # warm up: the spec-guided states are solved by Z3 once per spec (timed separately below)
    run_state_campaign(spec, gate, insert, budget=Budget(decisions=2_000), shrink_findings=False)
    r = run_state_campaign(
        spec, gate, insert, budget=Budget(decisions=args.decisions // 4), shrink_findings=False
    )
    single = r.decisions / r.seconds
    print(
        f"  one process:           {single:10,.0f} decisions/s ({r.decisions:,} in "
        f"{r.seconds:.2f} s)"
    )
    workers = os.cpu_count() or 1
    t0 = time.perf_counter()
    rep = run_fuzz(
        spec,
        {"id": "always-insert"},
        budget=Budget(decisions=args.decisions),
        modes=("state",),
        executor=LocalExecutor(workers),
        workers=workers,
    )
    wall = time.perf_counter() - t0
    assert rep.states is not None
    steady = rep.states.decisions / rep.states.seconds
    print(
        f"  {workers} local processes:    {steady:10,.0f} decisions/s in the workers, "
        f"{rep.states.decisions / wall:,.0f}/s counting process start-up "
        f"({rep.states.decisions:,} in {wall:.2f} s; target >= 100,000)"
    )

    from medvla_safety.analysis.fuzz.states import _GUIDED, StateGenerator

    _GUIDED.clear()
    t0 = time.perf_counter()
    n_guided = len(StateGenerator(spec).guided_states())
    prep = time.perf_counter() - t0
    print(
        f"\nspec-guided states: {n_guided}, solved by Z3 in {prep * 1000:.0f} ms once per spec "
        "(cached; included below as 'cold')"
    )
    print(
        "time to first finding, spec-guided vs uniform random states "
        f"(uniform: median over {args.seeds} seeds):"
    )
    for name, (bug, key) in BUGS.items():
        # warm up this bug's code paths first, so neither side pays the first-call costs
        first_finding(spec, gate, bug, key, guided=True, budget=200)
        first_finding(spec, gate, bug, key, guided=False, budget=200)
        g_t, g_n = first_finding(spec, gate, bug, key, guided=True, budget=5_000)
        u_t, u_n, hits = median_first(
            spec, gate, bug, key, guided=False, budget=args.uniform_budget, seeds=args.seeds
        )
        assert g_t is not None and g_n is not None, name
        cold = g_t + prep
        line = (
            f"  {name:42s} guided {g_t * 1000:6.2f} ms warm, {cold * 1000:6.1f} ms cold "
            f"({g_n} states);"
        )
        if u_t is None or u_n is None:
            print(
                f"{line} uniform: found by {hits}/{args.seeds} seeds within "
                f"{args.uniform_budget:,} states (ratio > {args.uniform_budget / g_n:,.0f}x "
                "by states)"
            )
        else:
            print(
                f"{line} uniform {u_t * 1000:8.2f} ms ({u_n:,} states); ratio "
                f"{u_t / g_t:,.1f}x warm, {u_t / cold:,.2f}x cold, {u_n / g_n:,.1f}x by "
                "states (target >= 10x)"
            )


if __name__ == "__main__":
    main()
