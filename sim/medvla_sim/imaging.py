"""Image-space operations of the microscope model: defocus blur, sensor noise, frame stamps.

Everything here is plain numpy (no scipy or OpenCV) and deterministic given its inputs and the
``numpy.random.Generator`` passed in.

Example:
    >>> import numpy as np
    >>> img = np.zeros((8, 40, 3), np.uint8)
    >>> write_stamp(img, 41)
    >>> read_stamp(img)
    41
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

__all__ = [
    "STAMP_ROWS",
    "STAMP_WIDTH",
    "gaussian_blur",
    "gaussian_kernel",
    "luminance",
    "noise_sigma",
    "read_stamp",
    "write_stamp",
]

FloatImage = npt.NDArray[np.float32]

#: The frame counter is stamped into the first pixels of row 0 (like a camera's embedded
#: frame information): a 4-pixel sync pattern and 24 counter bits, one pixel per bit.
STAMP_WIDTH = 28
#: Rows at the top of a frame that perception must ignore.
STAMP_ROWS = 1
_SYNC = (255, 0, 255, 0)
_BITS = 24


def gaussian_kernel(sigma_px: float) -> npt.NDArray[np.float32]:
    """A normalised 1-D Gaussian kernel of standard deviation ``sigma_px`` (radius 3σ)."""
    if sigma_px <= 0:
        return np.ones(1, dtype=np.float32)
    radius = max(1, math.ceil(3.0 * sigma_px))
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma_px) ** 2)
    out: npt.NDArray[np.float32] = (k / k.sum()).astype(np.float32)
    return out


def _convolve_axis(img: FloatImage, kernel: npt.NDArray[np.float32], axis: int) -> FloatImage:
    r = (len(kernel) - 1) // 2
    if r == 0:
        return img
    pad = [(0, 0)] * img.ndim
    pad[axis] = (r, r)
    padded = np.pad(img, pad, mode="edge")
    n = img.shape[axis]

    def shifted(i: int) -> FloatImage:
        sl = [slice(None)] * img.ndim
        sl[axis] = slice(i, i + n)
        view: FloatImage = padded[tuple(sl)]
        return view

    out: FloatImage = shifted(r) * kernel[r]
    tmp = np.empty_like(out)
    for i in range(r):  # the kernel is symmetric: pair the taps
        np.add(shifted(i), shifted(2 * r - i), out=tmp)
        tmp *= kernel[i]
        out += tmp
    return out


def gaussian_blur(img: FloatImage, sigma_px: float) -> FloatImage:
    """Blur the first two axes of ``img`` with a separable Gaussian (edge-replicated borders).

    Args:
        img: A float32 image, ``H×W`` or ``H×W×C``.
        sigma_px: Standard deviation in pixels; ``<= 0.05`` returns ``img`` unchanged.

    Returns:
        The blurred image (a new array unless unchanged).
    """
    if sigma_px <= 0.05:
        return img
    k = gaussian_kernel(sigma_px)
    return _convolve_axis(_convolve_axis(img, k, 0), k, 1)


def luminance(frame: npt.NDArray[np.uint8]) -> FloatImage:
    """Mean of the colour channels, scaled to [0, 1], as float32 ``H×W``."""
    f = frame.astype(np.float32)
    y: FloatImage = (f[..., 0] + f[..., 1] + f[..., 2]) * np.float32(1.0 / (3.0 * 255.0))
    return y


def noise_sigma(y: FloatImage) -> float:
    """Robust estimate of additive white noise in a luminance image (same units as ``y``).

    Applies the separable Laplacian-like mask ``[1,-2,1]ᵀ[1,-2,1]`` (which cancels flat areas and
    linear ramps) and takes the median absolute response, so the sparse edges of the scene do
    not count as noise. For an image with white noise of standard deviation σ, the mask's output
    has standard deviation 6σ.
    """
    if y.shape[0] < 3 or y.shape[1] < 3:
        return 0.0
    a = y[:-2] - 2.0 * y[1:-1] + y[2:]
    b = a[:, :-2] - 2.0 * a[:, 1:-1] + a[:, 2:]
    # The median of every other row and column is as robust and four times cheaper.
    sample = b[::2, ::2] if b.size > 4096 else b
    med = float(np.median(np.abs(sample)))
    return med / (0.6745 * 6.0)


def write_stamp(frame: npt.NDArray[np.uint8], counter: int) -> None:
    """Stamp ``counter`` (mod 2²⁴) into the top-left pixels of ``frame`` in place."""
    row = frame[0]
    for i, v in enumerate(_SYNC):
        row[i] = v
    c = counter % (1 << _BITS)
    for bit in range(_BITS):
        row[len(_SYNC) + bit] = 255 if (c >> bit) & 1 else 0


def read_stamp(frame: npt.NDArray[np.uint8]) -> int | None:
    """Read the frame counter stamped by :func:`write_stamp`; None when there is no valid stamp."""
    if frame.ndim != 3 or frame.shape[0] < 1 or frame.shape[1] < STAMP_WIDTH:
        return None
    px = frame[0, :STAMP_WIDTH].astype(np.int32).mean(axis=-1)
    sync = px[: len(_SYNC)]
    expected = np.asarray(_SYNC, dtype=np.float64)
    if np.any(np.abs(sync - expected) > 40):
        return None
    bits = px[len(_SYNC) :]
    if np.any((bits > 40) & (bits < 215)):
        return None
    return int(sum(1 << i for i, b in enumerate(bits) if b >= 128))
