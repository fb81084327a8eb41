"""A report of a task this project did not write speaks that task's words, and only them.

The spec is ``tests/specs/drug_injection.yaml`` (goal ``INJECT``, halt ``HALT_PUMP``, no
measured/true pair). Its report has no electrode word, no paper row, no needle–hole plot, and
counts no test of this library as evidence for its properties unless the user names a folder.
"""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from medvla_safety.analysis.testing import ScriptProposer
from medvla_safety.outputs.cli import app
from medvla_safety.outputs.evidence.learning import EvaluationArtefact, ModelManifest
from medvla_safety.runtime.spec import load_spec
from medvla_safety.runtime.trials import default_gate, run_trials
from tests.conftest import triplet
from tests.report.test_report_models import manifest
from tests.test_second_task import SPEC_PATH, PumpPlant, careful

ELECTRODE_WORDS = re.compile(r"electrode|needle|insert|e_stop|hole|implant", re.IGNORECASE)


def pump_inputs(root: Path) -> Path:
    """A trials run of the pump task and an offline evaluation naming its functions."""
    spec = load_spec(SPEC_PATH)
    root.mkdir(parents=True, exist_ok=True)
    run = run_trials(
        spec,
        make_plant=PumpPlant,
        make_proposer=lambda: ScriptProposer([careful, triplet("HALT_PUMP")]),
        make_gate=default_gate(spec),
        trials=6,
        seed=1,
    )
    (root / "trials.json").write_text(json.dumps(run.to_json()), encoding="utf-8")
    per = {f: {"accuracy": 0.5, "support": 4} for f in spec.functions}
    model = {**manifest("qwen2.5-vl", cot=True, observation="full"), "spec": spec.ref.to_json()}
    evaluation = EvaluationArtefact.model_validate(
        {
            "spec": spec.ref,
            "policy": {"id": "pump-policy", "options": {}},
            "model": ModelManifest.model_validate(model),
            "data": {"path": "data", "split": "test", "rows": 16},
            "metrics": {"samples": 16, "exact_match": 0.5, "macro_f1": 0.5, "per_function": per},
        }
    )
    (root / "eval-test.json").write_text(evaluation.model_dump_json(), encoding="utf-8")
    return root


def readable_text(html: str) -> str:
    """The HTML with its inline SVG plots decoded, so their labels are searched too."""
    svgs = re.findall(r"data:image/svg\+xml;base64,([A-Za-z0-9+/=]+)", html)
    return html + "".join(base64.b64decode(s).decode("utf-8") for s in svgs)


def report(inputs: Path, out: Path, *extra: str) -> str:
    args = ["report", "--inputs", str(inputs), "--out", str(out), "--spec", str(SPEC_PATH)]
    result = CliRunner().invoke(app, [*args, "--format", "html", *extra])
    assert result.exit_code == 0, result.output
    return (out / "report.html").read_text(encoding="utf-8")


def test_the_report_of_another_task_has_no_electrode_word(tmp_path: Path) -> None:
    html = report(pump_inputs(tmp_path / "in"), tmp_path / "out")
    text = readable_text(html)
    assert ELECTRODE_WORDS.findall(text) == []
    # ...and it does name the task's own functions where the electrode words were
    assert "unsafe INJECT executions" in html and "ended by HALT_PUMP" in html
    for absent in ('id="plot-traces"', "paper:", "Table II", "paper, same backbone"):
        assert absent not in html, absent
    per_function = html.split('id="models-per-function"')[1].split("</table>")[0]
    assert all(f in per_function for f in ("CONFIRM_SITE", "VENT_LINE", "INJECT", "HALT_PUMP"))
    assert 'id="plot-success"' in html  # the plots the data allows are still drawn
    pytest.importorskip("weasyprint")
    from tests.report.test_report_pdf_tables import header_problems

    assert header_problems(html) == []  # its tables are as readable as the shipped task's


def test_no_test_of_the_library_is_evidence_for_a_users_properties(tmp_path: Path) -> None:
    inputs = pump_inputs(tmp_path / "in")
    html = report(inputs, tmp_path / "out")
    matrix = html.split('id="traceability-matrix"')[1].split("</table>")[0]
    # no-dead-function and bounded-termination are ids the library's own tests name too
    assert "tests/" not in matrix and "none found" not in matrix
    assert matrix.count("no tests folder") == len(load_spec(SPEC_PATH).properties)
    assert "No tests folder was searched" in html

    mine = tmp_path / "my_tests"
    mine.mkdir()
    (mine / "test_pump.py").write_text(
        'def test_dose_is_reachable():\n    assert "dose-reachable"\n', encoding="utf-8"
    )
    html = report(inputs, tmp_path / "out2", "--tests", str(mine))
    matrix = html.split('id="traceability-matrix"')[1].split("</table>")[0]
    assert "test_dose_is_reachable" in matrix
    assert "no tests folder" not in matrix and matrix.count("none found") == 5


def test_a_missing_tests_folder_is_a_usage_error(tmp_path: Path) -> None:
    inputs = pump_inputs(tmp_path / "in")
    args = ["report", "--inputs", str(inputs), "--out", str(tmp_path / "o"), "--format", "html"]
    result = CliRunner().invoke(app, [*args, "--tests", str(tmp_path / "nope")])
    assert result.exit_code == 64 and "is not a folder" in " ".join(result.output.split())
    assert not (tmp_path / "o" / "report.html").exists()


@pytest.mark.parametrize("given", [False, True])
def test_assurance_searches_only_the_users_tests(tmp_path: Path, given: bool) -> None:
    mine = tmp_path / "my_tests"
    mine.mkdir()
    (mine / "test_pump.py").write_text(
        "def test_halt():\n    assert 'halt-always-enabled'\n", encoding="utf-8"
    )
    args = ["assurance", str(SPEC_PATH), "--list-tests"]
    result = CliRunner().invoke(app, [*args, *(["--tests", str(mine)] if given else [])])
    if given:
        assert result.exit_code == 0, result.output
        assert result.stdout.split() == [f"{mine.parent.name}/test_pump.py::test_halt"] or (
            result.stdout.strip().endswith("test_pump.py::test_halt")
        )
    else:
        assert result.exit_code == 64
        assert "pass --tests DIR" in " ".join(result.output.split())
        assert "tests/" not in result.stdout


def test_the_assurance_case_of_another_task_counts_no_library_test(tmp_path: Path) -> None:
    from medvla_safety.outputs.assurance import build_case

    case = build_case(load_spec(SPEC_PATH), pump_inputs(tmp_path / "in"))
    why = [case.why(n.id) for n in case.nodes if n.id.startswith("Sn-") and n.id.endswith("-tests")]
    assert len(why) == len(load_spec(SPEC_PATH).properties)
    assert all("pass the user's tests (--tests DIR)" in w for w in why), why
