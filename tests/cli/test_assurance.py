"""``medvla-safety assurance`` at the public surface: files, exit codes, what it prints."""

from __future__ import annotations

import json
from pathlib import Path

import yaml
from typer.testing import CliRunner

from medvla_safety.outputs.assurance.gsn2x import check_gsn2x
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.spec import Spec
from tests.assurance import conftest

# the complete evidence folder of tests/assurance (fixtures shared, not copied)
_proved, evidence, tests_dir = conftest._proved, conftest.evidence, conftest.tests_dir


def run(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(app, ["assurance", *args])
    return result.exit_code, result.output


def test_full_evidence_exits_0_and_writes_a_clean_case(
    evidence: Path, tests_dir: Path, tmp_path: Path
) -> None:
    out = tmp_path / "case.gsn.yaml"
    code, text = run("electrode-implantation-v1", "--evidence", str(evidence), "--out", str(out),
                     "--tests", str(tests_dir), "--svg", str(tmp_path / "svg"))  # fmt: skip
    assert code == 0, text
    assert "top goal supported" in text
    doc = yaml.safe_load(out.read_text())
    assert check_gsn2x(doc) == [] and doc["module"]["top_goal"] == "supported"
    assert (tmp_path / "svg" / "overview.svg").is_file()
    assert (tmp_path / "svg" / "S-H1.svg").read_text().startswith("<svg")


def test_missing_evidence_exits_1_and_names_the_gaps(
    evidence: Path, tests_dir: Path, tmp_path: Path
) -> None:
    (evidence / "trials.json").unlink()
    out = tmp_path / "case.gsn.yaml"
    code, text = run("electrode-implantation-v1", "--evidence", str(evidence), "--out", str(out),
                     "--tests", str(tests_dir), "--format", "json")  # fmt: skip
    assert code == 1, text
    report = json.loads(text)
    assert report["top_goal"] == "unsupported"
    assert [g["id"] for g in report["undeveloped"]] == ["G-trials"]
    assert "trials.json not found" in report["undeveloped"][0]["why"]
    assert yaml.safe_load(out.read_text())["G-trials"]["undeveloped"] is True


def test_a_junit_report_given_on_the_command_line_is_used(
    evidence: Path, tests_dir: Path, tmp_path: Path
) -> None:
    junit = tmp_path / "elsewhere.xml"
    (evidence / "junit.xml").rename(junit)
    args = ["electrode-implantation-v1", "--evidence", str(evidence), "--tests", str(tests_dir),
            "--out", str(tmp_path / "c.yaml")]  # fmt: skip
    assert run(*args)[0] == 1
    assert run(*args, "--junit", str(junit))[0] == 0


def test_bad_input_is_refused_with_a_reason(tmp_path: Path) -> None:
    code, text = run("electrode-implantation-v1", "--evidence", str(tmp_path / "nope"))
    assert code == 64 and "not a folder" in text
    code, text = run("no-such-spec", "--evidence", str(tmp_path))
    assert code == 3
    code, _ = run("electrode-implantation-v1", "--evidence", str(tmp_path), "--format", "xml")
    assert code == 64
    (tmp_path / "junit.xml").write_text("<nope/>")
    result = CliRunner().invoke(
        app, ["assurance", "electrode-implantation-v1", "--evidence", str(tmp_path),
              "--out", str(tmp_path / "c.yaml")],
    )  # fmt: skip
    assert result.exit_code != 0 and result.exception is not None
    assert "not a junit report" in str(result.exception)


def test_list_tests_prints_the_pytest_arguments_of_the_tests_naming_a_property(
    tests_dir: Path, tmp_path: Path, spec: Spec
) -> None:
    """What make demo hands to pytest: one argument a line, each test once, nothing else."""
    code, text = run("electrode-implantation-v1", "--list-tests", "--tests", str(tests_dir))
    assert code == 0, text
    lines = text.splitlines()
    assert lines == [
        f"tests/test_props.py::test_{i}" for i in sorted(range(len(spec.properties)), key=str)
    ]
    (tests_dir / "test_more.py").write_text(
        f"X = {spec.properties[0].id!r}\n\n\ndef test_a() -> None:\n    pass\n"
    )
    code, text = run("electrode-implantation-v1", "--list-tests", "--tests", str(tests_dir))
    assert "tests/test_more.py" in text.splitlines()  # a module-level mention runs the file
    (tests_dir / "test_more.py").unlink()
    empty = tmp_path / "empty"
    empty.mkdir()
    code, text = run("electrode-implantation-v1", "--list-tests", "--tests", str(empty))
    assert code == 1 and "no test" in text
    code, text = run("electrode-implantation-v1", "--list-tests", "--tests", str(tmp_path / "no"))
    assert code == 64 and "no tests folder" in text
    # the checkout's own tests: every line is a pytest argument that exists
    code, text = run("electrode-implantation-v1", "--list-tests")
    assert code == 0
    for arg in text.splitlines():
        assert Path(arg.split("::", 1)[0]).is_file(), arg
