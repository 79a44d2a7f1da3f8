"""Fine-scale samples and the 8-bit rounding: analytic gains and low-noise scenes."""

import dataclasses

import numpy as np
import pytest

from camnoise import estimate_nlf
from camnoise.errors import InvalidInputError
from camnoise.single.finescale import (
    FINE_KERNEL,
    convolve_full,
    fine_gain,
    fine_moments,
    fine_sums,
    quantization_variance,
)
from camnoise.single.options import EstimateOptions


def gradient(rows=256, cols=384):
    r = np.arange(rows)[:, None]
    c = np.arange(cols)[None, :]
    return np.stack([0.2 + 0.6 * (0.5 + 0.5 * np.sin(0.004 * c + 0.003 * r + k))
                     for k in (0.0, 0.7, 1.4)], axis=-1)


def textured(rows=256, cols=384, seed=3, amplitude=0.004):
    """The gradient plus ripples of 6–12 px period shared by R, G and B (luminance texture)."""
    g = np.random.default_rng(seed)
    r = np.arange(rows)[:, None]
    c = np.arange(cols)[None, :]
    tex = np.zeros((rows, cols))
    for _ in range(6):
        fr, fc = g.uniform(-1, 1, 2) * 2 * np.pi / g.uniform(6, 12)
        tex += np.sin(fr * r + fc * c + g.uniform(0, 2 * np.pi))
    tex *= amplitude / tex.std()
    return gradient(rows, cols) + tex[:, :, None]


def to_uint8(img, sigma, seed):
    noisy = np.clip(img + sigma * np.random.default_rng(seed).standard_normal(img.shape), 0, 1)
    return np.rint(noisy * 255).astype(np.uint8)


def test_gain_of_white_noise_is_one_at_every_spacing():
    rho = np.zeros((7, 7))
    rho[3, 3] = 1.0
    for scale in (1, 2):
        G, area2 = fine_gain(rho, scale)
        assert G == pytest.approx(1.0)
        # the output's correlation is the kernel's autocorrelation: (70/36)² for white
        assert area2 == pytest.approx((70 / 36) ** 2)


def test_gain_of_correlated_noise_matches_the_energy_it_passes():
    # noise averaged over horizontal pixel pairs: ρ(0, ±1) = 1/2
    rho = np.zeros((7, 7))
    rho[3, 3] = 1.0
    rho[3, 2] = rho[3, 4] = 0.5
    G, _ = fine_gain(rho, 1)
    assert G == pytest.approx(1 / 3)  # 1 + 2 · (−2/3) · 1/2
    w = np.random.default_rng(0).standard_normal((1, 400, 401, 1))
    x = (w[:, :, 1:] + w[:, :, :-1]) / np.sqrt(2)
    J = fine_moments(x, 1)
    y2, cnt = fine_sums(J, 384, 0)[:2]
    assert float(y2.sum() / cnt.sum()) == pytest.approx(G, rel=0.03)


def test_fine_operator_annihilates_quadratics():
    r, c = np.mgrid[0:64, 0:64].astype(float)
    q = (0.1 + 0.01 * r + 0.02 * c + 1e-4 * r * r - 2e-4 * r * c + 3e-4 * c * c)
    J = fine_moments(q[None, :, :, None], 1)
    y2, cnt = fine_sums(J, 32, 0)[:2]
    # nothing left but float32 rounding (rms < 1e-6, 0.0003 DN at 8 bits)
    assert np.all(y2 / cnt < 1e-12)
    lin = fine_moments(q[None, :, :, None] + 1e-3 * np.sin(r + c)[None, :, :, None], 1)
    # a ripple is seen: (2 cos 1 − 2)² / 6 · 1e-3 · sin → mean square 0.99e-8
    assert np.allclose(fine_sums(lin, 32, 0)[0] / cnt, 0.99e-8, rtol=0.05)
    assert np.sum(FINE_KERNEL**2) == pytest.approx(1.0)


def test_quantization_variance_detects_the_8bit_grid():
    img = to_uint8(gradient(64, 64), 0.01, 0) / 255.0
    assert quantization_variance(img) == pytest.approx(1 / (12 * 255**2))
    assert quantization_variance(img + 1e-4) == 0.0
    sixteen = np.rint(np.clip(gradient(64, 64) + 1e-3, 0, 1) * 65535) / 65535
    assert quantization_variance(sixteen) == 0.0  # 16-bit Δ²/12 is negligible


def test_estimate_sees_low_noise_through_shared_texture():
    # white noise of 1 DN under luminance texture of the same size: block residuals
    # read the sum (1.37× the noise before fine samples), the fine operator the noise
    sigma = 0.004
    est = estimate_nlf(to_uint8(textured(), sigma, 1))
    ratio = float(np.median(est.sigma[est.valid])) / sigma
    assert abs(ratio - 1.0) < 0.08, ratio
    off = estimate_nlf(to_uint8(textured(), sigma, 1),
                       options=EstimateOptions(fine_scale_samples=False))
    assert float(np.median(off.sigma[off.valid])) / sigma > ratio + 0.15


def test_8bit_rounding_removed_on_request():
    sigma = 0.003  # 0.77 DN: the rounding's Δ/√12 = 0.29 DN adds 7 % in quadrature
    img = to_uint8(gradient(), sigma, 2)
    default = estimate_nlf(img)  # the noise of the delivered file, rounding included
    camera = estimate_nlf(img, options=EstimateOptions(remove_quantization=True))
    with_rounding = float(np.median(default.sigma[default.valid]))
    without = float(np.median(camera.sigma[camera.valid]))
    assert without / sigma == pytest.approx(1.0, abs=0.03)
    expected = np.sqrt(1 + 1 / (12 * 255**2 * sigma**2))
    assert with_rounding / without == pytest.approx(expected, abs=0.03)


def test_fine_options_validated_and_round_trip():
    o = EstimateOptions(fine_scale_samples=False, remove_quantization=False)
    assert EstimateOptions.from_dict(o.to_dict()) == o
    with pytest.raises(InvalidInputError, match="fine_scale_samples"):
        EstimateOptions(fine_scale_samples="yes")
    with pytest.raises(InvalidInputError, match="remove_quantization"):
        dataclasses.replace(o, remove_quantization=1)


@pytest.mark.parametrize(("sa", "sb"), [((5, 5), (7, 7)), ((3, 9), (9, 9)), ((1, 1), (3, 2))])
def test_convolve_full_is_scipys_full_convolution(sa, sb):
    from scipy.signal import convolve2d

    rng = np.random.default_rng(2)
    a, b = rng.standard_normal(sa), rng.standard_normal(sb)
    np.testing.assert_allclose(convolve_full(a, b), convolve2d(a, b, mode="full"), atol=1e-13)
