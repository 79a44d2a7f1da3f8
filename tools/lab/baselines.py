"""Constant-parameter baselines for the benchmarks of the NLF-driven filters.

:func:`denoise_bilateral_fixed` (one range σ for every pixel and image) and
:func:`detect_edges_median` (Canny with median-based automatic thresholds) are
what :func:`camnoise.denoise_bilateral` and :func:`camnoise.detect_edges` are
compared with in ``tools/bench_apply.py``, ``tools/eval_apply.py`` and
``tools/tune_apply.py``; the package does not use them.  They use the same kernel
radius ⌈2σ⌉ and BT.601 luma as camnoise.apply.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from camnoise import InvalidInputError
from lab.arrays import as_float3

__all__ = ["denoise_bilateral_fixed", "detect_edges_median"]

LUMA_WEIGHTS = (0.299, 0.587, 0.114)


def _image(image: Any) -> np.ndarray:
    f = as_float3(image, min_size=3)
    if f.shape[2] not in (1, 3) or f.min() < 0 or f.max() > 1:
        msg = f"image must be (M, N), (M, N, 1) or (M, N, 3) in [0, 1], got {np.shape(image)}"
        raise InvalidInputError(msg)
    return f


def _positive(value: float, name: str) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        msg = f"{name} must be > 0 and finite, got {value!r}"
        raise InvalidInputError(msg)
    return v


def _luma(f: np.ndarray) -> np.ndarray:
    if f.shape[2] == 1:
        return f[:, :, 0].astype(np.float32)
    return (f.astype(np.float32) @ np.asarray(LUMA_WEIGHTS, np.float32)).astype(np.float32)


def denoise_bilateral_fixed(
    image: Any,
    *,
    range_sigma: float = 0.05,
    spatial_sigma: float = 3.0,
) -> np.ndarray:
    """Bilateral filter with one fixed setting: the constant-parameter baseline.

    ``cv2.bilateralFilter`` per band with range σ ``range_sigma`` (normalized
    units, the same for every pixel and every image) and spatial σ
    ``spatial_sigma`` (disc of radius ⌈2σ⌉, as :func:`camnoise.denoise_bilateral`).
    Takes the images :func:`camnoise.denoise_bilateral` takes and returns the
    float64 result in [0, 1] in the input's shape; bad input raises
    ``InvalidInputError``.
    """
    import cv2

    f = _image(image)
    range_sigma = _positive(range_sigma, "range_sigma")
    spatial_sigma = _positive(spatial_sigma, "spatial_sigma")
    d = 2 * max(1, math.ceil(2.0 * spatial_sigma)) + 1
    out = np.empty(f.shape, np.float64)
    for c in range(f.shape[2]):
        out[:, :, c] = cv2.bilateralFilter(
            np.ascontiguousarray(f[:, :, c], np.float32), d, range_sigma, spatial_sigma,
            borderType=cv2.BORDER_REFLECT_101,
        )
    np.clip(out, 0.0, 1.0, out=out)
    return out[:, :, 0] if np.ndim(image) == 2 else out


def detect_edges_median(
    image: Any,
    *,
    spread: float = 0.33,
    blur_sigma: float = math.sqrt(2.0),
) -> np.ndarray:
    """Canny with the usual median-based automatic thresholds (the baseline).

    The luma is quantized to 8 bits and smoothed with the same fixed Gaussian
    as :func:`camnoise.detect_edges`; with v its median, the thresholds are
    ``low = max(0, (1 − spread)·v)`` and ``high = min(255, (1 + spread)·v)``
    on OpenCV's uint8 Sobel scale (the common "auto Canny" recipe).

    ``spread`` is in (0, 1); ``blur_sigma`` is in pixels. Takes the images
    :func:`camnoise.detect_edges` takes and returns its (M, N) bool edge map;
    bad input raises ``InvalidInputError``.
    """
    import cv2

    f = _image(image)
    spread = _positive(spread, "spread")
    if spread >= 1:
        msg = f"spread must be in (0, 1), got {spread!r}"
        raise InvalidInputError(msg)
    blur_sigma = _positive(blur_sigma, "blur_sigma")
    g8 = np.rint(_luma(f) * 255.0).astype(np.uint8)
    sm = cv2.GaussianBlur(g8, (0, 0), blur_sigma, borderType=cv2.BORDER_REFLECT)
    v = float(np.median(sm))
    low = max(0.0, (1.0 - spread) * v)
    high = min(255.0, (1.0 + spread) * v)
    return cv2.Canny(sm, low, high, apertureSize=3, L2gradient=True) > 0
