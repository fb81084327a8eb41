"""Spec strength: the shipped spec's mutation analysis, serial and in worker processes.

Run: python benchmarks/mutation_speed.py [--jobs 2] [--skip-serial]

Three runs: worker processes stopping at each mutant's first refutation (``mutate
--first-killer``), worker processes listing every shallow killer (the default, which the
traceability matrix and the assurance case count per property), and the default serially.

Target (issue 12): every mutant of the shipped spec (~116) judged in <= 10 s on 2 cores. The
mutants are independent, so they run in ``LocalExecutor`` worker processes (the fuzzer's
executor); the serial run in the same process is the baseline, measured in the same run.
Both runs must give the same verdict for every mutant (the seed is fixed). The machine is
shared: wall times grow with its load, so the CPU time the workers spent is printed too.
"""

from __future__ import annotations

import argparse
import logging
import os
import time

from medvla_safety.executor import LocalExecutor, SerialExecutor
from medvla_safety.mutate import MutationReport, run_mutation
from medvla_safety.spec import load_spec
from medvla_safety.spec.document import spec_document


def run(
    executor: object, label: str, doc: dict[str, object], killers: str = "all"
) -> tuple[float, MutationReport]:
    start = time.perf_counter()
    report = run_mutation(doc, executor=executor, killers=killers)  # type: ignore[arg-type]
    seconds = time.perf_counter() - start
    art = report.artefact()
    cpu = art.cpu_seconds or 0.0
    print(
        f"{label:>22}: {seconds:6.1f} s wall, {cpu:5.1f} s CPU in the workers, for "
        f"{len(report.results)} mutants — score "
        f"{report.score:.0%} of {art.non_equivalent} non-equivalent design mutants, "
        f"{art.equivalent} equivalent, {art.requirement_only} requirement-only, "
        f"{art.assumption_only} assumption-only, {art.counts.get('invalid', 0)} invalid"
    )
    return seconds, report


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--jobs", type=int, default=2, help="worker processes")
    ap.add_argument("--skip-serial", action="store_true", help="only the parallel run")
    args = ap.parse_args()
    logging.disable(logging.CRITICAL)
    doc = spec_document(load_spec("electrode-implantation-v1"))
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}")
    run(LocalExecutor(args.jobs), f"{args.jobs} workers, first killer", doc, "first")
    parallel, rp = run(LocalExecutor(args.jobs), f"{args.jobs} workers, all killers", doc)
    if args.skip_serial:
        return
    serial, rs = run(SerialExecutor(), "serial, all killers (baseline)", doc)
    print(f"speed-up: {serial / parallel:.2f}x (target: <= 10 s with 2 workers)")
    cpu = rs.artefact().cpu_seconds or 0.0
    print(
        f"CPU per mutant (serial): {cpu / max(1, len(rs.results)) * 1000:.0f} ms; on {args.jobs} "
        f"idle cores the judging alone would take ~{cpu / args.jobs:.1f} s"
    )
    same = all(
        (a.id, a.status) == (b.id, b.status) for a, b in zip(rp.results, rs.results, strict=True)
    )
    print(f"same verdicts serial and parallel: {same}")


if __name__ == "__main__":
    main()
