"""The user's own policy and plant by import string (``package.module:Class``) on the CLI."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from medvla_safety.analysis.plugins import create_proposer, is_import_string, plant_factory
from medvla_safety.errors import MedVLAError
from medvla_safety.outputs.cli import app
from tests.cli.test_any_spec import ANOTHER_TASK

CONTROLLER = """
from medvla_safety.runtime.loop import ProposerReply
from medvla_safety.analysis.testing import FakePlantFactory


class ToyPolicy:
    id = "toy-policy-v1"

    def __init__(self, choice="INSERT"):
        self.choice = choice

    def propose(self, observation):
        raw = f"<think>t</think><answer>a</answer><function>{self.choice}</function>"
        return ProposerReply.from_raw(raw, observation)

    def close(self):
        pass


class ToyPlant(FakePlantFactory):
    made = 0

    def __call__(self, faults):
        ToyPlant.made += 1
        return super().__call__(faults)


NOT_A_POLICY = 3
"""


@pytest.fixture
def here(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    folder = tmp_path / "user"
    folder.mkdir()
    # a module name of its own: the import cache is per process
    (folder / "toy_controller_mod.py").write_text(CONTROLLER)
    monkeypatch.chdir(folder)
    monkeypatch.syspath_prepend(str(folder))
    return folder


def test_import_strings_are_recognised() -> None:
    assert is_import_string("pkg.mod:Class") and is_import_string("m:a.b")
    for bad in ("scripted", "pkg.mod", ":Class", "pkg:", "a b:C", "pkg.mod:Class:x", "1x:C"):
        assert not is_import_string(bad), bad


def test_the_users_policy_and_plant_load_by_import_string(here: Path) -> None:
    p = create_proposer("toy_controller_mod:ToyPolicy", choice="E_STOP")
    assert p.id == "toy-policy-v1" and p.choice == "E_STOP"  # type: ignore[attr-defined]
    factory = plant_factory("toy_controller_mod:ToyPlant", {})
    assert type(factory).__name__ == "ToyPlant"
    with pytest.raises(MedVLAError, match="cannot import 'no_such_module_xyz'"):
        create_proposer("no_such_module_xyz:Thing")
    with pytest.raises(MedVLAError, match="has no 'Missing'"):
        create_proposer("toy_controller_mod:Missing")
    with pytest.raises(MedVLAError, match="not callable"):
        create_proposer("toy_controller_mod:NOT_A_POLICY")


def test_fuzz_and_replay_a_policy_given_by_import_string(here: Path) -> None:
    runner = CliRunner()
    r = runner.invoke(
        app,
        [
            "fuzz",
            *("--spec", "electrode-implantation-v1"),
            *("--policy", "toy_controller_mod:ToyPolicy", "--mode", "state"),
            *("--budget", "200", "--jobs", "1", "--out", str(here / "fz")),
        ],
    )
    assert r.exit_code == 0, r.output
    report = json.loads((here / "fz" / "fuzz.json").read_text())
    assert report["policy"]["id"] == "toy_controller_mod:ToyPolicy"
    cases = sorted((here / "fz" / "cases").glob("*.json"))
    assert cases  # always INSERT: forbidden somewhere
    r = runner.invoke(app, ["replay", str(cases[0])])
    assert r.exit_code == 0 and "reproduced" in r.output, r.output


def test_simulate_with_the_users_policy_and_plant(here: Path) -> None:
    r = CliRunner().invoke(
        app,
        [
            "simulate",
            *("--spec", "electrode-implantation-v1"),
            *("--policy", "toy_controller_mod:ToyPolicy", "--option", "choice=E_STOP"),
            *("--plant", "toy_controller_mod:ToyPlant", "--trials", "2"),
            *("--out", str(here / "trials.json")),
        ],
    )
    assert r.exit_code in (0, 1), r.output  # the toy always stops: no success, no crash
    data = json.loads((here / "trials.json").read_text())
    assert data["policy"]["id"] == "toy_controller_mod:ToyPolicy"
    import toy_controller_mod  # type: ignore[import-not-found]

    assert toy_controller_mod.ToyPlant.made >= 1  # the trials ran on the user's plant


def test_a_bad_import_string_is_a_usage_error(here: Path) -> None:
    r = CliRunner().invoke(
        app,
        ["fuzz", "--spec", "electrode-implantation-v1", "--policy", "toy_controller_mod:Nope"],
    )
    assert r.exit_code == 64
    assert "has no 'Nope'" in " ".join(r.output.split())


def test_a_campaign_that_tests_nothing_fails_with_its_reason(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "arm_policy_mod.py").write_text(ANOTHER_TASK)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    runner = CliRunner()
    common = ["--budget", "100", "--jobs", "1", "--plant", "fake", "--episodes", "2"]
    common += ["--spec", "electrode-implantation-v1"]
    r = runner.invoke(
        app, ["fuzz", "--policy", "arm_policy_mod:ArmPolicy", "--mode", "state", *common]
    )
    flat = " ".join(r.output.split())
    assert r.exit_code == 1, r.output
    found = re.search(r"the policy does not speak this spec: (\d+) of 100 proposals", flat)
    assert found and int(found[1]) >= 90, flat[-600:]  # all but the invalid states
    assert "STOP_ARM" in flat
    common[common.index("fake")] = "arm_policy_mod:Falls"
    r = runner.invoke(app, ["fuzz", "--policy", "scripted", "--mode", "scenario", *common])
    flat = " ".join(r.output.split())
    assert r.exit_code == 1, r.output
    assert "2 scenario episode(s) crashed" in flat and "the plant fell over" in flat
