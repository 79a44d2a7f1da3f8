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

    Only for the shipped prior (the map was fitted to its components).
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


ABSCISSA_SHIFT = 0.8
"""c of the dark-end abscissa correction δ = c · τ τ′ (:func:`to_clean_abscissa`).

A block's mean is the mean of its *noisy* pixels, ``E f(clip(L + n))``, while the
NLF is indexed by the clean intensity ``f(L)``.  To second order δ = ½ f″(L) σ_L²
= ½ τ_w τ_w′ (τ_w the photosite noise, read-noise limit); quadrature over the
Table-1 camera and crf 140 puts the exact δ at 0.7–1.2 × ½ τ_w τ_w′ for I < 0.25
(clipping at 0 included).  Demosaiced noise has τ ≈ 0.78 τ_w, so ½ τ_w τ_w′ ≈
0.83 τ τ′ in the observed τ: c = 0.8.  Near black δ is +0.012–0.019 (crf row 59),
and with τ rising steeply there the uncorrected dark envelope read 0.82–0.86 of
the truth (a flat field: survivors of the clipping read only 4–5 % low, the rest
is this shift).  BSDS500 train, 30 images (round 4, ``tools/results/issue-3.md``),
RMS crf 59 | crf 140: off 0.00540 | 0.00482; c 0.6 0.00517 | 0.00468, 0.8
0.00517 | 0.00464, 1.0 0.00518 | 0.00470 (all intensities), 0.8 with
:data:`ABSCISSA_MAX` 0.3: 0.00514 | 0.00463 and no other camera of the sweep
worse by more than 1 %."""
ABSCISSA_MAX = 0.3
"""Only samples below this intensity are moved: above it δ changes sign and the
τ τ′ approximation is poor (0.4–2.6 × the exact δ at I = 0.3–0.5); correcting
every intensity made crf 10, 100, 163 and 190 1–4 % worse on train."""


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
