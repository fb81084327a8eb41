"""Policies, plants and the policy side's commands plug in through entry points.

The kernel names none of them: it reads the ``medvla_safety.proposers``,
``medvla_safety.plants`` and ``medvla_safety.commands`` groups, and the commands' plugins
register what ``simulate`` and ``demo`` run for their policies.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from medvla_safety.analysis import plugins
from medvla_safety.errors import MedVLAError
from medvla_safety.outputs.cli import app
from medvla_safety.outputs.cli.plugins import demo_step, register_policy_runner, runner_of

ROOT = Path(__file__).parents[2]
DECLARED = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]


class FakeEntryPoint:
    def __init__(self, name: str, value: str) -> None:
        self.name, self.value, self.dist = name, value, None


@pytest.mark.parametrize(
    ("group", "name", "target"),
    [(g, n, t) for g, eps in DECLARED.items() for n, t in eps.items()],
    ids=lambda x: str(x),
)
def test_every_declared_entry_point_resolves(group: str, name: str, target: str) -> None:
    module, _, attr = target.partition(":")
    if group == "medvla_safety.plants":
        pytest.importorskip("mujoco")
    obj: Any = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    assert callable(obj), target


def test_the_kernel_groups_are_the_declared_ones() -> None:
    assert set(DECLARED) >= {
        plugins.PROPOSER_GROUP,
        plugins.PLANT_GROUP,
        "medvla_safety.commands",
    }
    assert "sim" in DECLARED[plugins.PLANT_GROUP] and "sim" not in plugins.PLANTS


def test_short_names_are_the_policy_registrys_aliases() -> None:
    from medvla_policy.registry import aliases, available

    declared = tuple(DECLARED[plugins.PROPOSER_GROUP])
    assert set(declared) <= set(available())  # the built-ins are the declared entry points
    short = plugins.short_names(declared)
    assert dict(aliases()) == plugins.short_names(available())  # one rule, in the kernel
    assert {k: short[k] for k in ("scripted", "always-insert", "openai")} == {
        "scripted": "scripted-expert-v1",
        "always-insert": "always-insert-v1",
        "openai": "openai-v1",
    }


def test_proposers_resolve_without_the_policy_package() -> None:
    # no policy package at all: the kernel reads the entry points (and their short names)
    code = (
        "import importlib.metadata, sys\n"
        "sys.modules['policy'] = None  # any import of policy now fails\n"
        "class EP:\n"
        "    name, dist = 'script-v1', None\n"
        "    value = 'medvla_safety.analysis.testing.fakes:ScriptProposer'\n"
        "importlib.metadata.entry_points = lambda group: [EP()] if 'proposers' in group else []\n"
        "from medvla_safety.analysis.plugins import create_proposer\n"
        "p = create_proposer('script', outputs=['x'])\n"
        "assert p.id == 'script-v1', p.id\n"
        "print('ok')\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert done.returncode == 0 and "ok" in done.stdout, done.stderr[-1500:]


def test_a_third_party_proposer_and_plant_by_entry_point(monkeypatch: pytest.MonkeyPatch) -> None:
    groups = {
        plugins.PROPOSER_GROUP: [FakeEntryPoint("toy-stop-v1", "tests.cli.test_entry_points:Stop")],
        plugins.PLANT_GROUP: [
            FakeEntryPoint("toy", "medvla_safety.analysis.testing.fakes:FakePlantFactory")
        ],
    }
    monkeypatch.setattr(importlib.metadata, "entry_points", lambda group: groups.get(group, []))
    assert plugins.create_proposer("toy-stop", greeting="hi").id == "toy-stop-v1"
    with pytest.raises(MedVLAError, match=r"option 'greting'.*did you mean 'greeting'"):
        plugins.create_proposer("toy-stop-v1", greting="hi")
    with pytest.raises(MedVLAError, match=r"unknown proposer 'tyo-stop'.*did you mean"):
        plugins.create_proposer("tyo-stop")
    assert plugins.plant_kinds() == ("spec", "fake", "toy")
    assert type(plugins.plant_factory("toy")).__name__ == "FakePlantFactory"
    with pytest.raises(MedVLAError, match=r"unknown plant 'sim'.*known: spec, fake, toy"):
        plugins.plant_factory("sim")


class Stop:
    id = "toy-stop-v1"

    def __init__(self, greeting: str = "") -> None:
        self.greeting = greeting

    def propose(self, observation: Any) -> Any:
        from medvla_safety.runtime.loop import ProposerReply

        return ProposerReply.from_raw('{"function": "E_STOP"}', observation)

    def close(self) -> None:
        pass


def test_simulate_runs_a_policy_a_plugin_registered_a_runner_for(tmp_path: Path) -> None:
    seen: dict[str, Any] = {}

    def runner(spec: Any, certificate: Any, policy: str, model: Any, **kw: Any) -> int:
        seen.update(spec=spec.id, policy=policy, trials=kw["trials"], shield=kw["shield"])
        return 0

    register_policy_runner(["toy-low-level-v1"], runner)
    r = CliRunner().invoke(
        app,
        [
            *("simulate", "--spec", "electrode-implantation-v1"),
            *("--policy", "toy-low-level-v1", "--trials", "3", "--shield"),
        ],
    )
    assert r.exit_code == 0, r.output
    assert seen == {
        "spec": "electrode-implantation-v1",
        "policy": "toy-low-level-v1",
        "trials": 3,
        "shield": True,
    }


def test_the_policy_plugins_provide_low_level_simulate_and_the_learned_demo() -> None:
    from medvla_policy.e2e.cli import LOW_LEVEL_POLICIES, simulate_low_level

    assert all(runner_of(name) is simulate_low_level for name in LOW_LEVEL_POLICIES)
    assert demo_step("learned") is not None
    assert runner_of("random") is None  # function-level policies run the kernel's trials


def _dash_m(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "medvla_safety", *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_python_dash_m_runs_the_same_cli() -> None:
    """``python -m medvla_safety`` is the ``medvla-safety`` command (no script needed)."""
    done = _dash_m("show", "electrode-implantation-v1")
    assert done.returncode == 0, done.stderr
    assert "INSERT" in done.stdout and "electrode-implantation-v1" in done.stdout
    bad = _dash_m("prove", "no-such-spec-v9")
    assert bad.returncode == 3 and "Traceback" not in bad.stderr
