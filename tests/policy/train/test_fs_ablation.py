"""``train --no-fs``: the ablation with F(s) removed from the prompt, trained and served alike.

The model is trained on prompts without their ``F(s):`` line, its manifest says so, and the
``vlm`` proposer asks it the same way: the same prompt (text and hash) as in training, and
``evaluate`` counts no prompt mismatch.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from medvla_safety.outputs.cli import app

_TRAIN = ["--size", "1m", "--cot", "--max-steps", "2", "--batch-size", "4", "--lr", "3e-3",
          "--image-px", "64", "--threads", "1", "--format", "json"]  # fmt: skip


def _rows(data: Path) -> list[Any]:
    import datasets

    return list(datasets.load_from_disk(str(data / "dataset"))["train"])


@pytest.fixture(scope="module")
def no_fs_model(roi_set: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("no-fs") / "m"
    res = CliRunner().invoke(
        app,
        ["train", "--data", str(roi_set), "--out", str(out), *_TRAIN, "--roi-reader",
         "--roi-reader-epochs", "1", "--no-fs"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    return out


def test_the_model_is_trained_and_asked_without_fs(roi_set: Path, no_fs_model: Path) -> None:
    from medvla_policy.evaluate import observation_for
    from medvla_policy.model.hf import HFVisionLanguageProposer
    from medvla_policy.model.model_folder import read_manifest
    from medvla_policy.model.roi_reading import row_with_reading
    from medvla_safety.runtime.spec import load_spec

    m = read_manifest(no_fs_model)
    assert m is not None and m.prompt_shows_allowed is False
    assert "without F(s)" in m.summary()
    trained = json.loads((no_fs_model / "roi_readings.json").read_text())["rows"]
    proposer = HFVisionLanguageProposer(
        model_path=no_fs_model, device="cpu", constraint="off", max_new_tokens=4
    )
    spec = load_spec("electrode-implantation-v1")
    for row in _rows(roi_set):
        line = trained[row["id"]]["reading"]
        hidden = row_with_reading(row, line, shows_allowed=False)
        shown = row_with_reading(row, line)
        assert "F(s):" not in hidden["user"] and "F(s):" in shown["user"]
        assert trained[row["id"]]["prompt_sha256"] == hidden["prompt_sha256"]  # trained so
        obs = observation_for(row, spec)
        reply = proposer.propose(obs)
        assert reply.error is None, reply.error
        assert reply.meta["prompt_sha256"] == hidden["prompt_sha256"] != shown["prompt_sha256"]
        assert reply.meta["prompt_shows_allowed"] is False


def test_evaluate_finds_no_prompt_mismatch(
    roi_set: Path, no_fs_model: Path, tmp_path: Path
) -> None:
    out = tmp_path / "eval.json"
    res = CliRunner().invoke(
        app,
        ["evaluate", "--data", str(roi_set), "--model", str(no_fs_model), "--split", "train",
         "--option", "constraint=off", "--option", "max_new_tokens=4", "--out", str(out)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    doc = json.loads(out.read_text())
    assert doc["metrics"]["prompt_mismatches"] == 0
    assert doc["model"]["prompt_shows_allowed"] is False


def test_no_fs_without_the_reader_is_refused(roi_set: Path, tmp_path: Path) -> None:
    res = CliRunner().invoke(
        app, ["train", "--data", str(roi_set), "--out", str(tmp_path / "m"), *_TRAIN, "--no-fs"]
    )
    assert res.exit_code == 64, res.output
    assert "--no-fs" in res.output and "--roi-reader" in res.output
    assert not (tmp_path / "m" / "medvla_model.json").exists()
