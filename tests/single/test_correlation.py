"""The noise correlation: pure-noise statistics of patches, weak-texture re-measurement."""

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter
from scipy.signal import correlate2d

import camnoise
from camnoise.single import correlation, segment
from camnoise.single.correlation import Correlation, quadratic_stats, weak_texture_correlation
from camnoise.single.finescale import fine_gain
from camnoise.single.options import EstimateOptions
from camnoise.single.segment import extract

L = 3


def white_rho():
    rho = np.zeros((2 * L + 1, 2 * L + 1))
    rho[L, L] = 1.0
    return rho


BLUR = 0.7


def blur_rho():
    """Exact correlation of white noise blurred by scipy's Gaussian of σ = BLUR px."""
    impulse = np.zeros((41, 41))
    impulse[20, 20] = 1.0
    k = gaussian_filter(impulse, BLUR)
    a = correlate2d(k, k, mode="same")
    a = a[20 - L: 21 + L, 20 - L: 21 + L]
    return a / a[L, L]


def blurred(rng, shape):
    """Unit-variance noise of correlation :func:`blur_rho` over the two axes before the last."""
    m = 8  # margin: the filter's reflected border is cut off
    big = list(shape)
    big[-3] += 2 * m
    big[-2] += 2 * m
    n = gaussian_filter(rng.standard_normal(big), BLUR, axes=(-3, -2))
    n = n[..., m:-m, m:-m, :]
    return n / n.std()


def ripples(rows=256, cols=384, seed=3, amplitude=0.004):
    """A smooth colour gradient plus 6–12 px ripples shared by R, G and B."""
    g = np.random.default_rng(seed)
    r = np.arange(rows)[:, None]
    c = np.arange(cols)[None, :]
    base = np.stack([0.2 + 0.6 * (0.5 + 0.5 * np.sin(0.004 * c + 0.003 * r + k))
                     for k in (0.0, 0.7, 1.4)], axis=-1)
    tex = np.zeros((rows, cols))
    for _ in range(6):
        fr, fc = g.uniform(-1, 1, 2) * 2 * np.pi / g.uniform(6, 12)
        tex += np.sin(fr * r + fc * c + g.uniform(0, 2 * np.pi))
    return base + (amplitude / tex.std()) * tex[:, :, None]


@pytest.mark.parametrize("kind", ["white", "blur"])
def test_quadratic_stats_match_monte_carlo(rng, kind):
    rho = white_rho() if kind == "white" else blur_rho()
    kx, ky = correlation._grad_kernels(1)
    mean, var = quadratic_stats([kx, ky], rho)
    p = 32
    shape = (600, p + 1, p + 1, 1)
    x = (rng.standard_normal(shape) if kind == "white" else blurred(rng, shape))[..., 0]
    gx = x[:, :p, 1:] - x[:, :p, :p]
    gy = x[:, 1:, :p] - x[:, :p, :p]
    T = (gx**2 + gy**2).sum(axis=(1, 2))
    assert T.mean() == pytest.approx(mean * p * p, rel=0.02)
    # the infinite-patch variance: exact up to the patch border (a few % at 32 px)
    assert T.var() == pytest.approx(var * p * p, rel=0.15)


def test_fit_bias_matrix_predicts_the_residual_lag_products(rng):
    rho = blur_rho()
    K = correlation._fit_bias_matrix(correlation.WT_CORR_PATCH, L)
    pred = K @ rho.ravel()
    p = correlation.WT_CORR_PATCH
    x = blurred(rng, (20_000, p, p, 1))[..., 0].reshape(-1, p * p)
    t = np.arange(p) - (p - 1) / 2.0
    rr, cc = np.meshgrid(t, t, indexing="ij")
    D = correlation._design(rr, cc)
    res = (x - x @ np.linalg.pinv(D).T @ D.T).reshape(-1, p, p)
    meas = []
    for a, b in correlation._lags(L).tolist():
        x0 = res[:, max(0, a): p + min(0, a), max(0, b): p + min(0, b)]
        x1 = res[:, max(0, -a): p + min(0, -a), max(0, -b): p + min(0, -b)]
        meas.append(np.mean(x0 * x1))
    np.testing.assert_allclose(meas, pred, atol=0.01)
    # and the fit's bias is real: the residual lag-1 product is far below ρ(1)
    assert pred[L * (2 * L + 1) + L + 1] < rho[L, L + 1] - 0.2


def flat_correlation(noise):
    """The weak-texture correlation of ``noise`` (σ 0.01) on a flat grey field, every channel."""
    C = noise.shape[-1]
    x = 0.5 + 0.01 * noise
    rho, _ = correlation._weak_rho(x[None], np.zeros(C), np.ones(C), L, 32, list(range(C)))
    return rho


def test_weak_correlation_of_white_noise_on_a_flat_field(rng):
    rho = flat_correlation(rng.standard_normal((256, 384, 3)))
    for c in range(3):
        assert fine_gain(rho[c], 1)[0] == pytest.approx(1.0, abs=0.02)
        assert np.sum(rho[c, 1:-1, 1:-1]) == pytest.approx(1.0, abs=0.2)


def test_weak_correlation_of_correlated_grey_noise(rng):
    # the fit's bias is undone exactly; the cross-channel regression (none for one
    # channel) is what leaves correlated colour noise read a little whiter
    rho = flat_correlation(blurred(rng, (256, 384, 1)))[0]
    truth = blur_rho()
    # spacing 1: 0.08 against 0.072; spacing 2 reads 0.71-0.73 against 0.68 (the
    # window ends at lag 3 while this noise still correlates 0.1 there)
    assert fine_gain(rho, 1)[0] == pytest.approx(fine_gain(truth, 1)[0], abs=0.015)
    assert fine_gain(rho, 2)[0] == pytest.approx(fine_gain(truth, 2)[0], abs=0.06)


def test_the_reading_of_higher_gain_is_kept_where_the_block_reading_is_white_ish(rng):
    x = 0.5 + 0.01 * rng.standard_normal((1, 256, 384, 3))
    clip = (np.zeros(3), np.ones(3))
    low = np.tile(white_rho(), (3, 1, 1))
    low[:, L, L - 1] = low[:, L, L + 1] = 0.15  # a texture-lowered reading: G ≈ 0.8
    assert 0.4 < fine_gain(low[0], 1)[0] < 0.9
    block = Correlation(np.full(3, 1.3), np.full(3, 1.05), low, 7)
    got = weak_texture_correlation(x, *clip, block)
    assert got.n_blocks > 7
    for c in range(3):  # replaced by the weak-texture reading of the white noise
        assert fine_gain(got.rho[c], 1)[0] == pytest.approx(1.0, abs=0.02)
        assert got.area[c] == pytest.approx(1.0, abs=0.2)
    high = np.tile(white_rho(), (3, 1, 1))
    high[:, L, L - 1] = high[:, L, L + 1] = -0.05  # a reading above white: kept
    got = weak_texture_correlation(x, *clip, Correlation(np.ones(3), np.ones(3), high, 7))
    np.testing.assert_array_equal(got.rho, high)
    # correlated (demosaiced-like) readings are left alone, without re-measuring
    smooth = Correlation(np.full(3, 3.0), np.full(3, 2.0), np.tile(blur_rho(), (3, 1, 1)), 7)
    assert weak_texture_correlation(x, *clip, smooth) is smooth


def both_readings(x, monkeypatch):
    """The block correlation alone, and the one the estimator adopts, of the image ``x``."""
    adopted = extract(x, EstimateOptions()).correlation
    monkeypatch.setattr(segment, "weak_texture_correlation", lambda tiles, lo, hi, block: block)
    return extract(x, EstimateOptions()).correlation, adopted


def test_adopted_correlation_on_texture_is_never_less_white_than_either_reading(rng,
                                                                               monkeypatch):
    """Ripples as large as the noise pull the weak-texture reading alone below the block
    reading (texture is smoother than noise); the adopted rule keeps the whiter one."""
    img = ripples(amplitude=0.004)
    x = np.clip(img + 0.004 * rng.standard_normal(img.shape), 0, 1)
    block, adopted = both_readings(x, monkeypatch)
    weak = correlation._weak_rho(x[None], np.zeros(3), np.ones(3), L, 32, [0, 1, 2])[0]
    for c in range(3):
        g_b, g_a, g_w = (fine_gain(r[c], 1)[0] for r in (block.rho, adopted.rho, weak))
        assert g_w < g_b - 0.05  # the weak-texture reading is the one texture pulls down here
        assert g_a == pytest.approx(max(g_b, g_w))
        assert g_a > 0.9


def test_white_noise_on_a_photograph_reads_whiter_than_the_block_reading(shared_data,
                                                                       monkeypatch):
    """BSDS500 train photographs carry fine texture that the lowest-σ̂ blocks read as
    correlated noise (white noise at 2 DN read as G ≈ 0.8–0.9): the adopted reading
    is nearer the truth, G = 1, in every channel."""
    from camnoise.io import read_image

    files = sorted((shared_data / "images" / "BSDS500_images" / "train").glob("*.jpg"))
    if not files:
        pytest.skip("no BSDS500 train images in the shared data")
    img = read_image(files[0]).array[..., :3]
    x = np.rint(np.clip(img + 0.008 * np.random.default_rng(5).standard_normal(img.shape),
                        0, 1) * 255) / 255
    block, adopted = both_readings(x, monkeypatch)
    g_block = np.array([fine_gain(block.rho[c], 1)[0] for c in range(3)])
    g_adopted = np.array([fine_gain(adopted.rho[c], 1)[0] for c in range(3)])
    assert np.all(g_block < 0.97)  # the texture-lowered reading this guards against
    assert np.all(np.abs(g_adopted - 1) <= np.abs(g_block - 1))
    assert np.mean(np.abs(g_block - 1)) - np.mean(np.abs(g_adopted - 1)) > 0.02


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_white_noise_on_a_small_tiled_scene_reads_white(seed):
    # Every 32-px block of a 64x48 scene of 24-px tiles straddles a tile edge; the
    # correlation must come from blocks free of edges (truth: area 1), and the
    # processed-noise correction must leave the curve alone.  Before: area 10-11, the
    # curve raised by 13-29 %.
    from test_stress import scene

    rng = np.random.default_rng(seed)
    clean = scene(rng, 64, 48, 1, tile=24)
    img = np.clip(clean + rng.standard_normal(clean.shape) * (0.01 + 0.02 * clean), 0, 1)
    nlf = camnoise.estimate_nlf(img, rng=0)
    assert np.mean(nlf.diagnostics["correlation_area"]) < 3.0
    assert nlf.diagnostics["processed_noise"]["weight"] == 0.0
