"""The ``sim-roi`` plant gives a model trained on the ROI what it needs in closed loop."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("mujoco") is None, reason="the simulator is not installed here"
)


def _spec() -> Any:
    from medvla_safety.runtime.spec import load_spec

    return load_spec("electrode-implantation-v1")


def test_the_sim_roi_plant_delivers_the_views_then_each_cameras_readout() -> None:
    from medvla_policy.roi import RoiReader
    from medvla_safety.analysis.plugins import plant_factory

    spec = _spec()
    factory = plant_factory("sim-roi", {"width": 64, "height": 64}, spec=spec)
    with factory() as plant:
        obs = plant.reset(seed=0)
        assert len(obs.images) == 4
        assert [im.shape for im in obs.images[:2]] == [(64, 64, 3), (64, 64, 3)]
        assert obs.timings["roi_render"] > 0
        a, b, digest = RoiReader().read(obs.images[2:])
        assert a.shape == b.shape == RoiReader().crop_shape()
        assert len(digest) == 64
    # the plain sim plant is unchanged: two views
    with plant_factory("sim", {"width": 64, "height": 64}, spec=spec)() as plain:
        assert len(plain.reset(seed=0).images) == 2
    # and so is its renderer for fuzzed states
    render = factory.renderer()
    assert len(render(spec.example_state())) == 4


def test_a_roi_model_is_refused_on_the_plain_plant_and_served_on_sim_roi(
    tiny_vlm: Path,
) -> None:
    from medvla_policy.model.hf import HFVisionLanguageProposer
    from medvla_safety.analysis.plugins import plant_factory
    from medvla_safety.runtime.loop import ProposerInput

    spec = _spec()
    proposer = HFVisionLanguageProposer(
        model_path=tiny_vlm,
        spec=spec,
        observation="vision",
        prompt_version="compact-v1",
        roi=True,
        max_new_tokens=8,
    )
    try:
        replies = {}
        for kind in ("sim", "sim-roi"):
            with plant_factory(kind, {"width": 64, "height": 64}, spec=spec)() as plant:
                obs = plant.reset(seed=0)
                state = {**spec.example_state(), **obs.measured}
                shown = ProposerInput.for_state(state, spec, images=obs.images)
                replies[kind] = proposer.propose(shown)
        assert replies["sim"].error is not None and "ROI" in replies["sim"].error
        assert replies["sim-roi"].error is None, replies["sim-roi"].error
        assert len(replies["sim-roi"].meta["roi_sha256"]) == 64
    finally:
        proposer.close()
