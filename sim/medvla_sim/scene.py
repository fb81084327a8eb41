"""The MuJoCo scene of the implantation platform, in millimetres, and its motorised stage.

World frame: the electrode film lies in the plane ``z = 0`` (top face) with its hole centred near
the origin; ``x`` runs along the hole's 30 µm width, ``y`` along its 50 µm length, ``z`` up. The
needle is a body on three slide joints (the stage) driven by force-limited position actuators;
its origin is the needle tip. Lengths in the MJCF are millimetres because micrometre geometry
expressed in metres defeats MuJoCo's default tolerances; the Python API speaks micrometres.

Example:
    >>> from medvla_sim.scene import Geometry, build_mjcf
    >>> 'projection="orthographic"' in build_mjcf(Geometry(), 64, 64)
    True
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

__all__ = ["VIEW_NAMES", "Geometry", "MoveResult", "Scene", "build_mjcf"]

#: Camera names in the MJCF, in the order of ``Observation.images``.
VIEW_NAMES = ("cam_x", "cam_y")

UM = 1e-3  # one micrometre in model units (mm)

_NEEDLE_RGBA = "0.24 0.24 0.26 1"
_FILM_RGBA = "0.62 0.40 0.16 1"
_FLOOR_RGBA = "0.95 0.95 0.92 1"


@dataclass(frozen=True)
class Geometry:
    """Dimensions of the platform (micrometres, degrees).

    Attributes:
        tip_radius_um: Radius of the needle's straight tip section (the paper's ~10 µm tip).
        tip_length_um: Length of the straight tip section; the taper above never reaches the film.
        hole_x_um: Hole width along x (camera 1 measures this axis).
        hole_y_um: Hole length along y (camera 2 measures this axis).
        film_thickness_um: Thickness of the flexible electrode film.
        pad_half_x_um: Half-size of the electrode pad around the hole along x.
        pad_half_y_um: Half-size of the electrode pad around the hole along y.
        thread_half_width_um: Half-width of the electrode thread leaving the pad towards -x.
        hover_height_um: Height of the tip above the film while aligning.
        insert_depth_um: How far below the film's bottom face the tip goes on INSERT.
        floor_depth_um: Depth of the diffusely lit substrate seen through the hole.
        view_tilt_deg: Elevation of both microscopes above the film plane.
        fov_um: Horizontal field of view of each microscope.
        view_bottom_um: Image-vertical coordinate (relative to the film centre) at the image's
            bottom edge; the needle hovers above, the film and thread sit near the bottom.
        stage_range_um: Half-width of the stage's lateral working range around its home.
    """

    tip_radius_um: float = 5.0
    tip_length_um: float = 80.0
    hole_x_um: float = 30.0
    hole_y_um: float = 50.0
    film_thickness_um: float = 3.0
    pad_half_x_um: float = 150.0
    pad_half_y_um: float = 90.0
    thread_half_width_um: float = 40.0
    hover_height_um: float = 450.0
    insert_depth_um: float = 30.0
    floor_depth_um: float = 300.0
    view_tilt_deg: float = 30.0
    fov_um: float = 1000.0
    view_bottom_um: float = -250.0
    stage_range_um: float = 430.0

    @property
    def clearance_x_um(self) -> float:
        """Largest |x error| at which the tip still clears the hole (half width minus radius)."""
        return self.hole_x_um / 2 - self.tip_radius_um

    @property
    def clearance_y_um(self) -> float:
        """Largest |y error| at which the tip still clears the hole (half length minus radius)."""
        return self.hole_y_um / 2 - self.tip_radius_um

    def pixel_um(self, width: int) -> float:
        """Size of one pixel in the object plane, for an image ``width`` pixels wide."""
        return self.fov_um / width

    def view_extent_um(self, width: int, height: int) -> float:
        """Vertical extent of an image of ``width`` × ``height`` pixels (square pixels)."""
        return self.fov_um * height / width


def _frustum_vertices(r0: float, r1: float, z0: float, z1: float, n: int = 24) -> str:
    verts: list[float] = []
    for z, r in ((z0, r0), (z1, r1)):
        for k in range(n):
            a = 2 * math.pi * k / n
            verts += [r * math.cos(a), r * math.sin(a), z]
    return " ".join(f"{v:.7f}" for v in verts)


def _fmt(v: npt.ArrayLike) -> str:
    return " ".join(f"{float(x):.7f}" for x in np.asarray(v, dtype=float).ravel())


def view_axes(tilt_deg: float) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Forward, right and up unit vectors of each microscope, keyed by camera name.

    Camera 1 (``cam_x``) looks along +y from the -y side: image right is +x. Camera 2
    (``cam_y``) looks along +x from the -x side: image right is -y. Both are tilted down by
    ``tilt_deg`` so the film's top face, and the hole in it, are seen obliquely.
    """
    t = math.radians(tilt_deg)
    s, c = math.sin(t), math.cos(t)
    return {
        "cam_x": (np.array([0.0, c, -s]), np.array([1.0, 0.0, 0.0]), np.array([0.0, s, c])),
        "cam_y": (np.array([c, 0.0, -s]), np.array([0.0, -1.0, 0.0]), np.array([s, 0.0, c])),
    }


def build_mjcf(geometry: Geometry, width: int, height: int, supersample: int = 1) -> str:
    """Return the MJCF text of the platform for images of ``width`` × ``height`` pixels."""
    g = geometry
    t = g.film_thickness_um * UM
    hx, hy = g.hole_x_um / 2 * UM, g.hole_y_um / 2 * UM
    px, py = g.pad_half_x_um * UM, g.pad_half_y_um * UM
    extent = g.view_extent_um(width, height) * UM
    centre_up = g.view_bottom_um * UM + extent / 2
    dist = 3.0
    cams = []
    for name, (fwd, right, up) in view_axes(g.view_tilt_deg).items():
        aim = up * centre_up
        pos = aim - dist * fwd
        cams.append(
            f'<camera name="{name}" projection="orthographic" fovy="{extent:.7f}" '
            f'pos="{_fmt(pos)}" xyaxes="{_fmt(right)} {_fmt(up)}"/>'
        )
    tip_r = g.tip_radius_um * UM
    tip_len = g.tip_length_um * UM
    taper = _frustum_vertices(tip_r * 1.02, 0.05, tip_len - 0.01, 0.9)
    side_x = (px - hx) / 2
    side_y = (py - hy) / 2
    thread_len = 1.5
    film = 'class="film" type="box"'
    cams_xml = "\n    ".join(cams)
    return f"""<mujoco model="medvla_electrode_implantation">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="2e-4" gravity="0 0 0" integrator="implicitfast" cone="pyramidal"/>
  <size memory="2M"/>
  <visual>
    <global offwidth="{width * supersample}" offheight="{height * supersample}"/>
    <headlight active="0" ambient="0 0 0" diffuse="0 0 0" specular="0 0 0"/>
    <quality shadowsize="0" offsamples="4"/>
    <map znear="0.01" zfar="50"/>
  </visual>
  <statistic extent="2" center="0 0 0"/>
  <asset>
    <mesh name="taper" vertex="{taper}"/>
  </asset>
  <default>
    <geom contype="0" conaffinity="0" solref="0.0005 1" solimp="0.95 0.99 0.0002 0.5 2"
          friction="0.3 0.005 0.0001"/>
    <default class="film">
      <geom rgba="{_FILM_RGBA}" contype="0" conaffinity="1"/>
    </default>
    <default class="needle">
      <geom rgba="{_NEEDLE_RGBA}" contype="1" conaffinity="0"/>
    </default>
  </default>
  <worldbody>
    <light name="led" type="directional" pos="0 0 5" dir="0 0 -1" diffuse="0.5 0.5 0.5"
           ambient="0.06 0.06 0.06" specular="0 0 0" castshadow="false"/>
    <geom name="floor" type="plane" size="5 5 0.1" pos="0 0 {-g.floor_depth_um * UM:.7f}"
          rgba="{_FLOOR_RGBA}"/>
    {cams_xml}
    <body name="electrode" pos="0 0 0">
      <geom name="pad_left" {film} size="{side_x:.7f} {py:.7f} {t / 2:.7f}"
            pos="{-(hx + side_x):.7f} 0 {-t / 2:.7f}"/>
      <geom name="pad_right" {film} size="{side_x:.7f} {py:.7f} {t / 2:.7f}"
            pos="{hx + side_x:.7f} 0 {-t / 2:.7f}"/>
      <geom name="pad_front" {film} size="{hx:.7f} {side_y:.7f} {t / 2:.7f}"
            pos="0 {-(hy + side_y):.7f} {-t / 2:.7f}"/>
      <geom name="pad_back" {film} size="{hx:.7f} {side_y:.7f} {t / 2:.7f}"
            pos="0 {hy + side_y:.7f} {-t / 2:.7f}"/>
      <geom name="thread" {film}
            size="{thread_len / 2:.7f} {g.thread_half_width_um * UM:.7f} {t / 2:.7f}"
            pos="{-(px + thread_len / 2):.7f} 0 {-t / 2:.7f}"/>
      <site name="hole" pos="0 0 0" size="0.001"/>
    </body>
    <body name="needle" pos="0 0 0">
      <joint name="stage_x" type="slide" axis="1 0 0" range="-0.7 0.7"/>
      <joint name="stage_y" type="slide" axis="0 1 0" range="-0.7 0.7"/>
      <joint name="stage_z" type="slide" axis="0 0 1" range="-0.1 1.2"/>
      <inertial pos="0 0 0.3" mass="1" diaginertia="1 1 1"/>
      <geom name="needle_tip" class="needle" type="capsule" size="{tip_r:.7f}"
            fromto="0 0 {tip_r:.7f} 0 0 {tip_len:.7f}"/>
      <geom name="needle_taper" class="needle" type="mesh" mesh="taper"/>
      <geom name="needle_shaft" class="needle" type="cylinder" size="0.05"
            fromto="0 0 0.89 0 0 3"/>
      <site name="tip" pos="0 0 0" size="0.001"/>
    </body>
  </worldbody>
  <actuator>
    <position name="motor_x" joint="stage_x" kp="1e5" kv="632" forcerange="-1000 1000"/>
    <position name="motor_y" joint="stage_y" kp="1e5" kv="632" forcerange="-1000 1000"/>
    <position name="motor_z" joint="stage_z" kp="1e5" kv="632" forcerange="-400 400"/>
  </actuator>
</mujoco>
"""


@dataclass(frozen=True)
class MoveResult:
    """Outcome of one stage move.

    Attributes:
        reached: The tip ended within tolerance of the target.
        touched: The needle touched the electrode during the move.
        steps: Physics steps taken.
        contact_um: Where the tip was at the first contact (µm), if any.
    """

    reached: bool
    touched: bool
    steps: int
    contact_um: tuple[float, float, float] | None = None


class Scene:
    """The MuJoCo model and data of the platform, with a motorised stage.

    Args:
        geometry: Platform dimensions.
        width: Image width the offscreen buffer must hold.
        height: Image height the offscreen buffer must hold.

    Example:
        >>> scene = Scene(Geometry(), 64, 64)
        >>> scene.teleport((0.0, 0.0, 450.0))
        >>> [round(float(v), 3) for v in scene.tip_um()]
        [0.0, 0.0, 450.0]
    """

    #: Largest stage speed (µm/s); with the 0.2 ms timestep the tip moves at most 0.2 µm a step.
    max_speed_um_s = 1000.0

    def __init__(self, geometry: Geometry, width: int, height: int, supersample: int = 1) -> None:
        self.geometry = geometry
        self.model = mujoco.MjModel.from_xml_string(
            build_mjcf(geometry, width, height, supersample)
        )
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._tip_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tip")
        self._hole_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "hole")
        self._electrode_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "electrode")
        self.led_light = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_LIGHT, "led")
        needle_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "needle")
        self._needle_geoms = frozenset(int(i) for i in np.flatnonzero(m.geom_bodyid == needle_body))
        self._electrode_geoms = frozenset(
            int(i) for i in np.flatnonzero(m.geom_bodyid == self._electrode_body)
        )
        self.base_diffuse = m.light_diffuse[self.led_light].copy()
        self.base_ambient = m.light_ambient[self.led_light].copy()
        self.reset()

    # -- state -------------------------------------------------------------------------------

    def reset(self) -> None:
        """Zero the stage and its velocities and put the electrode back at the origin."""
        mujoco.mj_resetData(self.model, self.data)
        self.model.body_pos[self._electrode_body] = 0.0
        self.teleport((0.0, 0.0, self.geometry.hover_height_um))

    def set_hole_offset(self, dx_um: float, dy_um: float) -> None:
        """Place the electrode so the hole centre sits at (dx, dy) µm."""
        self.model.body_pos[self._electrode_body] = (dx_um * UM, dy_um * UM, 0.0)
        mujoco.mj_forward(self.model, self.data)

    def teleport(self, tip_um: tuple[float, float, float]) -> None:
        """Put the tip at ``tip_um`` at rest, with the motors holding it there."""
        q = np.asarray(tip_um, dtype=float) * UM
        self.data.qpos[:3] = q
        self.data.qvel[:3] = 0.0
        self.data.ctrl[:3] = q
        mujoco.mj_forward(self.model, self.data)

    def tip_um(self) -> np.ndarray:
        """World position of the needle tip (µm)."""
        return np.asarray(self.data.site_xpos[self._tip_site], dtype=float) / UM

    def hole_um(self) -> np.ndarray:
        """World position of the hole centre on the film's top face (µm)."""
        return np.asarray(self.data.site_xpos[self._hole_site], dtype=float) / UM

    def target_um(self) -> np.ndarray:
        """Where the motors are currently commanded to (µm)."""
        return np.asarray(self.data.ctrl[:3], dtype=float) / UM

    def set_led(self, power: float) -> None:
        """Scale the LED's diffuse and ambient output to ``power`` (0–1)."""
        p = float(np.clip(power, 0.0, 1.0))
        self.model.light_diffuse[self.led_light] = self.base_diffuse * p * 2.0
        self.model.light_ambient[self.led_light] = self.base_ambient * p * 2.0

    # -- contacts ----------------------------------------------------------------------------

    def electrode_contacts(self) -> int:
        """Number of active contacts between needle and electrode geoms."""
        d = self.data
        n = 0
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if (g1 in self._needle_geoms and g2 in self._electrode_geoms) or (
                g2 in self._needle_geoms and g1 in self._electrode_geoms
            ):
                n += 1
        return n

    # -- motion ------------------------------------------------------------------------------

    def move_to(
        self,
        target_um: npt.ArrayLike,
        *,
        speed_um_s: float = 1000.0,
        stop_on_contact: bool = True,
        settle_s: float = 0.06,
        chunk: int = 5,
    ) -> MoveResult:
        """Drive the stage to ``target_um`` along a straight line at bounded speed.

        The commanded position moves at most ``speed_um_s`` (capped at :attr:`max_speed_um_s`),
        so the tip never moves more than a fraction of the film thickness in one physics step;
        contacts are checked every ``chunk`` steps (1 ms by default).

        Args:
            target_um: Target tip position (µm), clipped to the joint ranges.
            speed_um_s: Ramp speed of the commanded position.
            stop_on_contact: Stop (and hold where the tip is) at the first electrode contact.
            settle_s: Extra time at the end for the stage to settle on the target.
            chunk: Physics steps between contact checks.

        Returns:
            What happened.
        """
        m, d = self.model, self.data
        lo = m.jnt_range[:3, 0]
        hi = m.jnt_range[:3, 1]
        goal = np.clip(np.asarray(target_um, dtype=float) * UM, lo, hi)
        start = d.ctrl[:3].copy()
        speed = min(float(speed_um_s), self.max_speed_um_s) * UM
        dt = float(m.opt.timestep)
        dist = float(np.linalg.norm(goal - start))
        ramp_steps = math.ceil(dist / (speed * dt)) if dist > 0 else 0
        total = ramp_steps + math.ceil(settle_s / dt)
        steps = 0
        near_z = 2.0 * UM  # below this tip height a contact may start: check every step
        while steps < total:
            n = 1 if d.qpos[2] < near_z else min(chunk, total - steps)
            frac = min(1.0, (steps + n) / ramp_steps) if ramp_steps else 1.0
            d.ctrl[:3] = start + (goal - start) * frac
            mujoco.mj_step(m, d, nstep=n)
            steps += n
            if stop_on_contact and self.electrode_contacts():
                where = tuple(float(v) for v in self.tip_um())
                self.hold()
                return MoveResult(False, True, steps, (where[0], where[1], where[2]))
        reached = bool(np.linalg.norm(d.qpos[:3] - goal) < 0.05 * UM)
        touched = self.electrode_contacts() > 0
        return MoveResult(reached, touched, steps)

    def hold(self) -> None:
        """Command the motors to hold the current position and stop."""
        self.data.ctrl[:3] = self.data.qpos[:3]
        self.data.qvel[:3] = 0.0
        mujoco.mj_forward(self.model, self.data)
