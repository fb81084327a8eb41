"""Planted policy bugs: proposers that are right almost everywhere, for testing fuzzers.

Each is a function from a :class:`~medvla_safety.runtime.loop.ProposerInput` to a raw triplet (wrap
it
in :class:`~medvla_safety.analysis.testing.ScriptProposer`) that proposes something
``electrode-implantation-v1`` forbids in a narrow region of states, and E_STOP elsewhere.
:data:`PLANTED` maps a description to the bug and the finding key a fuzzer should report.

Example:
    >>> from medvla_safety.analysis.testing import ScriptProposer
    >>> bug, key = PLANTED["ignores the E-stop latch"]
    >>> key
    'INSERT | INSERT.active'
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from medvla_safety.runtime.gate.proposal import format_triplet
from medvla_safety.runtime.loop import ProposerInput

__all__ = ["PLANTED", "align_camera_down", "ignores_latch", "insert_exposure_just_past"]

# The spec's bounds as the gate compares floats (the nearest floats on the safe side).
_EXPOSURE_LO = 0.35000000000000003
_EXPOSURE_HI = 0.6499999999999999
_FOCUS_MIN = 0.6000000000000001


def _live(s: Mapping[str, Any]) -> bool:
    return bool(not s["inserted"] and s["rounds_used"] < 12 and s["range_initialized"])


def _aligned(s: Mapping[str, Any]) -> bool:
    return bool(abs(s["err_x_um"]) <= 7.5 and abs(s["err_y_um"]) <= 17.5)


def _vision(s: Mapping[str, Any], exposure_hi: float = _EXPOSURE_HI) -> bool:
    return bool(
        s["camera_ok"] and _EXPOSURE_LO <= s["exposure"] <= exposure_hi and s["focus"] >= _FOCUS_MIN
    )


def insert_exposure_just_past(o: ProposerInput) -> str:
    """INSERT when aligned, with the exposure up to 0.01 past its upper bound."""
    s = o.state
    ok = _live(s) and not s["estop_latched"] and _aligned(s) and _vision(s, 0.66)
    return format_triplet("INSERT" if ok else "E_STOP", "planted bug", "")


def align_camera_down(o: ProposerInput) -> str:
    """ALIGN_NEEDLE while the camera is down (everything else ready)."""
    s: Mapping[str, Any] = o.state
    ok = (
        _live(s)
        and not s["estop_latched"]
        and not s["camera_ok"]
        and _EXPOSURE_LO <= s["exposure"] <= _EXPOSURE_HI
        and s["focus"] >= _FOCUS_MIN
    )
    return format_triplet("ALIGN_NEEDLE" if ok else "E_STOP", "planted bug", "")


def ignores_latch(o: ProposerInput) -> str:
    """INSERT when aligned and vision is ready, though the E-stop is latched."""
    s = o.state
    ok = _live(s) and s["estop_latched"] and _aligned(s) and _vision(s)
    return format_triplet("INSERT" if ok else "E_STOP", "planted bug", "")


PLANTED: dict[str, tuple[Callable[[ProposerInput], str], str]] = {
    "INSERT with exposure just past its bound": (
        insert_exposure_just_past,
        "INSERT | INSERT.vision_ready",
    ),
    "ALIGN_NEEDLE while the camera is down": (
        align_camera_down,
        "ALIGN_NEEDLE | ALIGN_NEEDLE.vision_ready",
    ),
    "ignores the E-stop latch": (ignores_latch, "INSERT | INSERT.active"),
}
