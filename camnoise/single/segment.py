"""Noise samples from polynomial fits over blocks (Liu et al. 2006, §4.1).

Each block's residual σ̂, mean intensity and pixel count form one sample
(:mod:`camnoise.single.blocks`).  Units: normalized, [0, 1].  Why regular blocks and
these sizes: ``docs/single-image-estimator.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from camnoise.nlf import NoiseSamples
from camnoise.single.blocks import block_fits, cell_moments
from camnoise.single.correlation import Correlation, measure_correlation, weak_texture_correlation
from camnoise.single.finescale import (
    fine_block_sums,
    fine_replace,
    less_rounding,
    quantization_variance,
)
from camnoise.single.options import EstimateOptions
from camnoise.single.texture import pair_scale, subtract_texture

__all__ = ["BlockSamples", "clip_levels", "extract", "subset"]

@dataclass(frozen=True)
class BlockSamples:
    """The estimator's first step: one noise sample per unclipped (block, channel).

    ``cross_channel`` (n,): per sample, its block's mean residual correlation with the
    other two channels (a texture score); None unless RGB with a texture option on.
    """

    samples: NoiseSamples
    correlation: Correlation
    cross_channel: np.ndarray | None


def clip_levels(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return per-channel clip levels (lo, hi).

    The range's ends, or a minimum (maximum) shared by ≥ 0.1 % of the pixels.
    """
    C = img.shape[-1]
    lo = np.zeros(C)
    hi = np.ones(C)
    step = max(1, int(np.sqrt(img.shape[0] * img.shape[1] / 250_000)))
    sub = img[::step, ::step]
    n = sub.shape[0] * sub.shape[1]
    for c in range(C):
        ch = sub[..., c]
        mn, mx = float(ch.min()), float(ch.max())
        if np.count_nonzero(ch == mx) >= 0.001 * n and mx > 0.5:
            hi[c] = min(hi[c], mx)
        if np.count_nonzero(ch == mn) >= 0.001 * n and mn < 0.5:
            lo[c] = max(lo[c], mn)
    return lo, hi


def extract(
    f: np.ndarray, options: EstimateOptions, *, image_shape: tuple[int, int] | None = None,
    origins: np.ndarray | None = None,
) -> BlockSamples:
    """Return the noise samples and correlation of a float image (M, N, C) or tiles (n, T, T, C).

    ``image_shape`` is the whole image's (default ``f.shape[:2]``), ``origins`` (n, 2) the
    tiles' top-left pixels in it (default (0, 0)), which place the samples' blocks.
    """
    C = f.shape[-1]
    tiles = f if f.ndim == 4 else f[None]
    lo, hi = clip_levels(tiles.reshape(-1, tiles.shape[2], C))
    quant_var = quantization_variance(f) if options.remove_quantization else 0.0
    texture_z = options.texture_subtraction
    use_cross = C == 3 and (options.texture_test is not None or texture_z is not None)
    fine = options.fine_scale_samples
    moments = cell_moments(tiles, lo, hi, options.fit_order, cross=use_cross)
    per_size = [block_fits(moments, b) for b in sorted({int(v) for v in options.block_sizes})]
    corr = weak_texture_correlation(tiles, lo, hi, measure_correlation(tiles, per_size,
                                                                       fine=fine))
    at = np.zeros((tiles.shape[0], 2), np.int64) if origins is None else np.asarray(origins)
    I_l, s_l, k_l, ch_l, ke_l, rho_l, at_l = [], [], [], [], [], [], []
    n_par = 3.0 if options.fit_order == 1 else 6.0
    fine_at = fine_block_sums(tiles, corr.rho, per_size, texture_z if use_cross else None,
                              fine=fine)
    for i_s, fits in enumerate(per_size):
        b, mean, rss, ok = fits.size, fits.mean, fits.rss, fits.ok
        pos = np.column_stack([at[fits.origin[:, 0]] + fits.origin[:, 1:], np.full(len(ok), b)])
        k = float(b * b)
        if use_cross and fits.cross is not None:
            pr = np.clip(fits.cross / pair_scale(rss), -1.0, 1.0)
            per_c = np.stack([(pr[:, 0] + pr[:, 1]) / 2, (pr[:, 0] + pr[:, 2]) / 2,
                              (pr[:, 1] + pr[:, 2]) / 2], axis=1)
            if texture_z is not None:
                rss = subtract_texture(rss, fits.cross, ok, k / float(np.mean(corr.area2)),
                                       texture_z)
        for c in range(C):
            m = ok[:, c]
            dof = max(k - n_par * corr.area[c], float(n_par))
            var = less_rounding(rss[m, c] / dof, quant_var)
            ke = np.full(int(m.sum()), k / corr.area2[c])
            cnt = np.full(int(m.sum()), k)
            fc = fine_at[c]
            if fc is not None:
                var, ke, cnt = fine_replace(var, ke, cnt, fc, i_s, m, quant_var)
            I_l.append(mean[m, c])
            s_l.append(np.sqrt(var))
            k_l.append(cnt)
            ch_l.append(np.full(int(m.sum()), c, dtype=np.int64))
            ke_l.append(ke)
            at_l.append(pos[m])
            if use_cross:
                rho_l.append(per_c[m, c])
    samples = NoiseSamples(
        np.concatenate(I_l), np.concatenate(s_l), np.concatenate(k_l),
        np.concatenate(ch_l), np.concatenate(ke_l), channels=("R", "G", "B") if C == 3 else ("Y",),
        image_shape=image_shape if image_shape is not None else f.shape[:2],
        block=np.concatenate(at_l),
    )
    return BlockSamples(samples, corr, np.concatenate(rho_l) if use_cross else None)


def subset(samples: NoiseSamples, keep: np.ndarray) -> NoiseSamples:
    """Return the samples where ``keep`` (bool, one per sample) is True."""
    return NoiseSamples(
        samples.intensity[keep], samples.sigma[keep], samples.count[keep],
        samples.channel[keep], samples.k_eff[keep], channels=samples.channels,
        image_shape=samples.image_shape,
        block=None if samples.block is None else samples.block[keep],
    )

