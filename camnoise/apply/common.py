"""What the NLF-driven filters share: the NLF argument, σn lookup tables, the kernel radius.

Intensities and σ are in normalized units ([0, 1]).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from camnoise._typing import FloatArray, RNGLike
from camnoise._validate import check_image, check_sigma, image_to_float
from camnoise.errors import InvalidInputError
from camnoise.nlf import N_BINS, NLF, PosteriorNLF, StackNLF, bin_centers
from camnoise.single.estimate import estimate_nlf

__all__ = ["LUMA_WEIGHTS", "LUT_SIZE", "SIGMA_FLOOR", "THREAD_MIN_PIXELS", "as_nlf",
           "float32_planes",
           "kernel_radius", "lut", "restore_shape", "sigma_table"]

#: Smallest σn used for the bilateral range kernel (normalized units, ≈ 0.26 DN
#: of 8 bits).  Below it a range kernel is narrower than any 8-bit step anyway,
#: and the floor keeps the variance-stabilized guide within a few thousand units.
SIGMA_FLOOR = 1e-3
#: Points of the lookup tables σn(I) and u(I) over [0, 1].
LUT_SIZE = 2049
#: Luma weights (ITU-R BT.601, as OpenCV's and MATLAB's rgb2gray).
LUMA_WEIGHTS = (0.299, 0.587, 0.114)
#: Eq.-14 images of at least this many pixels are processed two strips at a time in
#: threads (read as ``common.THREAD_MIN_PIXELS`` at call time).
THREAD_MIN_PIXELS = 1 << 20


def as_nlf(nlf: Any, n_channels: int, image: FloatArray, rng: RNGLike) -> NLF:
    """Return ``nlf`` as an :class:`NLF` of ``n_channels`` channels for ``image`` (M, N, C).

    None estimates it (seed ``rng``), a number is a constant σ, one channel is broadcast.
    """
    if nlf is None:
        src = image[:, :, 0] if image.shape[2] == 1 else image
        nlf = estimate_nlf(src, rng=rng)
    elif isinstance(nlf, StackNLF):
        nlf = nlf.to_nlf()
    elif isinstance(nlf, PosteriorNLF):
        nlf = NLF(nlf.intensity, np.maximum(nlf.median, 0.0), np.ones_like(nlf.median, bool),
                  channels=nlf.channels, method="posterior-median")
    elif isinstance(nlf, int | float | np.integer | np.floating) and not isinstance(nlf, bool):
        s = check_sigma(float(nlf), "nlf")
        return NLF(bin_centers(), np.full((n_channels, N_BINS), s),
                   np.ones((n_channels, N_BINS), bool),
                   channels=("Y",) if n_channels == 1 else ("R", "G", "B"), method="constant")
    if not isinstance(nlf, NLF):
        msg = (
            "nlf must be an NLF, StackNLF, PosteriorNLF, a constant σ (float) or None "
            f"(estimate from the image); got {type(nlf).__name__}"
        )
        raise InvalidInputError(msg)
    if nlf.n_channels == n_channels:
        return nlf
    if nlf.n_channels == 1:
        sig = np.repeat(nlf.sigma, n_channels, axis=0)
        val = np.repeat(nlf.valid, n_channels, axis=0)
        return NLF(nlf.intensity, sig, val, channels=("R", "G", "B")[:n_channels] if
                   n_channels == 3 else ("Y",) * n_channels, method=nlf.method,
                   params=dict(nlf.params))
    msg = (
        f"nlf has {nlf.n_channels} channel(s) {nlf.channels} but the image has {n_channels}; "
        "pass an NLF estimated from this kind of image (or a one-channel NLF)"
    )
    raise InvalidInputError(msg)


def float32_planes(image: Any, *, name: str = "image", min_size: int = 1) -> np.ndarray:
    """Return ``check_image(image)`` as float32 planes (C, M, N), one channel at a time.

    The same values without the float64 copy of the whole image (288 MB at 12 MP RGB);
    an image ``check_image`` refuses raises its error.
    """
    a = np.asarray(image)
    a3 = a[:, :, None] if a.ndim == 2 else a
    if a3.ndim != 3 or a3.shape[2] not in (1, 3) or min(a3.shape[:2]) < min_size:
        check_image(image, name=name, min_size=min_size)
    planes = np.empty((a3.shape[2], *a3.shape[:2]), np.float32)
    integer = np.issubdtype(a3.dtype, np.integer) and np.iinfo(a3.dtype).min == 0
    if not (integer or np.issubdtype(a3.dtype, np.floating)):
        check_image(image, name=name, min_size=min_size)  # bool, signed: as check_image
        return np.ascontiguousarray(np.moveaxis(check_image(image), -1, 0), np.float32)
    table = None
    if integer and a3.dtype.itemsize <= 2:  # image_to_float's x / max for every code
        top = np.iinfo(a3.dtype).max
        table = (np.arange(top + 1, dtype=np.float64) / float(top)).astype(np.float32)
    for c in range(a3.shape[2]):
        if table is not None:
            np.take(table, a3[:, :, c], out=planes[c], mode="clip")
            continue
        if integer:
            planes[c] = image_to_float(a3[:, :, c])
            continue
        ch = a3[:, :, c]
        if not (ch.min() >= 0.0 and ch.max() <= 1.0):  # NaN fails both, ±inf one
            check_image(image, name=name, min_size=min_size)  # raises, naming the problem
        planes[c] = ch
    return planes


def lut(x: np.ndarray, table: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``table`` (uniform over [0, 1]) at ``x`` (clipped), float32.

    ``cv2.remap`` (positions quantized to 1/32 of a step) within its 32767-pixel limit.
    """
    import cv2

    n = table.shape[0] - 1
    tab = np.ascontiguousarray(table, np.float32).reshape(1, -1)
    x = np.asarray(x, np.float32)
    if x.ndim == 2 and max(x.shape) < 32767:
        mx = np.clip(x, 0.0, 1.0) * np.float32(n)
        my = np.zeros_like(mx)
        return cv2.remap(tab, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    t = np.clip(x, 0.0, 1.0) * np.float32(n)
    i0 = np.minimum(t.astype(np.int32), n - 1)
    frac = t - i0
    lo = tab[0, i0]
    return lo + frac * (tab[0, i0 + 1] - lo)


def sigma_table(nlf: NLF, c: int) -> np.ndarray:
    """σn of channel ``c`` at ``linspace(0, 1, LUT_SIZE)``: the table :func:`lut` reads."""
    return nlf(np.linspace(0.0, 1.0, LUT_SIZE), c)


def restore_shape(out: np.ndarray, image: Any) -> FloatArray:
    """Drop the channel axis of ``out`` (M, N, 1) when ``image`` was two-dimensional."""
    return out[:, :, 0] if np.ndim(image) == 2 else out


def kernel_radius(spatial_sigma: float) -> int:
    """Radius ⌈2σ⌉ (at least 1) of the disc a bilateral kernel of spatial σ (pixels) covers."""
    return max(1, math.ceil(2.0 * spatial_sigma))
