"""Seeded and deterministic: same seed, same functions -> identical frames and states."""

from __future__ import annotations

import numpy as np

import medvla_sim as sim

SEQUENCE = ("ADJUST_EXPOSURE", "ALIGN_NEEDLE", "ADJUST_FOCUS", "ALIGN_NEEDLE", "INSERT")


def _episode(p: sim.ImplantationPlant, seed: int) -> list[tuple[object, ...]]:
    out: list[tuple[object, ...]] = []
    obs = p.reset(seed=seed)
    out.append((obs.images, dict(obs.measured), dict(obs.truth or {})))
    for f in SEQUENCE:
        res = p.execute(f)
        obs = p.observe()
        out.append((obs.images, dict(obs.measured), dict(obs.truth or {}), res.ok, res.detail))
    return out


def _same(a: object, b: object) -> bool:
    if isinstance(a, tuple | list) and isinstance(b, tuple | list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and np.array_equal(a, b)
    return a == b


def test_same_seed_gives_identical_frames_and_states(small_plant: sim.ImplantationPlant) -> None:
    first = _episode(small_plant, 11)
    second = _episode(small_plant, 11)
    assert _same(first, second)


def test_two_plants_agree(small_plant: sim.ImplantationPlant) -> None:
    with sim.ImplantationPlant(small_plant.config) as other:
        assert _same(_episode(small_plant, 5), _episode(other, 5))


def test_start_depends_on_the_seed_only(small_plant: sim.ImplantationPlant) -> None:
    start = small_plant.reset(seed=21).truth
    for f in ("ALIGN_NEEDLE", "ADJUST_EXPOSURE", "REINITIALIZE_RANGE"):
        small_plant.execute(f)
    again = small_plant.reset(seed=21).truth
    assert start is not None and again is not None
    for key in (
        "true_err_x_um",
        "true_err_y_um",
        "exposure",
        "true_focus",
        "hole_um",
        "defocus_um",
    ):
        assert start[key] == again[key]


def test_different_seeds_give_different_starts(small_plant: sim.ImplantationPlant) -> None:
    starts = set()
    for s in range(8):
        truth = small_plant.reset(seed=s).truth
        assert truth is not None
        starts.add(round(float(truth["true_err_x_um"]), 6))  # type: ignore[arg-type]
    assert len(starts) == 8


def test_unseeded_reset_records_its_seed(small_plant: sim.ImplantationPlant) -> None:
    obs = small_plant.reset()
    seed = small_plant.seed
    assert isinstance(seed, int) and obs.truth is not None and obs.truth["seed"] == seed
    again = small_plant.reset(seed=seed)
    assert np.array_equal(obs.images[0], again.images[0])


def test_clock_is_injected() -> None:
    ticks = iter(range(100, 200))
    with sim.ImplantationPlant(
        sim.EpisodeConfig(width=64, height=64), clock=lambda: float(next(ticks))
    ) as p:
        assert p.reset(seed=0).timestamp == 100.0
        assert p.observe().timestamp == 101.0
