"""Spec strength: the shipped spec's mutation analysis, old against new, in the same run.

Run: python benchmarks/mutation_speed.py [--jobs 2] [--rounds 3] [--before main] [--serial]

Each round times ``run_mutation`` on ``electrode-implantation-v1`` in fresh processes, the
code of git ``--before`` (default ``main``, exported to a scratch folder) and this tree's,
one after the other (alternately, so both see the same load), in two modes:
``--first-killer`` (stop at each mutant's first refutation) and the default (list every
shallow killer, which the traceability matrix and the assurance case count per property).
``--serial`` adds the default mode in one process (the baseline before worker processes).

Target (issue 12): every mutant (~116) judged in <= 10 s on 2 cores. The check: every
mutant's verdict (killed / survived / equivalent / unknown / invalid) and category (design /
requirement / assumption) must be the same in both trees, and in the default mode its set
of killing properties too (the first-killer mode names one killer, whichever is refuted
first). The machine is shared: wall times grow with its load, so the CPU time the workers
spent and the load average are printed with each figure. Exits 1 when results differ.

``--spec`` measures another spec and ``--mutants N`` only its first N mutants. Tiny (CI):
``--spec tests/specs/drug_injection.yaml --mutants 3 --rounds 1 --jobs 1 --before HEAD``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from mutation_kernel import ROOT, git_export  # the benchmarks' own folder is on sys.path


def measure(mode: str, jobs: int, out: str, spec: str, limit: int | None) -> None:
    """Time one mutation run of ``spec`` here; write the figures and results."""
    import logging

    from medvla_safety.analysis.executor import LocalExecutor, SerialExecutor
    from medvla_safety.analysis.mutate import mutants, run_mutation
    from medvla_safety.runtime.spec import load_spec
    from medvla_safety.runtime.spec.document import spec_document

    logging.disable(logging.CRITICAL)
    doc = spec_document(load_spec(spec))
    keep = None if limit is None else {m.id for m in mutants(doc)[:limit]}
    executor = SerialExecutor() if jobs == 1 else LocalExecutor(jobs)
    load = os.getloadavg()[0]
    cpu0, start = time.process_time(), time.perf_counter()
    report = run_mutation(
        doc,
        executor=executor,
        killers=mode,  # type: ignore[arg-type]
        only=None if keep is None else (lambda m: m.id in keep),
    )
    wall = time.perf_counter() - start
    parent_cpu = time.process_time() - cpu0
    art = report.artefact()
    Path(out).write_text(
        json.dumps(
            {
                "wall": wall,
                "workers_cpu": art.cpu_seconds or 0.0,
                "parent_cpu": parent_cpu,
                "load": load,
                "seed": art.seed,
                "score": report.score,
                "non_equivalent": art.non_equivalent,
                "equivalent": art.equivalent,
                "results": [
                    {
                        "id": r.id,
                        "status": r.status,
                        "category": r.category,
                        "killed_by": sorted(r.killed_by),
                    }
                    for r in report.results
                ],
            }
        ),
        "utf-8",
    )


def run_in(
    tree: Path, mode: str, jobs: int, scratch: Path, spec: str, limit: int | None
) -> dict[str, Any]:
    """One measurement in a fresh interpreter that imports the package from ``tree``."""
    out = scratch / f"{tree.name}-{mode}-{jobs}.json"
    env = {**os.environ, "PYTHONPATH": str(tree)}
    cmd = [sys.executable, __file__, "--measure", mode, "--jobs", str(jobs), "--out", str(out)]
    cmd += ["--spec", spec] + ([] if limit is None else ["--mutants", str(limit)])
    subprocess.run(cmd, cwd=tree, env=env, check=True)
    data: dict[str, Any] = json.loads(out.read_text("utf-8"))
    return data


def differences(old: dict[str, Any], new: dict[str, Any], killers: bool) -> list[str]:
    """Mutants whose verdict, category (or, with ``killers``, killing properties) differ."""
    a = {r["id"]: r for r in old["results"]}
    b = {r["id"]: r for r in new["results"]}
    out = [f"{i}: only in one run" for i in sorted(set(a) ^ set(b))]
    fields = ("status", "category", "killed_by") if killers else ("status", "category")
    for i in sorted(set(a) & set(b)):
        x, y = (tuple(r[f] for f in fields) for r in (a[i], b[i]))
        if x != y:
            out.append(f"{i}: {x} before, {y} now")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--jobs", type=int, default=2, help="worker processes")
    ap.add_argument("--rounds", type=int, default=3, help="alternate old/new this many times")
    ap.add_argument("--before", default="main", help="git ref of the old code (default main)")
    ap.add_argument("--serial", action="store_true", help="also the default mode serially")
    ap.add_argument("--spec", default="electrode-implantation-v1", help="spec id or file")
    ap.add_argument("--mutants", type=int, default=None, help="only the first N mutants")
    ap.add_argument("--measure", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.measure:
        measure(args.measure, args.jobs, args.out, args.spec, args.mutants)
        return
    modes = [("first", args.jobs), ("all", args.jobs)] + ([("all", 1)] if args.serial else [])
    print(f"machine: {os.cpu_count()} cores; old = {args.before}, new = this tree")
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        scratch = Path(tmp)
        old_tree = git_export(args.before, ["medvla_safety", "specs"], scratch / "before")
        spec = args.spec if not Path(args.spec).exists() else str(Path(args.spec).resolve())
        walls: dict[tuple[str, int, str], list[float]] = {}
        for rnd in range(1, args.rounds + 1):
            for mode, jobs in modes:
                label = f"{'first killer' if mode == 'first' else 'all killers'}, " + (
                    f"{jobs} workers" if jobs > 1 else "serial"
                )
                old = run_in(old_tree, mode, jobs, scratch, spec, args.mutants)
                new = run_in(ROOT, mode, jobs, scratch, spec, args.mutants)
                for tag, r in (("old", old), ("new", new)):
                    walls.setdefault((mode, jobs, tag), []).append(r["wall"])
                diff = differences(old, new, killers=mode == "all")
                ok = ok and not diff
                print(
                    f"round {rnd}, {label:>21}: old {old['wall']:5.1f} s wall "
                    f"({old['workers_cpu']:5.1f} s CPU in workers, load {old['load']:.1f}) | "
                    f"new {new['wall']:5.1f} s wall ({new['workers_cpu']:5.1f} s CPU, load "
                    f"{new['load']:.1f}) | {old['wall'] / new['wall']:.2f}x | "
                    f"{len(new['results'])} mutants, score {new['score']:.0%} of "
                    f"{new['non_equivalent']}, {new['equivalent']} equivalent, seed "
                    f"{new['seed']} | results {'identical' if not diff else 'DIFFER'}"
                )
                for line in diff:
                    print(f"    {line}")
        print("medians:")
        for mode, jobs in modes:
            old_m = statistics.median(walls[mode, jobs, "old"])
            new_m = statistics.median(walls[mode, jobs, "new"])
            print(
                f"  {mode:>5} killers, {jobs} worker(s): old {old_m:.1f} s, new {new_m:.1f} s "
                f"({old_m / new_m:.2f}x; target <= 10 s with 2 workers)"
            )
    print(f"same results old and new (verdicts; killing sets in the default mode): {ok}")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
