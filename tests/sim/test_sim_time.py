"""The spec's time base holds on the simulator: drift over INSERT's window, INSERT's duration.

The proof of ``insert-only-when-truly-aligned`` over the execution assumes both (issue 11
hole 8); ``benchmarks/sim_drift.py`` measures them over many episodes.
"""

from __future__ import annotations

from typing import Any

import numpy as np

import medvla_sim as sim
from medvla_safety.runtime.spec import load_spec
from medvla_sim.drift_eval import measure_drift
from tests.conftest import SPEC_PATH


def test_the_specs_drift_rate_and_insert_duration_hold(small_plant: sim.ImplantationPlant) -> None:
    timing = load_spec(SPEC_PATH).timing
    assert timing is not None
    # the state ages as long as the gate allows, then INSERT runs
    hold = float(timing.max_state_age_s + timing.max_clock_skew_s)
    rep = measure_drift(small_plant, [3, 4], hold_s=hold)
    assert rep.episodes == 2 and rep.inserted == 2
    for rate, name in zip(rep.max_rate_um_s, ("true_err_x_um", "true_err_y_um"), strict=True):
        assert rate <= timing.drift_per_s[name], (name, rate)
    assert rep.insert_s[0] <= timing.duration_s["INSERT"]
    # INSERT's descent was timed in physics time (483 um at 500 um/s, then settling)
    assert 0.9 < rep.insert_s[1] <= rep.insert_s[0]


def test_a_creeping_stage_is_measured(small_plant: sim.ImplantationPlant, monkeypatch: Any) -> None:
    # a stage that creeps 1 um along x while the state ages: far above the spec's budget
    scene = small_plant.rig.scene
    move_to = scene.move_to

    def creeping(target_um: Any, **kw: Any) -> Any:
        if kw.get("settle_s") == 0.5:
            target_um = np.asarray(target_um) + np.array([1.0, 0.0, 0.0])
        return move_to(target_um, **kw)

    monkeypatch.setattr(scene, "move_to", creeping)
    rep = measure_drift(small_plant, [3], hold_s=0.5)
    assert 0.9 < rep.max_moved_um[0] < 1.1 and rep.max_moved_um[1] < 1e-3
    assert rep.max_rate_um_s[0] > 1.0
