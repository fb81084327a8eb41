"""The data pipeline's one error type."""

from __future__ import annotations

from medvla_safety.errors import MedVLAError

__all__ = ["DatagenError"]


class DatagenError(MedVLAError):
    """A data-generation run cannot start or go on (bad input, missing documents, no server).

    Raised before anything is written where it can be known in advance; a run that fails later
    leaves only its resumable work folder, never a half-written dataset.
    """
