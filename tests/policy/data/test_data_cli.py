"""``medvla-safety datagen`` at the command line: a run, and bad input that writes nothing."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from medvla_safety.outputs.cli import app
from tests.conftest import SPEC_PATH

runner = CliRunner()


def invoke(*args: str) -> object:
    return runner.invoke(app, ["datagen", *args])


def test_a_small_run_prints_its_summary_as_json(tmp_path: Path) -> None:
    out = tmp_path / "out"
    r = invoke(
        "--samples",
        "14",
        "--out",
        str(out),
        "--executor",
        "serial",
        "--image-size",
        "64",
        "--format",
        "json",
    )
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["counts"]["sampled"] == 14
    assert (out / "dataset" / "dataset_dict.json").is_file()
    again = invoke("--samples", "14", "--out", str(out), "--executor", "serial")
    assert again.exit_code == 64
    assert "already holds a dataset" in " ".join(again.output.split())


@pytest.mark.parametrize(
    ("args", "code", "message"),
    [
        (["--spec", "no-such-spec-v9"], 3, "no spec file or registered spec id"),
        (["--samples", "6"], 64, "below the number of functions (7)"),
        (["--observation", "pixels"], 64, "--observation must be full or vision"),
        (["--vision-readout"], 64, "--vision-readout reads the views out: it needs"),
        (["--embedder", "word2vec"], 64, "unknown --embedder"),
        (
            ["--agent-server", "http://127.0.0.1:9/v1", "--agent-model", "m"],
            1,
            "failed to list its models after 3 tries",
        ),
    ],
)
def test_bad_input_is_a_clear_error_and_writes_nothing(
    tmp_path: Path, args: list[str], code: int, message: str
) -> None:
    out = tmp_path / "out"
    r = invoke(*args, "--out", str(out), "--executor", "serial", "--samples", "14", *args)
    assert r.exit_code == code, r.output
    assert message in " ".join(r.output.split())
    assert not out.exists()


def test_a_spec_without_task_documents_is_refused(tmp_path: Path) -> None:
    spec = tmp_path / "bare.yaml"
    shutil.copy(SPEC_PATH, spec)
    out = tmp_path / "out"
    r = invoke("--spec", str(spec), "--out", str(out), "--samples", "14")
    assert r.exit_code == 64, r.output
    assert "has no task documents" in " ".join(r.output.split())
    assert not out.exists()
