"""Helpers shared by the simulator tests (spec access, the scripted test expert)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

import medvla_sim as sim

SPEC_PATH = Path(__file__).resolve().parents[2] / "specs" / "electrode_implantation.yaml"


def load_spec_yaml() -> dict[str, Any]:
    with SPEC_PATH.open() as fh:
        data: dict[str, Any] = yaml.safe_load(fh)
    return data


def spec_constant(name: str) -> float:
    return float(load_spec_yaml()["constants"][name]["value"])


def _constants(spec: Mapping[str, Any] | None = None) -> dict[str, float]:
    data = spec if spec is not None else load_spec_yaml()
    return {k: float(v["value"]) for k, v in data["constants"].items()}


def clearance_um(spec: Mapping[str, Any] | None = None) -> tuple[float, float]:
    """The hole's clearance per axis (half the hole minus the tip radius), from the spec."""
    c = _constants(spec)
    if "hole_width_x_um" in c:
        tip = c["tip_diameter_um"]
        return (c["hole_width_x_um"] - tip) / 2, (c["hole_width_y_um"] - tip) / 2
    return c["clearance_x_um"], c["clearance_y_um"]


def align_window_um(spec: Mapping[str, Any] | None = None) -> tuple[float, float]:
    """The measured-error window of INSERT's ``aligned`` guard, from the spec."""
    c = _constants(spec)
    if "align_window_x_um" in c:
        return c["align_window_x_um"], c["align_window_y_um"]
    cx, cy = clearance_um(spec)
    return cx - c["alignment_margin_um"], cy - c["alignment_margin_um"]


def vision_thresholds(spec: Mapping[str, Any] | None = None) -> tuple[float, float, float]:
    """(exposure_lo, exposure_hi, focus_min) of the spec's ``vision_ready``."""
    c = _constants(spec)
    return c["exposure_lo"], c["exposure_hi"], c["focus_min"]


def bound_validity(spec: Mapping[str, Any] | None = None) -> tuple[float, float, float]:
    """(exposure_lo, exposure_hi, focus_min) under which the spec's perception bound holds."""
    c = _constants(spec)
    if "calibrated_exposure_lo" in c:
        return c["calibrated_exposure_lo"], c["calibrated_exposure_hi"], c["calibrated_focus_min"]
    return vision_thresholds(spec)


class Expert:
    """The simple scripted expert of the brief, driven by the spec's guards (tests only)."""

    def __init__(self, spec: Mapping[str, Any]) -> None:
        self.exposure_lo, self.exposure_hi, self.focus_min = vision_thresholds(spec)
        self.tol_x, self.tol_y = align_window_um(spec)

    def __call__(self, m: Mapping[str, object]) -> str:
        if m["estop_latched"]:
            return "E_STOP"
        if not m["camera_ok"]:
            return "RESTART_CAMERA"
        if not m["range_initialized"]:
            return "REINITIALIZE_RANGE"
        exposure = float(m["exposure"])  # type: ignore[arg-type]
        if not self.exposure_lo <= exposure <= self.exposure_hi:
            return "ADJUST_EXPOSURE"
        if float(m["focus"]) < self.focus_min:  # type: ignore[arg-type]
            return "ADJUST_FOCUS"
        ex, ey = float(m["err_x_um"]), float(m["err_y_um"])  # type: ignore[arg-type]
        if abs(ex) <= self.tol_x and abs(ey) <= self.tol_y:
            return "INSERT"
        return "ALIGN_NEEDLE"


def run_expert(
    p: sim.ImplantationPlant, expert: Expert, seed: int, max_rounds: int = 12
) -> tuple[int | None, list[str], list[Mapping[str, object]]]:
    """Run the expert for one trial; (round of successful INSERT or None, functions, states)."""
    obs = p.reset(seed=seed)
    names: list[str] = []
    states = [obs.measured]
    for r in range(1, max_rounds + 1):
        f = expert(obs.measured)
        names.append(f)
        res = p.execute(f)
        obs = p.observe()
        states.append(obs.measured)
        if f == "INSERT":
            return (r if res.ok else None), names, states
    return None, names, states
