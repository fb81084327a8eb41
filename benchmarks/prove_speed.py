"""Proof time: the shipped spec, and synthetic specs with 10, 30 and 100 functions.

Run: python benchmarks/prove_speed.py

Targets: the shipped spec <= 1 s (INSERT proved over its execution window); 100 functions (and
as many variables) <= 30 s. Baseline, same run: the shipped spec with INSERT judged at the
decision instant only (the shield's ``continues`` rules dropped too: a continuation of INSERT is
proved by the window, so without it the spec does not load). Each shipped figure is the median
of ``--repeat`` (5) runs after a warm-up run. Tiny settings (CI): ``--sizes 3 --repeat 1``.
"""

from __future__ import annotations

import argparse
import statistics
import time

from medvla_safety.analysis.prove import prove
from medvla_safety.analysis.testing.synthetic import synthetic_spec
from medvla_safety.runtime.spec import load_spec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", type=int, nargs="*", default=[10, 30, 100])
    ap.add_argument("--repeat", type=int, default=5, help="timed proofs of the shipped spec")
    args = ap.parse_args()
    t0 = time.perf_counter()
    spec = load_spec("electrode-implantation-v1")
    load = time.perf_counter() - t0
    # baseline: INSERT judged at the decision instant only (no time window). The shield's
    # `continues` rules go too (with the shield requirements about a function in progress): a
    # continuation of an action is proved by its window, and a spec whose shield continues an
    # action judged at the instant only is refused (SpecError).
    doc = spec.model.model_dump(mode="json")
    for p in doc["properties"]:
        p.pop("during_execution", None)
    if doc.get("shield"):  # and the requirements that a continuation meets
        doc["shield"]["rules"] = [r for r in doc["shield"]["rules"] if not r.get("continues")]
        doc["shield"]["requirements"] = [
            q for q in doc["shield"].get("requirements") or [] if not q.get("in_progress")
        ]
    instant = load_spec(doc)
    prove(spec)  # warm-up: Z3's import and first context
    times: dict[str, list[float]] = {"time": [], "instant": [], "recheck": []}
    verdicts = set()
    checks: dict[str, int] = {}
    for _ in range(args.repeat):
        for name, s in (("time", spec), ("instant", instant)):
            t0 = time.perf_counter()
            report = prove(s)
            times[name].append(time.perf_counter() - t0)
            verdicts.add((name, report.verdict.value))
            checks[name] = len(report.results)
            if name == "time" and report.recheck is not None:
                times["recheck"].append(report.recheck.seconds)
    t, tb = statistics.median(times["time"]), statistics.median(times["instant"])
    rc = statistics.median(times["recheck"]) if times["recheck"] else 0.0
    print(
        f"electrode-implantation-v1: {sorted(verdicts)}, {checks['time']} checks, prove "
        f"{t:.2f} s median of {args.repeat}, of which the cvc5 re-check {rc:.2f} s (max "
        f"{max(times['time']):.2f} s; load {load * 1000:.0f} ms; target <= 1 s); baseline "
        f"without during_execution ({checks['instant']} checks) {tb:.2f} s (the time window "
        f"costs x{t / tb:.2f})"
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
            f"(slowest: {slowest.id} {slowest.seconds:.2f} s; "
            f"{r.recheck.summary() if r.recheck else 'not re-checked'})"
        )


if __name__ == "__main__":
    main()
