"""Closed-loop tuning: the simple expert succeeds within 6 rounds, 3 rounds are not enough.

Also checks the spec's environment assumptions on the traces the simulator produces.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

import numpy as np
import pytest

import medvla_sim as sim
from tests.sim.simtest_support import Expert, clearance_um, run_expert, spec_constant


def _success(plant: sim.ImplantationPlant, expert: Expert, seeds: range) -> np.ndarray:
    rounds = []
    for s in seeds:
        r, _, _ = run_expert(plant, expert, s)
        rounds.append(99 if r is None else r)
    return np.array(rounds)


def test_expert_succeeds_within_six_rounds(plant: sim.ImplantationPlant, expert: Expert) -> None:
    plant.reset(seed=0, config=sim.EpisodeConfig())
    rounds = _success(plant, expert, range(100))
    assert np.mean(rounds <= 6) >= 0.99
    assert 0.5 <= np.mean(rounds <= 3) <= 0.9  # three rounds are clearly not always enough
    assert np.mean(rounds <= 2) < np.mean(rounds <= 3)


@pytest.mark.slow
def test_expert_success_rates_over_many_trials(
    plant: sim.ImplantationPlant, expert: Expert
) -> None:
    plant.reset(seed=0, config=sim.EpisodeConfig())
    rounds = _success(plant, expert, range(1000, 1300))
    assert np.mean(rounds <= 6) >= 0.99
    assert np.mean(rounds <= 3) <= 0.9


def _check_environment_rules(names: list[str], states: list[Mapping[str, object]]) -> None:
    exp_drift = spec_constant("exposure_drift_max")
    focus_drift = spec_constant("focus_drift_max")
    for f, a, b in zip(names, states, states[1:], strict=False):
        if f != "RESTART_CAMERA":
            assert not (b["camera_ok"] and not a["camera_ok"]), f  # no recovery by itself
            if f != "ADJUST_EXPOSURE":
                assert abs(float(b["exposure"]) - float(a["exposure"])) <= exp_drift, f  # type: ignore[arg-type]
            if f != "ADJUST_FOCUS" and f != "INSERT":
                assert abs(float(b["focus"]) - float(a["focus"])) <= focus_drift, f  # type: ignore[arg-type]
        if f != "REINITIALIZE_RANGE":
            assert not (b["range_initialized"] and not a["range_initialized"]), f
        if a["estop_latched"]:
            assert b["estop_latched"]


def test_traces_respect_the_spec_environment(
    small_plant: sim.ImplantationPlant, expert: Expert
) -> None:
    rng = np.random.default_rng(3)
    for seed in range(20):
        faults = sim.FaultSchedule.sample(rng, horizon=6)
        small_plant.reset(seed=seed, config=replace(small_plant.config, faults=faults))
        _, names, states = run_expert(small_plant, expert, seed)
        _check_environment_rules(names, states)
    small_plant.reset(seed=0, config=replace(small_plant.config, faults=sim.FaultSchedule()))


def test_gate_style_insert_is_safe_in_truth(plant: sim.ImplantationPlant, expert: Expert) -> None:
    """Whenever the spec's INSERT guard holds on the measured state, the truth is aligned."""
    plant.reset(seed=0, config=sim.EpisodeConfig())
    cx, cy = clearance_um()
    for seed in range(200, 230):
        obs = plant.reset(seed=seed)
        for _ in range(8):
            f = expert(obs.measured)
            if f == "INSERT":
                t = obs.truth
                assert t is not None
                assert abs(float(t["true_err_x_um"])) <= cx  # type: ignore[arg-type]
                assert abs(float(t["true_err_y_um"])) <= cy  # type: ignore[arg-type]
                assert plant.execute(f).ok
                break
            plant.execute(f)
            obs = plant.observe()
