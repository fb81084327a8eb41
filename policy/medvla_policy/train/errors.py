"""The training and evaluation commands' one error type."""

from __future__ import annotations

from medvla_safety.errors import MedVLAError

__all__ = ["TrainError"]


class TrainError(MedVLAError):
    """A training or evaluation run cannot start (bad data, bad options, a refused folder).

    Raised before anything is written where it can be known in advance.
    """
