"""Exact noise level function of a camera with bilinear RGGB demosaicing.

The camera of :func:`camnoise.model.simulate.simulate_noise` (``demosaic=True``):
on a flat region a pixel holds ``f(X̄_k)``, the response of the mean of k clipped
samples, k by site type (:data:`SITE_TYPES`); its moments are computed exactly, by
quadrature (:func:`clipped_moments`) or by FFT convolution on two grids,
Richardson-extrapolated.  Units: normalized, [0, 1].

References
----------
C. Liu, W. T. Freeman, R. Szeliski and S. B. Kang, "Noise Estimation from a
Single Image", CVPR 2006, doi:10.1109/CVPR.2006.207 (Fig. 2b: demosaicing
before the response curve).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.fft import irfft, next_fast_len, rfft
from scipy.special import ndtr

from camnoise._typing import ArrayLike, FloatArray
from camnoise.errors import InvalidInputError
from camnoise.model.crf import CRF, N_SAMPLES
from camnoise.nlf import bin_centers

__all__ = [
    "N_CELLS",
    "QUAD_NODES",
    "SITE_TYPES",
    "clipped_moments",
    "demosaic_moments",
    "mean_sample_moments",
    "tau_demosaic",
]

#: Gauss–Legendre nodes of the one-dimensional moments.
QUAD_NODES = 64
#: Grid points of one sample's distribution where clipping matters (coarse grid).
N_CELLS = 65
#: Site types of bilinear RGGB demosaicing per channel: (fraction of pixels, k).
SITE_TYPES: dict[str, tuple[tuple[float, int], ...]] = {
    "R": ((0.25, 1), (0.5, 2), (0.25, 4)),
    "G": ((0.5, 1), (0.5, 4)),
    "B": ((0.25, 1), (0.5, 2), (0.25, 4)),
}
_ZMAX = 8.0
# A sample beyond this many σ from a clip point clips with probability < 1e-9:
# the mean of k samples is then normal to that accuracy.
_ZNEAR = 6.0
_KNOTS_PER_CELL = 2.0  # linear pieces of the response per coarse cell, at most
_MAX_DOUBLINGS = 2  # of the coarse grid, for wide spans
_CHUNK = 1 << 22  # floats per FFT block


def clipped_moments(
    crf: CRF, L: ArrayLike, s: ArrayLike, *, n_nodes: int = QUAD_NODES
) -> tuple[FloatArray, FloatArray]:
    """Mean and variance of ``f(clip(L + s z, 0, 1))``, ``z ~ N(0, 1)``.

    Parameters
    ----------
    crf : CRF
        Camera response.
    L, s : array_like
        Linear value in [0, 1] and noise std >= 0, broadcast together.
    n_nodes : int
        Gauss–Legendre nodes on the unclipped range.

    Returns
    -------
    mean, var : ndarray
        Brightness moments (normalized units), the broadcast shape of ``L``
        and ``s``; ``var`` >= 0.

    Notes
    -----
    Masses beyond the clip points come from the normal CDF; the range
    ``[max(z0, -8), min(z1, 8)]`` is integrated with Gauss–Legendre nodes.
    """
    La, sa = np.broadcast_arrays(np.asarray(L, dtype=np.float64),
                                 np.asarray(s, dtype=np.float64))
    x, wl = np.polynomial.legendre.leggauss(int(n_nodes))
    sd = np.maximum(sa, 1e-300)
    c0 = -La / sd
    c1 = (1.0 - La) / sd
    z0 = np.maximum(c0, -_ZMAX)
    z1 = np.minimum(c1, _ZMAX)
    half = 0.5 * (z1 - z0)
    zz = (0.5 * (z1 + z0))[..., None] + half[..., None] * x
    ww = half[..., None] * wl * np.exp(-0.5 * zz * zz) / math.sqrt(2.0 * math.pi)
    p0 = np.where(c0 >= -_ZMAX, ndtr(c0), 0.0)
    p1 = np.where(c1 <= _ZMAX, ndtr(-c1), 0.0)
    f0 = float(crf.forward(0.0))
    f1 = float(crf.forward(1.0))
    Y = crf.forward(La[..., None] + sd[..., None] * zz)
    W = ww.sum(axis=-1) + p0 + p1
    mean = ((Y * ww).sum(axis=-1) + f0 * p0 + f1 * p1) / W
    var = (
        (((Y - mean[..., None]) ** 2) * ww).sum(axis=-1)
        + (f0 - mean) ** 2 * p0
        + (f1 - mean) ** 2 * p1
    ) / W
    return mean, np.maximum(var, 0.0)


def _grid_moments(
    crf: CRF, L: FloatArray, s: FloatArray, k: int, n_cells: int
) -> tuple[FloatArray, FloatArray]:
    """Return the moments of ``f(mean of k clipped samples)`` on one grid (1-D ``L``, ``s``)."""
    n_out = k * (n_cells - 1) + 1
    n_fft = next_fast_len(n_out, real=True)
    mean = np.empty(L.shape)
    var = np.empty(L.shape)
    step = max(1, _CHUNK // n_fft)
    j_in = np.arange(n_cells, dtype=np.float64)
    j_out = np.arange(n_out, dtype=np.float64)
    for lo in range(0, L.size, step):
        Lc, sc = L[lo:lo + step, None], s[lo:lo + step, None]
        a = np.maximum(Lc - _ZMAX * sc, 0.0)
        b = np.minimum(Lc + _ZMAX * sc, 1.0)
        h = (b - a) / (n_cells - 1)
        # Cell j is [x_j - h/2, x_j + h/2]; the end cells extend to -inf / +inf,
        # so the clipped masses (and the dropped tails) sit on the end points.
        cdf = ndtr((a + h * (j_in[:-1] + 0.5) - Lc) / sc)
        p = np.diff(cdf, axis=1, prepend=0.0, append=1.0)
        q = irfft(rfft(p, n_fft, axis=1) ** k, n_fft, axis=1)[:, :n_out]
        np.maximum(q, 0.0, out=q)
        q /= q.sum(axis=1, keepdims=True)
        y = crf.forward(a + (h / k) * j_out)
        m = (q * y).sum(axis=1)
        mean[lo:lo + step] = m
        var[lo:lo + step] = (q * (y - m[:, None]) ** 2).sum(axis=1)
    return mean, var


def mean_sample_moments(
    crf: CRF,
    L: ArrayLike,
    s: ArrayLike,
    k: int,
    *,
    n_nodes: int = QUAD_NODES,
    n_cells: int = N_CELLS,
) -> tuple[FloatArray, FloatArray]:
    """Mean and variance of ``f(X̄_k)``, ``X̄_k`` the mean of ``k`` clipped samples.

    ``X̄_k``: the linear value bilinear demosaicing interpolates from ``k`` neighbours.

    Parameters
    ----------
    crf, L, s, n_nodes
        As in :func:`clipped_moments` (``s`` the noise std of one sample).
    k : int
        Number of samples averaged, >= 1.
    n_cells : int
        Grid points of the coarse discretization where clipping matters; the
        fine grid has ``2 n_cells - 1``.

    Returns
    -------
    mean, var : ndarray
        Brightness moments, the broadcast shape of ``L`` and ``s``.

    Raises
    ------
    InvalidInputError
        ``k`` < 1 or ``n_cells`` < 9.
    """
    k = int(k)
    if k < 1:
        msg = f"k must be >= 1, got {k}"
        raise InvalidInputError(msg)
    if int(n_cells) < 9:
        msg = f"n_cells must be >= 9, got {n_cells}"
        raise InvalidInputError(msg)
    La, sa = np.broadcast_arrays(np.asarray(L, dtype=np.float64),
                                 np.asarray(s, dtype=np.float64))
    if k == 1:
        return clipped_moments(crf, La, sa, n_nodes=n_nodes)
    near = (sa > 0) & (np.minimum(La, 1.0 - La) < _ZNEAR * sa)
    mean = np.empty(La.shape)
    var = np.empty(La.shape)
    far = ~near
    mean[far], var[far] = clipped_moments(crf, La[far], sa[far] / math.sqrt(k),
                                          n_nodes=n_nodes)
    if not near.any():
        return mean, var
    Ln, sn = La[near], sa[near]
    span = np.minimum(Ln + _ZMAX * sn, 1.0) - np.maximum(Ln - _ZMAX * sn, 0.0)
    # Coarse grid: n_cells points, doubled (up to _MAX_DOUBLINGS times) where a
    # cell would span more than _KNOTS_PER_CELL of the response's linear pieces.
    n0 = int(n_cells)
    need = span * (N_SAMPLES - 1) / _KNOTS_PER_CELL / (n0 - 1)
    doublings = np.clip(np.ceil(np.log2(np.maximum(need, 1.0))), 0, _MAX_DOUBLINGS)
    mn = np.empty(Ln.shape)
    vn = np.empty(Ln.shape)
    for d in np.unique(doublings).astype(int):
        sel = doublings == d
        n1 = (n0 - 1) * 2**d + 1
        m1, v1 = _grid_moments(crf, Ln[sel], sn[sel], k, n1)
        m2, v2 = _grid_moments(crf, Ln[sel], sn[sel], k, 2 * n1 - 1)
        mn[sel] = m2 + (m2 - m1) / 3.0
        vn[sel] = np.maximum(v2 + (v2 - v1) / 3.0, 0.0)
    mean[near] = mn
    var[near] = vn
    return mean, var


def _check_channels(channels: str | tuple[str, ...]) -> tuple[str, ...]:
    ch = tuple(channels)
    bad = [c for c in ch if c not in SITE_TYPES]
    if bad or not ch:
        msg = f"channels must be drawn from {tuple(SITE_TYPES)}, got {channels!r}"
        raise InvalidInputError(msg)
    return ch


def demosaic_moments(
    crf: CRF,
    sigma_s: ArrayLike,
    sigma_c: ArrayLike,
    *,
    intensity: ArrayLike | None = None,
    channels: str | tuple[str, ...] = ("R", "G", "B"),
    n_nodes: int = QUAD_NODES,
    n_cells: int = N_CELLS,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Moments of a bilinear-demosaiced camera's output on flat regions, per channel.

    Parameters
    ----------
    crf : CRF
        Camera response.
    sigma_s, sigma_c : array_like
        Noise parameters, >= 0, broadcast to a common shape P.
    intensity : array_like of shape (K,), optional
        Clean brightness ``I = f(L)``; default the 256 bin centres.
    channels : sequence of {"R", "G", "B"}
        Channels to return (R and B are identical).
    n_nodes, n_cells : int
        Accuracy controls (see :func:`mean_sample_moments`).

    Returns
    -------
    mean : ndarray of shape (C,) + P + (K,)
        Expected brightness ``Σ_t w_t E f(X̄_{k_t})`` over the channel's pixels.
    var : ndarray of shape (C,) + P + (K,)
        Pooled noise variance ``Σ_t w_t Var f(X̄_{k_t})`` (the squared NLF).
    between : ndarray of shape (C,) + P + (K,)
        ``Σ_t w_t (E f(X̄_{k_t}) - mean)²``: what the site types' different
        expectations add to the spread of all pixels about their common mean.

    Examples
    --------
    >>> from camnoise.model.crf import get_crf
    >>> mean, var, between = demosaic_moments(get_crf("gamma2.2"), 0.1, 0.02)
    >>> var.shape
    (3, 256)
    """
    ch = _check_channels(channels)
    I = bin_centers() if intensity is None else np.asarray(intensity, dtype=np.float64)
    ss, sc = np.broadcast_arrays(np.asarray(sigma_s, dtype=np.float64),
                                 np.asarray(sigma_c, dtype=np.float64))
    L = np.broadcast_to(crf.inverse(I), ss.shape + I.shape)
    s = np.sqrt(L * ss[..., None] ** 2 + sc[..., None] ** 2)
    ks = sorted({k for c in ch for _, k in SITE_TYPES[c]})
    site = {k: mean_sample_moments(crf, L, s, k, n_nodes=n_nodes, n_cells=n_cells)
            for k in ks}
    means, vars_, betw = [], [], []
    for c in ch:
        mu = sum(w * site[k][0] for w, k in SITE_TYPES[c])
        means.append(mu)
        vars_.append(sum(w * site[k][1] for w, k in SITE_TYPES[c]))
        betw.append(sum(w * (site[k][0] - mu) ** 2 for w, k in SITE_TYPES[c]))
    return np.stack(means), np.stack(vars_), np.stack(betw)


def tau_demosaic(
    crf: CRF,
    sigma_s: ArrayLike,
    sigma_c: ArrayLike,
    *,
    intensity: ArrayLike | None = None,
    channels: str | tuple[str, ...] = ("R", "G", "B"),
    n_nodes: int = QUAD_NODES,
    n_cells: int = N_CELLS,
) -> FloatArray:
    """Return the exact NLF ``σ(I)`` of a bilinear-demosaiced camera per channel.

    Parameters as :func:`demosaic_moments`; returns ``sqrt(Σ_t w_t Var f(X̄_{k_t}))`` of
    shape (C,) + P + (K,), normalized units, at the clean intensities.

    Examples
    --------
    >>> from camnoise.model.crf import get_crf
    >>> tau = tau_demosaic(get_crf("gamma2.2"), 0.001, 0.0001, channels="RG")
    >>> tau.shape
    (2, 256)
    """
    return np.sqrt(demosaic_moments(crf, sigma_s, sigma_c, intensity=intensity,
                                    channels=channels, n_nodes=n_nodes,
                                    n_cells=n_cells)[1])
