"""The spatial correlation of the noise: on the smoothest blocks, and on weak-texture patches.

:func:`measure_correlation` reads it from the smoothest blocks' residuals;
:func:`weak_texture_correlation` re-measures it on weak-texture patches (Liu, Tanaka &
Okutomi 2013).  Measured figures: ``tools/results/low-noise.md``.

References
----------
X. Liu, M. Tanaka and M. Okutomi, "Single-Image Noise Level Estimation for
Blind Denoising", IEEE TIP 22(12), 5226–5237, 2013, doi:10.1109/TIP.2013.2283400.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.fft import irfft2, next_fast_len, rfft2
from scipy.special import gammaincinv

from camnoise.single.blocks import BlockFits
from camnoise.single.finescale import (
    MIN_FINE_GAIN,
    convolve_full,
    fine_gain,
    less_shared,
    patch_fine_ratio,
)

__all__ = [
    "MIN_CLEAN", "STRUCTURE_RING", "WT_CORR_MIN", "WT_CORR_PATCH", "WT_MIN_PATCHES",
    "WT_QUANTILE", "Correlation",
    "measure_correlation", "noise_quantile", "quadratic_stats", "weak_texture_correlation",
]

_CORR_LAG = 3  # autocorrelation window half-width in pixels
_CORR_BLOCKS = 32  # smooth blocks pooled per channel for the correlation
_CORR_POOL = 4
"""With fine samples, the correlation blocks are the least texture-dominated of this
many times as many lowest-σ̂ candidates per intensity bin."""

WT_QUANTILE = 0.99
"""A patch is weak-texture when its gradient energy is below this quantile of the
pure-noise distribution at the current σ (Liu et al. 2013 use 0.99)."""

WT_MIN_PATCHES = 8
"""An intensity band needs at least this many patches, and as many selected ones."""

WT_CORR_PATCH = 8
"""Side of the patches the weak-texture noise correlation is measured on."""

WT_CORR_MIN = 200
"""Fewer weak-texture patches than this per channel: the correlation is not re-measured."""


@dataclass(frozen=True)
class Correlation:
    """Spatial correlation of the noise per channel.

    ``rho`` (C, 7, 7): coefficients per lag; ``area`` (C,): ``Σ ρ`` over the inner window
    less the outer ring's offset; ``area2`` (C,): ``Σ ρ²`` (``k_eff = k / area2``); ``n_blocks``.
    """

    area: np.ndarray
    area2: np.ndarray
    rho: np.ndarray
    n_blocks: int


def measure_correlation(
    tiles: np.ndarray, fits: BlockFits | Sequence[BlockFits], *, fine: bool = False,
) -> Correlation:
    """Return the residual autocorrelation pooled over the smoothest of the blocks ``fits``.

    Per channel and 1/32 bin, the lowest-σ̂ blocks' normalized residuals correlated over
    the (2L+1)² lag window; blocks straddling an edge (:data:`STRUCTURE_RING`) are left
    out, and a channel with under :data:`MIN_CLEAN` blocks is read on a smaller size.
    """
    sizes = sorted([fits] if isinstance(fits, BlockFits) else list(fits),
                   key=lambda f: -f.size)
    C = tiles.shape[-1]
    L = _CORR_LAG
    rho = np.zeros((C, 2 * L + 1, 2 * L + 1))
    area = np.ones(C)
    area2 = np.ones(C)
    n_used = 0
    for c in range(C):
        got = None
        for i, f in enumerate(sizes):
            got = _channel_rho(tiles, f, c, fine=fine, strict=i < len(sizes) - 1)
            if got is not None:
                break
        if got is None:
            continue
        r, n_c = got
        n_used += n_c
        rho[c] = r
        inner = r[1:-1, 1:-1]
        area[c] = max(1.0, float(inner.sum()))
        area2[c] = max(1.0, float((inner**2).sum()))
    return Correlation(area=area, area2=area2, rho=rho, n_blocks=n_used)


STRUCTURE_RING = 0.3
"""A block whose residual correlation, averaged over the outer ring of lags (±L), exceeds
this straddles an edge (noise leaves ≈ 0 there; the sampling sd of one 16-px block's
ring mean is ≈ 0.05 for noise of area 10)."""

MIN_CLEAN = 4
"""Fewest structure-free blocks a block size must give a channel before a smaller size
is tried."""


def _channel_rho(
    tiles: np.ndarray, fits: BlockFits, c: int, *, fine: bool, strict: bool,
) -> tuple[np.ndarray, int] | None:
    """Return channel ``c``'s correlation (2L+1, 2L+1) on blocks ``fits`` and the blocks used.

    None when there are no usable blocks or (``strict``) fewer than :data:`MIN_CLEAN`
    free of structure.
    """
    L = _CORR_LAG
    b, origins, mean, rss, ok = fits.size, fits.origin, fits.mean, fits.rss, fits.ok
    t = np.arange(b, dtype=np.float64) - (b - 1) / 2.0
    rr, cc = np.meshgrid(t, t, indexing="ij")
    design = np.stack([np.ones_like(rr).ravel(), rr.ravel(), cc.ravel()], axis=1)
    pinv = np.linalg.pinv(design)
    sig = np.sqrt(rss[:, c] / (b * b - 3))
    good = ok[:, c] & (sig > 0)
    if not good.any():
        return None
    idx = np.flatnonzero(good)
    bins = np.minimum((mean[idx, c] * 32).astype(int), 31)
    order = np.lexsort((sig[idx], bins))
    sb = bins[order]
    start = np.r_[0, np.flatnonzero(sb[1:] != sb[:-1]) + 1]
    rank = np.arange(sb.size) - np.repeat(start, np.diff(np.r_[start, sb.size]))
    per_bin = max(1, -(-_CORR_BLOCKS // start.size))
    if not fine:
        chosen = idx[order[rank < per_bin]]
        flat = _gather(tiles, origins[chosen], b)[..., c].reshape(len(chosen), -1)
        res = (flat - (flat @ pinv.T) @ design.T).reshape(-1, b, b)
    else:
        res = _least_textured_blocks(tiles, origins, idx, order, rank, bins, b, c,
                                     per_bin, design, pinv, rss)
    if not len(res):
        return None
    res = res.reshape(len(res), -1)
    v = res.var(axis=1)
    keep = v > 0
    if not keep.any():
        return None
    res = (res[keep] / np.sqrt(v[keep])[:, None]).reshape(-1, b, b)
    # Per block, res(p) res(p + lag) summed over positions, all lags at once: the
    # power spectrum of the zero-padded residuals (padding ≥ L: no wrap-around),
    # divided by the positions each lag has, (b − |dr|)(b − |dc|).
    n_fft = next_fast_len(b + L, real=True)
    spec = rfft2(res, s=(n_fft, n_fft))
    lags = np.arange(-L, L + 1)
    count = (b - np.abs(lags))[:, None] * (b - np.abs(lags))[None, :]
    per_block = irfft2(spec.real**2 + spec.imag**2, s=(n_fft, n_fft))
    per_block = per_block[:, lags[:, None] % n_fft, lags[None, :] % n_fft] / count
    ring = np.ones((2 * L + 1, 2 * L + 1), dtype=bool)
    ring[1:-1, 1:-1] = False
    clean = per_block[:, ring].mean(axis=1) <= STRUCTURE_RING
    if strict and int(clean.sum()) < MIN_CLEAN:
        return None
    if clean.any():
        per_block = per_block[clean]
    r_res = per_block.mean(axis=0)
    # An affine fit's residuals are correlated less than the noise: each lag
    # loses about 3·A/k (A the correlation area, k = b²).  Undo that bias.
    k = float(b * b)
    n_lag = r_res.size
    a_res = float(r_res.sum())
    a_true = a_res / max(1.0 - (3.0 * n_lag - 3.0 * a_res) / k, 0.5)
    beta = 3.0 * a_true / k
    r = r_res * (1.0 - beta) + beta
    # Residual texture in the "smooth" blocks adds a roughly constant
    # correlation at every lag; measure it on the outer ring (lag L, where
    # demosaicing leaves none) and remove it from the inner window.
    base = max(0.0, float(r[ring].mean()))
    r = (r - base) / (1.0 - base)
    r[L, L] = 1.0
    return r, int(per_block.shape[0])


def _gather(tiles: np.ndarray, at: np.ndarray, b: int) -> np.ndarray:
    """Return the b×b blocks (n, b, b, C) of ``tiles`` at (tile, row, col) ``at`` (n, 3)."""
    out = np.empty((len(at), b, b, tiles.shape[-1]), dtype=tiles.dtype)  # slice copies:
    for i, (t, r, c) in enumerate(at.tolist()):  # 4x faster than fancy indexing
        out[i] = tiles[t, r: r + b, c: c + b]
    return out


def _least_textured_blocks(
    tiles: np.ndarray, origins: np.ndarray, idx: np.ndarray, order: np.ndarray,
    rank: np.ndarray, bins: np.ndarray, b: int, c: int, per_bin: int,
    design: np.ndarray, pinv: np.ndarray, rss: np.ndarray,
) -> np.ndarray:
    """Return affine-fit residuals (n, b, b) of channel ``c``: the least texture-dominated blocks.

    Among :data:`_CORR_POOL` × ``per_bin`` lowest-σ̂ candidates per bin, those with the
    highest fine-to-residual energy ratio in another channel (texture lowers it).
    """
    cand = order[rank < per_bin * _CORR_POOL]
    cb = bins[cand]
    oc = origins[idx[cand]]
    pt = _gather(tiles, oc, b)  # (n, b, b, C)
    C = pt.shape[-1]
    others = [d for d in range(C) if d != c] or [c]
    rank_by = 1 if C == 3 and c != 1 else others[0]
    score = patch_fine_ratio(np.ascontiguousarray(pt[..., rank_by]), rss[idx[cand], rank_by])
    o2 = np.lexsort((-score, cb))
    sb2 = cb[o2]
    start2 = np.r_[0, np.flatnonzero(sb2[1:] != sb2[:-1]) + 1]
    rank2 = np.arange(sb2.size) - np.repeat(start2, np.diff(np.r_[start2, sb2.size]))
    sel = o2[rank2 < per_bin]
    flat3 = pt[sel].reshape(len(sel), b * b, C)
    res3 = flat3 - design @ (pinv @ flat3)
    res = res3[..., c]
    if C == 3:
        res = less_shared(res, res3[..., others])
    return res.reshape(-1, b, b)


_MAX_ITER = 20


def _grad_kernels(s: int) -> tuple[np.ndarray, np.ndarray]:
    kx = np.zeros((1, s + 1))
    kx[0, 0], kx[0, s] = -1.0, 1.0
    return kx, kx.T.copy()


def quadratic_stats(kernels: list[np.ndarray], rho: np.ndarray) -> tuple[float, float]:
    """Return mean and variance per pixel of ``Σ_i (k_i ∗ x)²``, x unit noise of correlation ρ.

    ``mean = Σ_i c_ii(0)``, ``var = 2 Σ_ij Σ_u c_ij(u)²`` (``c_ij`` the outputs'
    cross-covariance): a patch of n pixels sums to mean ``n·mean``, variance ≈ ``n·var``.
    """
    size = max(max(k.shape) for k in kernels)
    ks = []
    for k in kernels:
        pad = np.zeros((size, size))
        pad[: k.shape[0], : k.shape[1]] = k
        ks.append(pad)
    cs = {}
    for i, a in enumerate(ks):
        for j in range(i, len(ks)):
            cs[(i, j)] = convolve_full(convolve_full(a, ks[j][::-1, ::-1]), rho)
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
    """Return one band's weak-texture selection (None if too few patches).

    ``t`` is each patch's gradient energy over its pure-noise mean (a σ² reading); the
    selection is the fixed point of ``t < q σ_T²``, σ_T² the selected patches' mean ``t``.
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
    """Return the design matrix of the quadratic fitted per correlation patch."""
    return np.stack([np.ones(rr.size), rr.ravel(), cc.ravel(), rr.ravel() ** 2, cc.ravel() ** 2,
                     (rr * cc).ravel()], axis=1)


@functools.lru_cache(maxsize=4)
def _fit_matrices(p: int, L: int) -> tuple[np.ndarray, np.ndarray]:
    """Return :func:`_fit_bias_matrix` and the patch fit's hat matrix (read-only, cached)."""
    t = np.arange(p, dtype=np.float64) - (p - 1) / 2.0
    rr, cc = np.meshgrid(t, t, indexing="ij")
    D = _design(rr, cc)
    H_hat = D @ np.linalg.pinv(D)
    K = _fit_bias_matrix(p, L)
    K.flags.writeable = False
    H_hat.flags.writeable = False
    return K, H_hat


def _fit_bias_matrix(p: int, L: int) -> np.ndarray:
    """Return K with ``acf = K ρ``, the pooled lag products of quadratic-fit residuals (p×p).

    Column u: the mean residual product at every lag of the window from unit noise
    covariance at lag u.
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
    tiles: np.ndarray, lo: np.ndarray, hi: np.ndarray, block: Correlation, *, n_bins: int = 32,
) -> Correlation:
    """Return the block correlation, re-measured on weak-texture patches where white-ish.

    Only channels whose block reading passes :data:`~camnoise.single.finescale.MIN_FINE_GAIN`:
    per intensity band, :data:`WT_CORR_PATCH`-pixel weak-texture patches' residuals,
    correlated with the fit's bias undone (:func:`_fit_bias_matrix`); the higher reading
    is kept, ``block`` when fewer than :data:`WT_CORR_MIN` patches.  ``lo``, ``hi``: clip levels.
    """
    C = block.rho.shape[0]
    L = block.rho.shape[-1] // 2
    white = [c for c in range(C) if fine_gain(block.rho[c], 1)[0] >= MIN_FINE_GAIN]
    got = _weak_rho(tiles, lo, hi, L, n_bins, white) if white else None
    if got is None:
        return block
    rho_w, n_used = got
    rho, area, area2 = block.rho.copy(), block.area.copy(), block.area2.copy()
    for c in white:
        # texture is smoother than noise and only lowers the fine operator's gain:
        # of the two readings the one with the higher gain is the less textured
        if fine_gain(rho_w[c], 1)[0] > fine_gain(rho[c], 1)[0]:
            rho[c] = rho_w[c]
            inner = rho_w[c, 1:-1, 1:-1]
            area[c] = max(1.0, float(inner.sum()))
            area2[c] = max(1.0, float((inner**2).sum()))
    return Correlation(area=area, area2=area2, rho=rho, n_blocks=block.n_blocks + n_used)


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
