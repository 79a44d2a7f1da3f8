"""The lower envelope of the noise samples (Liu et al. 2006, §4.2).

Texture only adds variance, so the lower edge of the σ̂ samples per channel and bin
(:data:`ENVELOPE_METHODS`) bounds the noise; reasons: ``docs/single-image-estimator.md``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from camnoise.errors import EstimationError
from camnoise.nlf import N_BINS, NoiseSamples, bin_centers, bin_index
from camnoise.single.options import EstimateOptions
from camnoise.single.segment import BlockSamples, subset
from camnoise.single.texture import texture_keep

__all__ = [
    "ENVELOPE_BIN_WIDTH", "ENVELOPE_METHODS", "FLAT_SIGMA", "MIXTURE_NOISE_BIAS",
    "MIXTURE_SMOOTH_FRACTION", "MIXTURE_TEXTURE_RANGE", "N_ENVELOPE_BINS",
    "TEXTURE_ALLOWANCE", "Envelope", "EnvelopeSelection", "lower_envelope", "mixture_bias",
    "select_envelope", "update_envelope",
]

FLAT_SIGMA = 1e-5
"""Blocks with σ̂ below this (normalized units; 0.0026 DN at 8 bits) are fitted
exactly: they carry no noise information and are left out of the envelope."""

ENVELOPE_BIN_WIDTH = 1 / 32
"""Width h of an envelope bin in intensity."""

MIXTURE_SMOOTH_FRACTION = 0.15
"""w of the mixture envelope: the fraction of a bin's samples taken as smooth."""

MIXTURE_TEXTURE_RANGE = 1.5
"""R of the mixture envelope: a textured sample's excess is uniform on
[0, R · median σ̂ of the bin]."""

MIXTURE_NOISE_BIAS = 3.6
"""β of the mixture edge on pure noise: for any number ≥ 2 of samples of effective count
k, the ML edge sits at σ / (1 + β/k) (a fixed smooth fraction w reads the lower part of
a bin that is all smooth), whatever the count; it is divided out
(:func:`mixture_bias`; ``tests/single/test_envelope.py``)."""

TEXTURE_ALLOWANCE = 0.98
"""The edge, exact on pure noise, is multiplied by this: the least textured blocks of
natural scenes still hold texture below the fit's resolution.  Fitted on BSDS500 train
and the CC60 clean sources (``tools/results/envelope-bias.md``)."""

N_ENVELOPE_BINS = max(1, round(1.0 / ENVELOPE_BIN_WIDTH))

_N_TAU = 24  # grid points of the mixture edge, refined by a parabola through the best three
_MAX_PER_BIN = 300  # samples per bin the mixture edge looks at
_LOG_SQRT_2PI = 0.5 * np.log(2 * np.pi)


@dataclass(frozen=True)
class Envelope:
    """Lower-envelope points, one per channel and occupied bin (of ``n_bins`` over [0, 1]).

    ``intensity``, ``sigma`` (> 0) and ``k``: the mean intensity of the samples that make
    the point, its σ̂ and effective count; ``n_samples`` the samples in the bin.
    """

    channel: np.ndarray
    intensity: np.ndarray
    sigma: np.ndarray
    k: np.ndarray
    bin: np.ndarray
    n_samples: np.ndarray
    n_bins: int

    def support(self, n_channels: int) -> np.ndarray:
        """Return the (n_channels, 256) mask of NLF grid bins that hold an envelope point."""
        valid = np.zeros((n_channels, N_BINS), dtype=bool)
        grid_bin = bin_index(bin_centers(), self.n_bins)
        for c in range(n_channels):
            occupied = np.zeros(self.n_bins, dtype=bool)
            occupied[self.bin[self.channel == c]] = True
            valid[c] = occupied[grid_bin]
        return valid


@dataclass(frozen=True)
class EnvelopeSelection:
    """The estimator's second step: the envelope, the samples it was made of and all of them.

    ``n_textured`` counts the samples the texture test left out.
    """

    envelope: Envelope
    samples: NoiseSamples
    all_samples: NoiseSamples
    n_textured: int


def select_envelope(blocks: BlockSamples, options: EstimateOptions) -> EnvelopeSelection:
    """Take the lower envelope of the samples the texture test keeps.

    EstimationError (samples in ``partial``) when no sample is usable.
    """
    samples = kept = blocks.samples
    n_textured = 0
    if options.texture_test is not None and blocks.cross_channel is not None:
        keep = texture_keep(samples, blocks.cross_channel, options.texture_test,
                            ENVELOPE_BIN_WIDTH)
        n_textured = int(np.count_nonzero(~keep))
        if n_textured:
            kept = subset(samples, keep)
    env = lower_envelope(kept, options)
    if env.sigma.size == 0:
        msg = (
            "no usable noise samples: every block is clipped or noise-free "
            f"({len(samples)} samples); the image carries no noise information"
        )
        raise EstimationError(msg, partial=samples)
    return EnvelopeSelection(env, kept, samples, n_textured)


_Groups = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""Sorted samples (σ̂ ascending within each (channel, bin) group): σ̂, k_eff, intensity,
group starts and ends."""


def _envelope_liu2006(groups: _Groups, overlap: float) -> tuple[list, list, list]:
    """Return the paper's envelope: per group the minimum-σ̂ sample, its k_eff and intensity."""
    sg, ke, I, starts, _ = groups
    return list(sg[starts]), list(ke[starts]), list(I[starts])


def _envelope_mixture(groups: _Groups, overlap: float) -> tuple[list, list, list]:
    """Return per group the maximum-likelihood lower edge of a smooth/textured mixture.

    A fraction :data:`MIXTURE_SMOOTH_FRACTION` of samples is smooth, ``σ̂ ~ N(τ, τ²/(2 k_eff))``,
    the rest ``τ`` plus a uniform excess (:data:`MIXTURE_TEXTURE_RANGE`); the edge is
    bias-corrected (:func:`mixture_bias`) and multiplied by :data:`TEXTURE_ALLOWANCE`.
    Groups over :data:`_MAX_PER_BIN` samples are thinned to evenly spaced ranks.
    """
    sg, ke, I, starts, ends = groups
    n_per = ends - starts
    keep = np.ones(sg.size, dtype=bool)
    thin = np.ones(starts.size)
    for gi in np.flatnonzero(n_per > _MAX_PER_BIN).tolist():
        a0, e0 = int(starts[gi]), int(ends[gi])
        keep[a0:e0] = False
        keep[a0 + np.round(np.linspace(0, e0 - a0 - 1, _MAX_PER_BIN)).astype(np.int64)] = True
        thin[gi] = (e0 - a0) / _MAX_PER_BIN
    idx = np.flatnonzero(keep)
    k_starts = np.asarray(np.searchsorted(idx, starts), dtype=np.int64)
    k_ends = np.asarray(np.searchsorted(idx, ends), dtype=np.int64)
    taus, resp = _mixture_edges(sg[idx], ke[idx], k_starts, k_ends, MIXTURE_TEXTURE_RANGE,
                                MIXTURE_SMOOTH_FRACTION)
    out_s, out_k, out_I = [], [], []
    for g in range(starts.size):
        sub = idx[k_starts[g] : k_ends[g]]
        k_b, I_b = ke[sub], I[sub]
        r_b = resp[k_starts[g] : k_ends[g]]
        wk = r_b * k_b
        bias = mixture_bias(float(np.sum(r_b) / np.sum(r_b / k_b))) if sub.size > 1 else 1.0
        out_s.append(float(taus[g]) / bias * TEXTURE_ALLOWANCE)
        out_k.append(max(float(thin[g] * np.sum(wk) / overlap), float(k_b[0])))
        out_I.append(float(np.sum(wk * I_b) / np.sum(wk)) if np.sum(wk) > 0 else float(I_b.mean()))
    return out_s, out_k, out_I


def mixture_bias(k_eff: float) -> float:
    """Return τ̂/σ of the mixture edge on pure noise of effective count ``k_eff``: 1/(1 + β/k).

    β = :data:`MIXTURE_NOISE_BIAS`; exact to 2 % from k = 8 (an 8-px block of
    bilinear-demosaiced red) up, for 2 to thousands of samples.

    Examples
    --------
    >>> round(mixture_bias(150.0), 4)  # a 16-px block of demosaiced green
    0.9766
    """
    return 1.0 / (1.0 + MIXTURE_NOISE_BIAS / max(float(k_eff), 1.0))


ENVELOPE_METHODS: dict[str, Callable[[_Groups, float], tuple[list, list, list]]] = {
    "mixture": _envelope_mixture,
    "min": _envelope_liu2006,
}
"""The lower-envelope rules of ``EstimateOptions.envelope``, by name."""


def lower_envelope(samples: NoiseSamples, options: EstimateOptions | None = None) -> Envelope:
    """Return per channel and intensity bin the lower edge of the σ̂ samples (§4.2).

    ``options.envelope`` picks the rule (:data:`ENVELOPE_METHODS`), ``block_sizes``
    the overlap (two grid offsets per size); samples below :data:`FLAT_SIGMA` are left
    out; the envelope is empty when none is usable.

    Examples
    --------
    >>> import numpy as np
    >>> from camnoise.nlf import NoiseSamples
    >>> s = NoiseSamples(np.array([0.5, 0.5, 0.51]), np.array([0.02, 0.03, 0.05]),
    ...                  np.full(3, 256.0), np.zeros(3, dtype=int), np.full(3, 200.0))
    >>> env = lower_envelope(s, EstimateOptions(envelope="min"))
    >>> env.sigma.tolist(), env.bin.tolist()
    ([0.02], [16])
    """
    o = EstimateOptions() if options is None else options
    n_bins = N_ENVELOPE_BINS
    ok = np.isfinite(samples.sigma) & (samples.sigma >= FLAT_SIGMA)
    ch = samples.channel[ok]
    I = samples.intensity[ok]
    sg = samples.sigma[ok]
    ke = samples.k_eff[ok]
    bins = bin_index(I, n_bins)
    if sg.size == 0:
        e = np.zeros(0)
        ei = np.zeros(0, dtype=np.int64)
        return Envelope(channel=ei, intensity=e, sigma=e, k=e, bin=ei, n_samples=ei, n_bins=n_bins)
    key = ch * n_bins + bins
    order = np.lexsort((sg, key))
    key, I, sg, ke, ch, bins = key[order], I[order], sg[order], ke[order], ch[order], bins[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    ends = np.r_[starts[1:], key.size]
    overlap = 2.0 * len(set(o.block_sizes))
    sigma, k, intensity = ENVELOPE_METHODS[o.envelope]((sg, ke, I, starts, ends), overlap)
    return Envelope(
        channel=np.asarray(ch[starts], dtype=np.int64), intensity=np.asarray(intensity, float),
        sigma=np.asarray(sigma, float), k=np.asarray(k, float),
        bin=np.asarray(bins[starts], dtype=np.int64),
        n_samples=np.asarray(ends - starts, dtype=np.int64), n_bins=n_bins,
    )


def _mixture_edges(
    s: np.ndarray, k: np.ndarray, starts: np.ndarray, ends: np.ndarray, R: float, w: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Return the ML lower edge τ per group of sorted samples and each sample's smooth weight."""
    n_per = ends - starts
    grp = np.repeat(np.arange(starts.size), n_per)
    s_min = s[starts]
    median = s[starts + (n_per - 1) // 2]
    hi = np.maximum(1.1 * median, 1.05 * s_min)
    frac = np.linspace(0.0, 1.0, _N_TAU)[None, :]
    grid = s_min[:, None] * np.exp(np.log(0.7) + frac * np.log(hi / (0.7 * s_min))[:, None])
    # The texture excess has a fixed width per group (R times its median σ̂): a
    # width proportional to τ would reward small τ with a denser textured part.
    width = (R * median)[grp][:, None]

    def loglik(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e = T / np.sqrt(2.0 * k)[:, None]
        u = (s[:, None] - T) / e
        la = np.log(w) - 0.5 * u * u - _LOG_SQRT_2PI - np.log(e)
        band = ndtr(u) - ndtr(u - width / e)
        lb = np.log1p(-w) + np.log(np.maximum(band, 1e-300)) - np.log(width)
        return la, lb

    T = grid[grp]
    la, lb = loglik(T)
    floor = np.log(1e-4) - np.log(10.0 * width)
    ll = np.logaddexp(np.logaddexp(la, lb), floor)
    tot = np.add.reduceat(ll, starts, axis=0)
    best = np.argmax(tot, axis=1)
    tau = grid[np.arange(starts.size), best]
    # Parabola through the best grid point and its neighbours (in log τ, the
    # grid's spacing is uniform there): sub-grid resolution from a coarse grid.
    inner = (best > 0) & (best < _N_TAU - 1)
    g_i = np.flatnonzero(inner)
    b_i = best[g_i]
    y0, y1, y2 = tot[g_i, b_i - 1], tot[g_i, b_i], tot[g_i, b_i + 1]
    den = y0 - 2.0 * y1 + y2
    off = np.where(den < 0, 0.5 * (y0 - y2) / np.where(den < 0, den, -1.0), 0.0)
    off = np.clip(off, -0.5, 0.5)
    step = np.log(hi[g_i] / (0.7 * s_min[g_i])) / (_N_TAU - 1)
    tau[g_i] = tau[g_i] * np.exp(off * step)
    la1, lb1 = loglik(tau[grp][:, None])
    r = np.exp(la1 - np.logaddexp(la1, lb1))[:, 0]
    one = n_per == 1
    tau[one] = s_min[one]
    r[np.isin(grp, np.flatnonzero(one))] = 1.0
    return tau, r


def update_envelope(
    env: Envelope, old: NoiseSamples, new: NoiseSamples, options: EstimateOptions,
) -> Envelope:
    """Return ``lower_envelope(new, options)``, recomputing only the groups that changed.

    ``new`` differs from ``old`` only in some intensities and counts, ``env`` is
    ``lower_envelope(old, options)``; the result equals the full recomputation.
    """
    n_bins = env.n_bins

    def keys(smp: NoiseSamples) -> np.ndarray:
        return smp.channel * n_bins + bin_index(smp.intensity, n_bins)

    usable = np.isfinite(new.sigma) & (new.sigma >= FLAT_SIGMA)
    moved = usable & ((new.intensity != old.intensity) | (new.k_eff != old.k_eff))
    k_new = keys(new)
    hit = np.union1d(keys(old)[moved], k_new[moved])
    part = lower_envelope(subset(new, np.isin(k_new, hit)), options)
    k_env = env.channel * n_bins + env.bin
    keep = ~np.isin(k_env, hit)
    k_all = np.concatenate([k_env[keep], part.channel * n_bins + part.bin])
    order = np.argsort(k_all, kind="stable")

    def cat(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.concatenate([a[keep], b])[order]

    return Envelope(
        channel=cat(env.channel, part.channel), intensity=cat(env.intensity, part.intensity),
        sigma=cat(env.sigma, part.sigma), k=cat(env.k, part.k), bin=cat(env.bin, part.bin),
        n_samples=cat(env.n_samples, part.n_samples), n_bins=n_bins,
    )


