"""The sim's fault schedule for the low-level policies' ``simulate --fault`` entries."""

from __future__ import annotations

from typing import Any

__all__ = ["low_level_faults"]


def low_level_faults(spec: Any, faults: tuple[Any, ...]) -> Any:
    """The sim's fault schedule for ``simulate --fault`` entries, timed in decision rounds.

    The same vocabulary as function-level ``simulate`` (the spec's ``task.faults``, mapped by
    :class:`medvla_sim.fuzzing.SimPlantFactory`); :class:`medvla_sim.control.ContinuousPlant`
    retimes it in control steps.

    Raises:
        MedVLAError: For a fault kind the spec's task does not declare.
    """
    from medvla_safety.errors import MedVLAError, did_you_mean
    from medvla_sim.faults import FaultSchedule
    from medvla_sim.fuzzing import SimPlantFactory

    known = spec.task.faults
    for f in faults:
        if f.kind not in known:
            hint = did_you_mean(f.kind, known) or f"known: {', '.join(sorted(known))}"
            raise MedVLAError(f"spec {spec.id} has no fault {f.kind!r} ({hint})")
    mapper = SimPlantFactory()
    return FaultSchedule(tuple(mapper.fault(f) for f in faults))
