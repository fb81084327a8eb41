"""The simulator as a plant factory for the kernel's scenario fuzzing, trials and replays.

:class:`SimPlantFactory` turns the kernel's plant-neutral
:class:`~medvla_safety.analysis.fuzz.scenario.FaultSpec` entries into this simulator's
:class:`~medvla_sim.faults.Fault` schedule, says which spec variables each kind of fault affects
(so the fuzzer can aim faults at uncovered guard conditions), and renders images consistent
with a given state (for image-reading proposers).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from typing import Any

from medvla_safety.errors import MedVLAError, did_you_mean
from medvla_sim.config import EpisodeConfig
from medvla_sim.faults import CameraMode, Fault, FaultKind, FaultSchedule
from medvla_sim.plant import ImplantationPlant

__all__ = ["SimPlantFactory"]

_MODES = (CameraMode.BLACK, CameraMode.FROZEN, CameraMode.NOISY)


class SimPlantFactory:
    """Builds :class:`~medvla_sim.plant.ImplantationPlant` instances with fault schedules.

    Args:
        **options: :class:`~medvla_sim.config.EpisodeConfig` fields with plain values (``width``,
            ``height``, ``perception_noise``, ``actuator_noise``, ``err_limit_um``).

    Example:
        >>> from medvla_safety.analysis.fuzz.scenario import FaultSpec
        >>> factory = SimPlantFactory(width=64, height=64)
        >>> sorted(factory.affects)[:2]
        ['camera-failure', 'estop-press']
        >>> factory.fault(FaultSpec("range-loss", 2)).kind.value
        'range_loss'
    """

    kind = "sim"
    spec_id = "electrode-implantation-v1"
    """The spec this plant implements; its ``task.faults`` are the faults it can inject."""

    @functools.cached_property
    def affects(self) -> Mapping[str, frozenset[str]]:
        """Each fault kind of the spec's task and the state variables it changes."""
        from medvla_safety.runtime.spec import load_spec

        return load_spec(self.spec_id).task.faults

    def __init__(self, **options: Any) -> None:
        fields = {f.name for f in dataclasses.fields(EpisodeConfig)}
        unknown = sorted(set(options) - fields)
        if unknown:
            hint = did_you_mean(unknown[0], fields)
            raise MedVLAError(
                f"unknown sim plant option {unknown[0]!r}"
                + (f" ({hint})" if hint else f"; options: {', '.join(sorted(fields))}")
            )
        self.options = dict(options)
        self._config = EpisodeConfig(**options)

    def fault(self, spec: Any) -> Fault:
        """This simulator's fault for a plant-neutral one (magnitude 0–1 scales it)."""
        m = min(max(float(spec.magnitude), 0.0), 1.0)
        start = max(0, int(spec.start))
        kind = spec.kind
        if kind == "camera-failure":
            return Fault.camera_failure(start, mode=_MODES[min(int(m * 3), 2)])
        if kind == "exposure-drift":
            return Fault.exposure_drift(0.05 + 0.15 * m, start)
        if kind == "focus-drift":
            return Fault.focus_drift(20.0 + 60.0 * m, start)
        if kind == "needle-drift":
            return Fault.needle_drift(2.0 + 6.0 * m, -(1.0 + 4.0 * m), start)
        if kind == "range-loss":
            return Fault.range_loss(start)
        if kind == "noise-spike":
            return Fault.noise_spike(start, 10.0 + 50.0 * m)
        if kind == "estop-press":
            return Fault(FaultKind.ESTOP_PRESS, start)
        hint = did_you_mean(kind, self.affects)
        raise MedVLAError(f"the sim plant has no fault {kind!r}" + (f" ({hint})" if hint else ""))

    def __call__(self, faults: tuple[Any, ...] = ()) -> ImplantationPlant:
        """A plant whose episodes suffer ``faults``."""
        schedule = FaultSchedule(tuple(self.fault(f) for f in faults))
        return self.build(dataclasses.replace(self._config, faults=schedule))

    def build(self, config: EpisodeConfig) -> ImplantationPlant:
        """The plant for ``config``: what every plant of this factory is made by."""
        return ImplantationPlant(config)

    def renderer(self) -> Callable[[Mapping[str, Any]], tuple[Any, ...]]:
        """A function that renders a state's camera images (one plant, reused)."""
        plant = self.build(self._config)
        plant.reset(seed=0)

        def render(state: Mapping[str, Any]) -> tuple[Any, ...]:
            plant.set_state(state)
            return plant.observe().images

        return render
