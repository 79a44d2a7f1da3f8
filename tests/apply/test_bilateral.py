"""camnoise.apply.bilateral: the per-pixel range kernels against the exact filter."""

from __future__ import annotations

import math

import numpy as np
import pytest
from apply_cases import add_noise, nlf_sqrt, pieces, rmse

from camnoise.apply import denoise_bilateral
from camnoise.apply.bilateral import ANCHOR_QUANTILES, bilateral_anchored, bilateral_exact
from camnoise.apply.common import LUT_SIZE, SIGMA_FLOOR, kernel_radius
from camnoise.apply.wiener import wiener_shrink_planes


def test_vst_close_to_exact_filter(rng):
    # The one-pass approximation of the input mode is looser than the exact
    # per-pixel kernel but denoises as well.
    clean = pieces(48, 48)
    nlf = nlf_sqrt(0.004, 0.0001)
    noisy = add_noise(clean, nlf, rng)
    exact = denoise_bilateral(noisy, nlf, method="exact", range_noise="input")
    sig = nlf.mean_sigma()
    vst = denoise_bilateral(noisy, nlf, method="vst", range_noise="input")
    assert np.abs(vst - exact).mean() < 0.1 * sig
    assert rmse(vst, clean) < 1.15 * rmse(exact, clean)


def test_exact_bilateral_analytic_constant_kernel():
    # With a huge range σ the bilateral filter is the truncated spatial Gaussian.
    rng = np.random.default_rng(5)
    band = rng.random((20, 20)).astype(np.float32) * 0.01 + 0.5
    table = np.full(LUT_SIZE, 10.0)
    out = bilateral_exact(band, table, 1.0, 1.95)
    r = kernel_radius(1.0)
    pad = np.pad(band.astype(np.float64), r, mode="reflect")
    num = np.zeros((20, 20))
    den = 0.0
    for di in range(-r, r + 1):
        for dj in range(-r, r + 1):
            if di * di + dj * dj <= r * r:
                w = math.exp(-(di * di + dj * dj) / 2.0)
                num += w * pad[r + di:r + di + 20, r + dj:r + dj + 20]
                den += w
    np.testing.assert_allclose(out, num / den, atol=1e-9)


def _residual_case(shared_data, level: tuple[float, float], rows: slice, cols: slice,
                   k: int = 1) -> tuple[np.ndarray, np.ndarray, object, np.ndarray]:
    """A BSDS500 train crop at a noise level, its eq.-14 output and residual range σ maps."""
    import cv2

    from camnoise.model.simulate import simulate_noise, true_nlf

    fn = sorted((shared_data / "images" / "BSDS500_images" / "train").glob("*.jpg"))[k]
    clean = cv2.imread(str(fn), cv2.IMREAD_COLOR)[rows, cols, ::-1] / 255.0
    noisy = simulate_noise(clean, crf=59, sigma_s=level[0], sigma_c=level[1], rng=4)
    nlf = true_nlf(59, *level)
    planes = np.ascontiguousarray(np.moveaxis(noisy, -1, 0), dtype=np.float32)
    rs: list[np.ndarray] = []
    s = np.clip(wiener_shrink_planes(planes, nlf, 9, residual=rs), 0, 1)
    sr = np.stack([np.float32(1.95) * np.maximum(r, np.float32(SIGMA_FLOOR)) for r in rs])
    return noisy, s, nlf, sr


@pytest.mark.parametrize("level", [(0.02, 0.005), (0.10, 0.02)])
def test_anchored_matches_exact_filter(shared_data, level):
    # The default per-pixel range kernel (2 bilateral passes + the σr → 0 and
    # σr → ∞ limits, cubic in σr/(σr + σc)) against the exact per-pixel
    # filter with the same residual range σ map, on a natural crop at a low
    # and a high noise level (σr spans 5-6× here).
    noisy, s, nlf, sr = _residual_case(shared_data, level, slice(0, 160), slice(0, 200))
    c = 1
    assert sr[c].max() / sr[c].min() > 3  # a real spread of range σ
    exact = bilateral_exact(s[c], None, 3.0, 1.95, sr=sr[c])
    anch = bilateral_anchored(s[c], None, 3.0, 1.95, sr=sr[c])
    d = np.abs(anch - exact) * 255
    # Measured (DN of 8 bits): mean 0.036 / 0.077, max 0.87 / 2.7.
    assert d.mean() < 0.1
    assert d.max() < 4.0
    # Without the two limits (the same two passes blended linearly in log σr,
    # held constant outside them) it is further from exact at the high level.
    lo, hi = (float(v) for v in np.percentile(sr[c], ANCHOR_QUANTILES))
    pos = np.clip(np.log(sr[c] / lo) / math.log(hi / lo), 0, 1)
    two = (1 - pos) * bilateral_anchored(s[c], None, 3.0, 1.95, sr=np.full_like(sr[c], lo)) \
        + pos * bilateral_anchored(s[c], None, 3.0, 1.95, sr=np.full_like(sr[c], hi))
    if level[0] > 0.05:
        assert d.max() < 0.7 * (np.abs(two - exact) * 255).max()
    # The public default is this filter on every band.
    out = denoise_bilateral(noisy, nlf)
    for b in range(3):
        np.testing.assert_allclose(
            out[:, :, b], np.clip(bilateral_anchored(s[b], None, 3.0, 1.95, sr=sr[b]), 0, 1),
            atol=1e-6)


def test_anchored_limits_and_constant_sigma(rng):
    # A constant range σ is one exact cv2.bilateralFilter pass; a narrow
    # spread (≤ 1.5×: two passes at its ends, linear in log σr) stays close to
    # the exact filter; and the filter is exact at its two levels.
    import cv2

    img = np.clip(pieces(64, 64)[:, :, 1] + rng.normal(0, 0.03, (64, 64)), 0, 1)
    img = img.astype(np.float32)
    const = np.full(img.shape, 0.05, np.float32)
    np.testing.assert_allclose(
        bilateral_anchored(img, None, 3.0, 1.95, sr=const),
        cv2.bilateralFilter(img, 13, 0.05, 3.0, borderType=cv2.BORDER_REFLECT_101), atol=1e-6)
    narrow = np.float32(0.05) * (1 + 0.05 * rng.random(img.shape, dtype=np.float32))
    d = np.abs(bilateral_anchored(img, None, 3.0, 1.95, sr=narrow)
               - bilateral_exact(img, None, 3.0, 1.95, sr=narrow))
    assert d.max() < 0.05 / 255
    two = np.where(np.arange(64)[None, :] < 32, np.float32(0.02), np.float32(0.08))
    two = np.broadcast_to(two, img.shape).astype(np.float32)
    # Percentiles of a two-valued map: both levels are exactly 0.02 and 0.08.
    out = bilateral_anchored(img, None, 3.0, 1.95, sr=two)
    for v, cols in ((0.02, slice(0, 32)), (0.08, slice(32, 64))):
        ref = cv2.bilateralFilter(img, 13, v, 3.0, borderType=cv2.BORDER_REFLECT_101)
        np.testing.assert_allclose(out[:, cols], ref[:, cols], atol=2e-6)

