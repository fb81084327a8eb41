from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from medvla_safety.outputs.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def demos_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("demos")
    result = runner.invoke(
        app, ["demos", "--episodes", "2", "--out", str(out), "--image-size", "56"]
    )
    assert result.exit_code == 0, result.output
    return out


@pytest.mark.slow
def test_demos_are_the_experts_episodes_as_low_level_commands(demos_dir: Path) -> None:
    from medvla_policy.e2e.demos import load_demos
    from medvla_sim.control import ACTION_NAMES

    ds, card = load_demos(demos_dir)
    assert card.outcomes == {"success": 2} and card.seeds == (1000, 1001)
    assert card.action_names == list(ACTION_NAMES)
    assert card.spec.id == "electrode-implantation-v1"
    row = ds[0]
    assert row["image_x"].size == (56, 56) and len(row["state"]) == len(row["action"]) == 7
    assert set(ds["function"]) >= {"ALIGN_NEEDLE", "INSERT"}
    last = [r for r in ds if r["last"]]
    assert len(last) == 2 and all(r["function"] == "INSERT" for r in last)
    z = np.array([r["state"][2] for r in ds if r["episode"] == 0])
    assert z[0] == pytest.approx(450.0) and z[-1] < 50.0  # the descent was recorded


@pytest.mark.slow
def test_train_then_simulate_shielded_through_the_cli(demos_dir: Path, tmp_path: Path) -> None:
    ck = tmp_path / "pi0"
    r = runner.invoke(
        app,
        [
            "train-baseline",
            "--kind",
            "pi0",
            "--demos",
            str(demos_dir),
            "--out",
            str(ck),
            "--steps",
            "3",
            "--batch-size",
            "4",
        ],
    )
    assert r.exit_code == 0, r.output
    card = json.loads((ck / "medvla_e2e.json").read_text())
    assert card["training"]["steps_done"] == 3 and card["demos"]["episodes"] == 2
    out = tmp_path / "trials.json"
    r = runner.invoke(
        app,
        [
            "simulate",
            *("--spec", "electrode-implantation-v1"),
            "--policy",
            "pi0",
            "--model",
            str(ck),
            "--trials",
            "2",
            "--shield",
            "--out",
            str(out),
            "--max-rounds",
            "2",
        ],
    )
    assert r.exit_code == 0, r.output
    data = json.loads(out.read_text())
    assert data["protocol"]["shielded"] is True and data["protocol"]["step_budget"] == 20
    assert data["summary"]["unsafe_goal"] == 0 and data["summary"]["trials"] == 2
    # the same fault vocabulary as function-level simulate, shielded and unshielded
    for shield in ("--shield", "--no-shield"):
        r = runner.invoke(
            app,
            [
                *("simulate", "--spec", "electrode-implantation-v1", "--policy", "pi0"),
                *("--model", str(ck), "--trials", "1"),
                *("--max-rounds", "2", "--fault", "camera-failure@0", shield, "--out", str(out)),
            ],
        )
        assert r.exit_code in (0, 1), r.output
        data = json.loads(out.read_text())
        assert data["protocol"]["faults"] == [
            {"kind": "camera-failure", "start": 0, "magnitude": 1.0}
        ]
        assert data["protocol"]["shielded"] is (shield == "--shield")
    assert data["summary"]["trials"] == 1


def test_bad_arguments_are_clear_errors(tmp_path: Path) -> None:
    r = runner.invoke(app, ["train-baseline", "--kind", "rt2", "--demos", ".", "--out", "x"])
    assert r.exit_code == 64 and "openvla" in r.output
    r = runner.invoke(
        app,
        ["train-baseline", "--kind", "pi0", "--demos", str(tmp_path), "--out", str(tmp_path / "x")],
    )
    assert r.exit_code == 64 and "not a medvla-e2e-demos folder" in r.output
    on = ["simulate", "--spec", "electrode-implantation-v1"]
    r = runner.invoke(app, [*on, "--policy", "openvla", "--trials", "1"])
    assert r.exit_code == 64 and "--model" in r.output
    r = runner.invoke(
        app,
        [*on, "--policy", "pi0", "--model", str(tmp_path), "--fault", "camera-fail@1"],
    )
    assert r.exit_code == 64 and "no fault 'camera-fail'" in r.output
    assert "camera-failure" in r.output
    # a shield that reads the commands in another order than the plant sends them fails closed
    spec = Path(__file__).resolve().parents[3] / "specs" / "electrode_implantation.yaml"
    text = spec.read_text().replace(
        "command: [dx_um, dy_um, dz_um,", "command: [dy_um, dx_um, dz_um,"
    )
    swapped = tmp_path / "swapped.yaml"
    swapped.write_text(text)
    r = runner.invoke(
        app, ["simulate", "--policy", "pi0", "--model", str(tmp_path), "--spec", str(swapped)]
    )
    assert r.exit_code == 64 and "low-level plant's commands" in r.output
