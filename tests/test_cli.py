"""The command line: exit codes, formats, certificates, audit verification."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import yaml
from typer.testing import CliRunner

from medvla_safety.outputs.cli import app
from tests.conftest import SPEC_PATH

runner = CliRunner()


def write_spec(tmp_path: Path, doc: dict[str, Any], name: str = "s.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(doc))
    return p


def test_prove_the_shipped_spec(tmp_path: Path) -> None:
    cert = tmp_path / "cert.json"
    r = runner.invoke(app, ["prove", str(SPEC_PATH), "--certificate", str(cert)])
    assert r.exit_code == 0, r.output
    assert "PROVED" in r.output and "REFUTED" not in r.output
    data = json.loads(cert.read_text())
    assert data["verdict"] == "PROVED" and data["seed"] == 0
    assert data["solver"].startswith("z3")


def test_prove_json_output_by_id() -> None:
    r = runner.invoke(app, ["prove", "electrode-implantation-v1", "--format", "json"])
    assert r.exit_code == 0
    data = json.loads(r.stdout)
    assert data["verdict"] == "PROVED" and data["exit_code"] == 0
    assert {x["verdict"] for x in data["results"]} == {"PROVED"}


def test_prove_refuted_exits_1_with_a_counterexample(tmp_path: Path, spec_doc: Any) -> None:
    spec_doc["functions"]["INSERT"]["requires"] = ["active", "vision_ready"]
    r = runner.invoke(app, ["prove", str(write_spec(tmp_path, spec_doc))])
    assert r.exit_code == 1
    assert "counterexample" in r.output and "true_err_" in r.output


def test_prove_unknown_exits_2(tmp_path: Path) -> None:
    from tests.prove.test_prove import TWO_STEP

    p = write_spec(tmp_path, TWO_STEP)
    r = runner.invoke(app, ["prove", str(p), "--k-max", "1", "--no-spacer"])
    assert r.exit_code == 2, r.output
    assert "UNKNOWN" in r.output


def test_spec_errors_exit_3(tmp_path: Path) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text(
        SPEC_PATH.read_text().replace(
            "requires: [active, camera_ok]", "requires: [active, camra_ok]", 1
        )
    )
    r = runner.invoke(app, ["prove", str(p)])
    assert r.exit_code == 3
    assert "did you mean 'camera_ok'?" in r.output
    assert f"{p}:" in r.output
    r = runner.invoke(app, ["prove", str(tmp_path / "missing.yaml")])
    assert r.exit_code == 3


def test_audit_verify(tmp_path: Path) -> None:
    from tests.audit.test_log import write_log

    p = tmp_path / "a.jsonl"
    write_log(p)
    r = runner.invoke(app, ["audit", "verify", str(p)])
    assert r.exit_code == 0 and "OK" in r.output
    lines = p.read_text().splitlines()
    del lines[1]
    p.write_text("\n".join(lines) + "\n")
    r = runner.invoke(app, ["audit", "verify", str(p), "--format", "json"])
    assert r.exit_code == 1
    assert json.loads(r.stdout)["problem"]["kind"] == "missing"


def test_schema_and_show() -> None:
    r = runner.invoke(app, ["schema"])
    assert r.exit_code == 0 and json.loads(r.stdout)["title"] == "SpecModel"
    r = runner.invoke(app, ["show", "electrode-implantation-v1"])
    assert r.exit_code == 0 and "ALIGN_NEEDLE" in r.output and "perception:err_x_um" in r.output
