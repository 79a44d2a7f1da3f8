"""Where on the intensity axis an envelope point sits: noisy block mean or clean intensity.

A block's mean is the mean of its *noisy* pixels, ``E f(clip(L + n))``, while the
NLF is indexed by the clean intensity ``f(L)``; the two differ where the
response is curved or the noise is clipped (the dark end).  Two remedies:
:func:`to_clean_abscissa` moves dark samples to the clean intensity
(``abscissa="clean"`` with the local prior, the default), and
:func:`observed_basis` re-indexes the prior curves by the noisy mean
(``abscissa="mean"``).  Measured effects: ``docs/single-image-estimator.md``.
"""

from __future__ import annotations

import functools
import json
from typing import Any

import numpy as np

from camnoise._registry import DATA_DIR
from camnoise.model.prior import load_prior
from camnoise.nlf import N_BINS, NoiseSamples, bin_centers

__all__ = ["ABSCISSA_MAX", "ABSCISSA_SHIFT", "observed_basis", "to_clean_abscissa"]

_ABSCISSA_NAME = "nlf_abscissa.json"


@functools.lru_cache(maxsize=1)
def _abscissa_map() -> tuple[np.ndarray, np.ndarray] | None:
    """``(offset (256,), P (256, m_max))`` of ``camnoise/data/nlf_abscissa.json`` or None."""
    p = DATA_DIR / _ABSCISSA_NAME
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
        off = np.asarray(doc["offset"], dtype=np.float64)
        P = np.asarray(doc["P"], dtype=np.float64)
    except (OSError, ValueError, KeyError):
        return None
    if off.shape != (N_BINS,) or P.ndim != 2 or P.shape[0] != N_BINS:
        return None
    if not (np.all(np.isfinite(off)) and np.all(np.isfinite(P))):
        return None
    off.flags.writeable = False
    P.flags.writeable = False
    return off, P


def observed_basis(prior: Any, m: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Return the prior's curves on the noisy-mean abscissa: (obs_mean, obs_basis (256, m)).

    Only for the shipped prior (the map was fitted to its components), and for m
    up to the map's columns (its 16 main components; None beyond).
    """
    amap = _abscissa_map()
    if amap is None:
        return None
    default = load_prior()
    if prior is not default and not (
        np.array_equal(np.asarray(prior.mean), np.asarray(default.mean))
        and np.shape(prior.components) == np.shape(default.components)
        and np.array_equal(np.asarray(prior.components), np.asarray(default.components))
    ):
        return None
    off, P = amap
    if m > P.shape[1]:
        return None
    return off, P[:, :m] * np.sqrt(np.asarray(prior.eigenvalues[:m]))[None, :]


ABSCISSA_SHIFT = 0.5
"""c of the dark-end abscissa correction δ = c · τ τ′ (:func:`to_clean_abscissa`).

The camera demosaics linear values, so a block mean is ``E f(X̄)`` with X̄ the
demosaiced linear value (variance σ_d²) and sits ½ f″(L) σ_d² above the clean
intensity to second order; with τ = f′ σ_d, τ τ′ = f″ σ_d² + f′ σ_d σ_d′, so
δ = ½ τ τ′ less a small shot-noise term: c = ½.  Measurements:
``docs/single-image-estimator.md``."""

ABSCISSA_MAX = 0.3
"""Only samples below this intensity are moved: above it δ changes sign and the
τ τ′ approximation is poor."""


def to_clean_abscissa(samples: NoiseSamples, tau: np.ndarray) -> NoiseSamples:
    """Move sample intensities from the noisy block mean to the clean intensity.

    ``I ← I − c · τ(I) τ′(I)`` with c = :data:`ABSCISSA_SHIFT`, for samples below
    :data:`ABSCISSA_MAX` (see there for the derivation); ``tau`` (C, 256) is a
    first estimate of the curve on the bin centres (normalized units), channel
    c of the samples uses ``tau[c]``.  σ̂, counts and channels are unchanged.
    """
    grid = bin_centers()
    I = samples.intensity.copy()
    for c in np.unique(samples.channel).tolist():
        t = tau[c]
        d = ABSCISSA_SHIFT * t * np.gradient(t, grid)
        sel = (samples.channel == c) & (I < ABSCISSA_MAX)
        I[sel] = np.clip(I[sel] - np.interp(I[sel], grid, d), 0.0, 1.0)
    return NoiseSamples(
        I, samples.sigma, samples.count, samples.channel, samples.k_eff,
        channels=samples.channels, image_shape=samples.image_shape,
    )
