import hashlib
import shutil
import time

import numpy as np
import pytest

from camnoise import load_prior
from camnoise.errors import InvalidInputError, ReadError
from camnoise.model import prior as priormod
from camnoise.model import prior_build
from camnoise.model.crf import load_crfs
from camnoise.model.datafile import read_registry
from camnoise.model.demosaic_truth import tau_demosaic
from camnoise.model.prior import NLFPrior
from camnoise.model.prior_build import build_prior
from camnoise.model.simulate import DEMOSAIC_FACTORS, tau_white


@pytest.fixture(scope="module")
def prior():
    return load_prior()


@pytest.fixture(scope="module")
def crfs():
    return load_crfs()


def test_shipped_prior_structure(prior):
    assert prior.mean.shape == (256,)
    n_quiet = prior.info["quiet_components"]
    assert 12 <= prior.m_max - n_quiet <= 16
    assert prior.components.shape == (prior.m_max, 256)
    assert 1 <= prior.m <= prior.m_max
    W = prior.components
    assert np.allclose(W @ W.T, np.eye(prior.m_max), atol=1e-5)
    assert np.all(np.diff(prior.eigenvalues[: prior.m_max - n_quiet]) <= 0)  # main ones
    assert prior.eigenvalues.min() > 0
    assert prior.b_min.shape == prior.b_max.shape == (255,)
    assert prior.h_min.shape == prior.h_max.shape == (254,)
    assert np.all(prior.b_min <= prior.b_max)
    assert np.all(prior.h_min <= prior.h_max)
    assert np.allclose(prior.demosaic_factors, DEMOSAIC_FACTORS)
    n_cam = 190 * priormod.SIGMA_S_EXTENDED.size * priormod.SIGMA_C_EXTENDED.size
    assert prior.info["n_cameras"] == n_cam
    assert prior.info["n_rows"] == 2 * n_cam  # R/B and G curves of every camera
    assert prior.info["demosaic"] == "exact"
    assert len(prior.info["crf_rows"]) == 190
    # The paper's grid is a subset of the training grid; real low-ISO cameras are inside.
    assert set(priormod.SIGMA_S_GRID) <= set(prior.info["sigma_s"])
    assert set(priormod.SIGMA_C_GRID) <= set(prior.info["sigma_c"])
    assert min(prior.info["sigma_s"][1:]) <= 0.0015
    assert min(prior.info["sigma_c"]) <= 0.0001
    assert prior.mean.min() > 0
    assert prior.tau_min.min() > 0  # every training NLF is positive


def test_npz_small_and_registered():
    npz = priormod._DATA / priormod.PRIOR_NAME
    assert npz.stat().st_size < 2e6
    reg = read_registry(priormod._DATA / "registry.txt")
    assert reg[npz.name] == hashlib.sha256(npz.read_bytes()).hexdigest()


def test_load_is_fast(prior):
    times = []
    for _ in range(5):
        priormod._load_cached.cache_clear()
        t = time.perf_counter()
        load_prior()
        times.append(time.perf_counter() - t)
    assert np.median(times) < 0.1
    assert load_prior() is load_prior()  # cached


def test_chosen_m_meets_heldout_rule(prior):
    held = prior.info["heldout"]
    assert set(held["subsets"]) == {"paper", "low_noise", "other"}
    rel = np.asarray(held["subsets"]["paper"]["rel_rms"])
    assert rel[prior.m - 1] <= 0.01
    assert prior.m == 1 or rel[prior.m - 2] > 0.01
    assert np.all(np.diff(held["rms"]) < 0)  # more components, smaller held-out error


@pytest.mark.slow
def test_every_training_nlf_satisfies_constraints(prior, crfs):
    # Recompute the training NLFs of every 19th CRF with today's code.
    rows = crfs.saturated_rows[::19]
    tau, params = prior_build.training_set_demosaiced(crfs, rows=rows)
    n_s, n_c = priormod.SIGMA_S_EXTENDED.size, priormod.SIGMA_C_EXTENDED.size
    assert params.shape == (rows.size, n_s, n_c, 3)
    X = tau.reshape(-1, 256)
    assert X.shape == (rows.size * n_s * n_c * 2, 256)
    assert X.min() > 0
    # Stored float32 rounding is the only slack allowed.
    assert prior.bound_violation(X).max() < 1e-6


def test_reconstructs_offgrid_cameras(prior, crfs):
    # Cameras not on the training grid (exact demosaiced G curves).
    errs = []
    for row in crfs.saturated_rows[::19]:
        for ss, sc in [(0.07, 0.025), (0.13, 0.035), (0.03, 0.045)]:
            t = tau_demosaic(crfs[row], ss, sc, channels="G")[0]
            r = prior.reconstruct(t)
            errs.append(np.sqrt(np.mean((r - t) ** 2)) / t.mean())
    assert np.mean(errs) < 0.01
    assert np.max(errs) < 0.04


def test_reconstructs_offgrid_low_noise_cameras(prior, crfs):
    # Low- and mid-ISO cameras between the grid points: with all stored components
    # the RMS error stays below a quarter of the 8-bit quantization noise.
    sigma_q = 1 / (255 * np.sqrt(12))
    n_main = prior.m_max - prior.info["quiet_components"]
    errs, rel, rel_main = [], [], []
    for row in crfs.saturated_rows[::19]:
        for ss, sc in [(0.002, 0.00015), (0.005, 0.0007), (0.012, 0.0015)]:
            t = tau_demosaic(crfs[row], ss, sc, channels="G")[0]
            r = prior.reconstruct(t, m=prior.m_max)
            errs.append(np.sqrt(np.mean((r - t) ** 2)))
            rel.append(errs[-1] / t.mean())
            r16 = prior.reconstruct(t, m=n_main)
            rel_main.append(np.sqrt(np.mean((r16 - t) ** 2)) / t.mean())
    assert np.max(errs) < 0.1 * sigma_q
    # the appended low-noise components: about 1 % where the main ones leave 2-5 %
    assert np.mean(rel) < 0.01
    assert np.mean(rel) < 0.5 * np.mean(rel_main)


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
    fac = np.unique(np.round(np.asarray(prior_build.DEMOSAIC_FACTORS), 12))
    return np.concatenate([f * flat for f in fac])


def test_projection_algebra(prior):
    assert np.allclose(prior.reconstruct(prior.mean), prior.mean)
    beta = np.array([0.01, -0.02, 0.005])
    tau = prior.curve(beta)
    assert np.allclose(prior.project(tau, m=3), beta)
    assert prior.basis().shape == (prior.m, 256)
    with pytest.raises(InvalidInputError, match="m must be"):
        prior.basis(99)


def test_bound_violation(prior):
    assert prior.bound_violation(prior.mean) == 0.0
    bad = prior.mean.copy()
    bad[100] += 0.05  # a spike: second difference far outside the bounds
    assert prior.bound_violation(bad) > 0.01
    assert prior.bound_violation(-prior.mean) > 0


def test_corrupt_prior_is_rejected(tmp_path):
    src = priormod._DATA / priormod.PRIOR_NAME
    dst = tmp_path / priormod.PRIOR_NAME
    shutil.copy(src, dst)
    shutil.copy(priormod._DATA / "registry.txt", tmp_path / "registry.txt")
    assert load_prior(dst).m == load_prior().m  # good copy, registry beside it: verified
    data = bytearray(dst.read_bytes())
    data[len(data) // 2] ^= 0xFF
    dst.write_bytes(bytes(data))
    priormod._load_cached.cache_clear()
    with pytest.raises(ReadError, match="sha256"):
        load_prior(dst)


def test_registry_parse_errors(text_file):
    cases = {
        "# comment\nnlf_prior.npz abc123\n": r"registry.txt, line 2: entry 'nlf_prior.npz'",
        "just-a-name\n": "line 1",
    }
    for text, match in cases.items():
        with pytest.raises(ReadError, match=match):
            read_registry(text_file("registry.txt", text))


def test_unreadable_prior_files(tmp_path):
    with pytest.raises(ReadError, match="not found"):
        load_prior(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ReadError, match="cannot read"):
        load_prior(tmp_path / "junk.npz")


def test_arrays_read_only(prior):
    with pytest.raises(ValueError, match="read-only"):
        prior.mean[0] = 1.0
    assert isinstance(prior, NLFPrior)
