"""The band model of the posterior: analytic cases, then what it does on images."""

from __future__ import annotations

import numpy as np
import pytest

from camnoise import sample_posterior
from camnoise.nlf import N_BINS, bin_centers
from camnoise.single import bands
from camnoise.single.envelope import Envelope
from camnoise.single.posterior import PosteriorOptions

SIGMA_Q8 = 1.0 / (255.0 * np.sqrt(12.0))


def test_effective_counts_share_the_model_error_over_the_correlation_length():
    # Channel 0: five points 1/32 apart; channel 1: one point.  With ℓ = 0.1 a point
    # shares its model error with those within ±0.05 (1/32 away: yes; 2/32: no).
    I = np.array([0.3, 0.3 + 1 / 32, 0.3 + 2 / 32, 0.3 + 3 / 32, 0.3 + 4 / 32, 0.5])
    ch = np.array([0, 0, 0, 0, 0, 1])
    k = np.full(6, 200.0)
    s = 0.1
    k2, n = bands.effective_counts(ch, I, k, s, 0.1)
    np.testing.assert_array_equal(n, [2, 3, 3, 3, 2, 1])
    # the defining identity: 1/(2k') + s² = 1/(2k) + n s²
    np.testing.assert_allclose(1 / (2 * k2) + s * s, 1 / (2 * k) + n * s * s, rtol=1e-12)
    assert k2[-1] == k[-1]
    k0, n0 = bands.effective_counts(ch, I, k, s, 0.0)
    np.testing.assert_array_equal(k0, k)
    np.testing.assert_array_equal(n0, 1.0)


def _envelope(bins, n_samples, channel=None):
    bins = np.asarray(bins)
    ch = np.zeros(bins.size, dtype=np.int64) if channel is None else np.asarray(channel)
    return Envelope(channel=ch, intensity=(bins + 0.5) / 32, sigma=np.full(bins.size, 0.01),
                    k=np.full(bins.size, 100.0), bin=bins, n_samples=np.asarray(n_samples),
                    n_bins=32)


def test_measured_bins_need_a_few_blocks():
    env = _envelope([4, 5, 6], [1, 3, 50])
    m = bands.measured_bins(env, 1)
    assert m.shape == (1, N_BINS)
    # envelope bin b covers grid bins 8b .. 8b + 7
    assert not m[0, 32:40].any()  # one block: a bound, not a measurement
    assert m[0, 40:56].all()
    assert m[0].sum() == 16
    rep = bands.measured_bins(env, 1, repeat=3)
    assert rep.shape == (3, N_BINS)
    assert (rep == m[0]).all()


def test_distance_to_measured_is_the_intensity_gap():
    m = np.zeros((2, N_BINS), dtype=bool)
    m[0, 100:110] = True
    d = bands.distance_to_measured(m)
    x = bin_centers()
    assert np.all(d[0, 100:110] == 0)
    np.testing.assert_allclose(d[0, 120], x[120] - x[109])
    np.testing.assert_allclose(d[0, 0], x[100] - x[0])
    assert np.all(d[1] == 1.0)  # no measured bin at all


def test_quantization_floor_and_processing_excess():
    assert bands.quantization_floor(8) == pytest.approx(SIGMA_Q8)
    assert bands.quantization_floor(16) == pytest.approx(1 / (65535 * np.sqrt(12)))
    assert bands.quantization_floor(None) == 0.0
    assert bands.processing_excess([14.0, 14.0, 14.0], 7.0) == pytest.approx(np.log(2.0))
    assert bands.processing_excess([3.0], 7.0) == 0.0
    assert bands.processing_excess(None, 7.0) == 0.0


def test_band_model_pieces_act_as_documented():
    g = np.random.default_rng(3)
    n = 4000
    med = np.full((1, N_BINS), 0.01)
    curves = med + 0.0004 * g.standard_normal((n, 1, N_BINS))
    dist = np.zeros((1, N_BINS))
    dist[0, 200:] = 0.25
    kw = {"distance": dist, "floor": 0.0, "rng": np.random.default_rng(0)}
    plain = bands.apply_band_model(curves, med, inflation=2.0, extrapolation_growth=0.0,
                                   discrepancy=0.0, **kw)
    np.testing.assert_allclose(plain, med + 2.0 * (curves - med))
    grown = bands.apply_band_model(curves, med, inflation=2.0, extrapolation_growth=4.0,
                                   discrepancy=0.0, **kw)
    np.testing.assert_allclose(grown[:, :, :200], plain[:, :, :200])
    np.testing.assert_allclose(grown[:, :, 200:] - med[:, 200:],
                               2.0 * (plain[:, :, 200:] - med[:, 200:]))
    # Two-sided discrepancy: every draw scaled by exp(λ z), z standard normal, so the
    # median is kept (the estimator's processed-noise correction already centres it)
    # and the band widens both ways: log-ratio quantiles ±1.645 λ at 90 %.
    up = bands.apply_band_model(curves, med, inflation=1.0, extrapolation_growth=0.0,
                                discrepancy=0.3, distance=dist, floor=0.0,
                                rng=np.random.default_rng(1))
    lr = np.log(up[:, 0, 0] / curves[:, 0, 0])
    assert np.median(lr) == pytest.approx(0.0, abs=0.02)
    np.testing.assert_allclose(np.quantile(lr, [0.05, 0.95]), [-0.3 * 1.645, 0.3 * 1.645],
                               atol=0.03)
    # Split normal: κ scales the upper half only; the median draw is still the curve.
    skew = bands.apply_band_model(curves, med, inflation=1.0, extrapolation_growth=0.0,
                                  discrepancy=0.3, distance=dist, floor=0.0,
                                  rng=np.random.default_rng(1), discrepancy_skew=2.5)
    ls = np.log(skew[:, 0, 0] / curves[:, 0, 0])
    assert np.median(ls) == pytest.approx(0.0, abs=0.02)
    np.testing.assert_allclose(np.quantile(ls, [0.05, 0.95]),
                               [-0.3 * 1.645, 2.5 * 0.3 * 1.645], atol=0.04)
    floored = bands.apply_band_model(curves, med, inflation=30.0, extrapolation_growth=0.0,
                                     discrepancy=0.0, distance=dist, floor=0.004,
                                     rng=np.random.default_rng(0))
    assert floored.min() == 0.004


@pytest.fixture(scope="module")
def quiet_image():
    """8-bit grey ramp with 1.2 DN of white noise: the inflated band reached 0 here."""
    g = np.random.default_rng(11)
    ramp = np.linspace(0.15, 0.85, 320)[None, :] * np.ones((192, 1))
    img = ramp + (1.2 / 255) * g.standard_normal(ramp.shape)
    return np.clip(np.rint(255 * img), 0, 255).astype(np.uint8)


def test_band_never_below_the_quantization_floor(quiet_image):
    post = sample_posterior(quiet_image, rng=4)
    assert post.diagnostics["bit_depth"] == 8
    assert post.lower.min() >= SIGMA_Q8 * (1 - 1e-12)
    assert post.median.min() >= SIGMA_Q8 * (1 - 1e-12)
    # The same image as floats on the 8-bit grid is the same input.
    post_f = sample_posterior(quiet_image / 255.0, rng=4)
    assert post_f.diagnostics["bit_depth"] == 8
    np.testing.assert_allclose(post_f.lower, post.lower, rtol=1e-9, atol=1e-15)


def test_valid_bins_are_measured_and_the_band_widens_outside(quiet_image):
    post = sample_posterior(quiet_image, rng=4)
    fit = post.map.fit
    env = fit.envelope
    v = post.map.valid[0]
    # every valid bin lies in an envelope bin of >= MIN_MEASURED_SAMPLES blocks
    grid_env_bin = (bin_centers() * env.n_bins).astype(int)
    counts = np.zeros(env.n_bins, dtype=int)
    counts[env.bin[env.channel == 0]] = env.n_samples[env.channel == 0]
    assert np.all(counts[grid_env_bin[v]] >= bands.MIN_MEASURED_SAMPLES)
    assert v.sum() > 100
    assert (~v).sum() > 30
    # relative width: narrowest where measured, wider the farther from the data
    w = (post.upper - post.lower)[0] / post.median[0]
    d = bands.distance_to_measured(post.map.valid)[0]
    far = d > 0.08
    assert far.any()
    assert np.median(w[far]) > 1.5 * np.median(w[v])


def test_lone_blocks_do_not_make_a_bin_valid():
    # A mid-grey field with one small dark patch: the patch's intensity bin holds a
    # block or two; before, any envelope point made its bins "supported by data".
    g = np.random.default_rng(5)
    img = np.full((160, 160), 0.6)
    img[8:24, 8:24] = 0.2
    img = img + 0.01 * g.standard_normal(img.shape)
    img8 = np.clip(np.rint(255 * img), 0, 255).astype(np.uint8)
    post = sample_posterior(img8, rng=2, sampler=PosteriorOptions(max_steps=1000))
    env = post.map.fit.envelope
    lone = env.bin[env.n_samples < bands.MIN_MEASURED_SAMPLES]
    assert lone.size  # the patch's bin exists as an envelope point ...
    grid_env_bin = (bin_centers() * env.n_bins).astype(int)
    assert not post.map.valid[0][np.isin(grid_env_bin, lone)].any()  # ... but is not valid


def test_effective_counts_widen_the_raw_posterior(quiet_image):
    raw = {"inflation": 1.0, "discrepancy_gain": 0.0, "extrapolation_growth": 0.0}
    indep = sample_posterior(quiet_image, rng=4,
                             sampler=PosteriorOptions(error_correlation=0.0, **raw))
    shared = sample_posterior(quiet_image, rng=4,
                              sampler=PosteriorOptions(error_correlation=0.15, **raw))
    v = indep.map.valid
    w0 = (indep.upper - indep.lower)[v]
    w1 = (shared.upper - shared.lower)[v]
    assert shared.diagnostics["envelope_points_per_correlation"] > 2
    assert np.median(w1 / w0) > 1.3


def test_processing_discrepancy_follows_the_noise_correlation():
    import cv2

    g = np.random.default_rng(8)
    ramp = np.linspace(0.2, 0.8, 320)[None, :] * np.ones((240, 1))
    white = ramp + 0.02 * g.standard_normal(ramp.shape)
    # Blurred noise (σ 1.5 px, rescaled to the same σ): a correlation area far above
    # that of demosaiced noise, as in-camera denoising and JPEG make it.
    n = cv2.GaussianBlur(g.standard_normal(ramp.shape), (0, 0), 1.5)
    blurred = ramp + 0.02 * n / n.std()
    opts = PosteriorOptions(discrepancy_gain=1.0, discrepancy_skew=1.0, max_steps=1500)
    pw = sample_posterior(np.clip(white, 0, 1), rng=1, sampler=opts)
    pb = sample_posterior(np.clip(blurred, 0, 1), rng=1, sampler=opts)
    assert pw.diagnostics["processing_excess"] == 0.0
    assert pw.diagnostics["discrepancy_scale"] == 0.0
    assert pb.diagnostics["processing_excess"] > 0.3
    v = pb.map.valid & (pb.lower > 0)
    assert v.sum() > 100
    up = np.log(pb.upper[v] / pb.median[v])
    down = np.log(pb.median[v] / pb.lower[v])
    # two-sided in log space: the band reaches up and down alike, and the median stays
    # on the estimate instead of being lifted above it
    assert 0.7 < np.median(up / down) < 1.4
    assert np.median(pb.median[v] / pb.map.sigma[v]) == pytest.approx(1.0, abs=0.05)
    vw = pw.map.valid & (pw.lower > 0)
    wide_w = np.median(np.log(pw.upper[vw] / pw.lower[vw]))
    assert np.median(up + down) > 1.5 * wide_w


@pytest.mark.parametrize(("kw", "match"), [
    ({"error_correlation": -0.1}, "error_correlation must be a finite number >= 0"),
    ({"discrepancy_gain": float("nan")}, "discrepancy_gain must be a finite number >= 0"),
    ({"extrapolation_growth": "1"}, "extrapolation_growth must be a finite number >= 0"),
    ({"discrepancy_reference": 0.0}, "discrepancy_reference must be > 0"),
    ({"discrepancy_skew": 0.5}, "discrepancy_skew must be a finite number >= 1"),
    ({"bit_depth": 0}, "bit_depth must be None or an integer in 1..32"),
    ({"bit_depth": True}, "bit_depth must be None or an integer in 1..32"),
])
def test_band_options_are_validated(kw, match):
    from camnoise.errors import InvalidInputError

    with pytest.raises(InvalidInputError, match=match):
        PosteriorOptions(**kw)


def test_skewed_discrepancy_widens_upward_and_keeps_the_median():
    import cv2

    g = np.random.default_rng(8)
    ramp = np.linspace(0.2, 0.8, 320)[None, :] * np.ones((240, 1))
    n = cv2.GaussianBlur(g.standard_normal(ramp.shape), (0, 0), 1.5)
    img = np.clip(ramp + 0.02 * n / n.std(), 0, 1)
    opts = PosteriorOptions(discrepancy_gain=1.0, discrepancy_skew=3.0, max_steps=1500)
    p = sample_posterior(img, rng=1, sampler=opts)
    assert p.diagnostics["discrepancy_skew"] == 3.0
    v = p.map.valid & (p.lower > 0)
    up = np.log(p.upper[v] / p.median[v])
    down = np.log(p.median[v] / p.lower[v])
    assert np.median(up / down) > 1.8
    # the band model's terms are median-zero: the median is the envelope posterior's
    assert np.median(p.median[v] / p.map.sigma[v]) == pytest.approx(1.0, abs=0.05)


def test_white_rgb_noise_gets_the_white_inflation():
    # White noise in every channel (no demosaicing: phone pipelines resized or binned)
    # carries the white factor of the inflation; demosaiced noise, a grey image and the
    # raw posterior (discrepancy gain 0) do not.
    g = np.random.default_rng(3)
    ramp = np.linspace(0.2, 0.8, 256)[None, :, None] * np.ones((192, 1, 3))
    img8 = np.clip(np.rint(255 * (ramp + 0.02 * g.standard_normal(ramp.shape))), 0, 255
                   ).astype(np.uint8)
    opts = PosteriorOptions(max_steps=1000)
    post = sample_posterior(img8, rng=1, sampler=opts)
    assert post.diagnostics["white_inflation"] == bands.WHITE_INFLATION > 1
    raw = sample_posterior(img8, rng=1, sampler=PosteriorOptions(max_steps=1000,
                                                                 discrepancy_gain=0.0))
    assert raw.diagnostics["white_inflation"] == 1.0
    v = post.map.valid & (raw.upper > raw.median)
    ratio = (post.upper - post.median)[v] / (raw.upper - raw.median)[v]
    assert np.median(ratio) == pytest.approx(bands.WHITE_INFLATION, rel=0.02)
    grey = sample_posterior(img8[..., 1], rng=1, sampler=opts)
    assert grey.diagnostics["white_inflation"] == 1.0
