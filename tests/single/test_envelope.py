"""The lower envelope (camnoise.single.envelope): its bias on pure noise is modelled.

Pure noise of known σ: each sample is σ·√(χ²_ν/ν) with ν = 2 k_eff, k_eff the block's
effective count (pixels over the noise's correlation area2: about 1.7 for bilinear-
demosaiced green, 3.7 for red and blue).  The envelope must read σ × TEXTURE_ALLOWANCE
whatever the number of flat blocks in the bin and the block size.
"""

from __future__ import annotations

import numpy as np
import pytest

from camnoise.nlf import NoiseSamples
from camnoise.single.envelope import (
    MIXTURE_NOISE_BIAS,
    TEXTURE_ALLOWANCE,
    lower_envelope,
    mixture_bias,
)
from camnoise.single.options import EstimateOptions

SIGMA = 0.03


def pure_noise_bins(rng: np.random.Generator, n: int, k_eff: np.ndarray,
                    groups: int) -> NoiseSamples:
    """``groups`` envelope groups (one channel each, bin 16) of ``n`` pure-noise samples.

    ``k_eff`` (n,) or scalar: each sample's effective count (mixed block sizes).
    """
    k = np.broadcast_to(np.asarray(k_eff, dtype=np.float64), (n,))
    nu = 2.0 * np.tile(k, groups)
    s = SIGMA * np.sqrt(rng.chisquare(nu) / nu)
    return NoiseSamples(np.full(s.size, 0.51), s, np.tile(k, groups) * 2.0,
                        np.repeat(np.arange(groups), n), np.tile(k, groups),
                        channels=tuple(f"c{g}" for g in range(groups)))


@pytest.mark.parametrize("block", [8, 16, 24, 32])
@pytest.mark.parametrize("area2", [1.7, 3.7])
@pytest.mark.parametrize("n", [1, 2, 5, 30, 300, 3000])
def test_mixture_edge_exact_on_pure_noise_whatever_the_count(rng, block, area2, n):
    k_eff = block * block / area2
    groups = max(24, 6000 // n)
    env = lower_envelope(pure_noise_bins(rng, n, k_eff, groups), EstimateOptions())
    assert env.sigma.size == groups
    ratio = np.median(env.sigma) / (SIGMA * TEXTURE_ALLOWANCE)
    # one sample: its median 1 − 1/(6 k); two and more: the mixture edge's model, to 2 %
    assert abs(ratio - 1.0) < 0.025


def test_mixed_block_sizes_in_one_bin(rng):
    # three block sizes of demosaiced red/blue in one bin, as the default estimate has
    k = np.repeat(np.array([16.0, 24.0, 32.0]) ** 2 / 3.7, [60, 25, 15])
    env = lower_envelope(pure_noise_bins(rng, k.size, k, 200), EstimateOptions())
    assert abs(np.median(env.sigma) / (SIGMA * TEXTURE_ALLOWANCE) - 1.0) < 0.02


def test_uncorrected_edge_reads_low_by_the_model(rng):
    # Without the model (β = 0) the same edge reads σ/(1 + β/k): the bias the model removes.
    k_eff = 64 / 3.7  # 8-px blocks of demosaiced red: the largest bias
    env = lower_envelope(pure_noise_bins(rng, 50, k_eff, 200), EstimateOptions())
    raw = np.median(env.sigma) / TEXTURE_ALLOWANCE * mixture_bias(k_eff)
    assert raw / SIGMA < 0.85
    assert mixture_bias(k_eff) == pytest.approx(1 / (1 + MIXTURE_NOISE_BIAS / k_eff))


def test_texture_above_the_noise_does_not_move_the_edge(rng):
    # 20 % pure-noise blocks, the rest with texture of up to 2σ: the edge stays at σ.
    n, groups, k_eff = 100, 100, 150.0
    smp = pure_noise_bins(rng, n, k_eff, groups)
    tex = np.where(rng.random(smp.sigma.size) < 0.8, rng.uniform(0, 2 * SIGMA, smp.sigma.size),
                   0.0)
    s = np.sqrt(smp.sigma**2 + tex**2)
    tex_smp = NoiseSamples(smp.intensity, s, smp.count, smp.channel, smp.k_eff,
                           channels=smp.channels)
    env = lower_envelope(tex_smp, EstimateOptions())
    assert abs(np.median(env.sigma) / (SIGMA * TEXTURE_ALLOWANCE) - 1.0) < 0.03
