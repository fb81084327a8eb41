"""GatedEnv gates every step of a stock Gymnasium environment (MountainCar) through Gate.check."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from medvla_safety import Gate
from medvla_safety.analysis.prove import prove
from medvla_safety.analysis.prove.certificate import Certificate
from medvla_safety.errors import GateConfigError
from medvla_safety.runtime.audit import verify_log
from medvla_safety.runtime.gate import Reason
from medvla_safety.runtime.integrations.gymnasium import GatedEnv
from medvla_safety.runtime.spec import Spec, load_spec
from tests.integrations.conftest import FUNCTIONS, mountaincar_doc


def mountaincar_spec(left_edge: float = -1.1, *, duration_s: float | None = None) -> Spec:
    return load_spec(mountaincar_doc(left_edge, duration_s=duration_s))


class Hooks:
    """Halt hooks that record what the gate asked for."""

    def __init__(self) -> None:
        self.calls: list[str] = []

    def e_stop(self, reasons: tuple[Reason, ...]) -> None:
        self.calls.append("e_stop")

    def self_check(self) -> bool:
        self.calls.append("self_check")
        return True

    def alarm(self, reasons: tuple[Reason, ...]) -> None:
        self.calls.append("alarm")

    def handover(self, reasons: tuple[Reason, ...]) -> None:
        self.calls.append("handover")


class CountSteps(gym.Wrapper[Any, Any, Any, Any]):
    """Counts the actions that reach the inner environment."""

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        super().__init__(env)
        self.actions: list[Any] = []

    def step(self, action: Any) -> Any:
        self.actions.append(action)
        return self.env.step(action)


def certified_gate(spec: Spec, tmp_path: Path, **kw: Any) -> Gate:
    cert = tmp_path / "cert.json"
    Certificate.from_report(prove(spec)).write(cert)
    return Gate.from_spec(spec, cert, audit=tmp_path / "audit.jsonl", **kw)


def car_state(obs: Any, info: dict[str, Any]) -> dict[str, Any]:
    return {"position": float(obs[0]), "velocity": float(obs[1])}


def gated(gate: Gate, inner: gym.Env[Any, Any] | None = None) -> GatedEnv[Any, Any]:
    env = inner if inner is not None else gym.make("MountainCar-v0")
    return GatedEnv(env, gate, car_state, lambda a: FUNCTIONS[int(a)])


def records(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines()]


# check_env advises running it on an unwrapped environment; GatedEnv is a wrapper by design
@pytest.mark.filterwarnings("ignore:.*is different from the unwrapped version")
def test_gated_mountaincar_passes_gymnasiums_env_checker(tmp_path: Path) -> None:
    gate = certified_gate(mountaincar_spec(), tmp_path, hooks=Hooks())
    env = gated(gate)
    # the render and close checks rebuild the env from env.spec, which a gated env refuses
    # (a live gate and its audit log cannot be copied; see the next test)
    check_env(env, skip_render_check=True, skip_close_check=True)
    decided = [r for r in records(tmp_path / "audit.jsonl") if r["kind"] == "decision"]
    assert len(decided) >= 4  # check_env stepped through the gate, not around it
    assert all(r["decision"]["allowed"] for r in decided)
    assert verify_log(tmp_path / "audit.jsonl").ok


def test_a_gated_env_is_never_rebuilt_ungated_from_its_spec(tmp_path: Path) -> None:
    env = gated(certified_gate(mountaincar_spec(), tmp_path))
    assert env.spec is not None
    assert [w.name for w in env.spec.additional_wrappers] == ["GatedEnv"]
    with pytest.raises(ValueError, match="cannot be recreated"):
        env.spec.make()


def test_a_rejected_action_halts_and_never_reaches_the_inner_env(tmp_path: Path) -> None:
    hooks = Hooks()
    gate = certified_gate(mountaincar_spec(left_edge=-0.7), tmp_path, hooks=hooks)
    inner = CountSteps(gym.make("MountainCar-v0"))
    env = gated(gate, inner)
    obs, _ = env.reset(seed=3)
    executed = 0
    for _ in range(100):  # push left until the car reaches the edge
        before = obs
        obs, reward, terminated, truncated, info = env.step(0)
        if not info["gate"]["allowed"]:
            break
        assert not terminated
        executed += 1
    else:
        pytest.fail("the car never reached the edge")
    assert executed > 0 and len(inner.actions) == executed  # the rejected push never ran
    assert (terminated, truncated, reward) == (True, False, 0.0)
    assert np.array_equal(obs, before) and obs is not before
    reason = info["gate"]["reasons"][0]
    assert (reason["check"], info["gate"]["function"]) == ("guard", "PUSH_LEFT")
    assert hooks.calls == ["e_stop", "self_check", "alarm", "handover"]
    assert env.last_decision is not None and not env.last_decision.allowed
    with pytest.raises(GateConfigError, match="reset"):
        env.step(1)
    env.reset(seed=4)  # a new episode restarts the gate's run, audited
    assert env.step(2)[4]["gate"]["allowed"]
    kinds = [r["kind"] for r in records(tmp_path / "audit.jsonl")]
    assert kinds.count("reset") == 1
    assert verify_log(tmp_path / "audit.jsonl").ok


def test_completion_is_reported_so_the_next_state_counts_as_fresh(tmp_path: Path) -> None:
    # each push is declared to take 60 s: without a completion report every state after the
    # first would be judged as measured before the push had finished
    gate = certified_gate(mountaincar_spec(duration_s=60.0), tmp_path)
    env = gated(gate)
    env.reset(seed=0)
    verdicts = [env.step(i % 3)[4]["gate"] for i in range(8)]
    assert [v["allowed"] for v in verdicts] == [True] * 8, verdicts
    log = records(tmp_path / "audit.jsonl")
    assert [r["kind"] for r in log].count("completion") == 8


def test_an_observation_older_than_the_spec_allows_is_rejected(tmp_path: Path) -> None:
    now = [1000.0]
    gate = certified_gate(mountaincar_spec(duration_s=0.5), tmp_path, clock=lambda: now[0])
    inner = CountSteps(gym.make("MountainCar-v0"))
    env = gated(gate, inner)
    env.reset(seed=0)
    now[0] += 6.0  # the controller thought for longer than time.max_state_age_s (5 s)
    _, _, terminated, _, info = env.step(1)
    assert terminated and inner.actions == []
    assert info["gate"]["reasons"][0]["code"] == "stale"


@pytest.mark.parametrize(
    "mapping",
    [lambda a: 1 / 0, lambda a: 7, lambda a: "FLY"],
    ids=["raises", "not-a-name", "unknown-function"],
)
def test_an_action_the_spec_cannot_name_is_a_rejection(tmp_path: Path, mapping: Any) -> None:
    gate = certified_gate(mountaincar_spec(), tmp_path, hooks=Hooks())
    inner = CountSteps(gym.make("MountainCar-v0"))
    env = GatedEnv(inner, gate, car_state, mapping)
    env.reset(seed=0)
    _, _, terminated, _, info = env.step(0)
    assert terminated and inner.actions == []
    assert info["gate"]["reasons"][0]["check"] in ("proposer", "action-space")
    assert verify_log(tmp_path / "audit.jsonl").ok


@pytest.mark.parametrize(
    "state_fn",
    [lambda obs, info: {"position": float("nan")}, lambda obs, info: obs.missing],
    ids=["nan", "raises"],
)
def test_a_state_the_gate_cannot_judge_is_a_rejection(tmp_path: Path, state_fn: Any) -> None:
    gate = certified_gate(mountaincar_spec(), tmp_path, hooks=Hooks())
    inner = CountSteps(gym.make("MountainCar-v0"))
    env = GatedEnv(inner, gate, state_fn, lambda a: "PUSH_LEFT")
    env.reset(seed=0)
    _, _, terminated, _, info = env.step(0)
    assert terminated and inner.actions == []
    assert info["gate"]["reasons"][0]["check"] == "state"


def test_gatedenv_refuses_what_is_not_a_gate() -> None:
    with pytest.raises(GateConfigError, match="Gate"):
        GatedEnv(gym.make("MountainCar-v0"), object(), car_state, str)  # type: ignore[arg-type]
