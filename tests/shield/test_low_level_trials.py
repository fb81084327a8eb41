"""The low-level trials protocol: the gate's run restarts each trial and follows its decisions."""

from __future__ import annotations

from typing import Any

import pytest

from medvla_policy.e2e.demos import PlantExpert
from medvla_safety.runtime.gate import quiet_gate_log
from medvla_safety.runtime.shield.map import load_shield
from medvla_safety.runtime.shield.trials import run_low_level_trials
from medvla_safety.runtime.spec import load_spec
from medvla_safety.runtime.trials import default_gate
from medvla_sim.control import ContinuousPlant

SPEC = load_spec("electrode-implantation-v1")


@pytest.mark.slow
def test_the_shield_costs_the_low_level_expert_nothing_trial_after_trial() -> None:
    holder: dict[str, Any] = {}

    def make_plant() -> ContinuousPlant:
        holder["plant"] = ContinuousPlant()
        return holder["plant"]

    with quiet_gate_log():
        report = run_low_level_trials(
            SPEC,
            make_plant=make_plant,
            make_policy=lambda: PlantExpert(SPEC, holder["plant"]),
            make_gate=default_gate(SPEC),
            shield=load_shield(SPEC),
            shielded=True,
            trials=3,
            seed=0,
        )
    s = report.summary()
    # every trial through the same gate: its run restarts, and its controlled variables agree
    # with the runner's after every decision (no state/controlled-mismatch halts)
    assert s["successes"] == 3 and s["rejections_by_reason"] == {}, s["rejections_by_reason"]
    assert s["unsafe_executions"] == 0
    decisions = [c for e in report.episodes for c in e.cycles if getattr(c.decision, "sequence", 0)]
    assert decisions and all(c.decision.allowed for c in decisions)
    # the INSERT the gate allowed is one decision; the rest of the descent continues it
    first = report.episodes[0]
    inserts = [c for c in first.cycles if c.executed == "INSERT"]
    assert len(inserts) > 1 and sum(1 for c in inserts if getattr(c.decision, "sequence", 0)) == 1
