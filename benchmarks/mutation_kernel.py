"""Mutation score of the kernel's fast tests (issue 14, "Tests that would notice").

Runs mutmut on a scratch copy of the repository (so the checkout gets no ``mutants/`` folder
and pyproject.toml needs no ``[tool.mutmut]`` section): the whole ``medvla_safety`` package is
copied, only the chosen modules are mutated, and each mutant runs only the tests that cover
it, out of the chosen test folders. One worker by default (the machine is shared).

    .venv/bin/python benchmarks/mutation_kernel.py                       # gate's safety modules
    .venv/bin/python benchmarks/mutation_kernel.py --mutate 'medvla_safety/gate/*'
    .venv/bin/python benchmarks/mutation_kernel.py --show-survivors      # the diffs, too

Prints killed / survived / timeouts / no tests and the score (killed over mutants with tests).
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_MUTATE = [
    "medvla_safety/gate/gate.py",
    "medvla_safety/gate/state.py",
    "medvla_safety/gate/proposal.py",
    "medvla_safety/gate/monitor.py",
]
DEFAULT_TESTS = ["tests/gate", "tests/audit"]


_CLEAR_CACHE = """

@pytest.fixture(autouse=True)
def _mutation_fresh_parse_cache() -> None:
    import medvla_safety.gate.proposal as _proposal

    _proposal._CACHE.clear()
"""


def _toml_list(items: list[str]) -> str:
    return "[" + ", ".join(json.dumps(i) for i in items) + "]"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mutate", nargs="+", default=DEFAULT_MUTATE, help="globs of files to mutate")
    ap.add_argument("--tests", nargs="+", default=DEFAULT_TESTS, help="test paths run per mutant")
    ap.add_argument("--max-children", type=int, default=1)
    ap.add_argument("--work", type=Path, default=None, help="scratch folder (default: a temp dir)")
    ap.add_argument("--sample", type=int, default=0, help="run a random sample of N mutants")
    ap.add_argument("--seed", type=int, default=14, help="the sample's random seed")
    ap.add_argument("--show-survivors", action="store_true")
    args = ap.parse_args()

    work = args.work or Path(tempfile.mkdtemp(prefix="medvla-mutation-"))
    work.mkdir(parents=True, exist_ok=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".hypothesis", ".pytest_cache")
    for folder in ("medvla_safety", "tests", "specs"):
        shutil.copytree(ROOT / folder, work / folder, dirs_exist_ok=True, ignore=ignore)
    # The parser memoises short outputs in a module-level dict; mutmut forks each mutant from
    # the process that ran the tests, so a warm cache would hide a mutated parser. Clear it
    # before every test (in the scratch copy only).
    with (work / "tests" / "conftest.py").open("a", encoding="utf-8") as conftest:
        conftest.write(_CLEAR_CACHE)
    pyproject = (ROOT / "pyproject.toml").read_text("utf-8")
    pyproject += (
        "\n[tool.mutmut]\n"
        'source_paths = ["medvla_safety"]\n'
        'also_copy = ["specs"]\n'
        f"only_mutate = {_toml_list(args.mutate)}\n"
        f"pytest_add_cli_args_test_selection = {_toml_list(args.tests)}\n"
        'pytest_add_cli_args = ["-p", "no:randomly", "-p", "no:xdist", "-q"]\n'
        "use_git_change_detection = false\n"
    )
    (work / "pyproject.toml").write_text(pyproject, "utf-8")

    mutmut = [sys.executable, "-m", "mutmut"]
    run = [*mutmut, "run", "--max-children", str(args.max_children)]
    t0 = time.perf_counter()
    chosen: list[str] = []
    if args.sample:
        # generate the mutants (and the per-test stats) only, then draw the sample
        subprocess.run([*run, "no-such-mutant"], cwd=work, check=False, capture_output=True)
        listing = subprocess.run(
            [*mutmut, "results", "--all", "true"],
            cwd=work,
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        names = sorted(line.split(":")[0].strip() for line in listing.splitlines() if ": " in line)
        chosen = sorted(random.Random(args.seed).sample(names, min(args.sample, len(names))))
        print(f"sample: {len(chosen)} of {len(names)} mutants, seed {args.seed}")
    subprocess.run([*run, *chosen], cwd=work, check=False)
    elapsed = time.perf_counter() - t0
    subprocess.run([*mutmut, "export-cicd-stats"], cwd=work, check=True, capture_output=True)
    stats = json.loads((work / "mutants" / "mutmut-cicd-stats.json").read_text("utf-8"))
    listing = subprocess.run(
        [*mutmut, "results", "--all", "true"], cwd=work, check=True, capture_output=True, text=True
    ).stdout
    pairs = [line.split(": ", 1) for line in listing.splitlines() if ": " in line]
    status = {name.strip(): verdict.strip() for name, verdict in pairs}
    if chosen:  # count the sample only
        counts: dict[str, int] = {}
        for name in chosen:
            counts[status.get(name, "missing")] = counts.get(status.get(name, "missing"), 0) + 1
        stats = {"total": len(chosen), **counts}
        for key in ("killed", "survived", "no tests", "skipped", "timeout"):
            stats.setdefault(key, 0)
        stats["no_tests"] = stats.pop("no tests")
    survivors = [name for name, st in status.items() if st == "survived"]
    tested = stats["total"] - stats["no_tests"] - stats["skipped"]
    score = stats["killed"] / tested if tested else 0.0
    print(f"\nmutated: {' '.join(args.mutate)}\ntests: {' '.join(args.tests)}")
    print(json.dumps(stats, indent=2))
    print(f"score: {stats['killed']}/{tested} = {score:.1%} (killed / mutants with tests)")
    print(f"wall: {elapsed:.0f} s with {args.max_children} worker(s); scratch copy: {work}")
    print("survivors:\n  " + "\n  ".join(survivors))
    if args.show_survivors:
        for name in survivors:
            subprocess.run([*mutmut, "show", name], cwd=work, check=False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
