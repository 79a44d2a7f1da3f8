"""Numerical pieces of the envelope likelihood: the Mills ratio and curve interpolation."""

from __future__ import annotations

import numpy as np
from scipy.special import log_ndtr

from camnoise.nlf import N_BINS

__all__ = ["LOG_SQRT_2PI", "interp_matrix", "mills_ratio"]

LOG_SQRT_2PI = 0.5 * np.log(2.0 * np.pi)


def interp_matrix(intensity: np.ndarray, n_bins: int = N_BINS) -> np.ndarray:
    """Dense linear-interpolation weights (n, n_bins) from the bin grid to ``intensity``."""
    x = np.clip(np.asarray(intensity, dtype=np.float64), 0.5 / n_bins, 1 - 0.5 / n_bins)
    pos = x * n_bins - 0.5
    i0 = np.clip(np.floor(pos).astype(np.int64), 0, n_bins - 2)
    t = pos - i0
    E = np.zeros((x.size, n_bins))
    rows = np.arange(x.size)
    E[rows, i0] = 1.0 - t
    E[rows, i0 + 1] += t
    return E


def mills_ratio(
    u: np.ndarray, log_cdf: np.ndarray | None = None, half_u2: np.ndarray | None = None,
) -> np.ndarray:
    """φ(u) / Φ(u), stable for very negative u.

    For u < −8 the direct form cancels two huge numbers; there the asymptotic
    series ``−u / (1 − 1/u² + 3/u⁴ − 15/u⁶)`` is exact to double precision.
    ``log_cdf`` (``log Φ(u)``) and ``half_u2`` (``u²/2``) may be passed when the
    caller has them already.
    """
    u = np.asarray(u, dtype=np.float64)
    if log_cdf is None:
        log_cdf = log_ndtr(u)
    if half_u2 is None:
        half_u2 = 0.5 * u * u
    far = u < -8.0
    out = np.zeros_like(u)
    # only where u >= -8: far out the two huge terms cancel badly (overflow risk)
    np.exp(-half_u2 - LOG_SQRT_2PI - log_cdf, out=out, where=~far)
    if not far.any():
        return out
    uf = u[far]
    i2 = 1.0 / (uf * uf)
    out[far] = -uf / (1.0 - i2 + 3.0 * i2 * i2 - 15.0 * i2 * i2 * i2)
    return out
