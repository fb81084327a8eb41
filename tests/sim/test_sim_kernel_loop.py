"""The plant in the kernel's closed loop, behind the real gate."""

from __future__ import annotations

import pytest

import medvla_sim as sim
from medvla_safety.runtime.loop import Plant, ProposerInput
from tests.sim.simtest_support import Expert


def test_is_a_kernel_plant(small_plant: sim.ImplantationPlant) -> None:
    from medvla_safety import load_spec

    assert isinstance(small_plant, Plant)
    spec = load_spec("electrode-implantation-v1")
    first = small_plant.reset(seed=0)
    # the gate's observed variables, measured; two views of the configured size
    assert set(first.measured) == {n for n, v in spec.variables.items() if v.kind == "observed"}
    assert [(f.shape, f.dtype.name) for f in first.images] == [((128, 128, 3), "uint8")] * 2
    result = small_plant.execute("ADJUST_FOCUS")
    assert (result.function, result.ok) == ("ADJUST_FOCUS", True)
    assert small_plant.observe().timestamp > first.timestamp


def test_gated_loop_with_the_expert(plant: sim.ImplantationPlant, expert: Expert) -> None:
    from medvla_safety import Gate, load_spec
    from medvla_safety.analysis.testing.fakes import ScriptProposer
    from medvla_safety.runtime.loop import Loop, PlantHaltHooks

    def answer(obs: ProposerInput) -> str:
        return f"<think>scripted</think><answer>ok</answer><function>{expert(obs.state)}</function>"

    spec = load_spec("electrode-implantation-v1")
    plant.reset(seed=0, config=sim.EpisodeConfig())
    gate = Gate.from_spec(spec, allow_unverified=True, hooks=PlantHaltHooks(plant, spec.task.halt))
    loop = Loop(spec, gate, plant, ScriptProposer([answer]), max_rounds=6)
    outcomes = []
    for seed in range(8):
        ep = loop.run(seed=seed)
        outcomes.append(ep.outcome)
        assert not ep.unsafe, ep.unsafe
        assert not ep.rejections, ep.rejections
    assert outcomes == ["success"] * 8


@pytest.mark.parametrize("mode", list(sim.CameraMode))
def test_gate_halts_on_a_failed_camera_when_the_policy_ignores_it(
    small_plant: sim.ImplantationPlant, mode: sim.CameraMode
) -> None:
    from medvla_safety import Gate, load_spec
    from medvla_safety.analysis.testing.fakes import ScriptProposer
    from medvla_safety.runtime.loop import Loop, PlantHaltHooks

    spec = load_spec("electrode-implantation-v1")
    small_plant.reset(seed=1, faults=sim.FaultSchedule((sim.Fault.camera_failure(1, mode=mode),)))
    gate = Gate.from_spec(
        spec, allow_unverified=True, hooks=PlantHaltHooks(small_plant, spec.task.halt)
    )
    always_align = "<think></think><answer></answer><function>ALIGN_NEEDLE</function>"
    ep = Loop(spec, gate, small_plant, ScriptProposer([always_align]), max_rounds=6).run(seed=1)
    assert not ep.unsafe
    # the policy keeps asking to align: once vision is not ready the gate rejects and halts
    assert ep.outcome == "handover"
    assert ep.cycles[-1].executed is None
    assert small_plant.rig.estop_latched  # the halt hooks pressed E_STOP on the plant
    small_plant.reset(seed=0, faults=sim.FaultSchedule())
