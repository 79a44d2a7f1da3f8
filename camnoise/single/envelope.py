"""The lower envelope of the noise samples (Liu et al. 2006, §4.2).

Texture and edges only add variance to a block's residual, so per channel and
intensity bin the smoothest blocks bound the noise from above: the lower edge
of the σ̂ samples is what the MAP fit (:mod:`camnoise.single.mapfit`) compares
the curve with.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import ndtr

from camnoise.errors import InvalidInputError
from camnoise.nlf import N_BINS, NoiseSamples, bin_centers, bin_index
from camnoise.single.finescale import quantization_variance
from camnoise.single.options import EstimateOptions
from camnoise.single.segment import clip_levels, subset
from camnoise.single.weaktex import WeakTexture, weak_texture_levels

__all__ = [
    "FLAT_SIGMA", "WT_SWITCH_Z", "Envelope", "lower_envelope", "update_envelope",
    "weak_texture_for",
    "with_weak_texture",
]

FLAT_SIGMA = 1e-5
"""Blocks with σ̂ below this (normalized units; 0.0026 DN at 8 bits) are fitted
exactly: they carry no noise information and are left out of the envelope.  An
image where more than 40 % of the unclipped blocks are like that is taken to be
noise-free (EstimationError)."""


@dataclass(frozen=True)
class Envelope:
    """Lower-envelope points (one per channel and occupied intensity bin).

    Attributes
    ----------
    channel : ndarray of shape (n,), int
    intensity : ndarray of shape (n,)
        Mean intensity of the samples that make the point.
    sigma : ndarray of shape (n,)
        Envelope σ̂ (> 0).
    k : ndarray of shape (n,)
        Effective sample count behind the point.
    bin : ndarray of shape (n,), int
        Envelope bin index.
    n_samples : ndarray of shape (n,), int
        Samples in the bin.
    n_bins : int
        Number of envelope bins over [0, 1].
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


WT_SWITCH_Z = 2.0
"""With ``weak_texture_combine="lower"`` a weak-texture level replaces its envelope
point where lower by more than this many joint standard errors
(``tools/results/low-noise.md``)."""


def weak_texture_for(
    work: np.ndarray, rho: np.ndarray, options: EstimateOptions
) -> WeakTexture | None:
    """Return the weak-texture levels ``options.weak_texture`` asks for, on the envelope's bins.

    ``work`` is the validated image (M, N, C) or its tiles (n, rows, cols, C);
    None when ``options.weak_texture`` is None.
    """
    if options.weak_texture is None:
        return None
    tiles = work if work.ndim == 4 else work[None]
    lo, hi = clip_levels(tiles.reshape(-1, tiles.shape[2], tiles.shape[3]))
    qv = quantization_variance(work) if options.remove_quantization else 0.0
    return weak_texture_levels(
        tiles, rho, method=options.weak_texture,
        n_bins=max(1, round(1.0 / options.envelope_bin_width)), lo=lo, hi=hi, quant_var=qv,
    )


def with_weak_texture(env: Envelope, weak: WeakTexture | None, combine: str) -> Envelope:
    """Return ``env`` with the weak-texture levels ``weak`` in its points.

    A point whose (channel, bin) has a weak-texture level takes that level and its
    count ``k`` — everywhere (``combine="replace"``) or only where the level is
    below the point by more than :data:`WT_SWITCH_Z` joint standard errors
    (``"lower"``: the envelope is an upper bound of the noise, texture only adds).
    The point's intensity and the bins the envelope supports are unchanged.
    """
    if weak is None or weak.sigma.size == 0 or env.sigma.size == 0:
        return env
    n_bins = env.n_bins
    if weak.n_bins != n_bins:
        msg = (f"weak-texture levels on {weak.n_bins} bins cannot enter an envelope of "
               f"{n_bins} bins; compute them with n_bins={n_bins}")
        raise InvalidInputError(msg)
    key_w = weak.channel * n_bins + weak.bin
    key_e = env.channel * n_bins + env.bin
    order = np.argsort(key_w)
    pos = np.searchsorted(key_w[order], key_e)
    pos = np.minimum(pos, key_w.size - 1)
    hit = key_w[order][pos] == key_e
    j = order[pos]
    s_w = np.where(hit, weak.sigma[j], np.inf)
    k_w = np.where(hit, weak.k[j], 1.0)
    if combine == "replace":
        use = hit
    else:
        sd = np.sqrt(1.0 / (2.0 * k_w) + 1.0 / (2.0 * np.maximum(env.k, 1.0)))
        use = hit & (s_w < env.sigma * (1.0 - WT_SWITCH_Z * sd))
    return Envelope(
        channel=env.channel, intensity=env.intensity,
        sigma=np.where(use, s_w, env.sigma), k=np.where(use, k_w, env.k), bin=env.bin,
        n_samples=env.n_samples, n_bins=n_bins,
    )


def lower_envelope(
    samples: NoiseSamples, options: EstimateOptions | None = None, *,
    weak: WeakTexture | None = None,
) -> Envelope:
    """Per channel and intensity bin, the lower edge of the σ̂ samples (§4.2).

    Parameters
    ----------
    samples : NoiseSamples
        Noise samples (:func:`camnoise.single.segment.extract_samples`).
    options : EstimateOptions, optional
        ``envelope`` (the rule), ``envelope_bin_width`` (h),
        ``envelope_smooth_fraction`` (w), ``envelope_texture_range`` (R),
        ``trim_width`` and ``block_sizes`` (how many samples cover each
        pixel); default :class:`~camnoise.single.options.EstimateOptions`.
    weak : WeakTexture or None
        Weak-texture levels (:mod:`camnoise.single.weaktex`) combined into the
        points by :func:`with_weak_texture` with ``options.weak_texture_combine``.

    Returns
    -------
    Envelope
        One point per channel and occupied bin; empty when no sample is usable.

    Notes
    -----
    ``"min"`` is the paper's envelope: the minimum-σ̂ sample and its
    ``k_eff``; the minimum of n noisy σ̂ is biased low by about
    ``z_n / sqrt(2 k_eff)`` (−20 % for 100 blocks of 16×16 demosaiced
    pixels).  ``"mixture"`` (default) is the maximum-likelihood lower edge of
    a two-part model of the bin's samples: a fraction w are smooth,
    ``σ̂ ~ N(τ, τ²/(2 k_eff))``, the rest carry texture, ``σ̂ = τ + excess``
    with the excess uniform on [0, R·median(σ̂)], blurred by the same noise;
    τ by grid search refined by a parabola.  ``"trimmed"`` starts at the
    minimum and iterates to the ``k``-weighted mean of the samples with
    ``σ̂ <= τ (1 + trim_width / sqrt(2 k_eff))``.  A mixture or trimmed
    point's count is ``Σ k_eff / overlap`` over its smooth samples.  Samples
    with σ̂ below :data:`FLAT_SIGMA` are left out.

    References
    ----------
    C. Liu, W. T. Freeman, R. Szeliski and S. B. Kang, "Noise Estimation from
    a Single Image", CVPR 2006, §4.2, doi:10.1109/CVPR.2006.207.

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
    kind, overlap, z_cut = o.envelope, o.block_overlap, o.trim_width
    n_bins = max(1, round(1.0 / o.envelope_bin_width))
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
    out: dict[str, list[Any]] = {k: [] for k in ("c", "I", "s", "k", "b", "n")}
    if kind == "mixture":
        # Bins with more than _MAX_PER_BIN samples are thinned by taking evenly
        # spaced ranks of the sorted σ̂ (the empirical distribution is kept).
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
        taus, resp = _mixture_edges(
            sg[idx], ke[idx], k_starts, k_ends, o.envelope_texture_range,
            o.envelope_smooth_fraction,
        )
    for g, (i0, i1) in enumerate(zip(starts.tolist(), ends.tolist(), strict=True)):
        s_b, k_b, I_b = sg[i0:i1], ke[i0:i1], I[i0:i1]
        if kind == "min":
            tau, kk, ii = s_b[0], k_b[0], I_b[0]
        elif kind == "mixture":
            tau = float(taus[g])
            sub = idx[k_starts[g] : k_ends[g]]
            s_b, k_b, I_b = sg[sub], ke[sub], I[sub]
            wk = resp[k_starts[g] : k_ends[g]] * k_b
            kk = max(float(thin[g] * np.sum(wk) / overlap), float(k_b[0]))
            ii = float(np.sum(wk * I_b) / np.sum(wk)) if np.sum(wk) > 0 else float(I_b.mean())
        else:
            tau = s_b[0]
            inc = np.zeros(s_b.size, dtype=bool)
            for _ in range(8):
                new = s_b <= tau * (1.0 + z_cut / np.sqrt(2.0 * k_b))
                new[0] = True
                if np.array_equal(new, inc):
                    break
                inc = new
                tau = float(np.sum(k_b[inc] * s_b[inc]) / np.sum(k_b[inc]))
            kk = max(float(np.sum(k_b[inc]) / overlap), float(k_b[0]))
            ii = float(np.sum(k_b[inc] * I_b[inc]) / np.sum(k_b[inc]))
        out["c"].append(ch[i0])
        out["I"].append(ii)
        out["s"].append(tau)
        out["k"].append(kk)
        out["b"].append(bins[i0])
        out["n"].append(i1 - i0)
    env = Envelope(
        channel=np.asarray(out["c"], dtype=np.int64), intensity=np.asarray(out["I"], float),
        sigma=np.asarray(out["s"], float), k=np.asarray(out["k"], float),
        bin=np.asarray(out["b"], dtype=np.int64), n_samples=np.asarray(out["n"], dtype=np.int64),
        n_bins=n_bins,
    )
    return with_weak_texture(env, weak, o.weak_texture_combine)


_N_TAU = 24
"""Grid points for the mixture edge, refined by a parabola through the best three
(0.15 % RMS from a 400-point grid on the Table-1 image; the former 48-point grid
without refinement: 0.35 %, at 1.6x the time)."""
_MAX_PER_BIN = 300  # samples per bin the mixture edge looks at
_LOG_SQRT_2PI = 0.5 * np.log(2 * np.pi)


def _mixture_edges(
    s: np.ndarray, k: np.ndarray, starts: np.ndarray, ends: np.ndarray, R: float, w: float,
) -> tuple[np.ndarray, np.ndarray]:
    """ML lower edges τ of groups of sorted samples (see :func:`lower_envelope`).

    ``s`` is sorted within each group ``s[starts[g]:ends[g]]``.  Returns τ per
    group and each sample's responsibility for the smooth component.
    """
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
    env: Envelope, old: NoiseSamples, new: NoiseSamples, options: EstimateOptions, *,
    weak: WeakTexture | None = None,
) -> Envelope:
    """Return ``lower_envelope(new, options)`` by recomputing only the groups that changed.

    ``new`` differs from ``old`` only in some intensities; just the (channel, bin)
    groups that hold a moved sample (before or after the move) are recomputed.
    Every envelope point depends only on its own group's samples, so the result equals
    the full recomputation; ``env`` must be ``lower_envelope(old, options, weak=weak)``.
    """
    n_bins = env.n_bins

    def keys(smp: NoiseSamples) -> np.ndarray:
        return smp.channel * n_bins + bin_index(smp.intensity, n_bins)

    usable = np.isfinite(new.sigma) & (new.sigma >= FLAT_SIGMA)
    moved = usable & (new.intensity != old.intensity)
    k_new = keys(new)
    hit = np.union1d(keys(old)[moved], k_new[moved])
    part = lower_envelope(subset(new, np.isin(k_new, hit)), options, weak=weak)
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


