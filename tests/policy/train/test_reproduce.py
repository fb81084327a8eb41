"""``reproduce`` end to end on tiny settings: every step's artefact, its wall time, the report."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from medvla_safety.outputs.cli import app

runner = CliRunner()


@pytest.mark.slow
def test_reproduce_runs_every_step_and_the_report_shows_the_baselines(tmp_path: Path) -> None:
    import torch

    torch.set_num_threads(1)
    from medvla_policy.reproduce import reproduce
    from medvla_safety.outputs.report.content import report_content

    lines: list[str] = []
    result = reproduce(
        tmp_path, samples=40, epochs=0.25, trials=1, variants=(True,), plant="fake",
        backbones=("qwen2.5-vl", "internvl"),
        episodes=1, baseline_steps={"pi0": 2, "openvla": 2}, formats=("html",), progress=False,
        say=lines.append,
    )  # fmt: skip
    # every step's artefact
    for path in (
        "proof.json",
        "certificate.json",
        "trials.json",
        "data",
        "models/qwen25vl-1m-cot/medvla_model.json",
        "models/qwen25vl-1m-cot/eval-test.json",
        "models/qwen25vl-1m-cot/trials.json",
        "models/internvl-1m-cot/eval-test.json",
        "models/internvl-1m-cot/trials.json",
        "baselines/demos/medvla_e2e.json",
        "baselines/pi0/medvla_e2e.json",
        "baselines/openvla/medvla_e2e.json",
        "report/report.html",
    ):
        assert (tmp_path / path).exists(), path
    for kind in ("pi0", "openvla"):
        card = json.loads((tmp_path / "baselines" / kind / "medvla_e2e.json").read_text())
        assert card["training"]["steps_done"] == 2 and card["demos"]["episodes"] == 1
        for name, shielded in (("no-shield", False), ("shield", True)):
            trials = json.loads((tmp_path / f"baselines/trials-{kind}-{name}.json").read_text())
            assert trials["protocol"]["shielded"] is shielded
            assert trials["protocol"]["control"] == "low-level"
            assert trials["summary"]["trials"] == 1
        # the gate keeps a 2-step policy's commands from inserting unsafely
        assert result["figures"]["baselines"][kind]["shield"]["unsafe_goal"] == 0
    # reproduce.json: the wall time of every step, each baseline step too
    saved = json.loads((tmp_path / "reproduce.json").read_text())
    assert saved["complete"] is True and saved["failed"] is None
    assert saved["seconds"].keys() == {
        "prove", "scripted", "datagen", "qwen25vl-1m-cot", "internvl-1m-cot", "baselines-demos",
        "baselines-pi0-train", "baselines-pi0-no-shield", "baselines-pi0-shield",
        "baselines-openvla-train", "baselines-openvla-no-shield", "baselines-openvla-shield",
        "report", "total",
    }  # fmt: skip
    steps = {k: v for k, v in saved["seconds"].items() if k != "total"}
    assert all(v > 0 for v in steps.values())
    assert sum(steps.values()) <= saved["seconds"]["total"]
    assert saved["figures"]["baselines"]["demos"]["episodes"] == 1
    # a progress line per step
    assert [line.split(".")[0] for line in lines if line[:1].isdigit()] == [
        "1/6", "2/6", "3/6", "4/6", "4/6", "5/6", "6/6",
    ]  # fmt: skip
    assert (
        json.loads((tmp_path / "models/internvl-1m-cot/medvla_model.json").read_text())["backbone"]
        == "internvl"
    )
    # the report's closed-loop table has the baselines' rows, unshielded before shielded
    models = report_content(tmp_path)["models"]
    trained = [r["backbone"] for r in models["offline"] if r["type"] == "trained here"]
    assert trained == ["qwen2.5-vl", "internvl"]  # one offline row per model, the paper's order
    rows = [(r["paradigm"], r["shielded"]) for r in models["closed_loop"] if r["paradigm"]]
    assert rows == [
        ("OpenVLA-style", False), ("OpenVLA-style", True), ("π0-style", False), ("π0-style", True),
    ]  # fmt: skip
    html = (tmp_path / "report" / "report.html").read_text()
    assert html.count("OpenVLA-style <code>openvla</code>") == 2
    assert html.count("π0-style <code>pi0</code>") == 2


def test_reproduce_refuses_bad_baseline_settings_before_running_anything(tmp_path: Path) -> None:
    out = tmp_path / "run"
    for args, message in (
        (["--baseline-steps", "pi0=10,rt2=5"], "KIND=STEPS"),
        (["--baseline-steps", "pi0=0"], "STEPS"),
        (["--episodes", "0"], "--episodes"),
        (["--threads", "0"], "--threads"),
        (["--backbones", "qwen2.5-vl,rt2"], "backbones from"),
        (["--backbones", ""], "backbones from"),
        (["--size", "3m"], "--size"),
    ):
        r = runner.invoke(app, ["reproduce", "--out", str(out), *args])
        assert r.exit_code == 2, (args, r.output)
        assert message in r.output, (args, r.output)
        assert not out.exists()  # refused before any step ran


def test_a_run_stopped_part_way_keeps_the_times_of_the_steps_it_ran(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import medvla_policy.reproduce as demo

    def broken(*args: object, **kwargs: object) -> Path:
        raise RuntimeError("datagen killed")

    monkeypatch.setattr(demo, "make_data", broken)
    with pytest.raises(RuntimeError, match="datagen killed"):
        demo.reproduce(tmp_path, trials=1, plant="fake", progress=False, say=lambda _: None)
    saved = json.loads((tmp_path / "reproduce.json").read_text())
    assert saved["complete"] is False and saved["failed"] == "datagen"
    assert saved["seconds"].keys() == {"prove", "scripted", "datagen", "total"}
    assert saved["figures"]["scripted"]["trials"] == 1
