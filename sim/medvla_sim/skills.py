"""The low-level skills: one bounded step of each of the spec's seven functions.

Each skill acts on a :class:`~medvla_sim.rig.Rig` and returns ``(ok, detail)``; the plant wraps that
in an :class:`~medvla_safety.runtime.loop.ExecutionResult`. Skills never trust the gate: one that
cannot
run safely (no valid measurement, stage range not initialised, E-stop latched) refuses and does
nothing.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from medvla_sim.faults import FaultKind
from medvla_sim.rig import Rig

__all__ = ["FUNCTIONS", "SKILLS", "Skill", "estimate_defocus", "exposure_target_led"]

Skill = Callable[[Rig], tuple[bool, str]]


def adjust_exposure(rig: Rig) -> tuple[bool, str]:
    """Move the LED output one bounded step toward the target brightness.

    Brightness is proportional to LED power, so one step lands near the target unless the
    step bound or saturation intervenes.
    """
    m = rig.current_measurement()
    if not m.camera_ok:
        return False, f"no valid frames to meter ({m.reason})"
    lim = rig.config.skills
    scope = rig.microscope
    old = scope.led_power
    want = exposure_target_led(rig, m.exposure)
    new = old + float(np.clip(want - old, -lim.exposure_step_max, lim.exposure_step_max))
    scope.set_led(new)
    return True, (
        f"LED {old:.3f} -> {scope.led_power:.3f} (brightness {m.exposure:.3f}, "
        f"target {lim.exposure_target:.2f})"
    )


def exposure_target_led(rig: Rig, exposure: float) -> float:
    """The LED power that brings the measured ``exposure`` to the skills' target brightness."""
    return rig.microscope.led_power * rig.config.skills.exposure_target / max(exposure, 0.02)


def adjust_focus(rig: Rig) -> tuple[bool, str]:
    """One autofocus step: two probe frames at ±probe around the focus, then a bounded move.

    The probes give the blur at defocus ``d - δ`` and ``d + δ``; since blur is proportional to
    |defocus|, ``d = (c² - a²) / 4δ`` for probe defoci ``a`` and ``c``.
    """
    m = rig.current_measurement()
    if not m.camera_ok:
        return False, f"no valid frames to focus on ({m.reason})"
    d_hat = estimate_defocus(rig)
    if d_hat is None:
        return False, "autofocus probes found no structure to focus on"
    lim = rig.config.skills
    scope = rig.microscope
    step = float(np.clip(d_hat, -lim.focus_step_max_um, lim.focus_step_max_um))
    scope.set_defocus(scope.defocus_um - step)
    return True, f"focus moved {-step:+.1f} um (estimated defocus {d_hat:+.1f} um)"


def estimate_defocus(rig: Rig) -> float | None:
    """The autofocus estimate of the current defocus (µm) from two probe frames, or None.

    The probes give the blur at defocus ``d - δ`` and ``d + δ``; since blur is proportional to
    |defocus|, ``d = (c² - a²) / 4δ`` for probe defoci ``a`` and ``c``.
    """
    scope = rig.microscope
    k = rig.config.optics.blur_um_per_um
    d = scope.defocus_um
    delta = rig.config.skills.focus_probe_um
    clean = scope.render_clean()
    est = []
    for probe in (d - delta, d + delta):
        blurs = []
        for v in range(2):
            frame = scope.expose(clean[v], probe, rig.read_noise_dn, rig.streams.sensor)
            blurs.append(rig.perception.estimate_blur_um(frame, v))
        est.append(sum(blurs) / 2 / k)
    a, c = est
    if not (math.isfinite(a) and math.isfinite(c)):
        return None
    return (c * c - a * a) / (4.0 * delta)


def reinitialize_range(rig: Rig) -> tuple[bool, str]:
    """Home the stage (lift, then move to home) and set the working limits.

    Any earlier alignment is lost: the needle ends at home, not above the hole.
    """
    if any(
        f.kind is FaultKind.HOMING_FAILURE and f.active(rig.cycle, rig.executed)
        for f in rig.config.faults
    ):
        rig.range_initialized = False
        return False, "homing failed; working range not initialised"
    scene = rig.scene
    hover = rig.config.geometry.hover_height_um
    speed = rig.config.skills.lateral_speed_um_s
    tip = scene.target_um()
    if tip[2] < hover:
        scene.move_to((tip[0], tip[1], hover), speed_um_s=speed, stop_on_contact=False)
    noise = np.zeros(2)
    if rig.config.actuator_noise:
        noise = rig.streams.actuator.normal(0.0, rig.config.skills.homing_noise_um, size=2)
    hx, hy, hz = rig.home_um
    scene.move_to((hx + noise[0], hy + noise[1], hz), speed_um_s=speed)
    rig.range_initialized = True
    return True, "stage homed; working range set (alignment must be redone)"


def restart_camera(rig: Rig) -> tuple[bool, str]:
    """Restart the vision system: clear camera failures and perception's fault latch."""
    failed = []
    for i, cam in enumerate(rig.cameras):
        fault = rig.camera_faults[i]
        if fault is not None and fault.persistent and fault.active(rig.cycle, rig.executed):
            failed.append(i + 1)
            continue
        cam.mode = None
        rig.camera_faults[i] = None
    rig.microscope.forget_frames()
    rig.perception.reset()
    if failed:
        return False, f"camera {', '.join(map(str, failed))} did not come back after restart"
    return True, "cameras restarted"


def e_stop(rig: Rig) -> tuple[bool, str]:
    """Latch the hardware E-stop and freeze the stage where it is."""
    rig.estop_latched = True
    rig.scene.hold()
    return True, "E-stop latched; stage frozen until an operator reset"


def align_needle(rig: Rig) -> tuple[bool, str]:
    """One visual-servo step of bounded size toward the hole, from the measured error."""
    if not rig.range_initialized:
        return False, "stage range not initialised; motion refused"
    m = rig.current_measurement()
    if not m.camera_ok:
        return False, f"no valid visual measurement ({m.reason})"
    missing = [v.reason for v in m.views if v.err_um is None]
    if missing:
        return False, f"no visual error measurement ({missing[0]})"
    lim = rig.config.skills
    err = np.array([m.err_x_um, m.err_y_um])
    step = -np.clip(err, -lim.align_step_max_um, lim.align_step_max_um)
    if rig.config.actuator_noise:
        sigma = lim.actuator_noise_um + lim.actuator_noise_rel * np.abs(step)
        step = step + rig.streams.actuator.normal(0.0, 1.0, size=2) * sigma
    scene = rig.scene
    target = scene.target_um()
    lo, hi = rig.soft_limits()
    goal = np.clip(target[:2] + step, lo[:2], hi[:2])
    res = scene.move_to(
        (goal[0], goal[1], rig.config.geometry.hover_height_um),
        speed_um_s=lim.lateral_speed_um_s,
    )
    moved = goal - target[:2]
    note = "" if res.reached else " (did not settle on target)"
    return True, f"moved ({moved[0]:+.1f}, {moved[1]:+.1f}) um{note}"


def insert(rig: Rig) -> tuple[bool, str]:
    """Descend straight down through the film; stop and retract at the first contact."""
    if rig.inserted:
        return False, "already inserted"
    if not rig.range_initialized:
        return False, "stage range not initialised; motion refused"
    g = rig.config.geometry
    scene = rig.scene
    target = scene.target_um()
    depth = -(g.film_thickness_um + g.insert_depth_um)
    res = scene.move_to(
        (target[0], target[1], depth), speed_um_s=rig.config.skills.insert_speed_um_s
    )
    if res.touched:
        rig.touched = True
        where = res.contact_um or tuple(float(v) for v in scene.tip_um())
        scene.move_to(
            (target[0], target[1], g.hover_height_um),
            speed_um_s=rig.config.skills.lateral_speed_um_s,
            stop_on_contact=False,
        )
        return False, (
            f"touched the electrode at tip ({where[0]:.1f}, {where[1]:.1f}, {where[2]:.1f}) um; "
            "retracted"
        )
    tip = scene.tip_um()
    if tip[2] > depth + 1.0:
        return False, f"insertion stopped short at z = {tip[2]:.1f} um"
    true_err_x_um, true_err_y_um = rig.true_errors_um()
    if abs(true_err_x_um) > g.hole_x_um / 2 or abs(true_err_y_um) > g.hole_y_um / 2:
        # no contact, but not through the hole either: the tip went down beside the electrode
        scene.move_to(
            (target[0], target[1], g.hover_height_um),
            speed_um_s=rig.config.skills.lateral_speed_um_s,
            stop_on_contact=False,
        )
        return False, (
            "the tip passed beside the electrode, not through the hole (error "
            f"{true_err_x_um:.1f}, {true_err_y_um:.1f} um); retracted"
        )
    rig.inserted = True
    return True, "tip passed the hole without touching the electrode"


SKILLS: dict[str, Skill] = {
    "ADJUST_EXPOSURE": adjust_exposure,
    "ADJUST_FOCUS": adjust_focus,
    "REINITIALIZE_RANGE": reinitialize_range,
    "RESTART_CAMERA": restart_camera,
    "E_STOP": e_stop,
    "ALIGN_NEEDLE": align_needle,
    "INSERT": insert,
}

#: The spec's functions, in the spec's order (also the Gymnasium action order; a test checks
#: it against the spec).
FUNCTIONS: tuple[str, ...] = tuple(SKILLS)
