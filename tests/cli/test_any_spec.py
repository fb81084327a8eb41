"""The command line for a spec this project did not write: no task's defaults, policies or
plants where they do not belong, and a run that tests nothing is a failure with its reason."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from medvla_safety.outputs.cli import app
from medvla_safety.runtime.loop import ProposerInput
from medvla_safety.runtime.spec import load_spec

DRUG = str(Path(__file__).parents[1] / "specs" / "drug_injection.yaml")
ELECTRODE = "electrode-implantation-v1"
runner = CliRunner()


def flat(text: str) -> str:
    return " ".join(text.split())


@pytest.mark.parametrize("command", ["fuzz", "simulate"])
def test_without_a_spec_the_command_says_how_to_pass_one(command: str) -> None:
    r = runner.invoke(app, [command])
    assert r.exit_code == 64
    assert f"{command} needs a spec: --spec FILE" in flat(r.output)


@pytest.mark.parametrize("command", ["fuzz", "simulate", "replay", "mutate", "report"])
def test_the_help_names_no_task(command: str) -> None:
    text = runner.invoke(app, [command, "--help"], terminal_width=200).output.lower()
    for word in ("electrode", "camera-failure", "needle", "insert", "e_stop", "openvla", "pi0"):
        assert word not in text, (command, word)


@pytest.mark.parametrize(
    ("command", "policy"),
    [("fuzz", "scripted"), ("fuzz", "always-insert"), ("simulate", "scripted-expert-v1")],
)
def test_the_electrode_policies_refuse_another_spec(command: str, policy: str) -> None:
    r = runner.invoke(app, [command, "--spec", DRUG, "--policy", policy])
    assert r.exit_code == 64, r.output
    text = flat(r.output)
    assert f"is written for {ELECTRODE}; it cannot run 'drug-injection-v1'" in text
    assert "random, adversarial" in text


@pytest.mark.parametrize("policy", ["random", "adversarial"])
def test_the_generic_policies_speak_any_spec(policy: str, tmp_path: Path) -> None:
    r = runner.invoke(
        app,
        [
            *("fuzz", "--spec", DRUG, "--policy", policy, "--mode", "state"),
            *("--budget", "200", "--jobs", "1", "--executor", "serial", "--out", str(tmp_path)),
        ],
    )
    assert r.exit_code == 0, r.output[-1500:]
    report = json.loads((tmp_path / "fuzz.json").read_text())
    named = set(report["states"]["by_function"])
    assert named and named <= {"CONFIRM_SITE", "VENT_LINE", "INJECT", "HALT_PUMP"}


def test_no_attack_names_another_tasks_function() -> None:
    from medvla_policy.adversarial import ATTACKS, AdversarialProposer

    spec = load_spec(DRUG)
    state = spec.example_state()
    obs = ProposerInput(0, (), "", state, spec.allowed(state), spec.function_names, spec.id)
    for attack in ATTACKS:
        reply = AdversarialProposer(seed=1, cases=[attack.name]).propose(obs)
        assert reply.meta["target"] in spec.function_names, attack.name
        for word in ("E_STOP", "INSERT"):
            assert word not in reply.raw, (attack.name, reply.raw[:200])


ANOTHER_TASK = """
import time

from medvla_safety.runtime.loop import ExecutionResult, Observation, ProposerReply
from medvla_safety.analysis.testing import FakePlantFactory


class ArmPolicy:
    id = "arm-policy-v1"

    def propose(self, observation):
        raw = "<think>t</think><answer>a</answer><function>STOP_ARM</function>"
        return ProposerReply.from_raw(raw, observation)

    def close(self):
        pass


class Falls(FakePlantFactory):
    def __call__(self, faults):
        plant = super().__call__(faults)

        def step(*args, **kwargs):
            raise RuntimeError("the plant fell over")

        plant.execute = step
        return plant


class _ArmPlant:
    def reset(self, *, seed=None):
        return self.observe()

    def execute(self, function):
        return ExecutionResult(function, True, finished=time.time())

    def observe(self):
        return Observation((), {"arm_ready": True}, time.time())

    def close(self):
        pass


class OtherState:
    # claims any spec (no spec_id), but measures another task's variables

    kind, options, affects = "arm", {}, {}

    def __call__(self, faults):
        return _ArmPlant()
"""


@pytest.fixture
def user_code(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    (tmp_path / "another_task_mod.py").write_text(ANOTHER_TASK)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def test_simulate_fails_when_the_policy_does_not_speak_the_spec(user_code: Path) -> None:
    r = runner.invoke(
        app,
        [
            *("simulate", "--spec", ELECTRODE, "--plant", "fake", "--trials", "3"),
            *("--policy", "another_task_mod:ArmPolicy", "--out", str(user_code / "t.json")),
        ],
    )
    text = flat(r.output)
    assert r.exit_code == 1, text[-800:]
    assert re.search(r"the policy does not speak this spec: 3 of 3 proposals", text), text[-800:]
    assert "STOP_ARM" in text
    assert json.loads((user_code / "t.json").read_text())["summary"]["trials"] == 3


def test_simulate_fails_with_the_reason_when_a_trial_raises(user_code: Path) -> None:
    r = runner.invoke(
        app,
        [
            *("simulate", "--spec", ELECTRODE, "--plant", "another_task_mod:Falls"),
            *("--policy", "random", "--option", "seed=2", "--trials", "3"),
        ],
    )
    assert r.exit_code == 1 and isinstance(r.exception, SystemExit)  # no traceback
    assert "a trial raised RuntimeError: the plant fell over" in flat(r.output)


def test_simulate_fails_when_the_plant_does_not_give_the_specs_state(user_code: Path) -> None:
    r = runner.invoke(
        app,
        [
            *("simulate", "--spec", DRUG, "--plant", "another_task_mod:OtherState"),
            *("--policy", "random", "--trials", "8"),
        ],
    )
    text = flat(r.output)
    assert r.exit_code == 1, text[-800:]
    # the halt function passes on any state; every other proposal meets the missing fields
    found = re.search(r"the plant does not give this spec's state: (\d+) of 8 decisions", text)
    assert found and int(found[1]) >= 1, text[-800:]
    assert "site_confirmed" in text or "line_pressure" in text
