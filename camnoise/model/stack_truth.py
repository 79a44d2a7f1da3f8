"""The NLF a stack of N frames of a simulated scene measures: the simulator's truth for stacks.

Unlike :func:`~camnoise.model.simulate.true_nlf` it models demosaicing on texture,
quantization and binning by the noisy mean (skew ``μ₃``), by Gauss–Hermite quadrature.
Checks: ``tools/results/stacks-emva.md`` ("Coverage of simulated sessions").
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr

from camnoise._typing import ArrayLike
from camnoise._validate import check_image
from camnoise.model.crf import CRF, as_crf
from camnoise.model.demosaic_truth import mean_sample_moments
from camnoise.model.simulate import bayer_mosaic, demosaic_bilinear
from camnoise.nlf import N_BINS, NLF, bin_centers

__all__ = ["stack_truth"]

_NODES = 24  # Gauss–Hermite nodes over the interpolated linear noise
_SUB = 4096  # level groups
_OCTAVE_STEPS = 32  # variance groups per octave
_ROWS = 128  # rows per chunk of the per-pixel moments
_STRIP = 256  # rows per strip of the image (even: the mosaic's phase), 2-row halo


def _sites_averaged(shape: tuple[int, int]) -> np.ndarray:
    """Return the mosaic samples bilinear RGGB demosaicing averages per pixel (1, 2 or 4)."""
    r = (np.arange(shape[0]) % 2)[:, None]
    c = (np.arange(shape[1]) % 2)[None, :]
    red = np.where((r == 0) & (c == 0), 1, np.where((r == 1) & (c == 1), 4, 2))
    green = np.where(r != c, 1, 4)
    blue = np.where((r == 1) & (c == 1), 1, np.where((r == 0) & (c == 0), 4, 2))
    return np.stack([red, green, blue], axis=-1).astype(np.float64)


def _moments(clean: np.ndarray, f: CRF, sigma_s: float, sigma_c: float, demosaic: bool,
             quantize: int | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-pixel mean, variance and third central moment of one simulated frame."""
    if demosaic:
        L = f.inverse(bayer_mosaic(clean))
        s2 = L * sigma_s**2 + sigma_c**2
        u = demosaic_bilinear(L)
        k = 1.0 / max(float(s2.max()), 1e-30)  # demosaic_bilinear works on [0, 1]
        v = demosaic_bilinear(s2 * k) / k / _sites_averaged(clean.shape[:2])
    else:
        u = f.inverse(clean)
        v = u * sigma_s**2 + sigma_c**2
    z, w = np.polynomial.hermite_e.hermegauss(_NODES)
    w = w / w.sum()
    m1, m2, m3 = (np.empty(clean.shape) for _ in range(3))
    for r0 in range(0, clean.shape[0], _ROWS):
        rows = slice(r0, r0 + _ROWS)
        img, ur, sd = clean[rows], u[rows], np.sqrt(v[rows])
        fu = f.forward(ur)
        s1, s2, s3 = (np.zeros(img.shape) for _ in range(3))
        for zi, wi in zip(z, w, strict=True):
            # the noise about the clean value (small: its raw moments lose no precision)
            d = np.clip(img + f.forward(ur + sd * zi) - fu, 0.0, 1.0) - img
            s1 += wi * d
            d2 = d * d
            s2 += wi * d2
            s3 += wi * d2 * d
        m1[rows] = img + s1
        m2[rows] = s2 - s1 * s1
        m3[rows] = s3 - 3.0 * s1 * s2 + 2.0 * s1**3
    if demosaic:
        _clipped_samples(clean, f, u, v, m1, m2)
    if quantize:
        m2 += 1.0 / (12.0 * float(2**int(quantize) - 1) ** 2)
    return m1, m2, m3


def _clipped_samples(clean: np.ndarray, f: CRF, u: np.ndarray, v: np.ndarray,
                     m1: np.ndarray, m2: np.ndarray) -> None:
    """Near black or white (6 σ), the moments of the mean of k samples clipped first, in place."""
    k = _sites_averaged(clean.shape[:2])
    s = np.sqrt(k * v)  # one sample's σ
    near = (u - 6.0 * s < 0.0) | (u + 6.0 * s > 1.0)
    for kk in (1, 2, 4):
        sel = near & (k == kk)
        if sel.any():
            # smooth in (u, s): computed once per group of alike pixels (u to 1/_SUB, s to
            # 1/(8 _OCTAVE_STEPS) octave), not per pixel (a 10 MP sky: ~25 GB, minutes)
            us, ls = u[sel], np.log2(np.maximum(s[sel], 1e-30))
            ju = np.round(us * _SUB).astype(np.int64)
            js = np.round(8 * _OCTAVE_STEPS * (ls - ls.min())).astype(np.int64)
            _, inv = np.unique(ju * (int(js.max()) + 1) + js, return_inverse=True)
            n = np.bincount(inv)
            ug, sg = np.bincount(inv, us) / n, 2.0 ** (np.bincount(inv, ls) / n)
            mean, var = mean_sample_moments(f, ug, sg, kk)
            m1[sel] = clean[sel] + (mean - f.forward(ug))[inv]
            m2[sel] = var[inv]


def _groups(mu: np.ndarray, var: np.ndarray, m3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return group keys (level 1/_SUB, variance 1/_OCTAVE_STEPS octave) and per-group sums.

    The sums (rows: count, Σ var, Σ μ₃/var, Σ μ) of pixels alike add across strips.
    """
    var = np.maximum(var, 1e-30)
    j = np.clip((mu * _SUB).astype(np.int64), 0, _SUB - 1)
    k = np.round(_OCTAVE_STEPS * np.log2(var)).astype(np.int64) + (1 << 19)  # ≥ 0
    return _reduce(j * (1 << 20) + k, np.stack([np.ones_like(mu), var, m3 / var, mu]))


def _reduce(keys: np.ndarray, sums: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Add the columns of ``sums`` that share a key."""
    groups, inv = np.unique(keys, return_inverse=True)
    return groups, np.stack([np.bincount(inv, w, minlength=groups.size) for w in sums])


def _binned(sums: np.ndarray, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Return the expected pooled variance and pixel count per bin (binned by N-frame mean)."""
    n, sum_var, sum_skew = sums[0], sums[1], sums[2]
    level = sums[3] / n
    spread = np.sqrt(sum_var / n / n_frames)
    edges = np.arange(N_BINS + 1) / N_BINS
    num, den = np.zeros(N_BINS), np.zeros(N_BINS)
    for g0 in range(0, n.size, 8192):
        g = slice(g0, g0 + 8192)
        a = (edges[None, :] - level[g, None]) / spread[g, None]
        cdf, pdf = ndtr(a), np.exp(-0.5 * a * a) / np.sqrt(2.0 * np.pi)
        cdf[:, 0], cdf[:, -1], pdf[:, 0], pdf[:, -1] = 0.0, 1.0, 0.0, 0.0  # the end bins
        p = np.diff(cdf, axis=1)  # P(mean in bin)
        shift = -np.diff(pdf, axis=1) * spread[g, None]  # E[(mean − μ) 1(mean in bin)]
        num += sum_var[g] @ p + sum_skew[g] @ shift
        den += n[g] @ p
    return num, den


def stack_truth(clean: ArrayLike, *, crf: CRF | int | str, sigma_s: float, sigma_c: float,
                n_frames: int, demosaic: bool = True, quantize: int | None = 8) -> NLF:
    """Return the NLF a stack of ``n_frames`` frames of ``clean`` through the simulator measures.

    ``clean`` and the camera as for :func:`~camnoise.model.simulate.simulate_noise`; σ per
    bin of the mean noisy intensity, valid where a pixel is expected.

    Examples
    --------
    >>> ramp = np.tile(np.linspace(0.1, 0.9, 64), (32, 1))
    >>> t = stack_truth(ramp, crf="linear", sigma_s=0.0, sigma_c=0.02, n_frames=8,
    ...                 demosaic=False, quantize=None)
    >>> bool(np.allclose(t.sigma[0][t.valid[0]], 0.02, rtol=0.01))
    True
    """
    f = as_crf(crf)
    img = check_image(clean)  # float64 (M, N, C) in [0, 1], from floats or integer codes
    grey = img.shape[2] == 1
    C = img.shape[2]
    parts: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in range(C)]
    for r0 in range(0, img.shape[0], _STRIP):  # memory bounded by a strip, not the image
        lo, hi = max(r0 - 2, 0), min(r0 + _STRIP + 2, img.shape[0])
        strip = img[lo:hi] if not grey else img[lo:hi, :, 0]
        mu, var, m3 = (a[r0 - lo:r0 - lo + _STRIP].reshape(-1, C) for a in _moments(
            strip, f, float(sigma_s), float(sigma_c), bool(demosaic and not grey), quantize))
        for c in range(C):
            parts[c].append(_groups(mu[:, c], var[:, c], m3[:, c]))
    sigma = np.zeros((C, N_BINS))
    valid = np.zeros((C, N_BINS), bool)
    for c in range(C):
        _, sums = _reduce(np.concatenate([k for k, _ in parts[c]]),
                             np.concatenate([v for _, v in parts[c]], axis=1))
        num, den = _binned(sums, int(n_frames))
        valid[c] = den >= 1.0
        sigma[c] = np.sqrt(np.maximum(num, 0.0) / np.maximum(den, 1e-12))
    channels = ("Y",) if C == 1 else ("R", "G", "B")[:C]
    return NLF(bin_centers(), sigma, valid, channels=channels, method="true",
               params={"crf": f.name, "sigma_s": float(sigma_s), "sigma_c": float(sigma_c),
                       "demosaic": bool(demosaic and not grey), "quantize": quantize,
                       "n_frames": int(n_frames), "abscissa": "mean intensity over the stack"})
