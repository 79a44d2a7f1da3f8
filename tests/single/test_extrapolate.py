"""The coarse curve the dictionary neighbours are fitted to (camnoise.single.extrapolate)."""

import numpy as np
import pytest

from camnoise.errors import InvalidInputError
from camnoise.model.simulate import true_nlf
from camnoise.nlf import bin_centers
from camnoise.single import extrapolate
from camnoise.single.envelope import Envelope
from camnoise.single.problem import build_problem


def known_envelope(crf, seed, n_bins=64):
    """Envelope points of a camera's true curve on [10/64, 52/64): a well-sampled bulk
    (k = 400) and sparse ends (k = 15 on the first and last three bins), σ̂ with its
    sampling error only."""
    truth = true_nlf(crf, 0.10, 0.04, demosaic=True, n_channels=3).sigma
    rng = np.random.default_rng(seed)
    I = (np.arange(10, 52) + 0.5) / n_bins
    k = np.full(I.size, 400.0)
    k[:3] = k[-3:] = 15.0
    ch = np.repeat(np.arange(3), I.size)
    II, kk = np.tile(I, 3), np.tile(k, 3)
    at = np.array([np.interp(x, bin_centers(), truth[c]) for x, c in zip(II, ch, strict=True)])
    sig = at * (1.0 + rng.normal(size=II.size) / np.sqrt(2.0 * kk))
    env = Envelope(channel=ch, intensity=II, sigma=sig, k=kk, bin=(II * n_bins).astype(int),
                   n_samples=np.full(II.size, 40), n_bins=n_bins)
    return env, truth


def shape_error(prob, valid, truth):
    """RMS of log(τ₀ / truth) about its mean on the valid bins (scale is free)."""
    tau0 = prob.curves(prob.solve(ftol=1e-3, maxiter=25, fallback=False)["x"])
    r = np.log(np.maximum(tau0[valid], 1e-6) / truth[valid])
    return float(np.sqrt(np.mean((r - r.mean()) ** 2)))


@pytest.mark.parametrize("crf", [59, 140])
def test_coarse_curve_follows_the_shape_of_a_well_sampled_envelope(crf):
    # An unbiased envelope of a known curve: the coarse MAP under the global prior
    # bends the curve towards the prior's shape; half the closeness width lets the
    # well-sampled bins hold their own shape (the ends keep their error).
    ratios = []
    for seed in range(3):
        env, truth = known_envelope(crf, seed)
        prob = build_problem(env, 3)
        valid = env.support(3)
        plain = shape_error(prob, valid, truth)
        coarse = shape_error(extrapolate.coarse_problem(prob, 0.5), valid, truth)
        ratios.append(coarse / plain)
    assert np.mean(ratios) < 0.85
    assert max(ratios) < 0.95


def test_coarse_problem_scales_only_the_closeness_width():
    env, _ = known_envelope(59, 0)
    prob = build_problem(env, 3)
    assert extrapolate.coarse_problem(prob, 1.0) is prob
    half = extrapolate.coarse_problem(prob, 0.5)
    assert half.s == pytest.approx(0.5 * prob.s)
    assert half.prior_weight == prob.prior_weight
    np.testing.assert_array_equal(half.A, prob.A)
    np.testing.assert_array_equal(half.b, prob.b)
    np.testing.assert_array_equal(half.mean, prob.mean)
    x = np.zeros((1, prob.n_params))
    # a smaller error floor makes every envelope point weigh more; the prior is the same
    assert half.log_prior(x)[0] == prob.log_prior(x)[0]
    assert half.log_likelihood(x)[0] != prob.log_likelihood(x)[0]


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_coarse_problem_rejects_a_bad_factor(bad):
    env, _ = known_envelope(59, 0)
    with pytest.raises(InvalidInputError, match="closeness factor"):
        extrapolate.coarse_problem(build_problem(env, 3), bad)
