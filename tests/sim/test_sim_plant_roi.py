"""The plant's ROI readout in its observations, and camera faults set by state (issue 25)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from medvla_policy.roi import RoiLayout, RoiReader, build_roi
from medvla_safety.runtime.loop import ProposerInput
from medvla_safety.runtime.spec import load_spec
from medvla_sim import EpisodeConfig, ImplantationPlant

WINDOW = RoiLayout().readout_window(512, 512)


@pytest.fixture(scope="module")
def plant() -> Iterator[ImplantationPlant]:
    with ImplantationPlant(EpisodeConfig(width=128, height=128)) as p:
        p.enable_roi(512, WINDOW)
        yield p


def test_observations_carry_the_roi_readout_after_the_views_and_its_cost(
    plant: ImplantationPlant,
) -> None:
    obs = plant.reset(seed=4)
    shapes = [np.asarray(f).shape for f in obs.images]
    assert shapes == [(128, 128, 3), (128, 128, 3), (273, 176, 3), (273, 176, 3)]
    assert obs.timings["roi_render"] > 0
    assert build_roi(obs.images[2:]).ok


def test_the_roi_leaves_the_views_and_the_measurements_as_they_were() -> None:
    with ImplantationPlant(EpisodeConfig(width=128, height=128)) as bare:
        before = bare.reset(seed=4)
    with ImplantationPlant(EpisodeConfig(width=128, height=128)) as p:
        p.enable_roi(512, WINDOW)
        after = p.reset(seed=4)
    assert before.measured == after.measured
    assert all(np.array_equal(a, b) for a, b in zip(before.images, after.images[:2], strict=False))


def test_the_proposer_side_cuts_the_plant_frames_and_tells_a_frozen_camera(
    plant: ImplantationPlant,
) -> None:
    spec = load_spec("electrode-implantation-v1")
    reader = RoiReader()
    obs = plant.reset(seed=6)
    meta: dict[str, object] = {}
    shown, error = reader.attach(
        ProposerInput.for_state(obs.measured, spec, allowed=frozenset(), images=obs.images), meta
    )
    assert error is None
    expected = build_roi(obs.images[2:])
    assert meta["roi_sha256"] == expected.sha256
    assert all(np.array_equal(a, b) for a, b in zip(shown.images[2:], expected.images, strict=True))
    plant.set_state({"camera_ok": False, "camera_fault": "frozen"})
    frozen = plant.observe()
    assert np.array_equal(frozen.images[2], obs.images[2])  # the last frame, repeated
    _, _, digest = reader.read(frozen.images[2:])
    assert digest == expected.sha256
    assert build_roi(frozen.images[2:], previous_counters=expected.counters).status == (
        "frozen",
        "frozen",
    )


@pytest.mark.parametrize(("fault", "status"), [("black", "black"), ("noisy", "noisy")])
def test_set_state_fails_the_cameras_the_way_asked(
    plant: ImplantationPlant, fault: str, status: str
) -> None:
    plant.reset(seed=7)
    plant.set_state({"camera_ok": False, "camera_fault": fault})
    obs = plant.observe()
    assert build_roi(obs.images[2:]).status == (status, status)
    assert obs.measured["camera_ok"] is False


def test_an_unknown_camera_fault_is_a_clear_error(plant: ImplantationPlant) -> None:
    plant.reset(seed=7)
    with pytest.raises(ValueError, match="camera_fault must be one of"):
        plant.set_state({"camera_ok": False, "camera_fault": "smoke"})


def test_a_missing_readout_is_refused_by_the_proposer_side(plant: ImplantationPlant) -> None:
    spec = load_spec("electrode-implantation-v1")
    obs = plant.reset(seed=8)
    shown = ProposerInput.for_state(obs.measured, spec, allowed=frozenset(), images=obs.images[:2])
    out, error = RoiReader().attach(shown, {})
    assert out is shown and error is not None and "ROI" in error
