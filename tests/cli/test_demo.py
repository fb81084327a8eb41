"""``demo``'s options that are refused before any step runs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from medvla_safety.outputs.cli import app

runner = CliRunner()


def test_demo_refuses_fewer_than_one_thread_before_writing_anything(tmp_path: Path) -> None:
    out = tmp_path / "out"
    r = runner.invoke(app, ["demo", "--out", str(out), "--threads", "0"])
    assert r.exit_code == 2, r.output
    assert "--threads" in r.output
    assert not out.exists()


def test_demo_runs_the_specs_expert_and_refuses_a_spec_that_names_none(tmp_path: Path) -> None:
    from medvla_safety.runtime.spec import load_spec
    from tests.conftest import SPEC_PATH

    text = SPEC_PATH.read_text()
    assert "  expert: scripted-expert-v1\n" in text
    bare = tmp_path / "no_expert.yaml"
    bare.write_text(text.replace("  expert: scripted-expert-v1\n", ""))
    assert load_spec(bare).task.expert is None
    out = tmp_path / "out"
    r = runner.invoke(app, ["demo", "--out", str(out), "--spec", str(bare), "--no-learned"])
    assert r.exit_code == 64, r.output
    assert "names no task.expert" in r.output and "--policy" in r.output
    assert not out.exists()  # refused before any step ran


@pytest.mark.slow
def test_demo_runs_and_fuzzes_the_proposer_the_spec_names(tmp_path: Path) -> None:
    from tests.conftest import SPEC_PATH

    spec = tmp_path / "electrode.yaml"
    spec.write_text(
        SPEC_PATH.read_text().replace(
            "  expert: scripted-expert-v1\n", "  expert: always-insert-v1\n"
        )
    )
    out = tmp_path / "out"
    args = ["demo", "--out", str(out), "--spec", str(spec), "--plant", "fake", "--trials", "2"]
    args += ["--fuzz-budget", "50", "--episodes", "1", "--no-mutation", "--no-learned"]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    trials = json.loads((out / "trials.json").read_text())
    fuzz = json.loads((out / "fuzz" / "fuzz.json").read_text())
    assert trials["policy"]["id"] == fuzz["policy"]["id"] == "always-insert-v1"
