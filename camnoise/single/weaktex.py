"""The noise correlation re-measured on weak-texture patches.

The lowest-σ̂ blocks of a photograph carry fine texture that reads as
correlated noise and lowers the fine operator's gain
(:mod:`camnoise.single.finescale`), the largest error left at low white noise.
:func:`weak_texture_correlation` re-measures the correlation on patches
selected as weak-texture by their gradient energy (Liu, Tanaka & Okutomi 2013):
a patch's gradient energy ``T = Σ (∂x)² + (∂y)²`` has, for pure noise of
variance σ² and correlation ρ, mean ``μ_T σ²`` and variance ``v_T σ⁴``
(:func:`quadratic_stats`), i.e. approximately a gamma distribution; patches
with ``T`` below its :data:`WT_QUANTILE` quantile are weak-texture, iterated to
a fixed point per intensity band.  Measured figures: ``tools/results/low-noise.md``.

References
----------
X. Liu, M. Tanaka and M. Okutomi, "Single-Image Noise Level Estimation for
Blind Denoising", IEEE TIP 22(12), 5226–5237, 2013, doi:10.1109/TIP.2013.2283400.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.special import gammaincinv

from camnoise.single.finescale import MIN_FINE_GAIN, fine_gain, less_shared

__all__ = [
    "WT_CORR_MIN",
    "WT_CORR_PATCH",
    "WT_MIN_PATCHES",
    "WT_QUANTILE",
    "noise_quantile",
    "quadratic_stats",
    "weak_texture_correlation",
]

WT_QUANTILE = 0.99
"""A patch is weak-texture when its gradient energy is below this quantile of the
pure-noise distribution at the current σ (Liu et al. 2013 use 0.99)."""

WT_MIN_PATCHES = 8
"""An intensity band needs at least this many patches, and as many selected ones."""

WT_CORR_PATCH = 8
"""Side of the patches the weak-texture noise correlation is measured on."""

WT_CORR_MIN = 200
"""Fewer weak-texture patches than this per channel: the correlation is not re-measured."""

_MAX_ITER = 20


def _grad_kernels(s: int) -> tuple[np.ndarray, np.ndarray]:
    kx = np.zeros((1, s + 1))
    kx[0, 0], kx[0, s] = -1.0, 1.0
    return kx, kx.T.copy()


def quadratic_stats(kernels: list[np.ndarray], rho: np.ndarray) -> tuple[float, float]:
    """Mean and variance per pixel of ``Σ_i (k_i ∗ x)²`` for unit-variance noise of correlation ρ.

    Parameters
    ----------
    kernels : list of 2-D arrays
        Linear operators applied to the same noise field.
    rho : ndarray (2L+1, 2L+1)
        Noise correlation by lag (centre lag 0); zero outside the window.

    Returns
    -------
    (mean, var)
        ``mean = Σ_i c_ii(0)`` and ``var = 2 Σ_ij Σ_u c_ij(u)²``, where ``c_ij`` is
        the cross-covariance of the outputs ``i`` and ``j``: the sum over a patch of
        ``n`` pixels has mean ``n·mean`` and variance ``≈ n·var`` (Gaussian noise,
        patch larger than the correlation length).
    """
    from scipy.signal import convolve2d, correlate2d

    size = max(max(k.shape) for k in kernels)
    ks = []
    for k in kernels:
        pad = np.zeros((size, size))
        pad[: k.shape[0], : k.shape[1]] = k
        ks.append(pad)
    cs = {}
    for i, a in enumerate(ks):
        for j in range(i, len(ks)):
            cs[(i, j)] = convolve2d(correlate2d(a, ks[j], mode="full"), rho, mode="full")
    centre = tuple(v // 2 for v in cs[(0, 0)].shape)
    mean = float(sum(cs[(i, i)][centre] for i in range(len(ks))))
    var = 0.0
    for (i, j), c in cs.items():
        var += (1.0 if i == j else 2.0) * 2.0 * float(np.sum(c * c))
    return mean, var


def _band_keys(I: np.ndarray, n_bins: int) -> np.ndarray:
    return np.clip((I * n_bins).astype(np.int64), 0, n_bins - 1)


def noise_quantile(shape: float) -> float:
    """:data:`WT_QUANTILE` quantile over the mean of a gamma distribution of this shape."""
    return float(gammaincinv(shape, WT_QUANTILE)) / shape


def _lto_band(t: np.ndarray, q: float) -> np.ndarray | None:
    """Weak-texture selection in one band: the selected mask, or None.

    ``t`` is each patch's gradient energy over its pure-noise mean per unit
    variance (a σ² reading); the selection is the fixed point of ``t < q σ_T²``
    with σ_T² the mean ``t`` of the selected patches — the gradient statistic read
    with its own noise gain.
    """
    s2 = float(np.median(t))
    sel = np.ones(t.size, dtype=bool)
    for _ in range(_MAX_ITER):
        new = t < q * s2
        if int(new.sum()) < WT_MIN_PATCHES:
            return None
        s2_new = float(t[new].mean())
        done = np.array_equal(new, sel) or abs(s2_new - s2) <= 1e-4 * s2
        sel, s2 = new, s2_new
        if done:
            break
    return sel


def _lags(L: int) -> np.ndarray:
    r, q = np.divmod(np.arange((2 * L + 1) ** 2), 2 * L + 1)
    return np.stack([r - L, q - L], axis=1)


def _design(rr: np.ndarray, cc: np.ndarray) -> np.ndarray:
    """The quadratic fitted per correlation patch."""
    return np.stack([np.ones(rr.size), rr.ravel(), cc.ravel(), rr.ravel() ** 2, cc.ravel() ** 2,
                     (rr * cc).ravel()], axis=1)


@functools.lru_cache(maxsize=4)
def _fit_matrices(p: int, L: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_fit_bias_matrix` and the hat matrix of the patch fit (read-only, cached)."""
    t = np.arange(p, dtype=np.float64) - (p - 1) / 2.0
    rr, cc = np.meshgrid(t, t, indexing="ij")
    D = _design(rr, cc)
    H_hat = D @ np.linalg.pinv(D)
    K = _fit_bias_matrix(p, L)
    K.flags.writeable = False
    H_hat.flags.writeable = False
    return K, H_hat


def _fit_bias_matrix(p: int, L: int) -> np.ndarray:
    """K with ``acf = K ρ``: the pooled lag products of quadratic-fit residuals of p×p patches.

    Column ``u`` is the mean residual product at every lag of the (2L+1)² window
    contributed by the noise covariance at lag ``u`` (unit value), so any ρ of the
    window maps linearly to the expected measured products (in units of the noise
    variance).
    """
    t = np.arange(p, dtype=np.float64) - (p - 1) / 2.0
    rr, cc = np.meshgrid(t, t, indexing="ij")
    D = _design(rr, cc)
    P = np.eye(p * p) - D @ np.linalg.pinv(D)
    r, q = np.divmod(np.arange(p * p), p)
    dr = r[None, :] - r[:, None]
    dq = q[None, :] - q[:, None]
    lags = _lags(L)
    n = lags.shape[0]
    masks = [(dr == a) & (dq == b) for a, b in lags.tolist()]
    counts = np.array([max(int(m.sum()), 1) for m in masks], dtype=np.float64)
    K = np.zeros((n, n))
    for j, (a, b) in enumerate(lags.tolist()):
        # one lag direction per column: a symmetric ρ sets the columns of u and −u alike
        M = P @ ((dr == a) & (dq == b)).astype(np.float64) @ P
        K[:, j] = [float(M[m].sum()) / c for m, c in zip(masks, counts, strict=True)]
    return K


def weak_texture_correlation(
    tiles: np.ndarray, lo: np.ndarray, hi: np.ndarray, rho: np.ndarray, area: np.ndarray,
    area2: np.ndarray, *, n_bins: int = 32,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Return the block correlation, re-measured on weak-texture patches where white-ish.

    Only channels whose block reading passes the spacing-1 fine operator at least
    :data:`camnoise.single.finescale.MIN_FINE_GAIN` (white-ish noise) are
    re-measured.  Per channel and intensity band, :data:`WT_CORR_PATCH`-pixel
    patches are selected as weak-texture by the fixed point of their gradient
    energy; their quadratic-fit residuals, with the part the
    other channels' residuals explain taken out (texture is shared by R, G and
    B, :func:`camnoise.single.finescale.less_shared`), are correlated over the
    (2L+1)² lag window, and the fit's bias is undone exactly
    (:func:`_fit_bias_matrix`).  Texture is smoother than noise and only lowers
    the fine operator's gain, so per channel the reading of higher spacing-1
    gain is kept: on photographs the lowest-σ̂ blocks read white noise as
    G ≈ 0.8–0.9, on smooth synthetic ripples the weak-texture patches do
    (``tools/results/low-noise.md``).  Correlated (demosaiced) noise keeps the
    block reading: there the channel regression reads the weak-texture
    correlation whiter than it is.

    Parameters
    ----------
    tiles : ndarray (n, H, W, C)
    lo, hi : ndarray (C,)
        Clipping levels: patches touching them are left out.
    rho, area, area2 : ndarray (C, 2L+1, 2L+1), (C,), (C,)
        The block-based measurement
        (:class:`camnoise.single.segment.Correlation`): its lag window, and what
        is returned when no channel is white-ish or a re-measured channel has
        fewer than :data:`WT_CORR_MIN` weak-texture patches.

    Returns
    -------
    (rho, area, area2, n_patches)
        ``rho`` with lag 0 = 1; ``area``/``area2`` of a replaced channel over the
        inner (2L−1)² window, as the block measurement's; the patches used (0
        when nothing was re-measured).
    """
    C = rho.shape[0]
    L = rho.shape[-1] // 2
    white = [c for c in range(C) if fine_gain(rho[c], 1)[0] >= MIN_FINE_GAIN]
    if not white:
        return rho, area, area2, 0
    got = _weak_rho(tiles, lo, hi, L, n_bins, white)
    if got is None:
        return rho, area, area2, 0
    rho_w, n_used = got
    rho, area, area2 = rho.copy(), area.copy(), area2.copy()
    for c in white:
        # texture is smoother than noise and only lowers the fine operator's gain:
        # of the two readings the one with the higher gain is the less textured
        if fine_gain(rho_w[c], 1)[0] > fine_gain(rho[c], 1)[0]:
            rho[c] = rho_w[c]
            inner = rho_w[c, 1:-1, 1:-1]
            area[c] = max(1.0, float(inner.sum()))
            area2[c] = max(1.0, float((inner**2).sum()))
    return rho, area, area2, n_used


def _weak_rho(
    tiles: np.ndarray, lo: np.ndarray, hi: np.ndarray, L: int, n_bins: int,
    channels: list[int],
) -> tuple[np.ndarray, int] | None:
    p = WT_CORR_PATCH
    n, H, W, C = tiles.shape
    hp, wp = H // p, W // p
    if hp == 0 or wp == 0:
        return None
    P = tiles[:, : hp * p, : wp * p].reshape(n, hp, p, wp, p, C).transpose(0, 1, 3, 2, 4, 5)
    P = P.reshape(-1, p, p, C)
    gx = P[:, :, 1:] - P[:, :, :-1]
    gy = P[:, 1:] - P[:, :-1]
    white = np.zeros((3, 3))
    white[1, 1] = 1.0
    mu_T, v_T = quadratic_stats(list(_grad_kernels(1)), white)
    n_T = 2.0 * p * (p - 1)  # gradient terms per patch
    t_all = ((gx * gx).sum(axis=(1, 2)) + (gy * gy).sum(axis=(1, 2))) / (n_T * mu_T / 2.0)
    q = noise_quantile(n_T / 2.0 * mu_T**2 / v_T)
    Im = P.mean(axis=(1, 2))
    clip = (P.min(axis=(1, 2)) <= lo) | (P.max(axis=(1, 2)) >= hi)
    K, H_hat = _fit_matrices(p, L)
    lags = _lags(L)
    rho = np.zeros((C, 2 * L + 1, 2 * L + 1))
    n_used = 0
    for c in channels:
        keys = _band_keys(Im[:, c], n_bins)
        sel = np.zeros(len(P), dtype=bool)
        for b in np.unique(keys[~clip[:, c]]).tolist():
            m = np.flatnonzero((keys == b) & ~clip[:, c])
            if m.size < WT_MIN_PATCHES:
                continue
            got = _lto_band(t_all[m, c], q)
            if got is not None:
                sel[m[got]] = True
        if int(sel.sum()) < WT_CORR_MIN:
            return None
        F = P[sel].reshape(-1, p * p, C).transpose(0, 2, 1)  # (n_sel, C, p²)
        R = (F - F @ H_hat).transpose(0, 2, 1)  # polynomial-fit residuals (n_sel, p², C)
        res = R[:, :, c]
        if C == 3:
            res = less_shared(res, R[:, :, [d for d in range(3) if d != c]])
        v = res.var(axis=1)
        ok = v > 0
        res = (res[ok] / np.sqrt(v[ok])[:, None]).reshape(-1, p, p)
        acf = np.zeros(lags.shape[0])
        for i, (a, b) in enumerate(lags.tolist()):
            x0 = res[:, max(0, a): p + min(0, a), max(0, b): p + min(0, b)]
            x1 = res[:, max(0, -a): p + min(0, -a), max(0, -b): p + min(0, -b)]
            acf[i] = float(np.mean(x0 * x1))
        sol, *_ = np.linalg.lstsq(K, acf, rcond=None)
        r2 = sol.reshape(2 * L + 1, 2 * L + 1)
        r2 = 0.5 * (r2 + r2[::-1, ::-1])
        if r2[L, L] <= 0:
            return None
        rho[c] = r2 / r2[L, L]
        n_used += int(ok.sum())
    return rho, n_used
