"""Mutation score of the kernel's fast tests (issue 14, "Tests that would notice").

Runs mutmut on a scratch copy of the repository (so the checkout gets no ``mutants/`` folder
and pyproject.toml needs no ``[tool.mutmut]`` section): the whole ``medvla_safety`` package is
copied, only the chosen modules are mutated, and each mutant runs only the tests that cover
it, out of the chosen test folders. One worker by default (the machine is shared).

    .venv/bin/python benchmarks/mutation_kernel.py                       # gate's safety modules
    .venv/bin/python benchmarks/mutation_kernel.py --package audit --sample 120
    .venv/bin/python benchmarks/mutation_kernel.py --package expr --sample 120 --before main
    .venv/bin/python benchmarks/mutation_kernel.py --show-survivors --json out.json

Prints killed / survived / timeouts / no tests and the score (killed over mutants with tests)
with its 95% Wilson interval when a sample was drawn. ``--before REF`` measures the same
mutants twice in one run: with the tests of git ``REF`` (its code too) and with the working
tree's; the sample is then drawn from the mutants that are identical in both (same function,
same mutated code), so the two scores are of exactly the same mutants. ``--after REF``
measures a commit instead of the working tree (which may then change while the run goes on).
"""

from __future__ import annotations

import argparse
import ast
import io
import json
import math
import random
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_MUTATE = [
    "medvla_safety/runtime/gate/gate.py",
    "medvla_safety/runtime/gate/ready.py",
    "medvla_safety/runtime/gate/operator.py",
    "medvla_safety/runtime/gate/state.py",
    "medvla_safety/runtime/gate/proposal.py",
    "medvla_safety/runtime/gate/monitor.py",
]
DEFAULT_TESTS = ["tests/gate", "tests/audit"]
PACKAGES: dict[str, list[str]] = {
    # the tests run against each package: its own, and those of the kernel that uses it
    "gate": ["tests/gate", "tests/audit"],
    "audit": ["tests/audit", "tests/gate", "tests/test_cli.py"],
    "expr": ["tests/expr", "tests/spec"],
}
# The crash tests that kill writer processes run the code in a subprocess, where mutmut cannot
# attribute it to a test, and take ~30 s: they are not run per mutant.
DESELECT = "not test_sigkill_at_random_points and not test_a_full_disk"
COPIED = ("medvla_safety", "tests", "specs")

_CLEAR_CACHE = """

@pytest.fixture(autouse=True)
def _mutation_fresh_parse_cache() -> None:
    import medvla_safety.runtime.gate.proposal as _proposal

    _proposal._CACHE.clear()
"""


def _toml_list(items: list[str]) -> str:
    return "[" + ", ".join(json.dumps(i) for i in items) + "]"


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval (95% by default) of ``k`` successes in ``n`` trials.

    Example:
        >>> [round(x, 3) for x in wilson(50, 100)]
        [0.404, 0.596]
    """
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def git_export(ref: str, paths: list[str], into: Path) -> Path:
    """The files under ``paths`` as git ``ref`` has them, written into ``into``."""
    archive = subprocess.run(
        ["git", "archive", "--format=tar", ref, *paths],
        cwd=ROOT,
        check=True,
        capture_output=True,
    ).stdout
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(into, filter="data")
    return into


def prepare(work: Path, mutate: list[str], tests: list[str], ref: str | None) -> None:
    """A scratch copy (of the working tree, or of git ``ref``) set up for mutmut."""
    work.mkdir(parents=True, exist_ok=True)
    if ref is None:
        ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".hypothesis", ".pytest_cache")
        for folder in COPIED:
            shutil.copytree(ROOT / folder, work / folder, dirs_exist_ok=True, ignore=ignore)
        pyproject = (ROOT / "pyproject.toml").read_text("utf-8")
    else:
        git_export(ref, [*COPIED, "pyproject.toml"], work)
        pyproject = (work / "pyproject.toml").read_text("utf-8")
    # The parser memoises short outputs in a module-level dict; mutmut forks each mutant from
    # the process that ran the tests, so a warm cache would hide a mutated parser. Clear it
    # before every test (in the scratch copy only).
    with (work / "tests" / "conftest.py").open("a", encoding="utf-8") as conftest:
        conftest.write(_CLEAR_CACHE)
    pyproject += (
        "\n[tool.mutmut]\n"
        'source_paths = ["medvla_safety"]\n'
        'also_copy = ["specs"]\n'
        f"only_mutate = {_toml_list(mutate)}\n"
        f"pytest_add_cli_args_test_selection = {_toml_list(tests)}\n"
        "pytest_add_cli_args = "
        f"{_toml_list(['-p', 'no:randomly', '-p', 'no:xdist', '-q', '-k', DESELECT])}\n"
        "use_git_change_detection = false\n"
    )
    (work / "pyproject.toml").write_text(pyproject, "utf-8")


def _mutmut(work: Path, *args: str, check: bool = True) -> str:
    return subprocess.run(
        [sys.executable, "-m", "mutmut", *args],
        cwd=work,
        check=check,
        capture_output=True,
        text=True,
    ).stdout


def statuses(work: Path) -> dict[str, str]:
    """Every mutant's name and its status (``killed``, ``survived``, ``not checked``...)."""
    pairs = [line.split(": ", 1) for line in _mutmut(work, "results", "--all", "true").splitlines()]
    return {p[0].strip(): p[1].strip() for p in pairs if len(p) == 2}


def mutant_sources(work: Path) -> dict[str, str]:
    """Each mutant's name and the code of its mutated function (to pair two trees' mutants)."""
    out: dict[str, str] = {}
    for path in (work / "mutants" / "medvla_safety").rglob("*.py"):
        module = ".".join(path.relative_to(work / "mutants").with_suffix("").parts)
        tree = ast.parse(path.read_text("utf-8"))
        for node in ast.walk(tree):
            if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            if node.name.rpartition("__mutmut_")[2].isdigit():
                out[f"{module}.{node.name}"] = ast.unparse(node)
    return out


def count(chosen: list[str], status: dict[str, str]) -> dict[str, Any]:
    """Counts of the chosen mutants' verdicts, the score and its 95% Wilson interval."""
    counts = {"killed": 0, "survived": 0, "timeout": 0, "no_tests": 0, "skipped": 0}
    counts |= {"not_checked": 0, "other": 0}  # not checked: a run cut short
    for name in chosen:
        verdict = status.get(name, "missing").replace(" ", "_")
        counts[verdict if verdict in counts else "other"] += 1
    tested = len(chosen) - counts["no_tests"] - counts["skipped"] - counts["not_checked"]
    killed = counts["killed"] + counts["timeout"]  # a mutant that hangs the tests is caught
    lo, hi = wilson(killed, tested)
    return {
        "total": len(chosen),
        **counts,
        "tested": tested,
        "score": killed / tested if tested else 0.0,
        "wilson95": [lo, hi],
        "survivors": [n for n in chosen if status.get(n) == "survived"],
    }


def run_sample(work: Path, chosen: list[str], max_children: int) -> tuple[dict[str, str], float]:
    """Run ``chosen`` mutants (all when empty); their statuses and the wall time."""
    t0 = time.perf_counter()
    run = [sys.executable, "-m", "mutmut", "run", "--max-children", str(max_children)]
    subprocess.run([*run, *chosen], cwd=work, check=False, stdout=subprocess.DEVNULL)
    return statuses(work), time.perf_counter() - t0


def generate(work: Path) -> float:
    """Generate the mutants and the per-test statistics (no mutant is run); the wall time."""
    t0 = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "mutmut", "run", "no-such-mutant"],
        cwd=work,
        check=False,
        capture_output=True,
    )
    return time.perf_counter() - t0


def show(label: str, result: dict[str, Any]) -> None:
    lo, hi = result["wilson95"]
    print(
        f"{label}: killed {result['killed']} (+{result['timeout']} timeouts), survived "
        f"{result['survived']}, no tests {result['no_tests']} of {result['total']}: score "
        f"{result['score']:.1%} (95% Wilson {lo:.1%}-{hi:.1%}), wall {result['wall_s']:.0f} s"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--package", choices=sorted(PACKAGES), help="mutate medvla_safety/PACKAGE")
    ap.add_argument("--mutate", nargs="+", default=None, help="globs of files to mutate")
    ap.add_argument("--tests", nargs="+", default=None, help="test paths run per mutant")
    ap.add_argument("--max-children", type=int, default=1)
    ap.add_argument("--work", type=Path, default=None, help="scratch folder (default: a temp dir)")
    ap.add_argument("--sample", type=int, default=0, help="run a random sample of N mutants")
    ap.add_argument("--seed", type=int, default=14, help="the sample's random seed")
    ap.add_argument("--before", metavar="REF", help="also run the sample with git REF's tests")
    ap.add_argument(
        "--after", metavar="REF", help="measure git REF, not the working tree (a frozen copy)"
    )
    ap.add_argument("--json", type=Path, default=None, help="write counts and survivors here")
    ap.add_argument(
        "--report-only",
        action="store_true",
        help="only count what an earlier run (same --work, options) left, e.g. one cut short",
    )
    ap.add_argument("--show-survivors", action="store_true")
    args = ap.parse_args()
    pkg = args.package
    mutate = args.mutate or ([f"medvla_safety/{pkg}/*.py"] if pkg else DEFAULT_MUTATE)
    tests = args.tests or (PACKAGES[pkg] if pkg else DEFAULT_TESTS)

    work = args.work or Path(tempfile.mkdtemp(prefix="medvla-mutation-"))
    trees = {"after": work / "after"}
    refs = {"after": args.after, "before": args.before}
    if args.before:
        trees = {"before": work / "before", **trees}
    gen_s: dict[str, float] = {}
    for label, tree in trees.items():
        if not args.report_only:
            prepare(tree, mutate, tests, refs[label])
            gen_s[label] = generate(tree)
    names = sorted(statuses(trees["after"]))
    population = len(names)
    if args.before:  # only the mutants that are exactly the same in both trees
        before_src, after_src = mutant_sources(trees["before"]), mutant_sources(trees["after"])
        names = [n for n in names if n in before_src and before_src[n] == after_src.get(n)]
    chosen = names
    if args.sample:
        chosen = sorted(random.Random(args.seed).sample(names, min(args.sample, len(names))))
    print(
        f"mutated: {' '.join(mutate)}\ntests: {' '.join(tests)}\n"
        f"mutants: {population}"
        + (
            f" ({len(names)} identical in {args.before} and {args.after or 'the working tree'})"
            if args.before
            else ""
        )
        + (f"; sample: {len(chosen)}, seed {args.seed}" if args.sample else "")
    )
    report: dict[str, Any] = {
        "mutate": mutate,
        "tests": tests,
        "population": population,
        "paired_population": len(names) if args.before else None,
        "sample": len(chosen) if args.sample else None,
        "seed": args.seed if args.sample else None,
        "before_ref": args.before,
        "after_ref": args.after,
        "runs": {},
    }
    for label, tree in trees.items():
        if args.report_only:
            status, wall = statuses(tree), 0.0
        else:
            status, wall = run_sample(tree, chosen if args.sample else [], args.max_children)
        result = count(chosen, status)
        result["wall_s"] = wall + gen_s.get(label, 0.0)
        report["runs"][label] = result
        show(label, result)
    survivors = report["runs"]["after"]["survivors"]
    if args.show_survivors or args.json:
        diffs = {n: _mutmut(trees["after"], "show", n, check=False) for n in survivors}
        report["survivor_diffs"] = diffs
        if args.show_survivors:
            for name, diff in diffs.items():
                print(f"--- {name}\n{diff}")
    print("survivors:\n  " + "\n  ".join(survivors))
    print(f"scratch copy: {work}")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n", "utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
