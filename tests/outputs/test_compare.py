"""Tests of outputs.compare on constructed NLF / PosteriorNLF / StackNLF with known answers."""

from __future__ import annotations

import json

import numpy as np
import pytest

from camnoise.errors import InvalidInputError
from camnoise.nlf import NLF, PosteriorNLF, StackNLF, bin_centers
from camnoise.outputs.compare import Comparison, compare

X = bin_centers()


def _stack(sigma, *, channels=("Y",), valid=None, count=1000, rel_ci=0.05):
    s = np.atleast_2d(np.asarray(sigma, dtype=np.float64))
    if valid is None:
        valid = np.ones(s.shape, dtype=bool)
    return StackNLF(
        X, s, s * (1 - rel_ci), s * (1 + rel_ci), np.full(s.shape, count, dtype=np.int64),
        valid, channels=channels, n_frames=16,
    )


def _nlf(sigma, *, channels=("Y",), valid=None):
    s = np.atleast_2d(np.asarray(sigma, dtype=np.float64))
    if valid is None:
        valid = np.ones(s.shape, dtype=bool)
    return NLF(X, s, valid, channels=channels, method="liu2006")


def _posterior(median, lower, upper, *, channels=("Y",), map_sigma=None):
    med = np.atleast_2d(median)
    m = _nlf(med if map_sigma is None else map_sigma, channels=channels)
    return PosteriorNLF(X, med, np.atleast_2d(lower), np.atleast_2d(upper), 0.9, m,
                        channels=channels)


def test_known_constant_offset():
    truth = 0.01 + 0.02 * X
    est = truth + 0.001
    c = compare(_nlf(est), _stack(truth))
    assert c.n_bins[0] == 256
    assert c.l2[0] == pytest.approx(0.001, rel=1e-9)
    assert c.linf[0] == pytest.approx(0.001, rel=1e-9)
    assert c.bias[0] == pytest.approx(0.001, rel=1e-9)
    # Count-weighted with equal counts: mean of 0.001 / truth.
    assert c.rel_error[0] == pytest.approx(np.mean(0.001 / truth), rel=1e-9)
    assert c.rel_bias[0] == pytest.approx(c.rel_error[0])
    assert c.inside is None
    assert c.point == "nlf"


def test_linf_and_l2_on_common_bins_only():
    truth = np.full(256, 0.01)
    est = truth.copy()
    est[10] += 0.005  # inside common bins
    est[200] += 0.05  # stack does not measure bin 200
    valid = np.ones(256, bool)
    valid[150:] = False
    st = _stack(truth, valid=valid[None])
    c = compare(_nlf(est), st)
    assert c.n_bins[0] == 150
    assert c.linf[0] == pytest.approx(0.005)
    assert c.l2[0] == pytest.approx(np.sqrt(0.005**2 / 150))


def test_estimate_valid_mask_respected():
    truth = np.full(256, 0.01)
    ev = np.zeros((1, 256), bool)
    ev[0, 50:100] = True
    c = compare(_nlf(truth * 2, valid=ev), _stack(truth))
    assert c.n_bins[0] == 50
    c_all = compare(_nlf(truth * 2, valid=ev), _stack(truth), valid_only=False)
    assert c_all.n_bins[0] == 256


def test_count_weighting():
    truth = np.full(256, 0.01)
    est = truth.copy()
    est[:128] *= 1.2  # 20 % high on the first half
    count = np.ones((1, 256), dtype=np.int64)
    count[0, :128] = 3
    st = StackNLF(X, truth[None], truth[None] * 0.9, truth[None] * 1.1, count,
                  np.ones((1, 256), bool))
    c = compare(_nlf(est), st)
    assert c.rel_error[0] == pytest.approx(0.2 * 3 / 4)


def test_fraction_inside_band_known():
    truth = np.full(256, 0.01)
    lo = np.full(256, 0.009)
    hi = np.full(256, 0.011)
    hi[:64] = 0.0095  # a quarter of the bins miss the truth
    post = _posterior(np.full(256, 0.0093), lo, hi)
    c = compare(post, _stack(truth, rel_ci=0.0))
    assert c.inside[0] == pytest.approx(0.75)
    assert c.overlap[0] == pytest.approx(0.75)
    # With the stack's own ±10 % CI, the missed bins overlap the band.
    c2 = compare(post, _stack(truth, rel_ci=0.1))
    assert c2.overlap[0] == pytest.approx(1.0)
    assert c2.inside[0] == pytest.approx(0.75)
    assert c.credibility == 0.9


def test_point_median_vs_map():
    truth = np.full(256, 0.01)
    post = _posterior(truth * 1.1, truth * 0.8, truth * 1.3, map_sigma=truth * 1.3)
    assert compare(post, _stack(truth)).rel_error[0] == pytest.approx(0.1)
    assert compare(post, _stack(truth), point="map").rel_error[0] == pytest.approx(0.3)
    with pytest.raises(InvalidInputError, match="point"):
        compare(post, _stack(truth), point="mean")


def test_verdicts():
    truth = 0.005 + 0.02 * X
    assert compare(_nlf(truth * 1.05), _stack(truth)).verdict == "agree"
    c = compare(_nlf(truth * 1.4), _stack(truth))
    assert c.verdict == "biased"
    assert any("overestimates" in r for r in c.reasons)
    wiggle = truth * (1 + 0.5 * np.sign(np.sin(40 * X)))
    assert compare(_nlf(wiggle), _stack(truth)).verdict == "disagree"
    valid = np.zeros((1, 256), bool)
    valid[0, :5] = True
    assert compare(_nlf(truth), _stack(truth, valid=valid)).verdict == "insufficient"
    # Accurate median but a band so narrow it misses the stack: not "agree".
    post = _posterior(truth * 1.05, truth * 1.04, truth * 1.06)
    cp = compare(post, _stack(truth, rel_ci=0.0))
    assert cp.inside[0] == 0.0
    assert cp.verdict != "agree"


def test_rgb_estimate_vs_mono_stack():
    truth = np.full(256, 0.01)
    est = np.stack([truth * 1.1, truth * 1.2, truth * 1.3])
    c = compare(_nlf(est, channels=("R", "G", "B")), _stack(truth))
    assert c.pairs == (("R", "Y"), ("G", "Y"), ("B", "Y"))
    np.testing.assert_allclose(c.rel_error, [0.1, 0.2, 0.3])
    assert "one channel" in c.notes[0]
    assert set(c.per_channel()) == {"R/Y", "G/Y", "B/Y"}


def test_mono_estimate_vs_rgb_stack():
    truth = np.stack([np.full(256, v) for v in (0.01, 0.02, 0.04)])
    c = compare(_nlf(np.full(256, 0.02)), _stack(truth, channels=("R", "G", "B")))
    assert c.pairs == (("Y", "R"), ("Y", "G"), ("Y", "B"))
    np.testing.assert_allclose(c.bias, [0.01, 0.0, -0.02])


def test_cfa_stack_vs_rgb_estimate():
    truth = np.stack([np.full(256, v) for v in (0.01, 0.02, 0.02, 0.03)])
    st = _stack(truth, channels=("R", "Gr", "Gb", "B"))
    est = _nlf(np.stack([np.full(256, v) for v in (0.01, 0.02, 0.03)]), channels=("R", "G", "B"))
    c = compare(est, st)
    assert c.pairs == (("R", "R"), ("G", "Gr"), ("G", "Gb"), ("B", "B"))
    np.testing.assert_allclose(c.bias, [0, 0, 0, 0], atol=1e-15)


def test_channel_name_match_reorders():
    truth = np.stack([np.full(256, v) for v in (0.01, 0.02, 0.03)])
    st = _stack(truth[::-1], channels=("B", "G", "R"))
    est = _nlf(truth, channels=("R", "G", "B"))
    c = compare(est, st)
    np.testing.assert_allclose(c.bias, 0, atol=1e-15)
    assert c.pairs[0] == ("B", "B")


def test_unmatchable_channels_need_a_map():
    st = _stack(np.full((2, 256), 0.01), channels=("U", "V"))
    est = _nlf(np.full((3, 256), 0.01), channels=("R", "G", "B"))
    with pytest.raises(InvalidInputError, match="channel_map"):
        compare(est, st)
    c = compare(est, st, channel_map={"G": ["U", "V"]})
    assert c.pairs == (("G", "U"), ("G", "V"))
    with pytest.raises(InvalidInputError, match="stack channel 'W'"):
        compare(est, st, channel_map={"G": "W"})


def test_bad_inputs():
    truth = np.full(256, 0.01)
    with pytest.raises(InvalidInputError, match="StackNLF or a known NLF"):
        compare(_nlf(truth), truth)
    with pytest.raises(InvalidInputError, match="NLF or a PosteriorNLF"):
        compare(truth, _stack(truth))
    with pytest.raises(InvalidInputError, match="min_bins"):
        compare(_nlf(truth), _stack(truth), min_bins=0)


def test_nan_and_zero_stack_bins_are_ignored_and_outputs_finite():
    truth = np.full(256, 0.01)
    s = truth.copy()
    s[:10] = np.nan
    s[10:20] = 0.0
    st = StackNLF(X, s[None], s[None], s[None], np.full((1, 256), 5), np.ones((1, 256), bool))
    c = compare(_nlf(truth), st)
    assert c.n_bins[0] == 236
    assert np.isfinite(c.l2[0])
    json.loads(c.to_json())  # NaN-free JSON


def test_inputs_unchanged_and_round_trip():
    truth = 0.01 + 0.01 * X
    est = _nlf(truth * 1.1)
    st = _stack(truth)
    before = (est.sigma.copy(), st.sigma.copy())
    post = _posterior(truth * 1.1, truth, truth * 1.2)
    c = compare(post, st)
    np.testing.assert_array_equal(est.sigma, before[0])
    np.testing.assert_array_equal(st.sigma, before[1])
    back = Comparison.from_json(c.to_json())
    np.testing.assert_allclose(back.rel_error, c.rel_error)
    assert back.pairs == c.pairs
    assert back.verdict == c.verdict
    assert c.lower.shape == (1, 256)
    assert c.credibility == 0.9
    with pytest.raises(ValueError, match="read-only"):
        c.estimate[0, 0] = 1.0


def _frames(n: int = 8, rows: int = 192, cols: int = 256, tile: int = 32):
    """A static piecewise-affine RGB scene, n frames of white noise σ(I) = 0.01 + 0.03 I."""
    g = np.random.default_rng(60211)
    r, c = np.mgrid[0:tile, 0:tile] / tile
    clean = np.empty((rows, cols, 3))
    for i in range(rows // tile):
        for j in range(cols // tile):
            for ch in range(3):
                lvl = g.uniform(0.05, 0.9)
                clean[i * tile:(i + 1) * tile, j * tile:(j + 1) * tile, ch] = (
                    lvl + 0.05 * (g.uniform(-1, 1) * r + g.uniform(-1, 1) * c))
    sig = 0.01 + 0.03 * clean
    return [np.clip(clean + sig * g.standard_normal(clean.shape), 0, 1) for _ in range(n)]


def test_end_to_end_single_image_posterior_against_a_measured_stack():
    from camnoise.single.posterior import sample_posterior
    from camnoise.stacks.stack import measure_stack_nlf

    frames = _frames()
    st = measure_stack_nlf(frames)
    # The stack recovers the injected NLF where it has pixels.
    v = st.valid[0] & np.isfinite(st.sigma[0])
    truth = 0.01 + 0.03 * X
    assert np.median(np.abs(st.sigma[0, v] - truth[v]) / truth[v]) < 0.05
    post = sample_posterior(frames[0], rng=8)
    c = compare(post, st)
    assert c.pairs == (("R", "R"), ("G", "G"), ("B", "B"))
    assert c.summary["n_bins"] >= 50
    assert c.summary["rel_error"] < 0.15
    assert c.summary["inside"] > 0.6
    assert c.verdict == "agree"
    json.loads(c.to_json())
    # The figure names the band and the fraction of the stack's bins inside it.
    from camnoise.outputs.plots import _band_label

    for p in range(3):
        label = _band_label(c, p)
        assert label == (f"single-image 90 % band ({100 * c.inside[p]:.0f} % of reference "
                         "bins inside)")


def test_a_known_nlf_is_an_exact_reference():
    truth = np.full(256, 0.01)
    c = compare(_nlf(1.12 * truth), _nlf(truth))
    assert c.rel_error[0] == pytest.approx(0.12)
    assert c.summary["reference_rel_halfwidth"] == 0.0
    assert c.verdict == "agree"
    assert any("known NLF" in n for n in c.notes)
    assert compare(_nlf(1.4 * truth), _nlf(truth)).verdict in ("biased", "disagree")


def test_a_reference_too_uncertain_to_fail_gives_no_verdict():
    truth = np.full(256, 0.01)
    wide = StackNLF(bin_centers(), truth[None], 0.7 * truth[None], 1.3 * truth[None],
                    np.full((1, 256), 1000), np.ones((1, 256), bool))
    c = compare(_nlf(1.25 * truth), wide)
    assert c.verdict == "insufficient"
    assert any("cannot tell" in r for r in c.reasons)
    tight = StackNLF(bin_centers(), truth[None], 0.98 * truth[None], 1.02 * truth[None],
                     np.full((1, 256), 1000), np.ones((1, 256), bool))
    c = compare(_nlf(1.05 * truth), tight)
    assert c.verdict == "agree"
    assert any("resolves ±2.0%" in r for r in c.reasons)
