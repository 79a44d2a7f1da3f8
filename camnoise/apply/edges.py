"""Canny edges with thresholds set from the image's average noise (Liu et al. 2006, §6)."""

from __future__ import annotations

import math

import numpy as np

from camnoise._typing import ArrayLike, BoolArray, FloatArray, RNGLike
from camnoise._validate import check_image, check_positive, check_sigma
from camnoise.apply.common import LUMA_WEIGHTS, as_nlf, lut, sigma_table
from camnoise.nlf import NLF, PosteriorNLF, StackNLF

__all__ = ["average_noise", "canny_relative", "canny_thresholds", "detect_edges", "luma"]


def luma(f: FloatArray) -> np.ndarray:
    """Luma (M, N) float32 of an (M, N, C) image: BT.601 weights, or its one channel."""
    if f.shape[2] == 1:
        return f[:, :, 0].astype(np.float32)
    w = np.asarray(LUMA_WEIGHTS, np.float32)
    return (f.astype(np.float32) @ w).astype(np.float32)


def average_noise(f: FloatArray, nlf: NLF) -> float:
    """σ̄: the luma's noise σ_Y(p)² = Σ_c w_c² σn_c(I_c(p))², averaged over ≤ ~10⁶ pixels."""
    step = max(1, int(math.sqrt(f.shape[0] * f.shape[1] / 1e6)))
    sub = f[::step, ::step]
    if f.shape[2] == 1:
        return float(np.mean(lut(sub[:, :, 0].astype(np.float32), sigma_table(nlf, 0))))
    var = np.zeros(sub.shape[:2], np.float32)
    for c, w in enumerate(LUMA_WEIGHTS):
        var += (w * lut(sub[:, :, c].astype(np.float32), sigma_table(nlf, c))) ** 2
    return float(np.mean(np.sqrt(var)))


def canny_thresholds(sigma_bar: float) -> tuple[float, float]:
    """Paper's Canny thresholds (0.4·high, high) for the image's average noise σ̄.

    ``high = 0.5·σ̄² + 2·σ̄ + 0.1`` (capped below 1), with σ̄ in normalized units
    and the thresholds as fractions of the image's maximum gradient magnitude
    (the MATLAB ``edge(I, 'canny', [low high])`` convention).

    Examples
    --------
    >>> canny_thresholds(0.0)
    (0.04, 0.1)
    """
    s = check_sigma(sigma_bar, "sigma_bar")
    high = min(0.5 * s * s + 2.0 * s + 0.1, 0.99)
    return round(0.4 * high, 12), round(high, 12)


def canny_relative(gray: np.ndarray, low: float, high: float,
                    blur_sigma: float) -> BoolArray:
    """Canny edges (bool (M, N)) of ``gray`` smoothed by ``blur_sigma`` (pixels).

    ``low`` and ``high`` are fractions of the maximum gradient magnitude.
    """
    import cv2

    sm = cv2.GaussianBlur(gray, (0, 0), blur_sigma, borderType=cv2.BORDER_REFLECT)
    # Sobel (aperture 3) on a ramp of slope g per pixel gives 8·g; divide by 8
    # so dx, dy are derivatives of the smoothed image in intensity units per pixel.
    dx = cv2.Sobel(sm, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REFLECT) / 8.0
    dy = cv2.Sobel(sm, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REFLECT) / 8.0
    peak = float(max(np.abs(dx).max(), np.abs(dy).max()))
    if peak <= 0.0:
        return np.zeros(gray.shape, bool)
    # cv2.Canny takes int16 derivatives: scale so the largest component is 2^14.
    k = 16384.0 / peak
    dx16 = np.rint(dx * k).astype(np.int16)
    dy16 = np.rint(dy * k).astype(np.int16)
    mag_max = float(np.sqrt(dx16.astype(np.float64) ** 2 + dy16.astype(np.float64) ** 2).max())
    edges = cv2.Canny(dx16, dy16, low * mag_max, high * mag_max, L2gradient=True)
    return edges > 0


def detect_edges(
    image: ArrayLike,
    nlf: NLF | StackNLF | PosteriorNLF | float | None = None,
    *,
    blur_sigma: float = math.sqrt(2.0),
    rng: RNGLike = None,
) -> BoolArray:
    """Canny edges with noise-adaptive thresholds (Liu et al. 2006, §6).

    Parameters
    ----------
    image : array_like of shape (M, N) or (M, N, 3)
        Float in [0, 1], or uint8/uint16; colour is converted to luma (BT.601).
    nlf : NLF, StackNLF, PosteriorNLF, float or None
        Noise level function (normalized units); a float is a constant σ;
        ``None`` estimates it first.  Thresholds: :func:`canny_thresholds`,
        ``docs/adaptive-filters.md``.
    blur_sigma : float
        σ in pixels of the Gaussian low-pass before the gradient (default √2,
        MATLAB's Canny default).
    rng : int, Generator or None
        Seed for the NLF estimate when ``nlf`` is None.

    Returns
    -------
    ndarray of shape (M, N), bool
        True on edge pixels.

    Raises
    ------
    InvalidInputError
        Bad image, NLF or parameters.

    Examples
    --------
    >>> import numpy as np
    >>> from camnoise.apply import detect_edges
    >>> img = np.zeros((32, 32)); img[:, 16:] = 1.0
    >>> e = detect_edges(img, 0.0)
    >>> sorted(set(np.nonzero(e)[1].tolist()))
    [15]
    """
    f = check_image(image, name="image", min_size=3)
    blur_sigma = check_positive(blur_sigma, "blur_sigma")
    model = as_nlf(nlf, f.shape[2], f, rng)
    low, high = canny_thresholds(average_noise(f, model))
    return canny_relative(luma(f), low, high, blur_sigma)
