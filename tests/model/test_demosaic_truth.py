import numpy as np
import pytest
from lab.montecarlo import measure_demosaic_mc

from camnoise.errors import InvalidInputError
from camnoise.model import demosaic_truth as dt
from camnoise.model.crf import CRF, get_crf
from camnoise.model.simulate import DEMOSAIC_FACTORS, tau_white, true_nlf
from camnoise.nlf import bin_centers

I = bin_centers()


def test_linear_crf_is_exactly_the_factor_even_where_clipped():
    # f = identity: Var(mean of k iid samples) = Var(one sample) / k, clipped or
    # not, so the pooled variance is exactly 9/16 (R, B) and 5/8 (G) of the white
    # one in every bin; the near-clip bins go through the FFT grid path.
    c = CRF.linear()
    for ss, sc in [(0.16, 0.06), (0.02, 0.001)]:
        tau = dt.tau_demosaic(c, ss, sc)
        white = tau_white(c, ss, sc)
        assert np.allclose(tau, np.array(DEMOSAIC_FACTORS)[:, None] * white, rtol=2e-5)


def test_small_noise_limit_is_the_factor():
    c = get_crf(59)
    tau = dt.tau_demosaic(c, 0.001, 0.0002)
    white = tau_white(c, 0.001, 0.0002)
    mid = slice(4, 252)
    dev = np.abs(tau[:, mid] / white[mid] / np.array(DEMOSAIC_FACTORS)[:, None] - 1)
    # The response is piecewise linear on 1024 samples: where the noise straddles
    # a kink, one sample and a mean of four see different slopes (0.26 % at most here).
    assert np.median(dev) < 2e-4
    assert dev.max() < 5e-3


@pytest.mark.parametrize("row", [0, 59, 160])
def test_grid_converged(row):
    # The default grid against a 4x finer one (both Richardson-extrapolated).
    c = get_crf(row)
    L = np.concatenate([np.linspace(0, 0.05, 40), np.linspace(0.95, 1, 20)])
    s = np.geomspace(1e-4, 0.15, 60)
    for k in (2, 4):
        m1, v1 = dt.mean_sample_moments(c, L, s, k)
        m2, v2 = dt.mean_sample_moments(c, L, s, k, n_cells=4 * dt.N_CELLS - 3)
        assert np.max(np.abs(np.sqrt(v1 / v2) - 1)) < 1.5e-3
        assert np.max(np.abs(m1 - m2)) < 1e-5


def test_grid_matches_quadrature_without_clipping():
    # Far from the clip points the mean of k samples is normal with std s / sqrt(k):
    # the grid path (forced by calling it directly) agrees with the 1-D quadrature.
    c = get_crf(59)
    L = np.array([0.2, 0.5, 0.8])
    s = np.array([0.01, 0.03, 0.02])
    for k in (2, 4):
        mq, vq = dt.clipped_moments(c, L, s / np.sqrt(k), n_nodes=1024)
        m1, v1 = dt._grid_moments(c, L, s, k, 129)
        m2, v2 = dt._grid_moments(c, L, s, k, 257)
        v = v2 + (v2 - v1) / 3
        assert np.allclose(np.sqrt(v / vq), 1, atol=2e-5)
        assert np.allclose(m2 + (m2 - m1) / 3, mq, atol=1e-6)


def test_monte_carlo_of_the_simulator():
    # crf row 59 at sigma_s 0.10, sigma_c 0.04, in bins where the constant factors
    # are 2.5-4 % off.  512^2 = 262,144 samples per bin and channel: the batch-means
    # standard error is 0.2-0.4 % there, so 1.5 % is > 3.5 standard errors.
    c = get_crf(59)
    Ib = I[[12, 69, 74, 140]]
    _exact_mean, var, between = dt.demosaic_moments(c, 0.10, 0.04, intensity=Ib)
    within, total, se = measure_demosaic_mc(c, 0.10, 0.04, Ib, n_side=512, rng=6187)
    assert np.all(se < 0.006)
    assert np.max(np.abs(within / np.sqrt(var) - 1)) < 0.015
    assert np.max(np.abs(total / np.sqrt(var + between) - 1)) < 0.015
    factor = np.array(DEMOSAIC_FACTORS)[:, None] * tau_white(c, 0.10, 0.04, intensity=Ib)
    off = np.abs(within / factor - 1)
    assert off[:, 1:3].min() > 0.02  # the constant factor is rejected where it is off


def test_true_nlf_uses_the_exact_curves():
    c = get_crf(59)
    nlf = true_nlf(c, 0.1, 0.04)
    assert np.allclose(nlf.sigma, dt.tau_demosaic(c, 0.1, 0.04))
    assert nlf.params["demosaic_model"].startswith("bilinear")
    assert nlf.valid.all()


def test_vectorized_over_cameras_and_channels():
    c = get_crf("gamma2.2")
    ss = np.array([[0.0, 0.05], [0.1, 0.16]])
    sc = np.array([0.01, 0.06])
    _m, v, b = dt.demosaic_moments(c, ss, sc, channels="RGB")
    assert v.shape == (3, 2, 2, 256)
    assert np.all(np.isfinite(v))
    assert np.all(v > 0)
    assert np.all(b >= 0)
    one = dt.demosaic_moments(c, 0.1, 0.01, channels="GR")
    assert np.allclose(one[1][1], v[0, 1, 0])
    assert np.allclose(one[1][0], v[1, 1, 0])
    assert np.array_equal(v[0], v[2])
    assert dt.tau_demosaic(c, 0.0, 0.0).max() < 1e-12  # no noise, no NLF


def test_bad_arguments():
    c = get_crf(59)
    with pytest.raises(InvalidInputError, match="k must be"):
        dt.mean_sample_moments(c, 0.5, 0.1, 0)
    with pytest.raises(InvalidInputError, match="n_cells"):
        dt.mean_sample_moments(c, 0.5, 0.1, 2, n_cells=3)
    with pytest.raises(InvalidInputError, match="channels"):
        dt.tau_demosaic(c, 0.1, 0.01, channels="RX")


def test_module_all():
    for name in dt.__all__:
        assert hasattr(dt, name)
