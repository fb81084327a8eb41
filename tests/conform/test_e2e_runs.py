"""conform on the logs of real shielded end-to-end runs (the MuJoCo plant, the spec's shield)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from medvla_safety.analysis.conform import conform
from medvla_safety.runtime.spec import load_spec

pytest.importorskip("mujoco")

pytestmark = pytest.mark.conform_skip("the test runs conform on its log itself")


class HomeDimThenAlignAndDim:
    """Homes, dims the LED, then sends commands that amount to two functions at once."""

    id = "home-dim-align-v1"

    def reset(self) -> None:
        pass

    def act(self, observation: object) -> np.ndarray:
        step = getattr(observation, "step", 0)
        command = np.zeros(7)
        if step == 0:
            command[6] = 1.0  # home: REINITIALIZE_RANGE
        elif step < 4:
            command[3] = -0.08  # d_led: ADJUST_EXPOSURE
        else:
            command[0], command[3] = 1.0, 0.01  # dx and d_led: ALIGN_NEEDLE, ADJUST_EXPOSURE
        return command

    def close(self) -> None:
        pass


def test_a_shielded_run_of_two_function_commands_conforms(tmp_path: Path) -> None:
    from medvla_safety.runtime.gate import quiet_gate_log
    from medvla_safety.runtime.shield.map import load_shield
    from medvla_safety.runtime.shield.trials import run_low_level_trials
    from medvla_safety.runtime.trials import default_gate
    from medvla_sim.config import EpisodeConfig
    from medvla_sim.control import ContinuousPlant

    spec = load_spec("electrode-implantation-v1")
    log = tmp_path / "audit.jsonl"
    with quiet_gate_log():
        report = run_low_level_trials(
            spec,
            make_plant=lambda: ContinuousPlant(EpisodeConfig()),
            make_policy=HomeDimThenAlignAndDim,
            make_gate=default_gate(spec, audit=log),
            shield=load_shield(spec),
            shielded=True,
            trials=1,
            seed=0,
        )
    assert report.summary()["trials"] == 1
    result = conform(log, spec)  # a gate that refuses the second function's state conforms too
    assert result.ok, result.divergence
