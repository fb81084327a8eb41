"""The sim plant with its ROI readout on: what a model trained with ``datagen --roi`` needs.

A model trained on the region of interest (issue 25) is shown, after the two camera views,
each camera's second-magnification readout; its proposer refuses an observation without them.
:class:`RoiSimPlantFactory` is the sim plant factory (``--plant sim``) whose plants deliver
that readout (``ImplantationPlant.enable_roi`` with :class:`~medvla_policy.roi_layout.RoiLayout`'s
sensor window), registered as the plant kind ``sim-roi``:

    medvla-safety simulate --spec electrode-implantation-v1 --plant sim-roi --policy vlm
        --option model_path=models/q25-1m-roi

It lives on the policy side because the window is the ROI layout's (the simulator does not
depend on the policy package).

Example:
    >>> factory = RoiSimPlantFactory(width=64, height=64)  # doctest: +SKIP
    >>> with factory() as plant:  # doctest: +SKIP
    ...     len(plant.reset(seed=0).images)
    4
"""

from __future__ import annotations

from medvla_policy.roi_layout import ROI_SENSOR_SIZE, RoiLayout
from medvla_sim.config import EpisodeConfig
from medvla_sim.fuzzing import SimPlantFactory
from medvla_sim.plant import ImplantationPlant

__all__ = ["RoiSimPlantFactory"]


class RoiSimPlantFactory(SimPlantFactory):
    """:class:`~medvla_sim.fuzzing.SimPlantFactory` whose plants add the ROI readout.

    Every observation carries four images: the two views, then camera 1's and camera 2's
    readout window (faults applied, its cost in ``timings["roi_render"]``), in trials and in
    the renderer of fuzzed states alike. The options are the sim plant's.
    """

    kind = "sim-roi"

    def build(self, config: EpisodeConfig) -> ImplantationPlant:
        """A sim plant for ``config`` with its ROI readout on."""
        plant = ImplantationPlant(config)
        width, height = ROI_SENSOR_SIZE
        plant.enable_roi(width, RoiLayout().readout_window(width, height))
        return plant
