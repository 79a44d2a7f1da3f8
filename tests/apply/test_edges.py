"""camnoise.apply.detect_edges: Canny with thresholds from the image's noise (paper §6)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from apply_cases import baselines, pieces, rmse

from camnoise.apply import canny_thresholds, detect_edges
from camnoise.apply.common import LUMA_WEIGHTS, as_nlf
from camnoise.apply.edges import average_noise
from camnoise.errors import InvalidInputError


def test_canny_thresholds_formula():
    assert canny_thresholds(0.0) == (0.04, 0.1)
    lo, hi = canny_thresholds(0.1)
    assert hi == pytest.approx(0.5 * 0.01 + 0.2 + 0.1)
    assert lo == pytest.approx(0.4 * hi)
    assert canny_thresholds(5.0)[1] < 1.0
    with pytest.raises(InvalidInputError, match="sigma_bar"):
        canny_thresholds(-1)


def test_average_noise_luma():
    img = np.full((8, 8, 3), 0.5)
    s = 0.02
    w = np.array(LUMA_WEIGHTS)
    assert average_noise(img, as_nlf(s, 3, img, None)) == pytest.approx(
        s * math.sqrt((w**2).sum()), rel=1e-4)
    g = img[:, :, :1]
    assert average_noise(g, as_nlf(s, 1, g, None)) == pytest.approx(s, rel=1e-4)


def test_step_edge_located():
    img = np.zeros((32, 40))
    img[:, 20:] = 0.8
    for det in (detect_edges(img, 0.0), baselines().detect_edges_median(img)):
        assert det.dtype == np.bool_
        assert det.shape == img.shape
        cols = np.nonzero(det.any(0))[0]
        assert set(cols.tolist()) <= {19, 20}
        assert det[:, 19:21].any(1).all()  # one continuous edge down the image


def test_adaptive_canny_rejects_noise_edges(rng):
    # A disc on a flat background with strong noise: the NLF thresholds keep
    # the contour and suppress the noise edges that noise-free thresholds give.
    M = N = 128
    yy, xx = np.mgrid[:M, :N]
    clean = np.where((yy - 64) ** 2 + (xx - 64) ** 2 < 35**2, 0.75, 0.25)
    sigma = 0.08
    noisy = np.clip(clean + rng.normal(0, sigma, clean.shape), 0, 1)
    gt = detect_edges(clean, 0.0)
    adaptive = detect_edges(noisy, sigma)
    fixed = detect_edges(noisy, 0.0)
    import cv2

    dist = cv2.distanceTransform((~gt).astype(np.uint8), cv2.DIST_L2, 3)
    false_a = np.count_nonzero(adaptive & (dist > 2))
    false_f = np.count_nonzero(fixed & (dist > 2))
    assert false_a < 0.2 * false_f
    # The contour is still found: most clean edge pixels have a detection within 2 px.
    dist_a = cv2.distanceTransform((~adaptive).astype(np.uint8), cv2.DIST_L2, 3)
    assert np.mean(dist_a[gt] <= 2) > 0.9


def test_higher_noise_gives_subset_of_edges(rng):
    img = np.clip(pieces(64, 64) + rng.normal(0, 0.03, (64, 64, 3)), 0, 1)
    low = detect_edges(img, 0.01)
    high = detect_edges(img, 0.05)
    assert high.sum() < low.sum()
    assert not np.any(high & ~low)  # raised hysteresis thresholds only remove edges


def test_edges_constant_image_and_inputs():
    assert not detect_edges(np.full((16, 16, 3), 0.4), 0.01).any()
    median = baselines().detect_edges_median
    assert not median(np.full((16, 16), 0.4)).any()
    u8 = np.zeros((24, 24, 3), np.uint8)
    u8[:, 12:] = 200
    before = u8.copy()
    e8 = detect_edges(u8, 0.0)
    np.testing.assert_array_equal(u8, before)
    np.testing.assert_array_equal(e8, detect_edges(u8 / 255.0, 0.0))
    with pytest.raises(InvalidInputError, match="blur_sigma must be > 0"):
        detect_edges(u8, 0.0, blur_sigma=0)
    with pytest.raises(InvalidInputError, match=r"spread must be in \(0, 1\)"):
        median(u8, spread=1.5)
    with pytest.raises(InvalidInputError, match="NaN or Inf"):
        detect_edges(np.full((8, 8), np.inf), 0.0)


def test_fixed_bilateral_baseline():
    rng = np.random.default_rng(11)
    clean = pieces(48, 48)
    noisy = np.clip(clean + rng.normal(0, 0.03, clean.shape), 0, 1)
    fixed = baselines().denoise_bilateral_fixed
    out = fixed(noisy, range_sigma=0.06)
    assert out.shape == noisy.shape
    assert rmse(out, clean) < 0.6 * rmse(noisy, clean)
    with pytest.raises(InvalidInputError, match="range_sigma must be > 0"):
        fixed(noisy, range_sigma=0)
