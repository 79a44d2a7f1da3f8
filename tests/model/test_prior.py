import hashlib
import shutil
import time

import numpy as np
import pytest
from lab import prior_build

from camnoise import load_prior
from camnoise.errors import InvalidInputError, ReadError
from camnoise.model import prior as priormod
from camnoise.model.crf import load_crfs
from camnoise.model.datafile import read_registry
from camnoise.model.demosaic_truth import tau_demosaic
from camnoise.model.prior import NLFPrior
from camnoise.model.simulate import DEMOSAIC_FACTORS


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
