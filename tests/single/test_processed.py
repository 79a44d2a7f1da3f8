"""The processed-noise correction: off on demosaiced noise, toward the stack truth on JPEG."""

from __future__ import annotations

import numpy as np
import pytest
from lab.processing import TYPICAL_COLOR_MATRIX, ProcessingPipeline, measure_processed_truth

import camnoise
from camnoise.errors import InvalidInputError
from camnoise.single import processed
from camnoise.single.options import EstimateOptions
from camnoise.single.posterior import PosteriorOptions

OFF = EstimateOptions(processed_noise=False)


def test_processing_weight_ramps_in_the_log_correlation_area():
    a0, w = processed.AREA_START, processed.AREA_WIDTH
    assert processed.processing_weight([6.0, 6.0, 6.0]) == 0.0
    assert processed.processing_weight(np.exp(a0)) == 0.0
    assert processed.processing_weight(np.exp(a0 + w / 2)) == pytest.approx(0.5)
    assert processed.processing_weight([np.exp(a0 + 2 * w)] * 3) == 1.0
    assert processed.processing_weight(None) == 0.0
    assert processed.processing_weight([np.nan]) == 0.0


def test_ratio_follows_the_documented_profile():
    la = (2.5, 2.3, 2.5)
    p = processed.processed_noise(np.exp(la))
    assert p.weight == 1.0
    b0, b1, b2, b3 = processed.COEFFICIENTS
    x = np.array([0.1, 0.5, 0.9])
    dev = np.asarray(la) - np.mean(la)
    rho = b0 + b1 * x[None] + b2 * x[None] ** 2 + b3 * dev[:, None]
    np.testing.assert_allclose(p.log_ratio(x),
                               np.clip(rho, processed.RHO_MIN, processed.RHO_MAX))
    # the less correlated channel is raised less
    assert np.all(p.ratio(x)[1] < p.ratio(x)[0])
    # half the weight is half the log ratio
    half = processed.ProcessedNoise(0.5, la)
    np.testing.assert_allclose(half.log_ratio(x), 0.5 * p.log_ratio(x))


def test_round_trip_and_bad_dict():
    p = processed.processed_noise([11.0, 9.0, 12.0])
    assert processed.ProcessedNoise.from_dict(p.to_dict()) == p
    with pytest.raises(InvalidInputError, match="weight, log_area and coefficients"):
        processed.ProcessedNoise.from_dict({"weight": 1.0})


def test_ratio_of_an_uncorrected_estimate_is_one():
    class Bare:
        def __init__(self) -> None:
            self.diagnostics: dict = {}

    np.testing.assert_array_equal(processed.ratio_of(Bare(), 3), np.ones((3, 256)))


def test_option_is_validated():
    with pytest.raises(InvalidInputError, match="processed_noise must be True or False"):
        EstimateOptions(processed_noise="yes")
    assert EstimateOptions.from_dict(OFF.to_dict()) == OFF


def _scene(rows: int = 256, cols: int = 384) -> np.ndarray:
    """A smooth colour scene with flat patches (known, texture-free)."""
    y, x = np.mgrid[0:rows, 0:cols] / max(rows, cols)
    img = np.stack([0.1 + 0.8 * x, 0.25 + 0.7 * (1 - y) * x, 0.1 + 0.7 * y], -1)
    for k, (r0, c0) in enumerate([(20, 20), (150, 60), (40, 250), (180, 300)]):
        img[r0:r0 + 50, c0:c0 + 60] = 0.2 + 0.15 * k
    return np.clip(img, 0, 1)


def _errors(nlf, truth) -> tuple[float, float]:
    """Count-weighted relative error and signed bias of an estimate on the stack's 32 bins."""
    gt = truth.sigma
    ok = np.isfinite(gt) & (gt > 0)
    est = nlf.sigma.reshape(nlf.sigma.shape[0], 32, -1).mean(axis=-1)
    w = truth.count[ok]
    rel = (est[ok] - gt[ok]) / gt[ok]
    return float(np.sum(w * np.abs(rel)) / w.sum()), float(np.sum(w * rel) / w.sum())


def _render(**processing):
    p = ProcessingPipeline(crf=59, sigma_s=0.03, sigma_c=0.004, **processing)
    return measure_processed_truth(_scene(), pipeline=p, n_frames=12, rng=3)


def test_plain_demosaiced_noise_is_left_alone():
    frame, truth = _render(demosaic="bilinear")
    on = camnoise.estimate_nlf(frame, rng=0)
    off = camnoise.estimate_nlf(frame, rng=0, options=OFF)
    assert on.diagnostics["processed_noise"]["weight"] == 0.0
    np.testing.assert_array_equal(on.sigma, off.sigma)
    assert off.diagnostics["processed_noise"] is None
    assert _errors(on, truth)[0] < 0.1
    assert on.confidence["notes"] == []


def test_jpeg_processed_noise_is_raised_toward_the_stack_truth():
    # JPEG q85 after edge-aware demosaicing and a colour matrix: the envelope reads the
    # blocks the quantizer smoothed most, about 12 % below the stack (pixel-average) σ
    frame, truth = _render(demosaic="ea", color_matrix=TYPICAL_COLOR_MATRIX,
                           white_balance=(2.0, 1.0, 1.6), jpeg_quality=85)
    on = camnoise.estimate_nlf(frame, rng=0)
    off = camnoise.estimate_nlf(frame, rng=0, options=OFF)
    assert on.diagnostics["processed_noise"]["weight"] > 0.9
    # a plain message, not a low-confidence warning
    (note,) = on.confidence["notes"]
    assert note.startswith("the noise is correlated over")
    assert "processed in camera" in note
    rel_on, bias_on = _errors(on, truth)
    rel_off, bias_off = _errors(off, truth)
    assert bias_off < -0.08
    assert abs(bias_on) < 0.5 * abs(bias_off)
    assert rel_on < 0.1 < rel_off
    # the posterior carries the same factor: its median follows the corrected curve
    post = camnoise.sample_posterior(on, rng=1, sampler=PosteriorOptions(max_steps=1000))
    v = on.valid
    assert np.median(post.median[v] / on.sigma[v]) == pytest.approx(1.0, abs=0.05)
