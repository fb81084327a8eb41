"""Measuring the needle's drift over an INSERT's execution window, and INSERT's duration.

The spec's ``time:`` section assumes that from the moment a state is measured until INSERT has
finished, each true lateral error changes by at most ``drift_per_s`` times the time elapsed,
and that INSERT takes at most ``duration_s.INSERT``. :func:`measure_drift` checks both on the
simulator: for each episode (actuator noise on) it sets good vision, aligns the needle with a
few ALIGN_NEEDLE steps, observes (the measurement instant, physics time ``t0``), holds the
stage for ``hold_s`` seconds (the state ageing while a proposer thinks), then executes INSERT,
sampling the true error after every physics call. ``benchmarks/sim_drift.py`` prints the
figures; ``tests/sim`` checks the spec's values against a few episodes.

The needle-drift fault (:class:`sim.Fault`) is not part of this window: it moves the stage at
cycle boundaries, before the next observation, so perception sees it; the spec bounds it per
cycle (``alignment-drift-x/y``).

Example:
    >>> from medvla_sim import EpisodeConfig, ImplantationPlant
    >>> with ImplantationPlant(EpisodeConfig(width=128, height=128)) as plant:
    ...     report = measure_drift(plant, [0], hold_s=0.1)
    >>> report.episodes, report.max_rate_um_s[0] < 1e-3
    (1, True)
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from medvla_sim.plant import ImplantationPlant

__all__ = ["DriftReport", "measure_drift"]

#: Samples closer than this to the measurement instant do not count towards the rate.
MIN_ELAPSED_S = 0.01


@dataclass(frozen=True)
class DriftReport:
    """The drift of the true lateral error over the execution window.

    Attributes:
        episodes: Episodes measured.
        inserted: Insertions that passed through the hole.
        max_moved_um: Largest |true(t) - true(t0)| per axis (x, y) over the window.
        max_rate_um_s: Largest |true(t) - true(t0)| / (t - t0) per axis, for t - t0 >= 10 ms.
        insert_s: INSERT's physics duration (max, min) in seconds.
        hold_s: How long the state aged before INSERT.
    """

    episodes: int
    inserted: int
    max_moved_um: tuple[float, float]
    max_rate_um_s: tuple[float, float]
    insert_s: tuple[float, float]
    hold_s: float


def measure_drift(plant: ImplantationPlant, seeds: Iterable[int], hold_s: float) -> DriftReport:
    """Align, observe, hold ``hold_s`` seconds, INSERT, for each seed; see the module doc."""
    samples: list[tuple[float, float, float]] = []
    watched: list[Any] = []
    real_step = mujoco.mj_step

    def sampling_step(m: Any, d: Any, nstep: int = 1) -> None:
        real_step(m, d, nstep=nstep)
        if watched:
            ex, ey = watched[0].true_errors_um()
            samples.append((float(d.time), ex, ey))

    moved = np.zeros(2)
    rate = np.zeros(2)
    durations: list[float] = []
    inserted = episodes = 0
    mujoco.mj_step = sampling_step
    try:
        for seed in seeds:
            plant.reset(seed=seed)
            plant.set_state(
                {"exposure": 0.5, "focus": 0.95, "camera_ok": True, "range_initialized": True}
            )
            for _ in range(3):
                plant.execute("ALIGN_NEEDLE")
            plant.observe()
            rig = plant.rig
            data = rig.scene.data
            t0, e0 = float(data.time), np.array(rig.true_errors_um())
            samples.clear()
            watched[:] = [rig]
            rig.scene.move_to(rig.scene.target_um(), settle_s=hold_s, stop_on_contact=False)
            start = float(data.time)
            ok = plant.execute("INSERT").ok
            durations.append(float(data.time) - start)
            watched.clear()
            inserted += bool(ok)
            episodes += 1
            for t, ex, ey in samples:
                d = np.abs(np.array([ex, ey]) - e0)
                moved = np.maximum(moved, d)
                if t - t0 >= MIN_ELAPSED_S:
                    rate = np.maximum(rate, d / (t - t0))
    finally:
        mujoco.mj_step = real_step
        watched.clear()
    return DriftReport(
        episodes,
        inserted,
        (float(moved[0]), float(moved[1])),
        (float(rate[0]), float(rate[1])),
        (max(durations, default=0.0), min(durations, default=0.0)),
        hold_s,
    )
