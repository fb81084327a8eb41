"""The MJCF scene: units, contacts at micrometre scale, bounded stage motion."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import medvla_sim as sim
from medvla_sim.scene import UM, Geometry, Scene, build_mjcf


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene(Geometry(), 64, 64)


def test_mjcf_is_in_millimetres_and_shadow_free() -> None:
    xml = build_mjcf(Geometry(), 64, 64)
    m = mujoco.MjModel.from_xml_string(xml)
    tip = m.geom("needle_tip")
    assert tip.size[0] == pytest.approx(0.005)  # 5 um tip radius in mm
    assert m.light_castshadow.sum() == 0
    assert m.ncam == 2
    assert all(m.cam_projection == mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC)


def test_geometry_clearances_match_the_hole() -> None:
    g = Geometry()
    assert g.clearance_x_um == pytest.approx(10.0)
    assert g.clearance_y_um == pytest.approx(20.0)


@pytest.mark.parametrize(
    ("ex", "ey", "touch"),
    [
        (0.0, 0.0, False),
        (9.9, 0.0, False),
        (-9.9, 19.9, False),
        (0.0, -19.9, False),
        (10.1, 0.0, True),
        (-10.1, 0.0, True),
        (0.0, 20.1, True),
        (12.0, 0.0, True),
        (40.0, -60.0, True),
    ],
)
def test_descent_touches_exactly_outside_the_clearance(
    scene: Scene, ex: float, ey: float, touch: bool
) -> None:
    scene.reset()
    scene.teleport((ex, ey, 450.0))
    res = scene.move_to((ex, ey, -33.0), speed_um_s=500.0)
    assert res.touched is touch
    if touch:
        assert res.contact_um is not None
        assert res.contact_um[2] > -(scene.geometry.film_thickness_um + 6.0)
    else:
        assert scene.tip_um()[2] == pytest.approx(-33.0, abs=0.1)


def test_tip_cannot_pass_through_the_film(scene: Scene) -> None:
    # Pushing on with full motor force after the contact does not tunnel through the film.
    scene.reset()
    scene.teleport((40.0, 30.0, 20.0))
    res = scene.move_to((40.0, 30.0, -60.0), speed_um_s=1000.0, stop_on_contact=False, settle_s=0.3)
    assert res.touched
    assert scene.tip_um()[2] > -1.0  # resting on the top face, within a micrometre
    assert scene.electrode_contacts() > 0


def test_stage_moves_at_most_a_fraction_of_a_micrometre_per_step(scene: Scene) -> None:
    scene.reset()
    scene.teleport((0.0, 0.0, 450.0))
    m, d = scene.model, scene.data
    d.ctrl[:3] = np.array([0.2, -0.2, 0.45])  # a 280 um jump of the command
    worst = 0.0
    # move_to ramps the command; check its per-step displacement directly
    scene.teleport((0.0, 0.0, 450.0))
    start = d.qpos[:3].copy()
    goal = np.array([200.0, -200.0, 450.0]) * UM
    for i in range(1, 2001):
        d.ctrl[:3] = start + (goal - start) * min(1.0, i / 1415)
        before = d.qpos[:3].copy()
        mujoco.mj_step(m, d)
        worst = max(worst, float(np.abs(d.qpos[:3] - before).max()) / UM)
    assert worst <= 0.25
    assert np.allclose(d.qpos[:3] / UM, [200.0, -200.0, 450.0], atol=0.5)


def test_lateral_move_reaches_the_target(scene: Scene) -> None:
    scene.reset()
    scene.teleport((0.0, 0.0, 450.0))
    res = scene.move_to((100.0, -80.0, 450.0))
    assert res.reached and not res.touched
    assert np.allclose(scene.tip_um(), [100.0, -80.0, 450.0], atol=0.05)


def test_hole_offset_moves_the_hole(scene: Scene) -> None:
    scene.set_hole_offset(12.0, -7.0)
    assert np.allclose(scene.hole_um()[:2], [12.0, -7.0])
    scene.reset()
    assert np.allclose(scene.hole_um()[:2], [0.0, 0.0])


def test_plant_exports_the_scene_geometry() -> None:
    assert sim.Geometry is Geometry
