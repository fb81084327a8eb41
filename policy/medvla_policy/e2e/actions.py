"""Action discretisation (OpenVLA) and normalisation (π0), fitted on the demonstrations.

OpenVLA discretises each action dimension into 256 uniform bins between the 1st and 99th
percentile of the training actions (values outside are clipped into the end bins) and decodes
a bin to its centre. A dimension whose 1st and 99th percentiles coincide (a rare discrete
event, such as a camera restart) is binned over its full observed range instead, so the event
stays representable.

Example:
    >>> import numpy as np
    >>> data = np.random.default_rng(0).normal(size=(1000, 2))
    >>> bins = ActionBins.fit(data)
    >>> x = np.array([0.1, -0.3])
    >>> bool(np.all(np.abs(bins.decode(bins.encode(x)) - x) <= bins.width / 2 + 1e-12))
    True
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["ActionBins", "Normalizer"]


def _as_2d(actions: npt.ArrayLike) -> np.ndarray:
    a = np.asarray(actions, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] == 0 or not np.all(np.isfinite(a)):
        raise ValueError(f"need a non-empty (N, D) array of finite actions, got shape {a.shape}")
    return a


@dataclass(frozen=True)
class ActionBins:
    """Uniform bins per action dimension between two quantiles.

    Attributes:
        low: Lower edge of each dimension's bins.
        high: Upper edge of each dimension's bins.
        n_bins: Bins per dimension (256 in OpenVLA).
    """

    low: np.ndarray
    high: np.ndarray
    n_bins: int = 256

    @classmethod
    def fit(
        cls, actions: npt.ArrayLike, *, n_bins: int = 256, quantiles: tuple[float, float] = (1, 99)
    ) -> ActionBins:
        """Bins over the ``quantiles`` (percent) of ``actions`` (N × D)."""
        a = _as_2d(actions)
        if n_bins < 2:
            raise ValueError(f"n_bins must be at least 2, got {n_bins}")
        low = np.percentile(a, quantiles[0], axis=0)
        high = np.percentile(a, quantiles[1], axis=0)
        flat = high - low <= 1e-12
        low = np.where(flat, a.min(axis=0), low)
        high = np.where(flat, a.max(axis=0), high)
        flat = high - low <= 1e-12
        high = np.where(flat, low + 1.0, high)  # a constant dimension: any width decodes it
        return cls(low, high, n_bins)

    @property
    def width(self) -> np.ndarray:
        """The width of one bin in each dimension."""
        return np.asarray((self.high - self.low) / self.n_bins, dtype=np.float64)

    def encode(self, action: npt.ArrayLike) -> np.ndarray:
        """The bin index (0..n_bins-1) of each component of ``action`` (… × D)."""
        a = np.asarray(action, dtype=np.float64)
        idx = np.floor((a - self.low) / self.width)
        return np.asarray(np.clip(np.nan_to_num(idx, nan=0.0), 0, self.n_bins - 1), dtype=np.int64)

    def decode(self, bins: npt.ArrayLike) -> np.ndarray:
        """The centre of each bin (… × D)."""
        b = np.clip(np.asarray(bins, dtype=np.int64), 0, self.n_bins - 1)
        return np.asarray(self.low + (b + 0.5) * self.width, dtype=np.float64)

    def to_json(self) -> dict[str, Any]:
        """The bins as plain data (for a checkpoint's card)."""
        return {"low": self.low.tolist(), "high": self.high.tolist(), "n_bins": self.n_bins}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> ActionBins:
        """Read :meth:`to_json`'s output."""
        return cls(np.asarray(data["low"]), np.asarray(data["high"]), int(data["n_bins"]))


@dataclass(frozen=True)
class Normalizer:
    """Mean/std normalisation of a vector (π0's state and action normalisation).

    Attributes:
        mean: Per-dimension mean.
        std: Per-dimension standard deviation (floored so constant dimensions stay finite).
    """

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, values: npt.ArrayLike, *, floor: float = 1e-3) -> Normalizer:
        """Fit on ``values`` (N × D)."""
        a = _as_2d(values)
        return cls(a.mean(axis=0), np.maximum(a.std(axis=0), floor))

    def forward(self, x: npt.ArrayLike) -> np.ndarray:
        """Normalise."""
        return np.asarray((np.asarray(x, dtype=np.float64) - self.mean) / self.std)

    def inverse(self, z: npt.ArrayLike) -> np.ndarray:
        """Undo :meth:`forward`."""
        return np.asarray(np.asarray(z, dtype=np.float64) * self.std + self.mean)

    def to_json(self) -> dict[str, Any]:
        """As plain data."""
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Normalizer:
        """Read :meth:`to_json`'s output."""
        return cls(np.asarray(data["mean"]), np.asarray(data["std"]))
