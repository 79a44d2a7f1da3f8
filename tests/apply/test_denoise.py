"""camnoise.apply.denoise_bilateral: eq. 14 then the adaptive bilateral filter (paper §6)."""

from __future__ import annotations

import concurrent.futures

import numpy as np
import pytest
from apply_cases import add_noise, baselines, nlf_sqrt, pieces, rmse

from camnoise.apply import common, denoise_bilateral
from camnoise.errors import InvalidInputError
from camnoise.nlf import NLF, PosteriorNLF, StackNLF


@pytest.mark.parametrize("sigma", [0.02, 0.06])
def test_denoise_constant_noise_gray(rng, sigma):
    clean = pieces()[:, :, 1]
    noisy = np.clip(clean + rng.normal(0, sigma, clean.shape), 0, 1)
    out = denoise_bilateral(noisy, sigma)
    assert out.shape == clean.shape
    assert out.dtype == np.float64
    assert rmse(out, clean) < 0.3 * rmse(noisy, clean)


def test_denoise_signal_dependent_beats_fixed_settings(rng):
    clean = pieces()
    nlf = nlf_sqrt(0.006, 1e-5)  # σ from 0.004 (dark) to 0.077 (bright)
    noisy = add_noise(clean, nlf, rng)
    # The best of several fixed range σ (spanning the NLF's range) loses to the adaptive filter.
    fixed_filter = baselines().denoise_bilateral_fixed
    fixed = min(rmse(fixed_filter(noisy, range_sigma=r), clean)
                for r in (0.02, 0.04, 0.08, 0.12, 0.2))
    adaptive_in = rmse(denoise_bilateral(noisy, nlf, range_noise="input"), clean)
    assert adaptive_in < 0.8 * fixed
    assert adaptive_in < 0.25 * rmse(noisy, clean)
    # The default (range σ from the noise left after eq. 14) smooths less on purpose:
    # this image has no texture to keep, so its margin is smaller (measured 0.91).
    adaptive = rmse(denoise_bilateral(noisy, nlf), clean)
    assert adaptive < 0.95 * fixed
    assert adaptive < 0.25 * rmse(noisy, clean)


def test_zero_noise_is_identity(rng):
    img = np.round(pieces() * 255) / 255
    out = denoise_bilateral(img, 0.0)
    # The range σ floor (1.95e-3) is half an 8-bit step: neighbours one step
    # away weigh exp(-2), so a 1-DN ramp moves by well under a quarter DN and
    # every step edge stays where it is.
    assert np.abs(out - img).max() < 0.25 / 255
    assert np.abs(out - img)[:, :, :2].max() < 1e-5


def test_dtypes_and_input_unchanged(rng):
    clean = pieces(40, 40)
    noisy = add_noise(clean, nlf_sqrt(), rng)
    u8 = np.round(noisy * 255).astype(np.uint8)
    u16 = u8.astype(np.uint16) * 257
    before = u8.copy()
    a = denoise_bilateral(u8, 0.03)
    b = denoise_bilateral(u8.astype(np.float64) / 255, 0.03)
    c = denoise_bilateral(u16, 0.03)
    np.testing.assert_array_equal(u8, before)
    np.testing.assert_allclose(a, b, atol=1e-6)
    np.testing.assert_allclose(a, c, atol=1e-6)
    f = noisy.copy()
    denoise_bilateral(f, 0.03)
    np.testing.assert_array_equal(f, noisy)


def test_nlf_kinds_accepted(rng):
    clean = pieces(40, 40)
    nlf = nlf_sqrt()
    noisy = add_noise(clean, nlf, rng)
    ref = denoise_bilateral(noisy, nlf)
    one = NLF(nlf.intensity, nlf.sigma[:1], nlf.valid[:1], channels=("Y",))
    np.testing.assert_allclose(denoise_bilateral(noisy, one), ref, atol=1e-7)
    z = np.zeros_like(nlf.sigma)
    stack = StackNLF(nlf.intensity, nlf.sigma, z, z, np.full(z.shape, 1000), nlf.valid,
                     channels=nlf.channels)
    np.testing.assert_allclose(denoise_bilateral(noisy, stack), ref, atol=1e-7)
    post = PosteriorNLF(nlf.intensity, nlf.sigma, nlf.sigma * 0.9, nlf.sigma * 1.1, 0.9, nlf,
                        channels=nlf.channels)
    np.testing.assert_allclose(denoise_bilateral(noisy, post), ref, atol=1e-7)


def test_estimates_nlf_when_none_and_is_deterministic(rng):
    clean = np.tile(np.linspace(0.1, 0.9, 128), (128, 1))
    clean = np.repeat(clean[:, :, None], 3, axis=2)
    noisy = np.clip(clean + rng.normal(0, 0.04, clean.shape), 0, 1)
    a = denoise_bilateral(noisy, rng=3)
    b = denoise_bilateral(noisy, rng=3)
    np.testing.assert_array_equal(a, b)
    assert rmse(a, clean) < 0.5 * rmse(noisy, clean)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"window": 4}, "window must be an odd integer"),
        ({"window": 1}, "window must be an odd integer"),
        ({"method": "fast"}, r"method must be one of .*'anchored'.*'exact'.*got 'fast'"),
        ({"spatial_sigma": 0}, "spatial_sigma must be > 0"),
        ({"range_scale": -1}, "range_scale must be finite and >= 0"),
    ],
)
def test_denoise_bad_parameters(kwargs, match):
    with pytest.raises(InvalidInputError, match=match):
        denoise_bilateral(np.full((16, 16), 0.5), 0.01, **kwargs)


def test_denoise_bad_inputs():
    img = np.full((16, 16, 3), 0.5)
    bad = img.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(InvalidInputError, match="NaN or Inf"):
        denoise_bilateral(bad, 0.01)
    with pytest.raises(InvalidInputError, match=r"nlf must be an NLF.*got str"):
        denoise_bilateral(img, "0.01")
    with pytest.raises(InvalidInputError, match="nlf must be finite and >= 0"):
        denoise_bilateral(img, -0.01)
    with pytest.raises(InvalidInputError, match=r"nlf has 3 channel\(s\).*image has 1"):
        denoise_bilateral(img[:, :, 0], nlf_sqrt())
    with pytest.raises(InvalidInputError, match="too small"):
        denoise_bilateral(np.full((2, 2), 0.5), 0.01)
    with pytest.raises(InvalidInputError, match="must have shape"):
        denoise_bilateral(np.zeros((8, 8, 2)), 0.01)


def test_residual_range_noise_denoises_better(shared_data):
    # On a natural (textured) image the range σ from the noise left after eq. 14
    # keeps texture that 1.95·σn of the input would blur: lower error.
    import cv2

    from camnoise.model.simulate import simulate_noise, true_nlf

    fn = sorted((shared_data / "images" / "BSDS500_images" / "train").glob("*.jpg"))[0]
    clean = cv2.imread(str(fn), cv2.IMREAD_COLOR)[:160, :160, ::-1] / 255.0
    noisy = simulate_noise(clean, crf=59, sigma_s=0.05, sigma_c=0.01, rng=3)
    nlf = true_nlf(59, 0.05, 0.01)
    e_in = rmse(denoise_bilateral(noisy, nlf, method="exact", range_noise="input"), clean)
    e_res = rmse(denoise_bilateral(noisy, nlf, range_noise="residual"), clean)
    e_res_x = rmse(denoise_bilateral(noisy, nlf, method="exact", range_noise="residual"), clean)
    assert e_res < 0.95 * e_in
    assert abs(e_res - e_res_x) < 0.02 * e_res
    # Without step (1) there is no residual: same as the input σn.
    a = denoise_bilateral(noisy, nlf, method="exact", wiener=False, range_noise="input")
    b = denoise_bilateral(noisy, nlf, method="exact", wiener=False, range_noise="residual")
    np.testing.assert_array_equal(a, b)


def test_residual_range_noise_bad_parameters():
    img = np.full((16, 16), 0.5)
    with pytest.raises(InvalidInputError,
                       match=r"range_noise must be one of .*'residual'.*'input'.*got 'output'"):
        denoise_bilateral(img, 0.01, range_noise="output")
    with pytest.raises(InvalidInputError,
                       match="needs method='anchored' or 'exact'"):
        denoise_bilateral(img, 0.01, range_noise="residual", method="vst")
    # The defaults: the residual mode with the anchored filter; vst for the input mode.
    ramp = np.clip(np.linspace(0.1, 0.9, 24)[None, :] + np.zeros((24, 1))
                   + np.random.default_rng(2).normal(0, 0.02, (24, 24)), 0, 1)
    np.testing.assert_array_equal(
        denoise_bilateral(ramp, 0.02),
        denoise_bilateral(ramp, 0.02, range_noise="residual", method="anchored"))
    np.testing.assert_array_equal(
        denoise_bilateral(ramp, 0.02, range_noise="input"),
        denoise_bilateral(ramp, 0.02, range_noise="input", method="vst"))


def test_threaded_bands_and_strips_equal_serial(rng, monkeypatch):
    # Large images filter two bands at a time and run eq. 14's gain in two
    # strips at a time; the output is the same as the serial path.
    nlf = nlf_sqrt()
    noisy = add_noise(pieces(200, 230), nlf, rng)
    serial = denoise_bilateral(noisy, nlf)
    pools: list[int] = []

    class CountingPool(concurrent.futures.ThreadPoolExecutor):
        def __init__(self, *args, **kwargs):
            pools.append(1)
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(concurrent.futures, "ThreadPoolExecutor", CountingPool)
    np.testing.assert_array_equal(denoise_bilateral(noisy, nlf), serial)
    assert pools == []  # below the size threshold nothing runs in threads
    monkeypatch.setattr(common, "THREAD_MIN_PIXELS", 0)
    threaded = denoise_bilateral(noisy, nlf)
    assert len(pools) == 1  # eq. 14's strips (the bands run one at a time: memory)
    np.testing.assert_array_equal(threaded, serial)


def test_float32_planes_are_check_image_in_float32():
    from camnoise._validate import check_image
    from camnoise.apply.common import float32_planes

    g = np.random.default_rng(2203)
    for img in (g.random((9, 7, 3)), (g.random((9, 7)) * 255).astype(np.uint8),
                (g.random((9, 7, 1)) * 65535).astype(np.uint16), g.random((9, 7, 3), np.float32)):
        want = np.moveaxis(check_image(img), -1, 0).astype(np.float32)
        np.testing.assert_array_equal(float32_planes(img), want)
    bad = g.random((9, 7, 3))
    bad[2, 3, 1] = np.nan
    with pytest.raises(InvalidInputError, match="NaN"):
        float32_planes(bad)
    with pytest.raises(InvalidInputError, match=r"expected \[0, 1\]"):
        float32_planes(np.full((9, 7), 1.5))
    with pytest.raises(InvalidInputError, match="too small"):
        float32_planes(np.zeros((2, 7)), min_size=3)
    with pytest.raises(InvalidInputError, match="shape"):
        float32_planes(np.zeros((9, 7, 2)))
