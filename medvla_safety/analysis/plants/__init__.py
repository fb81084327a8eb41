"""Plants the kernel ships: :class:`SpecPlant`, a plant built from any spec's own rules.

``--plant spec`` on the command line. It needs no simulator: the state moves by the spec's
function effects and environment rules, and the measured variables follow the hidden ones
within the spec's perception bounds, so any spec can be fuzzed and simulated before anyone
writes a plant for it.
"""

from medvla_safety.analysis.plants.spec_plant import SpecPlant, SpecPlantError, SpecPlantFactory

__all__ = ["SpecPlant", "SpecPlantError", "SpecPlantFactory"]
