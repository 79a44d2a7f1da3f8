"""Tests for camnoise.apply.filters: noise-adaptive bilateral filtering and Canny (paper §6)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from camnoise.apply import filters as A
from camnoise.apply.filters import (
    canny_thresholds,
    denoise_bilateral,
    denoise_bilateral_fixed,
    detect_edges,
    detect_edges_median,
)
from camnoise.errors import InvalidInputError
from camnoise.nlf import N_BINS, NLF, PosteriorNLF, StackNLF, bin_centers


# --------------------------------------------------------------------------- fixtures
def _pieces(M: int = 96, N: int = 96) -> np.ndarray:
    """Piecewise-constant colour image with a ramp: known clean truth."""
    yy, xx = np.mgrid[:M, :N]
    r = 0.2 + 0.5 * (xx > N // 2)
    g = 0.3 + 0.4 * ((yy > M // 3) & (xx < 3 * N // 4))
    b = 0.15 + 0.6 * xx / N
    return np.stack([r, g, b], -1)


def _nlf_sqrt(a: float = 0.002, c: float = 0.0001, n_channels: int = 3) -> NLF:
    """Signal-dependent NLF σ(I) = sqrt(a·I + c) (shot + read noise, linear camera)."""
    I = bin_centers()
    s = np.sqrt(a * I + c)
    return NLF(I, np.tile(s, (n_channels, 1)), np.ones((n_channels, N_BINS), bool),
               channels=("R", "G", "B")[:n_channels] if n_channels == 3 else ("Y",),
               method="true")


def _add_noise(clean: np.ndarray, nlf: NLF, rng: np.random.Generator) -> np.ndarray:
    out = np.empty_like(clean)
    for c in range(clean.shape[2]):
        s = nlf(clean[:, :, c], c)
        out[:, :, c] = clean[:, :, c] + s * rng.standard_normal(clean.shape[:2])
    return np.clip(out, 0, 1)


def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)))


# --------------------------------------------------------------------------- denoise
@pytest.mark.parametrize("sigma", [0.02, 0.06])
def test_denoise_constant_noise_gray(rng, sigma):
    clean = _pieces()[:, :, 1]
    noisy = np.clip(clean + rng.normal(0, sigma, clean.shape), 0, 1)
    out = denoise_bilateral(noisy, sigma)
    assert out.shape == clean.shape
    assert out.dtype == np.float64
    assert _rmse(out, clean) < 0.3 * _rmse(noisy, clean)


def test_denoise_signal_dependent_beats_fixed_settings(rng):
    clean = _pieces()
    nlf = _nlf_sqrt(0.006, 1e-5)  # σ from 0.004 (dark) to 0.077 (bright)
    noisy = _add_noise(clean, nlf, rng)
    # The best of several fixed range σ (spanning the NLF's range) loses to the adaptive filter.
    fixed = min(_rmse(denoise_bilateral_fixed(noisy, range_sigma=r), clean)
                for r in (0.02, 0.04, 0.08, 0.12, 0.2))
    adaptive_in = _rmse(denoise_bilateral(noisy, nlf, range_noise="input"), clean)
    assert adaptive_in < 0.8 * fixed
    assert adaptive_in < 0.25 * _rmse(noisy, clean)
    # The default (range σ from the noise left after eq. 14) smooths less on purpose:
    # this image has no texture to keep, so its margin is smaller (measured 0.91).
    adaptive = _rmse(denoise_bilateral(noisy, nlf), clean)
    assert adaptive < 0.95 * fixed
    assert adaptive < 0.25 * _rmse(noisy, clean)


def test_binned_matches_exact_filter(rng):
    clean = _pieces(48, 48)
    nlf = _nlf_sqrt(0.004, 0.0001)
    noisy = _add_noise(clean, nlf, rng)
    fast = denoise_bilateral(noisy, nlf, method="binned", range_noise="input")
    exact = denoise_bilateral(noisy, nlf, method="exact", range_noise="input")
    sig = nlf.mean_sigma()
    assert np.abs(fast - exact).max() < 0.1 * sig
    assert np.abs(fast - exact).mean() < 0.005 * sig
    # The one-pass approximation is looser but denoises as well.
    vst = denoise_bilateral(noisy, nlf, method="vst", range_noise="input")
    assert np.abs(vst - exact).mean() < 0.1 * sig
    assert _rmse(vst, clean) < 1.15 * _rmse(exact, clean)


def test_exact_bilateral_analytic_constant_kernel():
    # With a huge range σ the bilateral filter is the truncated spatial Gaussian.
    rng = np.random.default_rng(5)
    band = rng.random((20, 20)).astype(np.float32) * 0.01 + 0.5
    table = np.full(A._LUT_SIZE, 10.0)
    out = A._bilateral_exact(band, table, 1.0, 1.95)
    r = A._radius(1.0)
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


def test_wiener_flat_and_edge(rng):
    # Flat noise collapses toward the mean; a strong step edge is kept sharp.
    # (Within about two windows of the edge the gain stays high by design.)
    M = N = 96
    clean = np.full((M, N, 3), 0.3)
    clean[:, N // 2:] = 0.8
    sigma = 0.03
    noisy = clean + rng.normal(0, sigma, clean.shape)
    s = A._wiener(noisy, A._as_nlf(sigma, 3, noisy, None), 9).astype(np.float64)
    flat = s[8:-8, 6:N // 2 - 24] - clean[8:-8, 6:N // 2 - 24]
    assert flat.std() < 0.35 * sigma
    edge_cols = slice(N // 2 - 1, N // 2 + 1)
    # Across the edge the contrast survives (window means would halve it).
    contrast = s[:, N // 2 + 1].mean() - s[:, N // 2 - 2].mean()
    assert contrast > 0.4
    assert np.abs(s[:, edge_cols] - clean[:, edge_cols]).mean() < 2 * sigma


def test_wiener_uses_colour_covariance(rng):
    # Texture along the grey axis (R = G = B) is signal; noise orthogonal to it is not.
    M = N = 64
    yy, xx = np.mgrid[:M, :N]
    t = 0.15 * np.sin(xx / 1.5) * np.cos(yy / 2.0)
    clean = np.repeat((0.5 + t)[:, :, None], 3, axis=2)
    sigma = 0.03
    noisy = clean + rng.normal(0, sigma, clean.shape)
    s = A._wiener(noisy, A._as_nlf(sigma, 3, noisy, None), 9).astype(np.float64)
    err = (s - clean)[8:-8, 8:-8]
    grey = np.ones(3) / math.sqrt(3)
    along = err @ grey
    ortho = err - along[..., None] * grey
    # Orthogonal (chroma) noise: 2 of 3 dimensions, shrunk strongly.
    assert np.sqrt((ortho**2).sum(-1).mean() / 2) < 0.4 * sigma
    # The texture itself is kept: correlation with the truth stays high.
    est_t = s.mean(-1)[8:-8, 8:-8] - 0.5
    assert np.corrcoef(est_t.ravel(), t[8:-8, 8:-8].ravel())[0, 1] > 0.95


def test_zero_noise_is_identity(rng):
    img = np.round(_pieces() * 255) / 255
    out = denoise_bilateral(img, 0.0)
    # The range σ floor (1.95e-3) is half an 8-bit step: neighbours one step
    # away weigh exp(-2), so a 1-DN ramp moves by well under a quarter DN and
    # every step edge stays where it is.
    assert np.abs(out - img).max() < 0.25 / 255
    assert np.abs(out - img)[:, :, :2].max() < 1e-5


def test_dtypes_and_input_unchanged(rng):
    clean = _pieces(40, 40)
    noisy = _add_noise(clean, _nlf_sqrt(), rng)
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
    clean = _pieces(40, 40)
    nlf = _nlf_sqrt()
    noisy = _add_noise(clean, nlf, rng)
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
    pytest.importorskip("camnoise.single.estimate")
    clean = np.tile(np.linspace(0.1, 0.9, 128), (128, 1))
    clean = np.repeat(clean[:, :, None], 3, axis=2)
    noisy = np.clip(clean + rng.normal(0, 0.04, clean.shape), 0, 1)
    a = denoise_bilateral(noisy, rng=3)
    b = denoise_bilateral(noisy, rng=3)
    np.testing.assert_array_equal(a, b)
    assert _rmse(a, clean) < 0.5 * _rmse(noisy, clean)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"window": 4}, "window must be an odd integer"),
        ({"window": 1}, "window must be an odd integer"),
        ({"method": "fast"}, "unknown method 'fast'; choose one of"),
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
        denoise_bilateral(img[:, :, 0], _nlf_sqrt())
    with pytest.raises(InvalidInputError, match="too small"):
        denoise_bilateral(np.full((2, 2), 0.5), 0.01)
    with pytest.raises(InvalidInputError, match="must have shape"):
        denoise_bilateral(np.zeros((8, 8, 2)), 0.01)


def test_fixed_baseline():
    rng = np.random.default_rng(11)
    clean = _pieces(48, 48)
    noisy = np.clip(clean + rng.normal(0, 0.03, clean.shape), 0, 1)
    out = denoise_bilateral_fixed(noisy, range_sigma=0.06)
    assert out.shape == noisy.shape
    assert _rmse(out, clean) < 0.6 * _rmse(noisy, clean)
    with pytest.raises(InvalidInputError, match="range_sigma must be > 0"):
        denoise_bilateral_fixed(noisy, range_sigma=0)


# --------------------------------------------------------------------------- Canny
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
    w = np.array(A._LUMA)
    assert A._average_noise(img, A._as_nlf(s, 3, img, None)) == pytest.approx(
        s * math.sqrt((w**2).sum()), rel=1e-4)
    g = img[:, :, :1]
    assert A._average_noise(g, A._as_nlf(s, 1, g, None)) == pytest.approx(s, rel=1e-4)


def test_step_edge_located():
    img = np.zeros((32, 40))
    img[:, 20:] = 0.8
    for det in (detect_edges(img, 0.0), detect_edges_median(img)):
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
    img = np.clip(_pieces(64, 64) + rng.normal(0, 0.03, (64, 64, 3)), 0, 1)
    low = detect_edges(img, 0.01)
    high = detect_edges(img, 0.05)
    assert high.sum() < low.sum()
    assert not np.any(high & ~low)  # raised hysteresis thresholds only remove edges


def test_edges_constant_image_and_inputs():
    assert not detect_edges(np.full((16, 16, 3), 0.4), 0.01).any()
    assert not detect_edges_median(np.full((16, 16), 0.4)).any()
    u8 = np.zeros((24, 24, 3), np.uint8)
    u8[:, 12:] = 200
    before = u8.copy()
    e8 = detect_edges(u8, 0.0)
    np.testing.assert_array_equal(u8, before)
    np.testing.assert_array_equal(e8, detect_edges(u8 / 255.0, 0.0))
    with pytest.raises(InvalidInputError, match="blur_sigma must be > 0"):
        detect_edges(u8, 0.0, blur_sigma=0)
    with pytest.raises(InvalidInputError, match=r"spread must be in \(0, 1\)"):
        detect_edges_median(u8, spread=1.5)
    with pytest.raises(InvalidInputError, match="NaN or Inf"):
        detect_edges(np.full((8, 8), np.inf), 0.0)


# --------------------------------------------------------------------------- residual range σ
def test_wiener_residual_sigma_matches_measured_noise(rng):
    # Flat regions: eq. 14 pulls pixels to the window mean, so the noise left is
    # about σ/w; next to a strong edge the gain is ~1 and the noise left is ~σ.
    M = N = 128
    sigma = 0.03
    clean = np.full((M, N, 3), 0.4)
    clean[:, N // 2:] = 0.9
    z = np.ascontiguousarray(np.moveaxis(clean + rng.normal(0, sigma, clean.shape), -1, 0),
                             dtype=np.float32)
    res: list[np.ndarray] = []
    s = A._wiener_planes(z, A._as_nlf(sigma, 3, clean, None), 9, residual=res)
    assert len(res) == 3
    assert res[0].shape == (M, N)
    flat = (slice(10, -10), slice(8, N // 2 - 30))
    measured = float(np.std(s[1][flat] - clean[(*flat, 1)]))
    predicted = float(np.sqrt(np.mean(res[1][flat] ** 2)))
    assert 0.7 * measured < predicted < 1.4 * measured
    assert predicted < 0.3 * sigma
    # At the edge the gain stays high, so much more of the noise is left.
    edge = res[1][10:-10, N // 2 - 1:N // 2 + 1]
    assert np.median(edge) > 3 * predicted


def test_residual_range_noise_denoises_better(shared_data):
    # On a natural (textured) image the range σ from the noise left after eq. 14
    # keeps texture that 1.95·σn of the input would blur: lower error.
    import cv2

    from camnoise.model.simulate import simulate_noise, true_nlf

    fn = sorted((shared_data / "images" / "BSDS500_images" / "train").glob("*.jpg"))[0]
    clean = cv2.imread(str(fn), cv2.IMREAD_COLOR)[:160, :160, ::-1] / 255.0
    noisy = simulate_noise(clean, crf=59, sigma_s=0.05, sigma_c=0.01, rng=3)
    nlf = true_nlf(59, 0.05, 0.01)
    e_in = _rmse(denoise_bilateral(noisy, nlf, method="binned", range_noise="input"), clean)
    e_res = _rmse(denoise_bilateral(noisy, nlf, method="binned", range_noise="residual"), clean)
    e_res_x = _rmse(denoise_bilateral(noisy, nlf, method="exact", range_noise="residual"), clean)
    assert e_res < 0.95 * e_in
    assert abs(e_res - e_res_x) < 0.02 * e_res
    # Without step (1) there is no residual: same as the input σn.
    a = denoise_bilateral(noisy, nlf, method="binned", wiener=False)
    b = denoise_bilateral(noisy, nlf, method="binned", wiener=False, range_noise="residual")
    np.testing.assert_array_equal(a, b)


def test_residual_range_noise_bad_parameters():
    img = np.full((16, 16), 0.5)
    with pytest.raises(InvalidInputError, match="range_noise must be 'input' or 'residual'"):
        denoise_bilateral(img, 0.01, range_noise="output")
    with pytest.raises(InvalidInputError,
                       match="needs method='anchored', 'ladder', 'binned' or 'exact'"):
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
    with pytest.raises(InvalidInputError, match="order must be 1, 2 or 3"):
        A._bilateral_ladder(ramp.astype(np.float32), None, 3.0, 1.95,
                            sr=np.linspace(0.01, 0.1, 576, dtype=np.float32).reshape(24, 24),
                            order=4)


@pytest.mark.parametrize("order", [1, 2, 3])
def test_lagrange_weights_reproduce_polynomials(order):
    # The ladder's per-pixel weights are Lagrange interpolation in the level
    # index: they sum to 1 and reproduce every polynomial of degree <= order
    # exactly, at any position (ends of the ladder included).
    n = 6
    pos = np.linspace(0.0, n - 1, 157).astype(np.float32)
    W = np.stack([A._lagrange_weight(pos, k, n, order) for k in range(n)])
    for deg in range(order + 1):
        np.testing.assert_allclose((W * np.arange(n)[:, None] ** deg).sum(0), pos**deg,
                                   rtol=1e-4, atol=1e-4)
    # Only the order + 1 levels of each stencil are used, and exactly at a level
    # the weight is 1 there.
    assert ((W != 0).sum(0) <= order + 1).all()
    at = np.arange(n, dtype=np.float32)
    np.testing.assert_allclose(
        np.stack([A._lagrange_weight(at, k, n, order) for k in range(n)]), np.eye(n), atol=1e-6)


def test_ladder_matches_exact_filter(shared_data):
    # On a natural crop with the residual range σ map (which varies in space),
    # the default ladder (cubic through 4 levels) stays close to the exact
    # per-pixel filter; the linear ladder through the same levels does worse.
    import cv2

    from camnoise.model.simulate import simulate_noise, true_nlf

    fn = sorted((shared_data / "images" / "BSDS500_images" / "train").glob("*.jpg"))[1]
    clean = cv2.imread(str(fn), cv2.IMREAD_COLOR)[:96, :128, ::-1] / 255.0
    noisy = simulate_noise(clean, crf=59, sigma_s=0.10, sigma_c=0.02, rng=4)
    nlf = true_nlf(59, 0.10, 0.02)
    planes = np.ascontiguousarray(np.moveaxis(noisy, -1, 0), dtype=np.float32)
    rs: list[np.ndarray] = []
    s = np.clip(A._wiener_planes(planes, nlf, 9, residual=rs), 0, 1)
    sr = np.float32(1.95) * np.maximum(rs[1], np.float32(A._SIGMA_FLOOR))
    assert sr.max() / sr.min() > 3  # a real spread of range σ
    exact = A._bilateral_exact(s[1], None, 3.0, 1.95, sr=sr)
    cubic = A._bilateral_ladder(s[1], None, 3.0, 1.95, sr=sr, block=40)
    linear = A._bilateral_ladder(s[1], None, 3.0, 1.95, sr=sr, order=1, ratio=5.0)
    d3, d1 = np.abs(cubic - exact), np.abs(linear - exact)
    # Measured: mean 0.004 DN, max 0.17 DN (linear: mean 0.067 DN).
    assert d3.mean() < 0.02 / 255
    assert d3.max() < 1.0 / 255
    assert d3.mean() < 0.2 * d1.mean()
    # The public function gives the same as the private pieces.
    out = denoise_bilateral(noisy, nlf, method="ladder")
    np.testing.assert_allclose(out[:, :, 1], np.clip(cubic, 0, 1), atol=1e-6)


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
    s = np.clip(A._wiener_planes(planes, nlf, 9, residual=rs), 0, 1)
    sr = np.stack([np.float32(1.95) * np.maximum(r, np.float32(A._SIGMA_FLOOR)) for r in rs])
    return noisy, s, nlf, sr


@pytest.mark.parametrize("level", [(0.02, 0.005), (0.10, 0.02)])
def test_anchored_matches_exact_filter(shared_data, level):
    # The default per-pixel range kernel (2 bilateral passes + the σr → 0 and
    # σr → ∞ limits, cubic in σr/(σr + σc)) against the exact per-pixel
    # filter with the same residual range σ map, on a natural crop at a low
    # and a high noise level (σr spans 5-6× here; on 12 MP images it spans
    # 20-80×, where it is closer to exact than the 4-pass ladder).
    noisy, s, nlf, sr = _residual_case(shared_data, level, slice(0, 160), slice(0, 200))
    c = 1
    assert sr[c].max() / sr[c].min() > 3  # a real spread of range σ
    exact = A._bilateral_exact(s[c], None, 3.0, 1.95, sr=sr[c])
    anch = A._bilateral_anchored(s[c], None, 3.0, 1.95, sr=sr[c], block=48)
    d = np.abs(anch - exact) * 255
    # Measured (DN of 8 bits): mean 0.036 / 0.077, max 0.87 / 2.7.
    assert d.mean() < 0.1
    assert d.max() < 4.0
    # Without the two limits (the same two passes blended linearly in log σr,
    # held constant outside them) it is further from exact at the high level.
    lo, hi = (float(v) for v in np.percentile(sr[c], A._ANCHOR_QUANTILES))
    pos = np.clip(np.log(sr[c] / lo) / math.log(hi / lo), 0, 1)
    two = (1 - pos) * A._bilateral_anchored(s[c], None, 3.0, 1.95, sr=np.full_like(sr[c], lo)) \
        + pos * A._bilateral_anchored(s[c], None, 3.0, 1.95, sr=np.full_like(sr[c], hi))
    if level[0] > 0.05:
        assert d.max() < 0.7 * (np.abs(two - exact) * 255).max()
    # The public default is this filter on every band.
    out = denoise_bilateral(noisy, nlf)
    for b in range(3):
        np.testing.assert_allclose(
            out[:, :, b], np.clip(A._bilateral_anchored(s[b], None, 3.0, 1.95, sr=sr[b]), 0, 1),
            atol=1e-6)


def test_anchored_limits_and_constant_sigma(rng):
    # A constant range σ is one exact cv2.bilateralFilter pass; a narrow
    # spread (≤ 1.5×: two passes at its ends, linear in log σr) stays close to
    # the exact filter; and the filter is exact at its two levels.
    import cv2

    img = np.clip(_pieces(64, 64)[:, :, 1] + rng.normal(0, 0.03, (64, 64)), 0, 1)
    img = img.astype(np.float32)
    const = np.full(img.shape, 0.05, np.float32)
    np.testing.assert_allclose(
        A._bilateral_anchored(img, None, 3.0, 1.95, sr=const),
        cv2.bilateralFilter(img, 13, 0.05, 3.0, borderType=cv2.BORDER_REFLECT_101), atol=1e-6)
    narrow = np.float32(0.05) * (1 + 0.05 * rng.random(img.shape, dtype=np.float32))
    d = np.abs(A._bilateral_anchored(img, None, 3.0, 1.95, sr=narrow)
               - A._bilateral_exact(img, None, 3.0, 1.95, sr=narrow))
    assert d.max() < 0.05 / 255
    two = np.where(np.arange(64)[None, :] < 32, np.float32(0.02), np.float32(0.08))
    two = np.broadcast_to(two, img.shape).astype(np.float32)
    # Percentiles of a two-valued map: both levels are exactly 0.02 and 0.08.
    out = A._bilateral_anchored(img, None, 3.0, 1.95, sr=two, quantiles=(10.0, 90.0))
    for v, cols in ((0.02, slice(0, 32)), (0.08, slice(32, 64))):
        ref = cv2.bilateralFilter(img, 13, v, 3.0, borderType=cv2.BORDER_REFLECT_101)
        np.testing.assert_allclose(out[:, cols], ref[:, cols], atol=2e-6)


def test_whitened_gain_jacobi_matches_eigh(rng):
    # The vectorized Jacobi eigen-solver behind eq. 14 gives the same gain
    # matrix function as LAPACK eigh, on random, degenerate and near-degenerate
    # symmetric matrices (pure noise whitens to about the identity).
    X = rng.normal(size=(3000, 3, 3))
    M = X @ X.transpose(0, 2, 1) * rng.uniform(0.1, 3.0, (3000, 1, 1))
    M[:500] = np.eye(3) + 1e-9 * M[:500]
    M[500:1000] = 2.0 * np.eye(3)
    M[1000:1500] = np.diag([1.0, 1.0, 5.0]) + 1e-7 * M[1000:1500]
    M[1500:1600] = 0.0
    M = M.reshape(30, 100, 3, 3)
    G = A._whitened_gain(M)
    assert G.shape == M.shape
    np.testing.assert_allclose(G, A._whitened_gain_eigh(M), atol=1e-10)


def test_threaded_bands_and_strips_equal_serial(rng, monkeypatch):
    # Large images filter two bands at a time and run eq. 14's gain in two
    # strips at a time; the output is the same as the serial path.
    nlf = _nlf_sqrt()
    noisy = _add_noise(_pieces(200, 230), nlf, rng)
    serial = denoise_bilateral(noisy, nlf)
    monkeypatch.setattr(A, "_THREAD_MIN_PIXELS", 0)
    np.testing.assert_array_equal(denoise_bilateral(noisy, nlf), serial)
