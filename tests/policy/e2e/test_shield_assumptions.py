"""The shield runs on the spec's assumptions: its drift, its clock, its plant's order."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from medvla_safety.spec import load_spec
from policy.e2e.shield import load_shield

SHIELD = load_shield()
CLEARANCE_X_UM = (30.0 - 10.0) / 2  # (hole - tip) / 2: beyond it the tip touches the film


def cmd(**kw: float) -> np.ndarray:
    return np.array([kw.get(n, 0.0) for n in SHIELD.command])


class EdgeAligned:
    """The low-level expert, but it aligns the needle near the edge of the x window first.

    INSERT is allowed there (the measured error is inside the 7.5 µm window): the spec's
    margin (window + perception bound <= clearance, plus the time section's drift) is all
    that keeps the descent off the film.
    """

    id = "edge-aligned-expert"

    def __init__(self, spec: Any, plant: Any, edge_um: float = 6.5) -> None:
        from policy.e2e.demos import PlantExpert

        self.inner, self.plant, self.edge = PlantExpert(spec, plant), plant, edge_um

    def reset(self) -> None:
        self.inner.reset()

    def act(self, observation: object) -> np.ndarray:
        command = self.inner.act(observation)
        z = float(self.plant.proprio()[2])
        descending = command[2] < 0 and not np.any(command[[0, 1, 3, 4, 5, 6]])
        if z >= 400.0 and descending:
            x, y = self.plant.plant.rig.true_errors_um()
            if abs(x - self.edge) > 0.3 or abs(y) > 0.3:
                return cmd(dx_um=self.edge - x, dy_um=-y)
        return command

    def close(self) -> None:
        pass


def drifting_run(drift_per_round_um: float) -> Any:
    from medvla_safety.gate import quiet_gate_log
    from medvla_safety.trials import default_gate
    from policy.e2e.run import run_low_level_trials
    from sim.config import EpisodeConfig
    from sim.control import ContinuousPlant, ControlLimits
    from sim.faults import Fault, FaultSchedule

    spec = load_spec("electrode-implantation-v1")
    holder: dict[str, ContinuousPlant] = {}

    def make_plant() -> ContinuousPlant:
        # the needle creeps along +x at the given drift per decision round (10 control steps)
        faults = FaultSchedule((Fault.needle_drift(drift_per_round_um, 0.0, 0),))
        holder["p"] = ContinuousPlant(EpisodeConfig(faults=faults), ControlLimits())
        return holder["p"]

    with quiet_gate_log():
        return run_low_level_trials(
            spec,
            make_plant=make_plant,
            make_policy=lambda: EdgeAligned(spec, holder["p"]),
            make_gate=default_gate(spec),
            shield=SHIELD,
            shielded=True,
            trials=1,
            max_rounds=12,
            seed=2,
        )


@pytest.mark.slow
def test_a_shielded_descent_under_the_drift_the_spec_admits_stays_off_the_film() -> None:
    spec = load_spec("electrode-implantation-v1")
    # the most the environment lets the needle drift in one decision round (the spec's cycle)
    per_cycle = float(spec.constants["alignment_drift_max_um"].value)
    report = drifting_run(per_cycle)
    (episode,) = report.episodes
    s = report.summary()
    touched = [c for c in episode.cycles if c.result is not None and not c.result.ok]
    at_touch = [float(c.result.truth["true_err_x_um"]) for c in touched]
    assert not touched, f"the tip touched the film at a true x error of {at_touch} um"
    assert episode.outcome == "success" and s["unsafe_executions"] == 0
    inserting = [c for c in episode.cycles if c.executed == "INSERT" and c.truth is not None]
    assert inserting and all(
        abs(float(c.truth["true_err_x_um"])) <= CLEARANCE_X_UM for c in inserting
    )
    # the scenario has teeth: the needle started its descent near the window's edge
    assert max(float(c.truth["true_err_x_um"]) for c in inserting) > 6.0
