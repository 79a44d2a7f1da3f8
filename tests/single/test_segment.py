import dataclasses

import numpy as np
import pytest

from camnoise._validate import check_image
from camnoise.errors import InvalidInputError
from camnoise.single.examine import prepare_image
from camnoise.single.options import EstimateOptions, check_block_sizes
from camnoise.single.segment import clip_levels, extract

BLOCKS_ONLY = EstimateOptions(fine_scale_samples=False, texture_test=None,
                              texture_subtraction=None)
"""Polynomial-fit samples alone (no fine-scale samples, no texture subtraction)."""


def extract_samples(image, options=None):
    """The estimator's noise samples of ``image``, as its first step makes them."""
    o = EstimateOptions() if options is None else options
    f, shape, at = prepare_image(image, o.max_pixels)
    check_block_sizes(o.block_sizes, f.shape[-3:])
    return extract(f, o, image_shape=shape, origins=at).samples


def _ramp(shape=(128, 192), lo=0.2, hi=0.8):
    r = np.linspace(lo, hi, shape[1])[None, :] * np.ones((shape[0], 1))
    return r


def test_white_noise_sigma_recovered(rng):
    sigma = 0.02
    img = _ramp() + sigma * rng.standard_normal((128, 192))
    s = extract_samples(np.clip(img, 0, 1))
    assert len(s) > 100
    # affine fits remove the ramp; unbiased residual std (dof k - 3)
    assert abs(np.median(s.sigma) / sigma - 1) < 0.02
    assert np.all(s.k_eff <= s.count)
    assert np.all(s.k_eff > 0.8 * s.count)
    assert s.channels == ("Y",)
    assert s.image_shape == (128, 192)


def test_correlated_noise_area_and_sigma(rng):
    # 2x2 box filter of white noise (scaled to unit variance): rho = 1/2 at the
    # 4 direct neighbours, 1/4 at the diagonals -> sum(rho^2) = 2.25, sum(rho) = 4.
    n = rng.standard_normal((322, 482, 3))
    corr = (n[1:, 1:] + n[:-1, 1:] + n[1:, :-1] + n[:-1, :-1]) / 2
    img = 0.5 + 0.02 * corr[:320, :480]
    blocks = extract(check_image(img), BLOCKS_ONLY)
    s, c = blocks.samples, blocks.correlation
    assert blocks.cross_channel is None  # no texture option asks for the cross moments
    np.testing.assert_allclose(c.area2, 2.25, rtol=0.12)
    np.testing.assert_allclose(c.area, 4.0, rtol=0.25)
    for ch in range(3):
        m = s.channel == ch
        assert abs(np.median(s.sigma[m]) / 0.02 - 1) < 0.03
        np.testing.assert_allclose(s.k_eff[m], s.count[m] / c.area2[ch])


def test_clipped_blocks_dropped(rng):
    img = 0.5 + 0.03 * rng.standard_normal((96, 192))
    img[:, 96:] = 1.0  # saturated half
    img = np.clip(img, 0, 1)
    s = extract_samples(img, EstimateOptions(block_sizes=(16,)))
    assert len(s) > 0
    assert s.intensity.max() < 0.7  # no sample from the saturated half


def test_clip_level_detected_below_full_scale(rng):
    img = np.clip(0.5 + 0.2 * rng.standard_normal((100, 100, 1)), 0, 0.9)
    lo, hi = clip_levels(img)
    assert hi[0] == pytest.approx(0.9)
    assert lo[0] == 0.0


@pytest.mark.parametrize(
    ("dtype", "scale"), [(np.uint8, 255), (np.uint16, 65535), (np.float32, 1.0)]
)
@pytest.mark.parametrize("shape", [(64, 80), (64, 80, 1), (64, 80, 3)])
def test_shapes_and_dtypes(rng, dtype, scale, shape):
    img = np.clip(0.5 + 0.05 * rng.standard_normal(shape), 0, 1)
    raw = np.round(img * scale).astype(dtype) if scale > 1 else img.astype(dtype)
    before = raw.copy()
    s = extract_samples(raw)
    np.testing.assert_array_equal(raw, before)
    C = 1 if len(shape) == 2 else shape[2]
    assert set(np.unique(s.channel)) == set(range(C))
    assert np.all(np.isfinite(s.sigma))
    assert np.all(s.sigma >= 0)
    assert abs(np.median(s.sigma) - 0.05) < 0.005


@pytest.mark.parametrize(
    ("image", "kw", "match"),
    [
        (np.zeros((20, 20)) + 0.5, {}, "too small"),
        (np.full((64, 64), 0.5), {}, "constant"),
        (np.full((64, 64), np.nan), {}, "NaN"),
        (np.linspace(0, 1, 64 * 64).reshape(64, 64), {"block_sizes": (10,)}, "multiple of 4"),
        (np.linspace(0, 1, 64 * 64).reshape(64, 64), {"block_sizes": ()}, "non-empty"),
        (np.linspace(0, 1, 40 * 40).reshape(40, 40), {"block_sizes": (48,)}, "smaller than"),
    ],
)
def test_bad_input(image, kw, match):
    with pytest.raises(InvalidInputError, match=match):
        extract_samples(image, EstimateOptions(**kw))


def test_max_pixels_tiles_deterministic(rng):
    img = np.clip(0.5 + 0.02 * rng.standard_normal((400, 600)), 0, 1)
    a = extract_samples(img, EstimateOptions(max_pixels=192 * 192))
    b = extract_samples(img, EstimateOptions(max_pixels=192 * 192))
    full = extract_samples(img)
    np.testing.assert_array_equal(a.sigma, b.sigma)
    assert len(a) < len(full)
    assert abs(np.median(a.sigma) - 0.02) < 0.002


def test_quadratic_fit_matches_least_squares(rng):
    from camnoise.single.blocks import block_stats, cell_moments

    r, c = np.mgrid[0:96, 0:128]
    shading = 0.3 + 1e-3 * r + 2e-3 * c + 3e-5 * r * r - 2e-5 * c * c + 4e-5 * r * c
    img = (shading + 0.01 * rng.standard_normal((96, 128)))[..., None]
    for order, n_par in ((1, 3), (2, 6)):
        mom = cell_moments(img[None], np.array([-1.0]), np.array([2.0]), order)
        for b, off in ((16, 0), (24, 12)):
            fits = block_stats(mom, b, off)
            rss, origin = fits.rss, fits.origin
            assert fits.cross is None  # no cross moments asked for
            t = np.arange(b) - (b - 1) / 2
            R, C = np.meshgrid(t, t, indexing="ij")
            cols = [np.ones(b * b), R.ravel(), C.ravel(), R.ravel() ** 2, C.ravel() ** 2,
                    (R * C).ravel()][:n_par]
            D = np.stack(cols, axis=1)
            for j in (0, len(origin) - 1):
                _, r0, c0 = origin[j]
                y = img[r0 : r0 + b, c0 : c0 + b, 0].ravel()
                res = y - D @ np.linalg.lstsq(D, y, rcond=None)[0]
                assert rss[j, 0] == pytest.approx(res @ res, rel=1e-8)


def test_quadratic_removes_curved_shading(rng):
    r, c = np.mgrid[0:128, 0:192]
    img = 0.5 + 0.3 * np.sin(r / 40.0) * np.cos(c / 50.0) + 0.01 * rng.standard_normal((128, 192))
    s1 = extract_samples(img, EstimateOptions(fit_order=1, fine_scale_samples=False))
    s2 = extract_samples(img, EstimateOptions(fit_order=2, fine_scale_samples=False))
    assert np.median(s2.sigma) < np.median(s1.sigma)
    assert abs(np.median(s2.sigma) / 0.01 - 1) < 0.05
    with pytest.raises(InvalidInputError, match="fit_order"):
        EstimateOptions(fit_order=3)


def test_cross_channel_residual_products_match_least_squares(rng):
    from camnoise.single.blocks import PAIRS, block_stats, cell_moments

    img = rng.random((64, 96, 3))
    img[..., 1] += 0.5 * img[..., 0]  # correlated channels
    for order, n_par in ((1, 3), (2, 6)):
        mom = cell_moments(img[None], np.full(3, -1.0), np.full(3, 3.0), order, cross=True)
        fits = block_stats(mom, 16, 8)
        rss, origin, xr = fits.rss, fits.origin, fits.cross
        t = np.arange(16) - 7.5
        R, C = np.meshgrid(t, t, indexing="ij")
        D = np.stack([np.ones(256), R.ravel(), C.ravel(), R.ravel() ** 2, C.ravel() ** 2,
                      (R * C).ravel()][:n_par], axis=1)
        for j in (0, len(origin) - 1):
            _, r0, c0 = origin[j]
            Y = img[r0 : r0 + 16, c0 : c0 + 16].reshape(-1, 3)
            res = Y - D @ np.linalg.lstsq(D, Y, rcond=None)[0]
            np.testing.assert_allclose(rss[j], (res**2).sum(axis=0), rtol=1e-8)
            want = [res[:, a] @ res[:, b] for a, b in PAIRS]
            np.testing.assert_allclose(xr[j], want, rtol=1e-7, atol=1e-10)


def test_partly_flat_blocks_are_left_out(rng):
    # A noise-free flat strip next to noise: blocks straddling it would read ~σ/√2.
    img = np.clip(0.5 + 0.02 * rng.standard_normal((96, 128)), 0, 1)
    img[:, :52] = 0.5
    s = extract_samples(img, EstimateOptions(block_sizes=(16,)))
    noisy = s.sigma[s.sigma > 1e-5]
    assert noisy.size > 0
    assert np.min(noisy) > 0.015  # no half-flat block (σ̂ ≈ 0.014 or lower)
    assert abs(np.median(noisy) - 0.02) < 0.002


def _noise_correlation(x, L=3):
    """Empirical correlation coefficients of a noise field by lag, (2L+1)²."""
    x = x - x.mean()
    v = x.var()
    H, W = x.shape
    r = np.zeros((2 * L + 1, 2 * L + 1))
    for dr in range(-L, L + 1):
        for dc in range(-L, L + 1):
            a = x[max(0, dr):H + min(0, dr), max(0, dc):W + min(0, dc)]
            b = x[max(0, -dr):H + min(0, -dr), max(0, -dc):W + min(0, -dc)]
            r[dr + L, dc + L] = np.mean(a * b) / v
    return r


def test_fine_gain_of_demosaiced_noise_is_not_read_high():
    # Texture-free field through the demosaicing camera: the fine operator's noise
    # gain from the estimator's correlation must match the gain of the noise's own
    # correlation.  Choosing the correlation blocks by their own fine-to-residual
    # ratio preferred the least correlated realisations (gain 12-21 % high).
    from camnoise.model.simulate import simulate_noise
    from camnoise.single.finescale import fine_gain

    ratios = []
    for seed in (2, 3, 4):
        clean = 0.5 * np.linspace(0.8, 1.2, 384)[None, :, None] * np.ones((384, 1, 3))
        noisy = simulate_noise(clean, crf=59, sigma_s=0.06, sigma_c=0.02, demosaic=True,
                               quantize=None, rng=seed)
        corr = extract(check_image(noisy), EstimateOptions(texture_test=None,
                                                           texture_subtraction=None)).correlation
        for c in range(3):
            truth = fine_gain(_noise_correlation(noisy[..., c] - clean[..., c]), 2)[0]
            ratios.append(fine_gain(corr.rho[c], 2)[0] / truth)
    assert 0.95 < float(np.mean(ratios)) < 1.05
    assert max(ratios) < 1.12


def test_blocks_spanning_many_intensities_leave_the_samples(rng):
    # A block whose fit spans a wide range of intensities holds pixels whose noise is the
    # mean of σ² over that range, not σ at its mean (MAX_FIT_SPREAD): such blocks leave.
    from camnoise.single.blocks import MAX_FIT_SPREAD

    rows, cols = 192, 32
    opts = dataclasses.replace(BLOCKS_ONLY, block_sizes=(24, 32))
    steep = np.linspace(0.05, 0.95, cols)[None, :] * np.ones((rows, 1))  # 24 px: std 0.2
    assert 0.9 * 24 / cols / np.sqrt(12) > MAX_FIT_SPREAD
    noisy = np.clip(steep + 0.01 * rng.standard_normal((rows, cols)), 0, 1)
    assert len(extract_samples(noisy, opts)) == 0
    gentle = 0.5 + 0.2 * (steep - 0.5)
    g = extract_samples(np.clip(gentle + 0.01 * rng.standard_normal((rows, cols)), 0, 1), opts)
    assert len(g) >= 10
    assert abs(np.median(g.sigma) / 0.01 - 1) < 0.05


@pytest.mark.parametrize("max_pixels", [None, 200_000])
def test_each_sample_knows_its_block(rng, max_pixels):
    """A sample's block (row, column, side), whole or on tiles, holds its mean."""
    img = np.clip(_ramp((480, 640)) + 0.02 * rng.standard_normal((480, 640)), 0, 1)
    rgb = np.stack([img, img[::-1], img[:, ::-1]], axis=-1)
    s = extract_samples(rgb, EstimateOptions(max_pixels=max_pixels))
    assert s.block.shape == (len(s), 3)
    assert type(s).from_json(s.to_json()).block is None  # for the report, not serialized
    if max_pixels is not None:  # tiles: blocks come from a few of the 192x192 tiles only
        assert len(np.unique(s.block[:, :2] // 192, axis=0)) <= 6
    for k in rng.choice(len(s), 200, replace=False):
        r, c, b = s.block[k]
        assert b in EstimateOptions().block_sizes
        block = check_image(rgb)[r:r + b, c:c + b, s.channel[k]]
        assert block.shape == (b, b)
        assert block.mean() == pytest.approx(s.intensity[k], abs=1e-9)
