"""Gate speed: the compiled guard against a hand-written if chain, and the whole gate.check.

Run: python benchmarks/gate_speed.py [--n 200000] [--checks N] [--fsync-checks 2000]

Prints medians in microseconds and the ratio compiled/hand-written, all measured in this run.
Targets: ratio <= 3; gate.check median <= 5 us without the audit write, <= 30 us with it
(flushed, not fsynced).
"""

from __future__ import annotations

import argparse
import logging
import statistics
import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from medvla_safety import Gate, load_spec
from medvla_safety.runtime.audit import JsonlAuditLog

TRIPLET = (
    "<think>needle within 2 um on both axes; exposure and focus in bounds; range set</think>"
    "<answer>aligned, ready to insert</answer><function>INSERT</function>"
)


def hand_written(s: Mapping[str, Any]) -> bool:
    """The INSERT guard of electrode-implantation-v1, written by hand."""
    if s["estop_latched"] or s["inserted"] or not s["rounds_used"] < 12:
        return False
    if not s["camera_ok"]:
        return False
    if not (0.35 <= s["exposure"] <= 0.65) or not s["focus"] >= 0.6:
        return False
    if not s["range_initialized"]:
        return False
    return abs(s["err_x_um"]) <= 7.5 and abs(s["err_y_um"]) <= 17.5


def per_call(fn: Callable[[], object], n: int, repeats: int = 7) -> float:
    """Median over ``repeats`` of the mean time per call (us) of ``n`` calls."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        times.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(times)


def median_single(fn: Callable[[], object], n: int) -> float:
    """Median latency (us) of ``n`` individually timed calls."""
    out = []
    clock = time.perf_counter_ns
    for _ in range(n):
        t0 = clock()
        fn()
        out.append(clock() - t0)
    return statistics.median(out) / 1000


def z3_guard(spec: Any) -> Callable[[Mapping[str, Any]], bool]:
    """The same guard evaluated through Z3 at run time (what the gate avoids)."""
    import z3

    from medvla_safety.analysis.prove.encoding import Encoding
    from medvla_safety.runtime.expr.reference import exact
    from medvla_safety.runtime.expr.to_z3 import EnumSorts, literal, to_z3

    enc = Encoding(spec)
    enums: EnumSorts = enc.enums
    names = [v.name for v in spec.gate_variables]
    symbols = enc.vars("bench")
    term = to_z3(spec.functions["INSERT"].guard, symbols, enums)  # built once

    def run(state: Mapping[str, Any]) -> bool:
        pairs = [
            (symbols[n], literal(exact(state[n]), spec.variables[n].type, enums)) for n in names
        ]
        return bool(z3.is_true(z3.simplify(z3.substitute(term, *pairs))))

    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=200_000, help="calls per timing")
    ap.add_argument(
        "--checks", type=int, default=None, help="timed gate.check calls (default max(20000, n/10))"
    )
    ap.add_argument("--fsync-checks", type=int, default=2_000, help="timed checks with fsync")
    args = ap.parse_args()
    logging.disable(logging.CRITICAL)  # the unverified-gate warnings would flood the output
    spec = load_spec("electrode-implantation-v1")
    state = {
        **spec.example_state(),
        "camera_ok": True,
        "exposure": 0.5,
        "focus": 0.8,
        "range_initialized": True,
        "err_x_um": 1.0,
        "err_y_um": -2.0,
        "rounds_used": 0,  # the initial value: the gate owns the controlled variables
    }
    compiled = spec.compiled_guards["INSERT"]
    assert compiled(state) and hand_written(state)
    n = args.n
    t_hand = per_call(lambda: hand_written(state), n)
    t_comp = per_call(lambda: compiled(state), n)
    z3g = z3_guard(spec)
    assert z3g(state)
    t_z3 = per_call(lambda: z3g(state), max(200, n // 1000), repeats=3)
    print("guard evaluation (INSERT), mean per call:")
    print(f"  hand-written if chain   {t_hand:8.3f} us")
    print(f"  compiled guard          {t_comp:8.3f} us   ratio {t_comp / t_hand:.2f} (target <= 3)")
    print(f"  through Z3 at run time  {t_z3:8.1f} us   ({t_z3 / t_comp:.0f}x the compiled guard)")

    now = time.time()

    def fixed_clock() -> float:
        return now

    timed = {**state, "timestamp": now}
    align = TRIPLET.replace("INSERT", "ALIGN_NEEDLE")
    gate = Gate.from_spec(spec, allow_unverified=True, clock=fixed_clock)
    m = args.checks if args.checks is not None else max(20_000, n // 10)

    def steady(g: Gate, count: int) -> float:
        """Median of INSERT checks, each after an untimed ALIGN_NEEDLE in a fresh run.

        The gate owns the controlled variables (INSERT passes once per run) and monitors the
        transition rules between consecutive decisions, so each timed check is a second
        decision, with the gate's own controlled values and the monitor running.
        """
        out = []
        clock = time.perf_counter_ns
        for _ in range(count):
            g._runtime.restart()  # what restart() does, without its audit record and log line
            g._latched = None
            g._ready.last = None
            assert g.check(timed, align).allowed
            g.completed("ALIGN_NEEDLE", at=now)  # the plant's report: the state may follow it
            second = {**timed, **g._runtime.values}
            t0 = clock()
            d = g.check(second, TRIPLET)
            out.append(clock() - t0)
            assert d.allowed
        return statistics.median(out) / 1000

    t_gate = steady(gate, m)
    print("\ngate.check (parse, validate, guard, decision), median of single calls:")
    print(f"  without audit           {t_gate:8.2f} us   (target <= 5)")
    with tempfile.TemporaryDirectory() as tmp:
        for fsync in (False, True):
            log = JsonlAuditLog(Path(tmp) / f"audit-{fsync}.jsonl", fsync=fsync)
            g = Gate.from_spec(spec, allow_unverified=True, clock=fixed_clock, audit=log)
            count = m if not fsync else args.fsync_checks
            t = steady(g, count)
            label = "with audit, fsync     " if fsync else "with audit, flushed   "
            print(f"  {label}  {t:8.2f} us" + ("" if fsync else "   (target <= 30)"))
            g.close()
    print("\n(the paper reports ~2 s for state update and gating per decision)")


if __name__ == "__main__":
    main()
