"""tools/lab/prior_build.py: training curves, held-out errors, weighted PCA, quiet components."""

import numpy as np
import pytest
from lab import prior_build
from lab.prior_build import build_prior

from camnoise.errors import InvalidInputError
from camnoise.model.crf import load_crfs
from camnoise.model.demosaic_truth import tau_demosaic
from camnoise.model.simulate import DEMOSAIC_FACTORS, tau_white


@pytest.fixture(scope="module")
def crfs():
    return load_crfs()


def test_reconstructs_heldout_crfs(crfs):
    # Train on rows < 100, test on saturated rows >= 100 (whole CRFs held out).
    rows = crfs.saturated_rows
    train, test = rows[rows < 100][::2], rows[rows >= 100][::6]
    small = build_prior(crfs, rows=train, sigma_s=[0, 0.04, 0.08, 0.12, 0.16],
                        sigma_c=[0.01, 0.03, 0.06], demosaic="factor", m_max=12, m=12,
                        n_folds=0)
    assert small.info["heldout"] is None
    errs = []
    for row in test:
        t = 0.75 * tau_white(crfs[row], 0.07, 0.025)
        r = small.reconstruct(t, m=12)
        errs.append(np.sqrt(np.mean((r - t) ** 2)) / t.mean())
    # Films outside the training rows still reconstruct to a few percent.
    assert np.median(errs) < 0.03
    assert np.mean(errs) < 0.06
    # Fewer components reconstruct worse.
    r3 = [np.sqrt(np.mean((small.reconstruct(t, m=3) - t) ** 2)) / t.mean()
          for t in [0.75 * tau_white(crfs[row], 0.07, 0.025) for row in test]]
    assert np.mean(r3) > np.mean(errs)


def test_build_prior_needs_folds_or_m(crfs):
    with pytest.raises(InvalidInputError, match="n_folds"):
        build_prior(crfs, rows=[0, 1], sigma_s=[0.1], sigma_c=[0.02], m_max=1, n_folds=0)
    with pytest.raises(InvalidInputError, match="noise-free"):
        build_prior(crfs, rows=[0, 1], sigma_s=[0, 0.1], sigma_c=[0, 0.02], m=1, n_folds=0)
    with pytest.raises(InvalidInputError, match="demosaic"):
        build_prior(crfs, rows=[0, 1], sigma_s=[0.1], sigma_c=[0.02], demosaic="vng", m=1,
                    n_folds=0)


def test_build_prior_exact_curves(crfs):
    rows = [0, 59, 100, 140]
    grid = {"sigma_s": [0.003, 0.04, 0.12], "sigma_c": [0.0005, 0.02]}
    tau, _ = prior_build.training_set_demosaiced(crfs, rows=rows, **grid)
    assert tau.shape == (4, 3, 2, 2, 256)
    # Noisy cameras: exact at RATIO_BINS, the interpolated ratio elsewhere, against
    # the exact curve at every bin.
    full = tau_demosaic(crfs[59], 0.12, 0.02, channels="RG", n_cells=65)
    assert np.max(np.abs(tau[1, 2, 1] / full - 1)) < 5e-3
    quiet = tau_demosaic(crfs[59], 0.003, 0.0005, channels="RG")
    assert np.allclose(tau[1, 0, 0], quiet, rtol=1e-3)
    p = build_prior(crfs, rows=rows, curves=tau, m=3, n_folds=2, **grid)
    assert p.info["demosaic"] == "exact"
    assert p.info["n_rows"] == 4 * 3 * 2 * 2
    subs = p.info["heldout"]["subsets"]
    # Curves per subset, over 4 CRFs x 2 channels: paper (0.04 | 0.12, 0.02), low noise
    # (0.003, 0.0005), the other three.
    assert {k: v["n_curves"] for k, v in subs.items()} == {"paper": 16, "low_noise": 8,
                                                          "other": 24}
    X = tau.reshape(-1, 256)
    assert np.allclose(p.tau_min, X.min(axis=0))
    with pytest.raises(InvalidInputError, match="curves must have shape"):
        build_prior(crfs, rows=rows, curves=tau[:3], m=3, n_folds=0, **grid)


def test_weighted_pca_serves_quiet_cameras(crfs):
    # Quiet and noisy cameras on 24 CRFs, whole CRFs held out: weighting each curve by
    # 1 / its mean σ lowers the quiet cameras' relative error at the same m.
    rows = crfs.saturated_rows[::8]
    grid = {"sigma_s": [0.003, 0.12], "sigma_c": [0.0005, 0.04]}
    low = {}
    for p in (0.0, 1.0):
        pr = build_prior(crfs, rows=rows, demosaic="factor", m=4, m_max=4, n_folds=3,
                         weight_power=p, **grid)
        low[p] = pr.info["heldout"]["subsets"]["low_noise"]["rel_rms"][-1]
        assert pr.info["pca_weight_power"] == p
        # The MAP's Gaussian prior needs the unweighted variance of each coefficient.
        X = _factor_rows(crfs, rows, grid)
        scores = (X - pr.mean) @ pr.components.T
        np.testing.assert_allclose(pr.eigenvalues, (scores**2).sum(0) / (len(X) - 1),
                                   rtol=1e-6)
    assert low[1.0] < 0.7 * low[0.0], low
    with pytest.raises(InvalidInputError, match="weight_power"):
        build_prior(crfs, rows=rows, demosaic="factor", m=1, n_folds=0,
                    weight_power=-1.0, **grid)


def test_quiet_components_append_and_leave_the_main_ones(crfs):
    rows = crfs.saturated_rows[::8]
    grid = {"sigma_s": [0.003, 0.12], "sigma_c": [0.0005, 0.04]}
    base = build_prior(crfs, rows=rows, demosaic="factor", m=4, m_max=4, n_folds=3, **grid)
    ext = build_prior(crfs, rows=rows, demosaic="factor", m=4, m_max=4, n_folds=3,
                      quiet_components=3, **grid)
    assert (ext.m_max, ext.m) == (7, 4)
    assert ext.info["quiet_components"] == 3
    np.testing.assert_array_equal(ext.components[:4], base.components)
    np.testing.assert_array_equal(ext.eigenvalues[:4], base.eigenvalues)
    W = ext.components
    np.testing.assert_allclose(W @ W.T, np.eye(7), atol=1e-10)
    low = ext.info["heldout"]["subsets"]["low_noise"]["rel_rms"]
    assert len(low) == 7
    assert low[6] < 0.5 * low[3], low  # held-out quiet cameras: 3 more components help
    X = _factor_rows(crfs, rows, grid)
    scores = (X - ext.mean) @ W[4:].T
    np.testing.assert_allclose(ext.eigenvalues[4:], (scores**2).sum(0) / (len(X) - 1),
                               rtol=1e-6)
    with pytest.raises(InvalidInputError, match="quiet_components"):
        build_prior(crfs, rows=rows, demosaic="factor", m=1, n_folds=0,
                    quiet_components=-1, **grid)


def _factor_rows(crfs, rows, grid):
    tau, _ = prior_build.training_set(crfs, rows=rows, **grid)
    flat = tau.reshape(-1, 256)
    fac = np.unique(np.round(np.asarray(DEMOSAIC_FACTORS), 12))
    return np.concatenate([f * flat for f in fac])
