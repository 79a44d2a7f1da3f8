import numpy as np
import pytest
from lab.montecarlo import measure_nlf_mc

from camnoise.errors import InvalidInputError
from camnoise.model import simulate
from camnoise.model.crf import CRF, get_crf
from camnoise.model.simulate import (
    DEMOSAIC_FACTORS,
    bayer_mosaic,
    demosaic_bilinear,
    simulate_noise,
    tau_white,
    true_nlf,
)
from camnoise.nlf import bin_centers

I = bin_centers()


def brute_tau(c, ss, sc):
    """Reference: dense trapezoid over z in [-9, 9] with 40,001 points."""
    z = np.linspace(-9, 9, 40001)
    w = np.exp(-(z**2) / 2)
    w /= w.sum()
    L = c.inverse(I)
    s = np.sqrt(L * ss**2 + sc**2)
    Y = c.forward(L[:, None] + s[:, None] * z)
    m = Y @ w
    return np.sqrt(((Y - m[:, None]) ** 2) @ w)


def test_linear_crf_analytic():
    # f = identity, no clipping away from the ends: tau = sqrt(I sigma_s^2 + sigma_c^2).
    nlf = true_nlf(CRF.linear(), 0.05, 0.01, demosaic=False, n_channels=1)
    mid = (I > 0.15) & (I < 0.7)  # >= 5 sigma from both clip points
    expect = np.sqrt(I * 0.05**2 + 0.01**2)
    assert np.allclose(nlf.sigma[0, mid], expect[mid], rtol=1e-6)
    # Clipping at 0 halves the variance at L=0 ... at least it lowers tau there.
    assert nlf.sigma[0, 0] < expect[0]


@pytest.mark.parametrize("row", [0, 59, 100, 159, 190])
@pytest.mark.parametrize(("ss", "sc"), [(0.0, 0.01), (0.07, 0.025), (0.16, 0.06)])
def test_quadrature_matches_brute_force(row, ss, sc):
    c = get_crf(row)
    t = tau_white(c, ss, sc)
    ref = brute_tau(c, ss, sc)
    assert np.max(np.abs(t / ref - 1)) < 5e-4


def test_true_nlf_fields():
    nlf = true_nlf(59, 0.07, 0.025)
    assert nlf.method == "true"
    assert nlf.channels == ("R", "G", "B")
    assert nlf.sigma.shape == (3, 256)
    assert nlf.valid.all()
    assert np.array_equal(nlf.sigma[0], nlf.sigma[2])
    # Exact demosaiced NLF: the constant factors hold only for small noise.
    white = true_nlf(59, 0.07, 0.025, demosaic=False)
    factor = np.array(DEMOSAIC_FACTORS)[:, None] * white.sigma
    assert 0.01 < np.abs(nlf.sigma / factor - 1).max() < 0.2
    small = true_nlf(59, 0.002, 0.0005)
    white_small = true_nlf(59, 0.002, 0.0005, demosaic=False)
    mid = slice(8, 248)
    ratio = small.sigma[:, mid] / white_small.sigma[:, mid]
    dev = np.abs(ratio / np.array(DEMOSAIC_FACTORS)[:, None] - 1)
    assert np.median(dev) < 5e-4  # kinks of the sampled response: 0.23 % at most
    assert dev.max() < 5e-3
    assert np.all(np.isfinite(nlf.sigma))
    assert np.all(nlf.sigma > 0)
    assert true_nlf("gamma2.2", 0.0, 0.0).sigma.max() < 1e-12  # no noise, no NLF


@pytest.mark.parametrize("crf", [59, "gamma2.2"])
def test_mc_matches_true_white(crf):
    # A camera not on the training grid (sigma_s = 0.07, sigma_c = 0.025).
    mc = measure_nlf_mc(crf, 0.07, 0.025, demosaic=False, rng=781, n_rows=200, step_width=14)
    tr = true_nlf(crf, 0.07, 0.025, demosaic=False)
    rel = mc.sigma / tr.sigma - 1
    # 2376 samples/bin: statistical RMS ~ 1/sqrt(2 * 2376) = 1.45 %.
    assert np.sqrt(np.mean(rel**2)) < 0.02
    assert abs(rel.mean()) < 0.003


def test_mc_matches_true_demosaic():
    mc = measure_nlf_mc(59, 0.07, 0.025, demosaic=True, rng=4412, n_rows=200, step_width=14)
    tr = true_nlf(59, 0.07, 0.025, demosaic=True)
    rel = mc.sigma / tr.sigma - 1
    # The demosaic factor is confirmed per channel to < 0.5 % on average ...
    assert np.all(np.abs(rel.mean(axis=1)) < 0.005)
    # ... and per bin within 5 % RMS: only 1/4 of the R (B) pixels are independent
    # samples, 594 per bin, so the statistical RMS alone is about 3 % (2 % for G).
    assert np.all(np.sqrt(np.mean(rel**2, axis=1)) < 0.05)


def test_demosaic_variance_factor_from_weights(rng):
    # White unit noise mosaic through the demosaicer: pooled variance per channel.
    m = 0.5 + 0.02 * rng.standard_normal((400, 400))
    d = demosaic_bilinear(m)[2:-2, 2:-2] - 0.5
    var = d.reshape(-1, 3).var(axis=0) / 0.02**2
    assert np.allclose(var, [0.5625, 0.625, 0.5625], rtol=0.03)
    assert np.allclose(np.sqrt([0.5625, 0.625, 0.5625]), DEMOSAIC_FACTORS)


def test_bayer_channel_order():
    img = np.empty((6, 8, 3))
    img[...] = [0.2, 0.5, 0.8]
    m = bayer_mosaic(img)
    assert m[0, 0] == 0.2
    assert m[0, 1] == 0.5
    assert m[1, 0] == 0.5
    assert m[1, 1] == 0.8
    out = demosaic_bilinear(m)
    assert np.allclose(out, img, atol=1e-4)  # R stays R (OpenCV's naming trap)


def test_same_seed_same_output():
    img = np.linspace(0.05, 0.95, 16 * 12 * 3).reshape(16, 12, 3)
    a = simulate_noise(img, crf=60, sigma_s=0.1, sigma_c=0.02, rng=5)
    b = simulate_noise(img, crf=60, sigma_s=0.1, sigma_c=0.02, rng=np.random.default_rng(5))
    c = simulate_noise(img, crf=60, sigma_s=0.1, sigma_c=0.02, rng=6)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


@pytest.mark.parametrize("demosaic", [True, False])
def test_shapes_dtypes_and_input_untouched(demosaic):
    img = np.linspace(0.05, 0.95, 16 * 12 * 3).reshape(16, 12, 3)
    keep = img.copy()
    out = simulate_noise(img, crf="gamma2.2", sigma_s=0.05, sigma_c=0.01, demosaic=demosaic,
                         rng=1)
    assert np.array_equal(img, keep)
    assert out.shape == img.shape
    assert out.dtype == np.float64
    assert out.min() >= 0
    assert out.max() <= 1
    assert np.allclose(out * 255, np.rint(out * 255))
    u8 = np.rint(img * 255).astype(np.uint8)
    out8 = simulate_noise(u8, crf="gamma2.2", sigma_s=0.05, sigma_c=0.01, demosaic=demosaic,
                          quantize=16, rng=1)
    assert out8.shape == img.shape
    assert np.allclose(out8 * 65535, np.rint(out8 * 65535))


def test_grey_image_white_noise():
    img = np.full((32, 32), 0.5)
    out = simulate_noise(img, crf=CRF.linear(), sigma_s=0.0, sigma_c=0.05, demosaic=False,
                         quantize=None, rng=3)
    assert out.shape == (32, 32)
    assert np.std(out - 0.5) == pytest.approx(0.05, rel=0.1)
    out3 = simulate_noise(img[:, :, None], crf=CRF.linear(), sigma_s=0.0, sigma_c=0.05,
                          demosaic=False, rng=3)
    assert out3.shape == (32, 32, 1)


def test_bad_arguments():
    img = np.full((8, 8, 3), 0.5)
    kw = {"crf": "gamma2.2", "sigma_s": 0.05, "sigma_c": 0.01}
    with pytest.raises(InvalidInputError, match="sigma_s"):
        simulate_noise(img, **{**kw, "sigma_s": -0.1})
    with pytest.raises(InvalidInputError, match="sigma_c"):
        simulate_noise(img, **{**kw, "sigma_c": float("nan")})
    with pytest.raises(InvalidInputError, match=r"expected \[0, 1\]"):
        simulate_noise(img + 1.0, **kw)
    with pytest.raises(InvalidInputError, match="shape"):
        simulate_noise(np.zeros((4, 4, 2)), **kw)
    with pytest.raises(InvalidInputError, match="NaN"):
        simulate_noise(np.full((4, 4, 3), np.nan), **kw)
    with pytest.raises(InvalidInputError, match="demosaic=False"):
        simulate_noise(np.full((8, 8), 0.5), **kw)
    with pytest.raises(InvalidInputError, match="quantize"):
        simulate_noise(img, **kw, quantize=12)
    with pytest.raises(InvalidInputError, match="crf"):
        simulate_noise(img, crf=2.2, sigma_s=0.05, sigma_c=0.01)
    with pytest.raises(InvalidInputError, match="rng"):
        simulate_noise(img, **kw, rng="seed")
    with pytest.raises(InvalidInputError, match="sigma_s"):
        true_nlf(59, -0.01, 0.02)
    with pytest.raises(InvalidInputError, match="n_channels"):
        true_nlf(59, 0.1, 0.02, n_channels=2)
    with pytest.raises(InvalidInputError, match="n_channels=3"):
        true_nlf(59, 0.1, 0.02, n_channels=1)


def test_paper_sanity_values():
    # crf(60), sigma_s = 0.10, sigma_c = 0.04; see tools/results/foundation-prior-simulator.md.
    white59 = true_nlf(59, 0.10, 0.04, demosaic=False).sigma[0]
    white60 = true_nlf(60, 0.10, 0.04, demosaic=False).sigma[0]
    assert white59.mean() == pytest.approx(0.1024, abs=2e-4)
    assert white60.max() == pytest.approx(0.1234, abs=2e-4)
    # With the bilinear factor, row 60's R/B maximum is within 1 % of the paper's 0.0932.
    assert 0.75 * white60.max() == pytest.approx(0.0932, rel=0.01)


def test_module_all():
    for name in simulate.__all__:
        assert hasattr(simulate, name)




@pytest.mark.parametrize(("demosaic", "quantize"), [(True, 8), (True, None), (False, 16)])
def test_stack_frames_equal_repeated_single_frames(demosaic, quantize):
    rng = np.random.default_rng(4417)
    img = rng.random((34, 46, 3)) if demosaic else rng.random((34, 46))
    g = np.random.default_rng(91)
    one = [simulate.simulate_noise(img, crf=59, sigma_s=0.1, sigma_c=0.04, demosaic=demosaic,
                                   quantize=quantize, rng=g) for _ in range(3)]
    kw = {"crf": 59, "sigma_s": 0.1, "sigma_c": 0.04, "n_frames": 3, "demosaic": demosaic,
          "quantize": quantize}
    stack = list(simulate.simulate_stack(img, rng=91, **kw))
    buf = np.empty(img.shape)
    into = [f.copy() for f in simulate.simulate_stack(img, rng=91, out=buf, **kw)]
    for a, b, c in zip(one, stack, into, strict=True):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)
    assert not np.array_equal(one[0], one[1])
    with pytest.raises(InvalidInputError, match="out must be a float64 array"):
        next(simulate.simulate_stack(img, rng=1, out=np.empty(img.shape, np.float32), **kw))
