"""Pooling per-pixel variances into the 256-bin grid by mean intensity, with χ² intervals.

A bin's σ² is Σ m2 / Σ(n − 1); its interval's degrees of freedom come from
:func:`pooled_variance_spread`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from camnoise.nlf import N_BINS, bin_index
from camnoise.stacks.checkpoint import StackState
from camnoise.stacks.corrections import correlation_factor
from camnoise.stacks.fpn import FpnSums, highpass
from camnoise.stacks.options import StackOptions

__all__ = ["Binned", "bin_stack", "drift_pivot", "level_scale", "membership_gain",
           "pooled_variance_spread"]

FPN_SAMPLES = 8_000_000  # values used for the fixed-pattern statistics of large frames
H_WINDOW = 9  # bins over which the variances' heterogeneity is pooled


@dataclass(frozen=True)
class Binned:
    """Per-bin statistics of a stack (arrays of shape (C, 256), normalized units)."""

    sigma: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    count: np.ndarray
    valid: np.ndarray
    rel_width: np.ndarray  # (upper − lower) / sigma
    correlation_factor: np.ndarray  # (C,)
    heterogeneity: np.ndarray  # (C, 256): relative variance of the pixels' own variances
    n_frames: int
    mean_intensity: np.ndarray  # mean normalized level of the pixels in each bin (NaN: empty)
    fpn_sigma: np.ndarray | None = None
    spatial: dict[str, Any] | None = None


def membership_gain(r: np.ndarray) -> np.ndarray:
    """How random a bin's membership is, 0 to 1, for a mean spread ``r`` (in bin widths).

    ``1 − ∫p² / ∫p`` over true levels spread evenly about the bin, ``p`` the
    probability that a pixel's N-frame mean (normal, standard deviation ``r``)
    falls in the bin: 0 when the means are exact, 1 when they spread over many bins.
    """
    from scipy.special import ndtr  # normal CDF (heavy: imported when needed)

    grid = np.geomspace(1e-3, 1e3, 121)
    mu = np.linspace(-0.5, 0.5, 201)[None, :] * (1.0 + 16.0 * grid[:, None])
    p = ndtr((mu + 0.5) / grid[:, None]) - ndtr((mu - 0.5) / grid[:, None])
    table = 1.0 - (p * p).sum(axis=1) / p.sum(axis=1)
    return np.interp(np.log(np.clip(r, grid[0], grid[-1])), np.log(grid), table)


def pooled_variance_spread(var: np.ndarray, sum_v2: np.ndarray, sum_dof: np.ndarray,
                           count: np.ndarray, same: np.ndarray, F: np.ndarray,
                           n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Relative variance of each bin's pooled variance, and the heterogeneity H per bin.

    ``(2 / Σ(n − 1) + H g / count) (1 + (F − 1) q)``: the χ² part with correlation factor
    F, plus the per-pixel variance spread ``H`` (:func:`membership_gain`).  Arrays (C, 256).
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.maximum(count, 1).astype(np.float64)
        q = np.clip(same / (2.0 * n), 0.0, 1.0)
        shared = 1.0 + (F[:, None] - 1.0) * q  # correlated neighbours in the bin count less
        chi2 = 2.0 * shared / sum_dof
        h_bin = sum_v2 / n / var**2 - 1.0 - 2.0 * n / sum_dof
        ok = (count >= 2) & np.isfinite(h_bin)
        kernel = np.bartlett(H_WINDOW + 2)[1:-1]
        num = np.array([np.convolve(np.where(ok[c], h_bin[c] * count[c], 0.0), kernel, "same")
                        for c in range(var.shape[0])])
        den = np.array([np.convolve(np.where(ok[c], count[c], 0.0), kernel, "same")
                        for c in range(var.shape[0])])
        H = np.maximum(np.where(den > 0, num / den, 0.0), 0.0)
        g = membership_gain(np.sqrt(np.maximum(var, 0.0) / max(n_frames, 1)) * N_BINS)
        # ... and move in and out of it together
        return chi2 + H * g * shared / n, H


def level_scale(state: StackState) -> float:
    """Mean level of the frames relative to the first one, to which corrected frames were scaled.

    It brings the stack back to the average brightness (1 when nothing was corrected).
    """
    if not state.corrected:
        return 1.0
    applied = np.ones(len(state.ratios))
    applied[state.corrected] = np.asarray(state.ratios)[state.corrected]
    return float(np.mean(applied))


def drift_pivot(state: StackState, options: StackOptions) -> np.ndarray:
    """Black level of the drift correction in stored units, per channel."""
    black = 0.0 if options.black_level is None else options.black_level
    return state.offset + black / state.scale


def bin_stack(state: StackState, options: StackOptions, *, fpn: bool = False) -> Binned:
    """Bin the accumulated stack; with ``fpn`` also the fixed-pattern and spatial statistics."""
    H, W, C = state.shape
    acc = state.acc
    per_pixel = np.ndim(acc.count) > 0
    sum_m2 = np.zeros((C, N_BINS))
    sum_dof: np.ndarray = np.zeros((C, N_BINS))
    count = np.zeros((C, N_BINS), dtype=np.int64)
    n_bad = np.zeros((C, N_BINS), dtype=np.int64)
    sum_level = np.zeros((C, N_BINS))
    sum_v2 = np.zeros((C, N_BINS))  # Σ of squared per-pixel variances
    same = np.zeros((C, N_BINS))  # right and lower neighbours in the same bin
    sums = FpnSums(C)
    nframes = int(np.max(acc.count)) if per_pixel else int(acc.count)
    rows = options.tile_rows
    NB = C * N_BINS
    chan_off = (np.arange(C) * N_BINS)[None, None, :]
    off = state.offset[None, None, :]
    sc = state.scale[None, None, :]
    c_level = level_scale(state)
    black = drift_pivot(state, options)[None, None, :]

    def mean_of(rows: slice) -> np.ndarray:
        m = acc.mean_rows(rows)
        # frames were drift-corrected to the first frame's level: rescale to their mean level
        return m if c_level == 1.0 else black + (m - black) * c_level

    def flat_bins(values: np.ndarray) -> np.ndarray:
        # normalized value -> bin index + channel offset, one bincount for all channels
        return bin_index((values - off) * sc) + chan_off

    def add(acc_: np.ndarray, idx: np.ndarray, w: np.ndarray | None = None) -> None:
        acc_ += np.bincount(
            idx.ravel(), weights=None if w is None else w.ravel(), minlength=NB + 1
        )[:NB].reshape(C, N_BINS)

    # FPN and spatial statistics from about FPN_SAMPLES values (every k-th tile) on big
    # frames: plenty for per-bin σ, and the final pass stays cheap.
    fpn_every = max(1, math.ceil(H * W * C / FPN_SAMPLES))
    prev_last: np.ndarray | None = None
    for ti, r0 in enumerate(range(0, H, rows)):
        r1 = min(r0 + rows, H)
        mean_t = mean_of(slice(r0, r1))
        m2_t = acc.m2_rows(slice(r0, r1))
        if c_level != 1.0:
            m2_t = m2_t * c_level**2
        bad_t = state.bad[r0:r1]
        b = flat_bins(mean_t)
        if per_pixel:
            nn = acc.count[r0:r1].astype(np.float64)
            good = ~bad_t & (nn >= 2)
        else:
            nn = None
            good = ~bad_t if int(acc.count) >= 2 else np.zeros_like(bad_t)
        bg = np.where(good, b, NB)  # bad pixels go to a dump bin
        add(sum_m2, bg, m2_t)
        add(count, bg)
        add(sum_level, bg, (mean_t - off) * sc)
        add(n_bad, np.where(good, NB, b))
        if per_pixel:
            add(sum_dof, bg, nn - 1)
        add(sum_v2, bg, (m2_t / (np.maximum(nn, 2) - 1 if per_pixel else
                                 max(int(acc.count) - 1, 1))) ** 2)
        add(same, bg[:, :-1], bg[:, 1:] == bg[:, :-1])
        add(same, bg[:-1], bg[1:] == bg[:-1])
        if prev_last is not None:  # the lower neighbours across the tile boundary
            add(same, prev_last, bg[0] == prev_last)
        prev_last = bg[-1]
        if fpn and ti % fpn_every == 0:
            h0, h1 = max(r0 - 1, 0), min(r1 + 1, H)
            resid_t, local_t = (
                a[r0 - h0 : r0 - h0 + (r1 - r0)] for a in highpass(mean_of(slice(h0, h1)))
            )
            n_used = nn if per_pixel else float(acc.count)
            v_over_n = m2_t / (np.maximum(n_used, 2) - 1) / n_used  # stored units²
            sums.add_tile(
                add,
                resid=resid_t,
                # binned by the neighbours' mean, not the pixel's own (which selects on r)
                bins_local=np.where(good, flat_bins(local_t), NB),
                bins_own=bg,
                v_over_n=v_over_n,
                norm=(mean_t - off) * sc,
            )
    sum_m2 *= (state.scale**2)[:, None]
    sum_v2 *= (state.scale**4)[:, None]
    sums.scale_to_normalized(state.scale)
    if not per_pixel:
        sum_dof = count * float(int(acc.count) - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        var = np.where(sum_dof > 0, sum_m2 / sum_dof, np.nan)
    sigma = np.sqrt(var)
    F = correlation_factor(state.corr, state.corr_n, state.shape)
    rel_var, het = pooled_variance_spread(var, sum_v2, sum_dof, count, same, F, nframes)
    with np.errstate(invalid="ignore", divide="ignore"):
        dof = np.where(sum_dof > 0, 2.0 / rel_var, 0.0)
    from scipy.special import chdtri  # inverse upper-tail χ² (heavy: imported when needed)

    a = 1.0 - options.confidence
    with np.errstate(invalid="ignore", divide="ignore"):
        lo_q = chdtri(np.maximum(dof, 1e-9), a / 2)
        hi_q = chdtri(np.maximum(dof, 1e-9), 1 - a / 2)
        lower = np.where(dof > 0, np.sqrt(var * dof / lo_q), np.nan)
        upper = np.where(dof > 0, np.sqrt(var * dof / hi_q), np.nan)
        frac_bad = n_bad / np.maximum(n_bad + count, 1)
    valid = (
        (count >= options.min_pixels_per_bin)
        & np.isfinite(sigma)
        & (frac_bad <= options.max_clipped_fraction)
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        rel_width = np.where(sigma > 0, (upper - lower) / sigma, np.inf)
        mean_intensity = np.where(count > 0, sum_level / count, np.nan)
    return Binned(
        sigma=sigma, lower=lower, upper=upper, count=count, valid=valid, rel_width=rel_width,
        correlation_factor=F, heterogeneity=het, n_frames=nframes, mean_intensity=mean_intensity,
        fpn_sigma=sums.fpn_sigma(options.min_pixels_per_bin) if fpn else None,
        spatial=sums.spatial(state.channels) if fpn else None,
    )
