"""Noise level per intensity band from weak-texture patches: a second estimator family.

The block samples (:mod:`camnoise.single.segment`) and their lower envelope
(:mod:`camnoise.single.envelope`) bound the noise from above by the smoothest
blocks.  At everyday low noise the smoothest 16–32 px blocks still carry
texture as large as the noise.  Two patch statistics pick the noise out of
small patches instead, per channel and envelope intensity bin:

``"lto"`` — weak-texture selection (Liu, Tanaka & Okutomi 2013).  A patch's
gradient energy ``T = Σ (∂x)² + (∂y)²`` (differences ``s`` pixels apart) has,
for pure noise of variance σ² and the measured correlation ρ, mean
``μ_T σ²`` and variance ``v_T σ⁴`` (:func:`quadratic_stats`, exact for
Gaussian noise up to the patch border), i.e. approximately a gamma
distribution.  Patches with ``T`` below its :data:`WT_QUANTILE` quantile at
the *current* σ are weak-texture; σ² is re-measured on them as the mean
fine-scale energy ``Σ (M ∗ x)² / (G n)`` (the Immerkær operator ``M`` at the
same spacing, gain ``G`` from ρ, :mod:`camnoise.single.finescale`), and the
two steps are iterated to a fixed point.

``"pca"`` — the smallest eigenvalues of the patch covariance (Chen, Zhu &
Heng 2015).  Fine-scale residual patches ``M ∗ x`` of the band, whitened by
the residual's own noise correlation (from ρ: ``Cov = G σ² R_y``), have the
covariance ``G σ² I`` plus texture of low rank; σ² is the mean of the
eigenvalues that are noise — the largest tail of the sorted spectrum whose
mean does not exceed its median — divided by G.

The spacing ``s`` is the finest of :data:`camnoise.single.finescale.FINE_SCALES`
whose operator sees at least :data:`camnoise.single.finescale.MIN_FINE_GAIN`
of the noise: demosaiced noise is low-pass (spacing 1 passes ≈ 3 % of a red
or blue channel's noise variance, spacing 2 ≈ 60 %).  The result per
(channel, bin) is a σ with an effective count ``k`` (pixels over the
residual's ``Σ ρ_y²``) that :func:`camnoise.single.envelope.with_weak_texture`
combines with the envelope point (``EstimateOptions.weak_texture``, off by
default: on photographs these levels are no lower than the envelope).

The same weak-texture selection re-measures the noise correlation
(:func:`weak_texture_correlation`, ``EstimateOptions.weak_texture_correlation``,
on by default): the lowest-σ̂ blocks of a photograph carry fine texture that
reads as correlated noise and lowers the fine operator's gain, the largest
error left at low white noise.  Measured figures and the reasons for the
defaults: ``tools/results/low-noise.md``.

References
----------
X. Liu, M. Tanaka and M. Okutomi, "Single-Image Noise Level Estimation for
Blind Denoising", IEEE TIP 22(12), 5226–5237, 2013, doi:10.1109/TIP.2013.2283400.

G. Chen, F. Zhu and P. A. Heng, "An Efficient Statistical Method for Image
Noise Level Estimation", ICCV 2015, doi:10.1109/ICCV.2015.62.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from camnoise.errors import InvalidInputError
from camnoise.single.finescale import (
    FINE_KERNEL,
    FINE_SCALES,
    MIN_FINE_GAIN,
    fine_gain,
    less_rounding,
)

__all__ = [
    "WEAK_TEXTURE_METHODS",
    "WT_CORR_FIT",
    "WT_CORR_MIN",
    "WT_CORR_PATCH",
    "WT_CORR_SHARED",
    "WT_MIN_PATCHES",
    "WT_PATCH",
    "WT_QUANTILE",
    "WeakTexture",
    "noise_quantile",
    "quadratic_stats",
    "weak_texture_correlation",
    "weak_texture_levels",
]

WEAK_TEXTURE_METHODS = ("lto", "pca")
"""The patch statistics of :func:`weak_texture_levels`."""

WT_PATCH = 8
"""Side of the non-overlapping patches in pixels (``"lto"``); ``"pca"`` uses 5×5."""

WT_QUANTILE = 0.99
"""A patch is weak-texture when its gradient energy is below this quantile of the
pure-noise distribution at the current σ (Liu et al. 2013 use 0.99)."""

WT_MIN_PATCHES = 8
"""A band needs at least this many patches (and, for ``"lto"``, selected patches)."""

_PCA_PATCH = 5
_MAX_ITER = 20


@dataclass(frozen=True)
class WeakTexture:
    """Weak-texture noise levels per channel and intensity bin.

    Attributes
    ----------
    channel, bin : ndarray of int, shape (n,)
        Channel index and envelope bin (``n_bins`` bins over [0, 1]).
    intensity : ndarray, shape (n,)
        Mean intensity of the patches used.
    sigma : ndarray, shape (n,)
        Noise σ (normalized units).
    k : ndarray, shape (n,)
        Effective independent pixels behind σ (``σ̂² ~ σ² χ²_k / k``).
    n_patches : ndarray of int, shape (n,)
        Patches used.
    scale : ndarray of int, shape (C,)
        Operator spacing per channel (0: no spacing sees enough noise).
    n_bins : int
    """

    channel: np.ndarray
    bin: np.ndarray
    intensity: np.ndarray
    sigma: np.ndarray
    k: np.ndarray
    n_patches: np.ndarray
    scale: np.ndarray
    n_bins: int


def _grad_kernels(s: int) -> tuple[np.ndarray, np.ndarray]:
    kx = np.zeros((1, s + 1))
    kx[0, 0], kx[0, s] = -1.0, 1.0
    return kx, kx.T.copy()


def _fine_kernel(s: int) -> np.ndarray:
    k = np.zeros((2 * s + 1, 2 * s + 1))
    k[::s, ::s] = FINE_KERNEL
    return k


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


def _pick_scale(rho: np.ndarray) -> tuple[int, float, float]:
    for sc in FINE_SCALES:
        G, a2 = fine_gain(rho, sc)
        if G >= MIN_FINE_GAIN:
            return sc, G, a2
    return 0, 0.0, float("inf")


def _filters(x: np.ndarray, s: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fine residual, gradient energy and the image over the common valid region.

    ``x`` (n, H, W) float32; returns arrays of shape (n, H − 2s, W − 2s).
    """
    H, W = x.shape[1], x.shape[2]
    d = x[:, :, : W - 2 * s] + x[:, :, 2 * s:] - 2.0 * x[:, :, s: W - s]
    y = (d[:, : H - 2 * s] + d[:, 2 * s:] - 2.0 * d[:, s: H - s]) / 6.0
    core = x[:, s: H - s, s: W - s]
    gx = x[:, s: H - s, 2 * s:] - core
    gy = x[:, 2 * s:, s: W - s] - core
    return y, gx * gx + gy * gy, core


def _patch_sums(v: np.ndarray, p: int) -> np.ndarray:
    n, h, w = v.shape
    hp, wp = h // p, w // p
    return v[:, : hp * p, : wp * p].reshape(n, hp, p, wp, p).sum(axis=(2, 4), dtype=np.float64)


def _band_keys(I: np.ndarray, n_bins: int) -> np.ndarray:
    return np.clip((I * n_bins).astype(np.int64), 0, n_bins - 1)


def noise_quantile(shape: float) -> float:
    """:data:`WT_QUANTILE` quantile over the mean of a gamma distribution of this shape."""
    from scipy.special import gammaincinv

    return float(gammaincinv(shape, WT_QUANTILE)) / shape


def _lto_band(t: np.ndarray, q: float) -> np.ndarray | None:
    """Weak-texture selection in one band: the selected mask, or None.

    ``t`` is each patch's gradient energy over its pure-noise mean per unit
    variance (a σ² reading); the selection is the fixed point of ``t < q σ_T²``
    with σ_T² the mean ``t`` of the selected patches — the gradient statistic read
    with its own noise gain (the image's own fine structure raises the gradient
    energy above what a fine-scale σ predicts: a threshold from that σ selects
    nothing).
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


def _ry_matrix(rho: np.ndarray, s: int, G: float, p: int) -> np.ndarray:
    """Correlation matrix of a p×p patch of the fine residual (taps ``s`` apart)."""
    from scipy.signal import convolve2d, correlate2d

    k = _fine_kernel(s)
    ry = convolve2d(correlate2d(k, k, mode="full"), rho, mode="full") / G
    c = ry.shape[0] // 2
    r, q = np.divmod(np.arange(p * p), p)
    dr = r[:, None] - r[None, :]
    dq = q[:, None] - q[None, :]
    inside = (np.abs(dr) <= c) & (np.abs(dq) <= c)
    R = np.zeros((p * p, p * p))
    R[inside] = ry[c + dr[inside], c + dq[inside]]
    return R


def _pca_level(Z: np.ndarray) -> float | None:
    """Chen et al.: mean of the noise eigenvalues of the (whitened) patches Z (n, d)."""
    if Z.shape[0] < max(WT_MIN_PATCHES, Z.shape[1] // 2):
        return None
    Zc = Z - Z.mean(axis=0)
    lam = np.linalg.eigvalsh(Zc.T @ Zc / max(Z.shape[0] - 1, 1))[::-1]  # descending
    for i in range(lam.size):
        tail = lam[i:]
        if tail.mean() <= np.median(tail):
            return float(tail.mean())
    return float(lam[-1])


def weak_texture_levels(
    tiles: np.ndarray, rho: np.ndarray, *, method: str, n_bins: int,
    lo: np.ndarray, hi: np.ndarray, quant_var: float = 0.0,
) -> WeakTexture:
    """Noise σ per channel and intensity bin from weak-texture patches.

    Parameters
    ----------
    tiles : ndarray (n, H, W, C)
        The examined image (or its tiles), float in [0, 1].
    rho : ndarray (C, 2L+1, 2L+1)
        Measured noise correlation per channel
        (:attr:`camnoise.single.segment.Correlation.rho`).
    method : {"lto", "pca"}
        The patch statistic (module docstring).
    n_bins : int
        Intensity bins over [0, 1] (the envelope's).
    lo, hi : ndarray (C,)
        Clipping levels per channel: patches touching them are left out.
    quant_var : float
        The rounding's Δ²/12 to take out of every level (0: keep it).

    Returns
    -------
    WeakTexture
        One entry per channel and bin with enough patches.
    """
    if method not in WEAK_TEXTURE_METHODS:
        msg = (f"method must be one of {', '.join(WEAK_TEXTURE_METHODS)}, got {method!r}; "
               "pass one of those names")
        raise InvalidInputError(msg)
    n, H, W, C = tiles.shape
    out: dict[str, list[float]] = {k: [] for k in ("c", "b", "I", "s", "k", "n")}
    scales = np.zeros(C, dtype=np.int64)
    for c in range(C):
        s, G, a2 = _pick_scale(rho[c])
        if s == 0 or H <= 4 * s + WT_PATCH or W <= 4 * s + WT_PATCH:
            continue
        scales[c] = s
        x = tiles[..., c].astype(np.float32)
        y, g2, core = _filters(x, s)
        p = WT_PATCH if method == "lto" else _PCA_PATCH
        Ip = _patch_sums(core, p).ravel() / (p * p)
        mn = core[:, : (core.shape[1] // p) * p, : (core.shape[2] // p) * p]
        hp, wp = core.shape[1] // p, core.shape[2] // p
        blocks = mn.reshape(n, hp, p, wp, p)
        clip = ((blocks.min(axis=(2, 4)) <= lo[c]) | (blocks.max(axis=(2, 4)) >= hi[c])).ravel()
        keys = _band_keys(Ip, n_bins)
        npx = float(p * p)
        if method == "lto":
            E = _patch_sums(y * y, p).ravel()
            mu_T, v_T = quadratic_stats(list(_grad_kernels(s)), rho[c])
            t_all = _patch_sums(g2, p).ravel() / (npx * mu_T)
            q = noise_quantile(npx * mu_T**2 / v_T)
        else:
            R = _ry_matrix(rho[c], s, G, p)
            w, V = np.linalg.eigh(R)
            Wm = (V / np.sqrt(np.maximum(w, 1e-3 * w.max()))) @ V.T
            yp = y[:, : hp * p, : wp * p].reshape(n, hp, p, wp, p).transpose(0, 1, 3, 2, 4)
            Z = yp.reshape(-1, p * p).astype(np.float64) @ Wm
        for b in np.unique(keys[~clip]).tolist():
            m = (keys == b) & ~clip
            if int(m.sum()) < WT_MIN_PATCHES:
                continue
            if method == "lto":
                sel = _lto_band(t_all[m], q)
                if sel is None:
                    continue
                s2 = float(E[m][sel].mean()) / (G * npx)
                used = int(sel.sum())
                I_b = float(Ip[m][sel].mean())
                k_b = used * npx / a2
            else:
                lev = _pca_level(Z[m])
                if lev is None:
                    continue
                s2 = lev / G
                used = int(m.sum())
                I_b = float(Ip[m].mean())
                k_b = used * npx / a2
            v = float(less_rounding(np.asarray(s2), quant_var))
            if not np.isfinite(v) or v <= 0:
                continue
            out["c"].append(c)
            out["b"].append(b)
            out["I"].append(I_b)
            out["s"].append(np.sqrt(v))
            out["k"].append(k_b)
            out["n"].append(used)
    return WeakTexture(
        channel=np.asarray(out["c"], dtype=np.int64), bin=np.asarray(out["b"], dtype=np.int64),
        intensity=np.asarray(out["I"], float), sigma=np.asarray(out["s"], float),
        k=np.asarray(out["k"], float), n_patches=np.asarray(out["n"], dtype=np.int64),
        scale=scales, n_bins=int(n_bins),
    )


WT_CORR_PATCH = 8
"""Side of the patches the weak-texture noise correlation is measured on."""

WT_CORR_MIN = 200
"""Fewer weak-texture patches than this per channel: the correlation is not re-measured."""


def _lags(L: int) -> np.ndarray:
    r, q = np.divmod(np.arange((2 * L + 1) ** 2), 2 * L + 1)
    return np.stack([r - L, q - L], axis=1)


WT_CORR_FIT = 2
"""Order of the polynomial fitted per correlation patch (2: quadratic)."""


WT_CORR_SHARED = True
"""Take the part the other channels' residuals explain out of each patch residual."""


def _design(rr: np.ndarray, cc: np.ndarray) -> np.ndarray:
    cols = [np.ones(rr.size), rr.ravel(), cc.ravel()]
    if WT_CORR_FIT == 2:
        cols += [rr.ravel() ** 2, cc.ravel() ** 2, (rr * cc).ravel()]
    return np.stack(cols, axis=1)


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
    """K with ``acf = K ρ``: the pooled lag products of affine-fit residuals of p×p patches.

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
    energy (as the ``"lto"`` levels, :func:`weak_texture_levels`); their
    polynomial-fit residuals (order :data:`WT_CORR_FIT`), with the part the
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
    from camnoise.single.finescale import less_shared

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
        if C == 3 and WT_CORR_SHARED:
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
