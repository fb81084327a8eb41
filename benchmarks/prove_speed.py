"""Proof time: the shipped spec, and synthetic specs with 10, 30 and 100 functions.

Run: python benchmarks/prove_speed.py

Targets: the shipped spec <= 2 s; 100 functions (and as many variables) <= 30 s.
"""

from __future__ import annotations

import argparse
import time

from medvla_safety.prove import prove
from medvla_safety.spec import load_spec
from medvla_safety.testing.synthetic import synthetic_spec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", type=int, nargs="*", default=[10, 30, 100])
    args = ap.parse_args()
    t0 = time.perf_counter()
    spec = load_spec("electrode-implantation-v1")
    load = time.perf_counter() - t0
    t0 = time.perf_counter()
    report = prove(spec)
    t = time.perf_counter() - t0
    print(
        f"electrode-implantation-v1: {len(report.results)} checks, {report.verdict.value}, "
        f"prove {t:.2f} s (load {load * 1000:.0f} ms; target <= 2 s)"
    )
    for n in args.sizes:
        doc = synthetic_spec(n)
        s = load_spec(doc)
        t0 = time.perf_counter()
        r = prove(s)
        t = time.perf_counter() - t0
        slowest = max(r.results, key=lambda x: x.seconds)
        print(
            f"synthetic n={n:3d}: {len(s.functions)} functions, {len(s.variables)} variables, "
            f"{len(r.results)} checks, {r.verdict.value}, prove {t:.2f} s "
            f"(slowest: {slowest.id} {slowest.seconds:.2f} s)"
        )


if __name__ == "__main__":
    main()
