"""Camera frames for models: checked ``H×W×3`` uint8 arrays to PIL images and data URLs.

numpy and Pillow are imported when a function is called, never at import time.

Example:
    >>> import numpy as np
    >>> frame = np.zeros((4, 6, 3), dtype=np.uint8)
    >>> to_pil(frame).size
    (6, 4)
    >>> to_data_url(frame).startswith("data:image/png;base64,")
    True
"""

from __future__ import annotations

import base64
import io
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from medvla_safety.errors import MissingDependencyError

if TYPE_CHECKING:
    from PIL.Image import Image

__all__ = ["FrameError", "check_frame", "to_data_url", "to_pil", "to_pil_all"]


class FrameError(ValueError):
    """A camera frame is not an ``H×W×3`` uint8 array (the proposer answers with an error)."""


def check_frame(frame: Any, index: int = 0) -> Any:
    """Return ``frame`` as a C-contiguous ``H×W×3`` uint8 numpy array, or raise FrameError.

    Example:
        >>> import numpy as np
        >>> check_frame(np.zeros((2, 2), dtype=np.uint8))
        Traceback (most recent call last):
        ...
        medvla_policy.model.images.FrameError: frame 0 has shape (2, 2); expected H×W×3
    """
    try:
        import numpy as np
    except ImportError as exc:  # pragma: no cover - numpy ships with every extra
        raise MissingDependencyError("camera frames", "vlm", "numpy") from exc
    arr = np.asarray(frame)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise FrameError(f"frame {index} has shape {arr.shape}; expected H×W×3")
    if arr.dtype != np.uint8:
        raise FrameError(f"frame {index} has dtype {arr.dtype}; expected uint8")
    if arr.shape[0] < 1 or arr.shape[1] < 1:
        raise FrameError(f"frame {index} is empty ({arr.shape})")
    return np.ascontiguousarray(arr)


def to_pil(frame: Any, index: int = 0) -> Image:
    """One checked frame as an RGB PIL image."""
    try:
        from PIL import Image as PILImage
    except ImportError as exc:
        raise MissingDependencyError("camera frames", "vlm", "PIL") from exc
    return PILImage.fromarray(check_frame(frame, index))


def to_pil_all(frames: Sequence[Any]) -> list[Image]:
    """Every frame as an RGB PIL image, in order."""
    return [to_pil(f, i) for i, f in enumerate(frames)]


def to_data_url(frame: Any, index: int = 0) -> str:
    """One checked frame as a ``data:image/png;base64,…`` URL (lossless)."""
    buf = io.BytesIO()
    to_pil(frame, index).save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")
