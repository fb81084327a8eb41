"""The report's parts on their own: test search, guard conditions, provenance, licences."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from typer.testing import CliRunner

from medvla_safety.outputs.cli import app
from medvla_safety.outputs.evidence.provenance import code_version, package_sha256, third_party
from medvla_safety.outputs.evidence.traceability import find_tests, related_atoms, traceability
from medvla_safety.outputs.report import ReportFiles, build_report
from medvla_safety.runtime.spec import Spec
from tests.report.conftest import SPEC_PATH


def test_find_tests_matches_whole_ids_only(tmp_path: Path) -> None:
    tests = tmp_path / "tests"
    (tests / "sub").mkdir(parents=True)
    (tests / "report").mkdir()
    (tests / "sub" / "test_a.py").write_text(
        "import pytest\n"
        "IDS = ['estop-latches']\n\n"
        "@pytest.mark.parametrize('pid', ['goal-reachable'])\n"
        "def test_one(pid):\n    assert pid\n\n"
        "def test_two():\n    assert 'estop-latch' != 'x'\n\n"
        "class TestGroup:\n    def test_three(self):\n        assert 'estop-latch'\n\n"
        "def helper():\n    return 'goal-reachable'\n"
    )
    (tests / "report" / "test_b.py").write_text("def test_x():\n    assert 'estop-latch'\n")
    found = find_tests(tests, ["estop-latch", "estop-latches", "goal-reachable", "unused"])
    assert found["estop-latch"] == [
        "tests/sub/test_a.py::test_two",
        "tests/sub/test_a.py::TestGroup::test_three",
    ]
    assert found["estop-latches"] == ["tests/sub/test_a.py (module level)"]
    assert found["goal-reachable"] == ["tests/sub/test_a.py::test_one"]  # via its decorator
    assert found["unused"] == []


def test_related_guard_conditions(spec: Spec) -> None:
    by_id = {p.id: p for p in spec.properties}
    insert = related_atoms(by_id["insert-only-when-truly-aligned"], spec)
    assert "abs(err_x_um) <= align_window_x_um" in insert and "camera_ok" in insert
    assert related_atoms(by_id["estop-always-enabled"], spec) == []  # E_STOP requires true
    assert related_atoms(by_id["goal-reachable"], spec) == ["not inserted"]
    budget = related_atoms(by_id["budget-respected"], spec)  # through enabled(F)
    assert "rounds_used < max_rounds" in budget


def test_traceability_without_evidence_says_not_run(spec: Spec) -> None:
    matrix = traceability(spec, None, None, None, None, None)
    assert matrix["status"] == "ok" and not matrix["unaddressed"]
    row = matrix["hazards"][0]["properties"][0]
    assert row["verdict"] == "not run" and row["tests"] is None
    assert row["atoms_covered"] is None and row["kills"] is None


def test_the_real_tests_are_found_for_the_shipped_properties(built: ReportFiles) -> None:
    content = built.content
    rows = [p for h in content["traceability"]["hazards"] for p in h["properties"]]
    insert = next(p for p in rows if p["id"] == "insert-only-when-truly-aligned")
    assert any(t.startswith("tests/prove/test_prove.py::") for t in insert["tests"])
    assert not any(t.startswith("tests/report/") for p in rows for t in p["tests"])
    assert insert["kills"] and insert["atoms_covered"] == insert["atoms"] > 0


def test_package_hash_covers_py_files_only(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    (pkg / "__pycache__").mkdir(parents=True)
    (pkg / "a.py").write_text("x = 1\n")
    (pkg / "__pycache__" / "a.cpython-311.pyc").write_bytes(b"junk")
    (pkg / "notes.txt").write_text("ignored")
    first, count = package_sha256(pkg)
    assert count == 1
    (pkg / "notes.txt").write_text("still ignored")
    assert package_sha256(pkg)[0] == first
    (pkg / "a.py").write_text("x = 2\n")
    assert package_sha256(pkg)[0] != first


def test_code_version_in_and_outside_a_git_checkout(tmp_path: Path) -> None:
    pkg = tmp_path / "repo" / "pkg"
    pkg.mkdir(parents=True)
    (pkg / "a.py").write_text("x = 1\n")
    outside = code_version(pkg)
    assert outside.git_commit is None and outside.package_files == 1
    git = ["git", "-C", str(pkg.parent), "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "add", "pkg/a.py"], check=True)
    subprocess.run([*git, "commit", "-q", "-m", "c"], check=True)
    clean = code_version(pkg)
    assert clean.git_commit is not None and len(clean.git_commit) == 40
    assert clean.git_dirty is False
    (pkg / "b.py").write_text("y = 1\n")  # code that is not in the commit
    dirty = code_version(pkg)
    assert dirty.git_dirty is True and dirty.package_untracked == ("pkg/b.py",)
    assert dirty.package_sha256 != clean.package_sha256


def test_third_party_lists_the_dependencies_with_versions_and_licences() -> None:
    found = {d.name.lower(): d for d in third_party()}
    for name in ("pydantic", "z3-solver", "pyyaml", "typer", "rich", "jinja2", "weasyprint"):
        assert name in found, name
        assert found[name].version and found[name].licence
    assert found["pydantic"].via == "core" and found["jinja2"].via == "extra report"
    assert "medvla-safety" not in found


@pytest.mark.slow
def test_a_report_from_the_full_mutation_analysis(complete_inputs: Path, tmp_path: Path) -> None:
    """The whole ``mutate`` command (158 mutants, ~30 s on 2 cores) feeds the report.

    It is also issue 12's check at the public surface: the shipped spec kills every
    non-equivalent design mutant of its functions and its time base, and each mutant proved
    equivalent carries its proof. Issue 21: the shield's heights and rules are mutated too;
    no property reads them (the proved model is over functions, not commands), but the
    compiler refuses a shield that leaves a function unissuable, continues one no rule
    starts, or breaks one of its requirements, so none survives: each is invalid, for that.
    """
    import shutil

    root = tmp_path / "in"
    shutil.copytree(complete_inputs, root)
    result = CliRunner().invoke(
        app,
        ["mutate", str(SPEC_PATH), "--executor", "serial", "--out", str(root / "mutation.json")],
    )
    assert result.exit_code == 0, result.output
    assert "of non-equivalent mutants killed" in " ".join(result.output.split())
    data = json.loads((root / "mutation.json").read_text())
    design = [r for r in data["results"] if r["category"] == "design"]
    open_ = [r for r in design if r["status"] in ("survived", "unknown")]
    assert open_ == [], [(r["id"], r["detail"]) for r in open_]
    shield = [r for r in data["results"] if r["operator"] in ("scale-shield", "drop-shield-rule")]
    heights = [r for r in shield if "heights." in r["id"]]
    assert len(heights) == 2 and all(r["status"] == "invalid" for r in heights)
    assert all("shield requirement" in r["detail"] for r in heights)
    drops = [r for r in shield if r["operator"] == "drop-shield-rule"]
    assert len(drops) == 8 and all(r["status"] == "invalid" for r in drops)
    reasons = ("no shield rule starts", "but no rule starts it", "shield requirement")
    assert all(any(why in r["detail"] for why in reasons) for r in drops)
    assert not any(r["operator"] == "scale-time" and r["status"] != "killed" for r in design)
    killed = len([r for r in design if r["status"] == "killed"])
    assert data["non_equivalent"] == killed + len(open_)
    assert data["score"] == round(killed / (killed + len(open_)), 4)
    equivalent = [r for r in data["results"] if r["status"] == "equivalent"]
    assert equivalent and all(r["equivalence"]["verdict"] == "equivalent" for r in equivalent)
    assert data["requirement_only"] > 0 and data["assumption_only"] > 0
    files = build_report(root, tmp_path / "out", formats=["html"])
    section = files.content["mutation"]
    assert len(section["equivalent"]) == len(equivalent)
    assert section["non_equivalent"] == data["non_equivalent"]
    assert section["counts"] == data["counts"] and section["total"] == len(data["results"])
    assert len(section["survived"]) == data["counts"]["survived"]
    assert sum(o["total"] for o in section["operators"]) == len(data["results"])
    html = files.html.read_text(encoding="utf-8") if files.html else ""
    for r in data["results"]:
        if r["status"] in ("survived", "equivalent"):
            assert r["id"] in html
    assert "requirement-only" in html and "assumption-only" in html
