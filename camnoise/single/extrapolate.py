"""Outside the data: the nearest simulated camera curves (local prior, dictionary).

The envelope supports the curve only on the intensity bins it occupies.  Beyond
them the PCA prior extrapolates (the paper's), or the curve borrows the shape of
the simulated camera curves of ``camnoise/data/nlf_dictionary.json`` nearest to
it on the supported bins (:func:`extrapolate_dictionary`): as the centre of a
local prior for a second MAP solve (``extrapolation="local"``, the default) or
joined to the estimate directly (``"dictionary"``).
"""

from __future__ import annotations

import dataclasses
import functools
import json
from typing import TYPE_CHECKING

import numpy as np

from camnoise._registry import DATA_DIR
from camnoise.errors import InvalidInputError
from camnoise.nlf import N_BINS
from camnoise.single.threads import single_threaded_blas

if TYPE_CHECKING:
    from camnoise.single.mapfit import MAPProblem

__all__ = [
    "COARSE_CLOSENESS_FACTOR",
    "LOCAL_PRIOR_WEIGHT",
    "coarse_problem",
    "dictionary",
    "extrapolate_dictionary",
]

LOCAL_PRIOR_WEIGHT = 10.0
"""Weight of the prior term in the ``extrapolation="local"`` re-solve: the prior
centred on the nearest simulated cameras is trusted 10× the training spread's prior
(``docs/single-image-estimator.md``)."""
COARSE_CLOSENESS_FACTOR = 1.0
"""The coarse MAP the neighbours are fitted to uses the closeness width s times this
(:func:`coarse_problem`).  1 (the estimator's own problem): a smaller factor helps
some cameras and hurts others (``tools/results/single-image-map.md``)."""
_DICTIONARY_NAME = "nlf_dictionary.json"
_N_NEIGHBOURS = 20


@functools.lru_cache(maxsize=1)
def dictionary() -> np.ndarray | None:
    """Curves (N, 256) of ``camnoise/data/nlf_dictionary.json`` (None if absent)."""
    p = DATA_DIR / _DICTIONARY_NAME
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
        D = np.asarray(doc["mean"]) + np.asarray(doc["coefficients"]) @ np.asarray(
            doc["components"]
        )
    except (OSError, ValueError, KeyError):
        return None
    D = np.maximum(D, 0.0)
    D = D[np.all(np.isfinite(D), axis=1) & (D.max(axis=1) > 0)]
    D.flags.writeable = False
    return D if D.shape[1] == N_BINS and D.shape[0] else None


@functools.lru_cache(maxsize=1)
def _dictionary_squares() -> np.ndarray | None:
    """Return ``dictionary() ** 2``, computed once."""
    D = dictionary()
    if D is None:
        return None
    D2 = D * D
    D2.flags.writeable = False
    return D2


def coarse_problem(prob: MAPProblem, factor: float | None = None) -> MAPProblem:
    """Return the MAP problem whose coarse solution the dictionary neighbours are fitted to.

    ``prob`` with the closeness width s (the model-error floor of every
    envelope point, in units of σ̂) times ``factor`` (default
    :data:`COARSE_CLOSENESS_FACTOR`; 1 returns ``prob`` itself).  With a factor
    below 1 each point's error is closer to its own sampling error σ̂/√(2k):
    the well-sampled bulk of the envelope weighs more against the global PCA
    prior than the sparse bins at the data's ends, so the prior's shape pulls
    the bulk less and the ends keep their larger uncertainty.  The prior and
    the constraints are unchanged.

    Parameters
    ----------
    prob : MAPProblem
    factor : float, optional
        > 0.

    Returns
    -------
    MAPProblem
        ``prob`` with ``s`` scaled by the factor (``prob`` itself for 1); raises
        :class:`~camnoise.errors.InvalidInputError` for a factor not finite and > 0.
    """
    f = COARSE_CLOSENESS_FACTOR if factor is None else float(factor)
    if not (np.isfinite(f) and f > 0):
        msg = (f"the closeness factor must be a finite number > 0, got {factor!r}; pass "
               f"None for the default {COARSE_CLOSENESS_FACTOR}")
        raise InvalidInputError(msg)
    if f == 1.0:
        return prob
    return dataclasses.replace(prob, s=prob.s * f)


def extrapolate_dictionary(
    sigma: np.ndarray, valid: np.ndarray, curves: np.ndarray,
    n_neighbours: int = _N_NEIGHBOURS, *, joint: bool = False, targets_only: bool = False,
) -> np.ndarray:
    """Replace σ outside ``valid`` by the nearest simulated camera curves.

    Every dictionary curve d is scaled to each channel's estimate on its valid
    bins (weighted least squares, weights 1/σ²).  The ``n_neighbours`` curves
    with the smallest residual — summed over the channels when ``joint`` (one
    camera: channels share the response and noise parameters up to a gain,
    so a channel with little data borrows the shape seen in the others) —
    are scaled per channel and averaged; that fills the invalid bins, times
    the ratio estimate/neighbour-mean interpolated from the valid bins (so the
    curve is continuous where the data end).

    Parameters
    ----------
    sigma, valid : ndarray of shape (C, 256)
    curves : ndarray of shape (N, 256)
    n_neighbours : int
    targets_only : bool
        Return, per channel with valid bins, the scaled mean of the nearest
        curves over all 256 bins (no joining; other channels unchanged).
    joint : bool
        Choose the neighbours on the summed residual (train sweep: RMS 0.0051,
        max 0.0094) or per channel (0.0050, 0.0093; the default).

    Returns
    -------
    ndarray of shape (C, 256), finite and >= 0
    """
    out = np.array(sigma, dtype=np.float64, copy=True)
    grid = np.arange(sigma.shape[1])
    sq = _dictionary_squares() if curves is dictionary() else None
    curves2 = curves * curves if sq is None else sq
    C = sigma.shape[0]
    scale = np.zeros((C, curves.shape[0]))
    resid = np.zeros((C, curves.shape[0]))
    has = np.array([bool(valid[c].any()) for c in range(C)])
    w = np.where(valid, 1.0 / np.maximum(sigma, 1e-4) ** 2, 0.0)  # (C, 256)
    t0 = np.where(valid, sigma, 0.0)
    wt = w * t0
    # best scale a = Σ w d t / Σ w d², residual Σ w t² − (Σ w d t)² / Σ w d²; one
    # product per sum for all channels (one BLAS thread: estimate_nlf's caller
    # limits it, a multi-threaded BLAS on a busy machine costs more than it saves)
    with single_threaded_blas():
        s_dt = (curves @ wt.T).T  # (C, N)
        s_dd = np.maximum((curves2 @ w.T).T, 1e-30)
    for c in np.flatnonzero(has):
        scale[c] = s_dt[c] / s_dd[c]
        resid[c] = float(np.sum(wt[c] * t0[c])) - s_dt[c] * s_dt[c] / s_dd[c]
    total = resid[has].sum(axis=0) if has.any() else None
    for c in np.flatnonzero(has):
        v = valid[c]
        if v.all() and not targets_only:
            continue
        r = total if joint and total is not None else resid[c]
        best = np.argsort(r, kind="stable")[:n_neighbours]
        tt = (scale[c, best, None] * curves[best]).mean(axis=0)
        if targets_only:
            out[c] = tt
            continue
        ratio = np.interp(grid, np.flatnonzero(v), sigma[c][v] / np.maximum(tt[v], 1e-9))
        out[c][~v] = (tt * ratio)[~v]
    return np.maximum(np.nan_to_num(out, nan=0.0, posinf=0.0), 0.0)
