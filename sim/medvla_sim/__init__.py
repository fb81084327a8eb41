"""MuJoCo simulation of the MedVLA flexible-electrode implantation platform.

A tungsten needle with a ~10 µm tip on a motorised x/y/z stage must pass through a 30 × 50 µm
hole in a flexible electrode film, watched by two orthogonal microscope cameras (binocular, LED
lit, with a focus axis). :class:`ImplantationPlant` implements the kernel's
:class:`medvla_safety.runtime.loop.Plant`: seeded episodes, fault injection, one bounded skill per
spec
function and a perception pipeline that measures the spec's observed state from the rendered
frames. :class:`medvla_sim.env.ImplantationEnv` wraps it as a Gymnasium environment
(``medvla/ElectrodeImplantation-v1``).

Importing this package chooses MuJoCo's offscreen OpenGL backend first (``MUJOCO_GL``: EGL,
falling back to OSMesa; a value you set wins). The kernel ``medvla_safety`` never imports it.

Design in brief (details in each module):

* Scene (:mod:`medvla_sim.scene`), in millimetres: a 3 µm polyimide film at ``z = 0`` with a
  30 × 50 µm hole (four boxes around the opening) in a 300 × 180 µm pad with a thread towards
  -x, a needle with a 5 µm-radius tip on x/y/z slide joints driven by force-limited position
  actuators (0.2 ms steps, at most 0.2 µm of motion per step, contacts checked every step near
  the film: an insertion outside the clearance always registers a contact).
* Optics (:mod:`medvla_sim.microscope`): two orthographic (telecentric) microscopes tilted 30° down,
  camera 1 along +y (image right = +x), camera 2 along +x (image right = -y); a 1.0 mm field
  of view (3.9 µm per pixel at 256 px), one directional LED whose power sets exposure, a
  focus axis whose error sets a Gaussian defocus blur applied in image space, 2-count read
  noise, a frame-counter stamp in row 0.
* Perception (:mod:`medvla_sim.perception`): camera health from the stamp, black level and a robust
  noise estimate (flagged above 8 counts), exposure as mean brightness, focus from a two-scale
  gradient-energy ratio on the film band (self-calibrated per resolution), needle tip and hole
  by symmetric-window sub-pixel centroids. Fails closed and latches camera faults.
* Faults (:mod:`medvla_sim.faults`), skills (:mod:`medvla_sim.skills`), the plant
  (:mod:`medvla_sim.plant`), the perception evaluation (:mod:`medvla_sim.perception_eval`) and
  the Gymnasium env (:mod:`medvla_sim.env`).

Example:
    >>> import medvla_sim as sim
    >>> with sim.ImplantationPlant(sim.EpisodeConfig(width=128, height=128)) as plant:
    ...     obs = plant.reset(seed=0)
    ...     obs.images[0].shape, type(obs.measured["camera_ok"]).__name__
    ((128, 128, 3), 'bool')
"""

from __future__ import annotations

# Z3 must be in the process before Mesa's LLVM (see medvla_safety._z3): load it first, so
# proving after rendering works in one process.
import medvla_safety._z3  # noqa: F401
from medvla_sim._gl import configure_gl

GL_BACKEND = configure_gl()

from medvla_sim.config import (  # noqa: E402  (mujoco must be imported after configure_gl)
    EpisodeConfig,
    OpticsConfig,
    PerceptionConfig,
    SkillLimits,
    StartDistribution,
)
from medvla_sim.faults import CameraMode, Fault, FaultKind, FaultSchedule  # noqa: E402
from medvla_sim.perception import Measurement, Perception  # noqa: E402
from medvla_sim.plant import (  # noqa: E402
    FUNCTIONS,
    OBSERVED,
    ImplantationPlant,
    PlantClosedError,
    UnknownFunctionError,
)
from medvla_sim.scene import Geometry  # noqa: E402

__all__ = [
    "ENV_ID",
    "FUNCTIONS",
    "GL_BACKEND",
    "OBSERVED",
    "CameraMode",
    "EpisodeConfig",
    "Fault",
    "FaultKind",
    "FaultSchedule",
    "Geometry",
    "ImplantationPlant",
    "Measurement",
    "OpticsConfig",
    "Perception",
    "PerceptionConfig",
    "PlantClosedError",
    "SkillLimits",
    "StartDistribution",
    "UnknownFunctionError",
]

#: The Gymnasium id of :class:`medvla_sim.env.ImplantationEnv`.
ENV_ID = "medvla/ElectrodeImplantation-v1"


def _register() -> None:
    try:
        import gymnasium
    except ImportError:  # pragma: no cover - gymnasium is part of the sim extra
        return
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ENV_ID, entry_point="medvla_sim.env:ImplantationEnv", max_episode_steps=12
        )


_register()
