"""Texture across colour channels: subtraction of the shared part, and the texture test.

Texture is common to R, G and B (up to a gain), camera noise nearly independent
between them, so a block's residual cross products tell one from the other.
"""

from __future__ import annotations

import numpy as np

from camnoise.nlf import NoiseSamples
from camnoise.single.blocks import PAIRS

__all__ = [
    "TEXTURE_BASE_PCT", "TEXTURE_BASE_Z", "TEXTURE_CAP", "TEXTURE_MIN_KEEP", "pair_scale",
    "subtract_texture", "texture_keep",
]

TEXTURE_CAP = 0.65
"""At most this fraction of a block's RSS is taken out as texture."""
TEXTURE_BASE_PCT = 10.0
"""Percentile of the blocks' pair correlations that estimates the noise's own
cross-channel correlation (with :data:`TEXTURE_BASE_Z`)."""
TEXTURE_BASE_Z = 0.64
"""The noise baseline is the percentile above plus this many 1/√k_eff."""


def pair_scale(rss: np.ndarray) -> np.ndarray:
    """``√(R_a R_b)`` per block for the channel pairs :data:`PAIRS`, shape (n, 3)."""
    a, b = [p for p, _ in PAIRS], [q for _, q in PAIRS]
    return np.sqrt(np.maximum(rss[:, a] * rss[:, b], 1e-300))


def subtract_texture(
    rss: np.ndarray, xr: np.ndarray, ok: np.ndarray, k_eff: float, z: float
) -> np.ndarray:
    """Return the blocks' RSS (n, 3) less the texture shared by R, G and B.

    One-factor model ``X_ij = ρ0_ij √(R_i R_j) + a_i a_j T`` of the cross products ``xr``;
    blocks above ``ρ0 + z/√k_eff`` are corrected, by at most :data:`TEXTURE_CAP` of the RSS.
    """
    scale = pair_scale(rss)
    pr = xr / scale
    usable = ok.all(axis=1)
    base = np.zeros(len(PAIRS))
    if int(usable.sum()) >= 20:
        base = np.percentile(pr[usable], TEXTURE_BASE_PCT, axis=0)
        base = np.maximum(base + TEXTURE_BASE_Z / np.sqrt(k_eff), 0.0)
    significant = np.all(pr > base + z / np.sqrt(k_eff), axis=1)
    x = xr - base * scale
    tex = np.zeros_like(rss)
    sel = significant & np.all(x > 0, axis=1)  # then every ratio below is finite and > 0
    xs = x[sel]
    tex[sel, 0] = xs[:, 0] * xs[:, 1] / xs[:, 2]
    tex[sel, 1] = xs[:, 0] * xs[:, 2] / xs[:, 1]
    tex[sel, 2] = xs[:, 1] * xs[:, 2] / xs[:, 0]
    return rss - np.minimum(tex, TEXTURE_CAP * rss)


TEXTURE_MIN_KEEP = 3
"""An envelope bin keeps all its samples if fewer than this pass the texture test."""


def texture_keep(
    samples: NoiseSamples, rho: np.ndarray, z: float, bin_width: float
) -> np.ndarray:
    """Return which samples pass the cross-channel texture test.

    A sample is kept when its block's cross-channel residual correlation ``rho`` is at
    most the channel's 10th percentile (the noise baseline) plus ``z / sqrt(k_eff)``;
    envelope bins where fewer than :data:`TEXTURE_MIN_KEEP` would remain keep all theirs.
    """
    keep = np.ones(len(samples), dtype=bool)
    n_bins = max(1, round(1.0 / bin_width))
    bins = np.clip((samples.intensity * n_bins).astype(np.int64), 0, n_bins - 1)
    for c in np.unique(samples.channel).tolist():
        sel = samples.channel == c
        if sel.sum() < 20:
            continue
        base = float(np.percentile(rho[sel], 10))
        keep[sel] = rho[sel] <= base + z / np.sqrt(samples.k_eff[sel])
    key = samples.channel * n_bins + bins
    n_all = np.bincount(key, minlength=n_bins * (int(samples.channel.max(initial=0)) + 1))
    n_keep = np.bincount(key[keep], minlength=n_all.size)
    restore = (n_keep < TEXTURE_MIN_KEEP)[key]
    return keep | restore

