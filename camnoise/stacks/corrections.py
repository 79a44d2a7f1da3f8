"""Corrections of a real stack: registration, brightness drift, noise correlation, outliers.

Pure functions: the run (:mod:`camnoise.stacks.run`) keeps the references and passes them in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from camnoise.nlf import N_BINS, bin_index
from camnoise.stacks.accumulate import Accumulator

__all__ = ["CORR_FRAMES", "CORR_LAG", "OutlierTest", "central_crop", "correlation_factor",
           "correlation_products", "drift_is_significant", "drift_ratio", "drift_sample",
           "level_is_measurable", "mean_level", "outlier_reference", "phase_shift",
           "registration_patch"]

CORR_LAG = 3  # noise correlation measured over lags |dr|, |dc| <= 3
CORR_CROP = 256  # ... on a central crop of this many rows and columns
CORR_FRAMES = 8  # ... from the deviations of frames 2..9 (enough for the lags that matter)
DRIFT_SAMPLES = 1_000_000  # samples (whole rows) used to measure a frame's brightness
DRIFT_Z = 4.0  # a drift ratio is corrected when it is this many standard errors from 1 ...
DRIFT_TOL = 1e-4  # ... and at least this far (smaller drifts change no variance measurably)


# --------------------------------------------------------------------------- registration
def registration_patch(data: np.ndarray) -> np.ndarray:
    """Central ≤1024² crop, channel mean, float32, non-finite set to 0."""
    patch = data[central_crop(data.shape, 1024)].astype(np.float32).mean(axis=2)
    return np.nan_to_num(patch, nan=0.0, posinf=0.0, neginf=0.0)


def phase_shift(ref: np.ndarray, patch: np.ndarray) -> tuple[float, float]:
    """Sub-pixel shift (rows, columns) of ``patch`` against ``ref`` by phase correlation."""
    import cv2

    ch, cw = ref.shape
    win = cv2.createHanningWindow((cw, ch), cv2.CV_32F)
    (dx, dy), _resp = cv2.phaseCorrelate(ref, patch, win)
    return float(dy), float(dx)


# --------------------------------------------------------------------------- drift
def drift_sample(
    data: np.ndarray,
    pivot: np.ndarray,
    scale: np.ndarray,
    clip: tuple[float | None, float | None],
) -> np.ndarray:
    """Every k-th row (~1e6 samples) as normalized signal above ``pivot``; NaN where clipped."""
    H, W, C = data.shape
    step = max(1, math.ceil(H * W * C / DRIFT_SAMPLES))
    sub = data[::step].astype(np.float32)
    ok = np.isfinite(sub)
    lo, hi = clip
    if lo is not None:
        ok &= sub > lo
    if hi is not None:
        ok &= sub < hi
    norm = (sub - pivot.astype(np.float32)) * scale.astype(np.float32)
    norm[~ok] = np.nan
    return norm


def mean_level(sample: np.ndarray) -> tuple[float, float]:
    """Mean of the finite values of a drift sample and its standard error (0, 0 if none)."""
    v = sample[np.isfinite(sample)]
    if v.size < 2:
        return 0.0, 0.0
    return float(np.mean(v, dtype=np.float64)), float(np.std(v, dtype=np.float64)) / math.sqrt(
        v.size
    )


def level_is_measurable(level: float, level_se: float) -> bool:
    """Tell whether a signal above black is significantly positive (> 4 standard errors)."""
    return level > DRIFT_Z * level_se and level > 0


def drift_ratio(sample: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
    """Ratio of a frame's signal above black to the first frame's, and its standard error.

    The error is from the difference to the ratio-scaled first frame (the scene cancels).
    """
    good = np.isfinite(sample) & np.isfinite(ref)
    n = int(np.count_nonzero(good))
    if n < 2:
        return 1.0, 0.0
    x = sample[good].astype(np.float64)
    y = ref[good].astype(np.float64)
    level = float(np.mean(x))
    base = float(np.mean(y))
    if not level_is_measurable(base, float(np.std(y)) / math.sqrt(n)) or level <= 0:
        return 1.0, 0.0
    r = level / base
    se = float(np.std(x - r * y)) / math.sqrt(n) / base
    return r, se


def drift_is_significant(ratio: float, se: float) -> bool:
    """Correct a ratio only beyond :data:`DRIFT_Z` standard errors and :data:`DRIFT_TOL`.

    Below the floor no variance changes measurably, and integer frames keep their exact sums.
    """
    return abs(ratio - 1.0) > max(DRIFT_TOL, DRIFT_Z * se)


# --------------------------------------------------------------------------- correlation
def central_crop(shape: tuple[int, ...], size: int = CORR_CROP) -> tuple[slice, slice]:
    """Rows and columns of the central ≤ ``size``² crop (that of the noise correlation)."""
    H, W = shape[:2]
    ch, cw = min(H, size), min(W, size)
    r0, c0 = (H - ch) // 2, (W - cw) // 2
    return slice(r0, r0 + ch), slice(c0, c0 + cw)


def correlation_products(dev: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """Mean products d(p)·d(p+lag), (C, 2, 2, 2L+1, 2L+1), of deviations from the running mean.

    Normalized by a local 15x15 noise level (the scene's range is not heteroscedasticity),
    with the 2x2 sites kept apart (a demosaiced image has a different variance at each).
    """
    import cv2

    ch, cw, C = dev.shape
    L = CORR_LAG
    ok = ~bad & np.isfinite(dev)
    d = np.where(ok, dev, 0.0)
    out = np.zeros((C, 2, 2, 2 * L + 1, 2 * L + 1))
    for c in range(C):
        dc = d[:, :, c]
        loc = cv2.blur(dc * dc, (15, 15), borderType=cv2.BORDER_REFLECT)
        dc = np.where(loc > 0, dc / np.sqrt(np.where(loc > 0, loc, 1.0)), 0.0)
        for i in range(-L, L + 1):
            for j in range(-L, L + 1):
                a = dc[max(0, i) : ch + min(0, i), max(0, j) : cw + min(0, j)]
                b = dc[max(0, -i) : ch + min(0, -i), max(0, -j) : cw + min(0, -j)]
                prod = a * b
                for p in range(2):
                    for q in range(2):
                        blk = prod[(p - max(0, i)) % 2 :: 2, (q - max(0, j)) % 2 :: 2]
                        if blk.size:
                            out[c, p, q, i + L, j + L] = float(blk.mean())
    return out


def correlation_factor(corr_sum: np.ndarray, corr_n: int, shape: tuple[int, int, int]
                       ) -> np.ndarray:
    """Variance inflation F = n Σ_ij c_ij² / (Σ c_ii)² of a pooled variance, per channel.

    F from the covariances c_ij of Gaussian noise (Var(Σ s_i²) = 2/(N−1) Σ_ij c_ij²):
    what a bin of whole neighbourhoods of correlated pixels loses in degrees of freedom.
    """
    C = shape[2]
    F = np.ones(C)
    L = CORR_LAG
    if corr_n < 1:
        return F
    n_pix = min(shape[0], CORR_CROP) * min(shape[1], CORR_CROP) / 4
    noise = 3.0 / math.sqrt(n_pix * corr_n)
    for c in range(C):
        cov = corr_sum[c] / corr_n  # (2, 2, 2L+1, 2L+1)
        c0 = float(cov[:, :, L, L].mean())
        if c0 <= 0:
            continue
        keep = np.abs(cov) > noise * c0  # drop lags within sampling noise (positive bias)
        keep[:, :, L, L] = True
        F[c] = max(1.0, float(np.sum(np.where(keep, cov, 0.0) ** 2) / 4.0) / c0**2)
    return F


# --------------------------------------------------------------------------- outliers
def outlier_reference(
    acc: Accumulator,
    bad: np.ndarray,
    offset: np.ndarray,
    scale: np.ndarray,
    extremes: tuple[np.ndarray, np.ndarray] | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Pass-1 reference of the outlier test: per-pixel mean (float32) and robust σ per bin.

    σ from the bin's median variance (a few outliers do not raise it); a pixel of implausibly
    high variance is referred to its mean without its most extreme sample.  Stored units.
    """
    from scipy.special import chdtri  # inverse upper-tail χ² (heavy: imported when needed)

    var = acc.variance()
    C = acc.shape[2]
    sig = np.zeros((C, N_BINS))
    n = int(acc.count)
    # median of χ²_{n-1}/(n-1): the median per-pixel variance under-estimates σ² by this
    med_factor = float(chdtri(n - 1, 0.5) / (n - 1))
    mean = acc.mean_rows()
    for c in range(C):
        norm = (mean[:, :, c] - offset[c]) * scale[c]
        b = bin_index(norm).ravel()
        v = var[:, :, c].ravel()
        okm = ~bad[:, :, c].ravel() & np.isfinite(v)
        order = np.argsort(b[okm], kind="stable")
        bs, vs = b[okm][order], v[okm][order]
        edges = np.searchsorted(bs, np.arange(N_BINS + 1))
        for k in range(N_BINS):
            seg = vs[edges[k] : edges[k + 1]]
            if seg.size:
                sig[c, k] = math.sqrt(float(np.median(seg)) / med_factor)
        # empty bins: nearest non-empty value; zero-σ bins get a floor
        filled = sig[c] > 0
        if filled.any():
            idx = np.arange(N_BINS)
            sig[c] = np.interp(idx, idx[filled], sig[c][filled])
        sig[c] = np.maximum(sig[c], 1e-3 / scale[c])  # floor: 0.1 % of full scale
    ref = mean.copy()
    lim = chdtri(n - 1, 0.001) / (n - 1)
    if extremes is not None and n > 2:
        for c in range(C):
            norm = (mean[:, :, c] - offset[c]) * scale[c]
            s_ref = sig[c][bin_index(norm)]
            sus = var[:, :, c] > lim * s_ref**2
            mx = extremes[1][:, :, c].astype(np.float64)
            mn = extremes[0][:, :, c].astype(np.float64)
            m = mean[:, :, c]
            ext = np.where(mx - m > m - mn, mx, mn)
            ref[:, :, c] = np.where(sus, (n * m - ext) / (n - 1), m)
    return ref.astype(np.float32), sig


@dataclass(frozen=True)
class OutlierTest:
    """Pass-2 test: keep samples within ``threshold`` σ of the pass-1 reference.

    The reference mean holds part of each sample, so the limit is scaled by √((n1−1)/n1).
    """

    ref: np.ndarray  # float32 (H, W, C), stored units
    sigma: np.ndarray  # (C, 256), stored units
    offset: np.ndarray
    scale: np.ndarray
    threshold: float
    n_pass1: int

    def __call__(self, x: np.ndarray, rows: slice) -> np.ndarray:
        """Mask of the inliers of the (corrected) tile ``x`` at ``rows``."""
        ref = self.ref[rows].astype(np.float64)
        norm = (ref - self.offset) * self.scale
        b = bin_index(norm)
        sig = self.sigma[np.arange(self.sigma.shape[0])[None, None, :], b]
        n1 = max(self.n_pass1, 2)
        lim = self.threshold * sig * math.sqrt((n1 - 1) / n1)
        return np.abs(x - ref) <= lim
