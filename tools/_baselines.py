"""Constant-parameter baselines for the benchmarks of the NLF-driven filters.

:func:`denoise_bilateral_fixed` (one range σ for every pixel and image) and
:func:`detect_edges_median` (Canny with median-based automatic thresholds) are
what :func:`camnoise.denoise_bilateral` and :func:`camnoise.detect_edges` are
compared with in ``tools/bench_apply.py``, ``tools/eval_apply.py`` and
``tools/tune_apply.py``; the package does not use them.
"""

from __future__ import annotations

import math

import numpy as np

from camnoise._typing import ArrayLike, BoolArray, FloatArray
from camnoise._validate import check_image, check_positive
from camnoise.apply.common import kernel_radius, restore_shape
from camnoise.apply.edges import luma
from camnoise.errors import InvalidInputError

__all__ = ["denoise_bilateral_fixed", "detect_edges_median"]


def denoise_bilateral_fixed(
    image: ArrayLike,
    *,
    range_sigma: float = 0.05,
    spatial_sigma: float = 3.0,
) -> FloatArray:
    """Bilateral filter with one fixed setting: the constant-parameter baseline.

    ``cv2.bilateralFilter`` per band with range σ ``range_sigma`` (normalized
    units, the same for every pixel and every image) and spatial σ
    ``spatial_sigma`` (disc of radius ⌈2σ⌉, as :func:`camnoise.denoise_bilateral`).
    Takes the images :func:`camnoise.denoise_bilateral` takes and returns the
    float64 result in [0, 1] in the input's shape; bad input raises
    ``InvalidInputError``.
    """
    import cv2

    f = check_image(image, name="image", min_size=3)
    range_sigma = check_positive(range_sigma, "range_sigma")
    spatial_sigma = check_positive(spatial_sigma, "spatial_sigma")
    d = 2 * kernel_radius(spatial_sigma) + 1
    out = np.empty(f.shape, np.float64)
    for c in range(f.shape[2]):
        out[:, :, c] = cv2.bilateralFilter(
            np.ascontiguousarray(f[:, :, c], np.float32), d, range_sigma, spatial_sigma,
            borderType=cv2.BORDER_REFLECT_101,
        )
    np.clip(out, 0.0, 1.0, out=out)
    return restore_shape(out, image)


def detect_edges_median(
    image: ArrayLike,
    *,
    spread: float = 0.33,
    blur_sigma: float = math.sqrt(2.0),
) -> BoolArray:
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

    f = check_image(image, name="image", min_size=3)
    spread = check_positive(spread, "spread")
    if spread >= 1:
        msg = f"spread must be in (0, 1), got {spread!r}"
        raise InvalidInputError(msg)
    blur_sigma = check_positive(blur_sigma, "blur_sigma")
    g8 = np.rint(luma(f) * 255.0).astype(np.uint8)
    sm = cv2.GaussianBlur(g8, (0, 0), blur_sigma, borderType=cv2.BORDER_REFLECT)
    v = float(np.median(sm))
    low = max(0.0, (1.0 - spread) * v)
    high = min(255.0, (1.0 + spread) * v)
    return cv2.Canny(sm, low, high, apertureSize=3, L2gradient=True) > 0
