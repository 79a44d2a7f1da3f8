"""Bilateral filters whose range σ varies per pixel, built from ``cv2.bilateralFilter`` passes.

Each takes ``(band, sig_table, spatial_sigma, range_scale, *, sr=None)`` (range σ
``range_scale·max(σn(Ī_p), SIGMA_FLOOR)``, or the map ``sr``) and returns the float32
band, borders mirrored.  Accuracy and speed: ``docs/adaptive-filters.md``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from camnoise.apply.common import SIGMA_FLOOR, kernel_radius, lut

__all__ = ["ANCHOR_QUANTILES", "ANCHOR_SCALE_QUANTILE", "BILATERAL_METHODS",
           "bilateral_anchored", "bilateral_exact", "bilateral_vst"]

#: :func:`bilateral_anchored`: percentiles of a band's range-σ map at which
#: the two ``cv2.bilateralFilter`` passes run, and the percentile that sets the
#: scale σc of the interpolation variable σr / (σr + σc).
ANCHOR_QUANTILES = (20.0, 90.0)
ANCHOR_SCALE_QUANTILE = 99.9
_BLOCK = 128  # rows combined at a time by bilateral_anchored


def bilateral_exact(band: np.ndarray, sig_table: np.ndarray, spatial_sigma: float,
                     range_scale: float, *, sr: np.ndarray | None = None) -> np.ndarray:
    """Exact per-pixel-range bilateral filter in float64 (the reference; slow)."""
    b = np.asarray(band, np.float64)
    r = kernel_radius(spatial_sigma)
    if sr is None:
        sr = _range_sigma(b.astype(np.float32), sig_table, spatial_sigma, range_scale)
    sr = np.asarray(sr, np.float64)
    k = -0.5 / sr**2
    pad = np.pad(b, r, mode="reflect")
    num = np.zeros_like(b)
    den = np.zeros_like(b)
    M, N = b.shape
    for di in range(-r, r + 1):
        for dj in range(-r, r + 1):
            rr = di * di + dj * dj
            if rr > r * r:
                continue
            q = pad[r + di:r + di + M, r + dj:r + dj + N]
            w = math.exp(-rr / (2.0 * spatial_sigma**2)) * np.exp(k * (q - b) ** 2)
            num += w * q
            den += w
    return (num / den).astype(np.float32)


def _range_sigma(b: np.ndarray, sig_table: np.ndarray, spatial_sigma: float,
                 range_scale: float) -> np.ndarray:
    """σr(p) = range_scale·max(σn(Ī_p), floor), Ī the band smoothed by the spatial Gaussian.

    Ī estimates the noise-free intensity (the pixel's own value would make σr noisy).
    """
    import cv2

    smooth = cv2.GaussianBlur(b, (0, 0), spatial_sigma, borderType=cv2.BORDER_REFLECT_101)
    return np.float32(range_scale) * np.maximum(lut(smooth, sig_table),
                                                np.float32(SIGMA_FLOOR))


def bilateral_anchored(band: np.ndarray, sig_table: np.ndarray, spatial_sigma: float,
                        range_scale: float, *, sr: np.ndarray | None = None) -> np.ndarray:
    """Per-pixel range σr(p) from two constant-σr filters and the filter's two limits.

    Each output is the cubic in x = σr / (σr + σc) through the pixel (x = 0), the spatial
    mean (x = 1) and two passes at :data:`ANCHOR_QUANTILES`; a span of at most 1.5× takes
    two passes blended linearly in log σr.
    """
    import cv2

    b = np.ascontiguousarray(band, np.float32)
    if sr is None:
        sr = _range_sigma(b, sig_table, spatial_sigma, range_scale)
    sr = np.ascontiguousarray(sr, np.float32)
    lo, hi = float(sr.min()), float(sr.max())
    d = 2 * kernel_radius(spatial_sigma) + 1
    if hi <= lo * 1.0001:  # constant range σ: one exact pass
        return cv2.bilateralFilter(b, d, lo, spatial_sigma, borderType=cv2.BORDER_REFLECT_101)
    if hi <= 1.5 * lo:
        # Narrow span: the two passes at its ends, linear in log σr (no extrapolation).
        g1: np.ndarray = cv2.bilateralFilter(b, d, lo, spatial_sigma,
                                             borderType=cv2.BORDER_REFLECT_101)
        g2: np.ndarray = cv2.bilateralFilter(b, d, hi, spatial_sigma,
                                             borderType=cv2.BORDER_REFLECT_101)
        t = (np.log(sr) - np.float32(math.log(lo))) * np.float32(1.0 / math.log(hi / lo))
        np.clip(t, 0.0, 1.0, out=t)
        return g1 + t * (g2 - g1)
    step = max(1, int(math.sqrt(sr.size / 1e6)))
    sub = sr[::step, ::step]
    s1, s2, sc = (float(v) for v in np.percentile(sub, [*ANCHOR_QUANTILES,
                                                        ANCHOR_SCALE_QUANTILE]))
    # Two distinct levels, at least 1.5× apart (a narrow bulk: centred on it).
    if s2 < 1.5 * s1:
        g = math.sqrt(s1 * s2)
        s1, s2 = g / math.sqrt(1.5), g * math.sqrt(1.5)
    sc = max(sc, s2)
    f1: np.ndarray = cv2.bilateralFilter(b, d, s1, spatial_sigma,
                                         borderType=cv2.BORDER_REFLECT_101)
    f2: np.ndarray = cv2.bilateralFilter(b, d, s2, spatial_sigma,
                                         borderType=cv2.BORDER_REFLECT_101)
    f3: np.ndarray = cv2.GaussianBlur(b, (d, d), spatial_sigma,
                                      borderType=cv2.BORDER_REFLECT_101)
    # Newton form of the cubic through (0, b), (x1, f1), (x2, f2), (1, f3).
    x1, x2 = s1 / (s1 + sc), s2 / (s2 + sc)
    k01, k12, k23 = (np.float32(1.0 / v) for v in (x1, x2 - x1, 1.0 - x2))
    k02, k13 = np.float32(1.0 / x2), np.float32(1.0 / (1.0 - x1))
    fx1, fx2, fsc = np.float32(x1), np.float32(x2), np.float32(sc)
    # In place, block by block: the passes become the divided differences and
    # f3 the output.
    xb = np.empty((min(_BLOCK, b.shape[0]), b.shape[1]), np.float32)
    tb = np.empty_like(xb)
    for r0 in range(0, b.shape[0], _BLOCK):
        rows = slice(r0, r0 + _BLOCK)
        z, a1, a2, a3 = b[rows], f1[rows], f2[rows], f3[rows]
        x, t = xb[:z.shape[0]], tb[:z.shape[0]]
        np.subtract(a3, a2, out=a3)
        a3 *= k23                               # f[x2, x3]
        np.subtract(a2, a1, out=a2)
        a2 *= k12                               # f[x1, x2]
        np.subtract(a1, z, out=a1)
        a1 *= k01                               # f[x0, x1]
        a3 -= a2
        a3 *= k13                               # f[x1, x2, x3]
        a2 -= a1
        a2 *= k02                               # f[x0, x1, x2]
        a3 -= a2                                # f[x0..x3] (x3 − x0 = 1)
        np.add(sr[rows], fsc, out=x)
        np.divide(sr[rows], x, out=x)           # x = σr / (σr + σc)
        np.subtract(x, fx2, out=t)
        a3 *= t
        a3 += a2
        np.subtract(x, fx1, out=t)
        a3 *= t
        a3 += a1
        a3 *= x
        a3 += z
    return f3


def _vst_table(sigma: np.ndarray) -> np.ndarray:
    """Variance-stabilizing transform u(I) = ∫₀ᴵ dt / σn(t) on the uniform grid."""
    inv = 1.0 / np.maximum(sigma, SIGMA_FLOOR)
    dx = 1.0 / (sigma.shape[0] - 1)
    return np.concatenate([[0.0], np.cumsum(0.5 * (inv[1:] + inv[:-1]) * dx)])


def bilateral_vst(band: np.ndarray, sig_table: np.ndarray, spatial_sigma: float,
                   range_scale: float) -> np.ndarray:
    """One constant-range pass on the stabilized band u(I) = ∫ dI/σn, then u⁻¹ (no ``sr``).

    The noise of u is 1 everywhere and u_q − u_p ≈ (I_q − I_p)/σn for similar neighbours.
    """
    import cv2

    b = np.ascontiguousarray(band, np.float32)
    tab = _vst_table(sig_table)
    u = lut(b, tab / tab[-1])  # u / u(1), in [0, 1]
    d = 2 * kernel_radius(spatial_sigma) + 1
    o = cv2.bilateralFilter(u, d, float(range_scale / tab[-1]), spatial_sigma,
                            borderType=cv2.BORDER_REFLECT_101)
    # Inverse transform: I(u) tabulated on a uniform grid of u / u(1).
    grid = np.linspace(0.0, 1.0, tab.shape[0])
    inv = np.interp(grid, tab / tab[-1], grid)
    return lut(o, inv)


#: Name of each per-pixel range kernel (``denoise_bilateral(method=...)``) → filter.
BILATERAL_METHODS: dict[str, Callable[..., np.ndarray]] = {
    "anchored": bilateral_anchored, "vst": bilateral_vst, "exact": bilateral_exact}
