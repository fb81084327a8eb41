"""The Gymnasium environment."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import medvla_sim as sim
from medvla_sim.env import ImplantationEnv

CFG = sim.EpisodeConfig(width=64, height=64)


def test_registered() -> None:
    assert sim.ENV_ID in gym.registry
    assert gym.registry[sim.ENV_ID].entry_point == "medvla_sim.env:ImplantationEnv"


@pytest.mark.parametrize("render_mode", [None, "rgb_array"])
def test_check_env_passes(render_mode: str | None) -> None:
    env = gym.make(sim.ENV_ID, config=CFG, render_mode=render_mode)
    try:
        check_env(env.unwrapped)  # warnings are errors in this project
    finally:
        env.close()


def test_spaces_follow_the_spec(spec_yaml: dict[str, Any]) -> None:
    env = ImplantationEnv(CFG)
    try:
        actions = env.action_space
        assert isinstance(actions, gym.spaces.Discrete)
        assert actions.n == len(spec_yaml["functions"])
        names = [env.function_name(i) for i in range(int(actions.n))]
        assert names == list(spec_yaml["functions"])
        observed = {
            k for k, v in spec_yaml["state"].items() if v.get("kind", "observed") == "observed"
        }
        obs_space = env.observation_space
        assert isinstance(obs_space, gym.spaces.Dict)
        state_space = obs_space["state"]
        assert isinstance(state_space, gym.spaces.Dict)
        assert set(state_space.spaces) == observed
    finally:
        env.close()


def test_observed_table_is_the_specs_in_order(spec_yaml: dict[str, Any]) -> None:
    # ``sim.OBSERVED`` is the one list of the plant's measured names: the order of
    # ``Observation.measured`` and of the environment's state space.
    observed = [k for k, v in spec_yaml["state"].items() if v.get("kind", "observed") == "observed"]
    assert list(sim.OBSERVED) == observed
    bools = {k for k in observed if spec_yaml["state"][k]["type"] == "bool"}
    assert {k for k, kind in sim.OBSERVED.items() if kind == "bool"} == bools


def test_episode_rewards_and_info() -> None:
    env = ImplantationEnv(CFG, render_mode="rgb_array")
    try:
        obs, info = env.reset(seed=3)
        assert obs in env.observation_space
        assert "true_err_x_um" in info["truth"]
        frame = env.render()
        assert frame is not None and frame.shape == (64, 132, 3)
        rig = env.plant.rig
        hole = rig.scene.hole_um()
        rig.scene.teleport((hole[0], hole[1], rig.config.geometry.hover_height_um))
        rig.changed()
        obs, reward, terminated, truncated, info = env.step(sim.FUNCTIONS.index("INSERT"))
        assert (reward, terminated, truncated) == (1.0, True, False)
        assert info["function"] == "INSERT" and info["ok"] is True
        env.reset(seed=3)
        _, _, terminated, _, info = env.step(np.int64(sim.FUNCTIONS.index("E_STOP")))
        assert terminated and info["measured"]["estop_latched"] is True
        with pytest.raises(ValueError):
            env.step(7)
    finally:
        env.close()


def test_time_limit_from_registration() -> None:
    env = gym.make(sim.ENV_ID, config=CFG)
    try:
        env.reset(seed=0)
        flags = []
        for _ in range(12):
            _, _, terminated, truncated, _ = env.step(sim.FUNCTIONS.index("ADJUST_FOCUS"))
            flags.append((terminated, truncated))
        # cut off by the registration's step limit exactly at its 12th step, never ended
        assert gym.registry[sim.ENV_ID].max_episode_steps == 12
        assert flags == [(False, False)] * 11 + [(False, True)]
    finally:
        env.close()
