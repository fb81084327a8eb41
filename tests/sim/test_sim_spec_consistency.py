"""The simulator agrees with the spec it is meant to exercise (read from the YAML)."""

from __future__ import annotations

from typing import Any

import pytest

import medvla_sim as sim
from medvla_sim import perception
from tests.sim.simtest_support import clearance_um, vision_thresholds


def _const(spec_yaml: dict[str, Any], name: str) -> float:
    return float(spec_yaml["constants"][name]["value"])


def test_functions_and_observed_state(spec_yaml: dict[str, Any]) -> None:
    assert tuple(spec_yaml["functions"]) == sim.FUNCTIONS
    observed = [k for k, v in spec_yaml["state"].items() if v.get("kind", "observed") == "observed"]
    with sim.ImplantationPlant(sim.EpisodeConfig(width=64, height=64)) as p:
        obs = p.reset(seed=0)
        assert list(obs.measured) == observed  # the spec's variables, in the spec's order
        m = p.rig.measurement
        assert m is not None
        perceived = m.state()
        assert {k: obs.measured[k] for k in perceived} == perceived
        assert set(observed) - set(perceived) == {"range_initialized", "estop_latched"}
        assert obs.truth is not None
        hidden = {k for k, v in spec_yaml["state"].items() if v.get("kind") == "hidden"}
        assert hidden <= set(obs.truth)
        for key, value in obs.measured.items():
            kind = spec_yaml["state"][key]["type"]
            assert isinstance(value, bool if kind == "bool" else float), key
            assert not isinstance(value, bool) or kind == "bool"


def test_geometry_matches_the_hole(spec_yaml: dict[str, Any]) -> None:
    g = sim.Geometry()
    cx, cy = clearance_um(spec_yaml)
    assert (g.clearance_x_um, g.clearance_y_um) == pytest.approx((cx, cy))


def test_domains(spec_yaml: dict[str, Any]) -> None:
    limit = _const(spec_yaml, "lateral_limit_um")
    cfg = sim.EpisodeConfig()
    assert cfg.err_limit_um == limit
    g = cfg.geometry
    # every true error the stage can produce lies inside the spec's domain
    assert g.stage_range_um + cfg.start.hole_offset_um <= limit


def test_perception_uses_the_spec_thresholds(spec_yaml: dict[str, Any]) -> None:
    lo, hi, fmin = vision_thresholds(spec_yaml)
    assert (lo, hi, fmin) == (perception.EXPOSURE_LO, perception.EXPOSURE_HI, perception.FOCUS_MIN)


def test_drift_bounds(spec_yaml: dict[str, Any]) -> None:
    """The default fault sampler stays inside the spec's environment rules."""
    import inspect

    params = inspect.signature(sim.FaultSchedule.sample).parameters
    assert params["needle_rate_max_um"].default <= _const(spec_yaml, "alignment_drift_max_um")
    assert params["exposure_rate_max"].default <= _const(spec_yaml, "exposure_drift_max")
