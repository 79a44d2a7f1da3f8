import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from camnoise.errors import InvalidInputError, ReadError
from camnoise.model import crf as crfmod
from camnoise.model.crf import CRF, get_crf, load_crfs, saturated_mask

UNSATURATED = [155, 163, 164, 165, 166, 167, 168, 169, 170, 171, 193]


@pytest.fixture(scope="module")
def crfs():
    return load_crfs()  # the copy shipped in the prior


def test_saturated_rule_gives_190(shared_data):
    s = load_crfs(shared_data / "crf")
    assert len(s) == 201
    assert s.saturated.sum() == 190
    assert np.flatnonzero(~s.saturated).tolist() == UNSATURATED
    # Every row starts at 0 and ends at 1: "reaches 1" cannot be the rule.
    assert np.all(s.B[:, 0] == 0)
    assert np.allclose(s.B[:, -1], 1)


def test_shipped_curves_need_no_data_folder(crfs):
    assert crfs.source.endswith("nlf_prior.npz")
    assert len(crfs) == 201
    assert crfs.saturated.sum() == 190
    assert np.flatnonzero(~crfs.saturated).tolist() == UNSATURATED


def test_shipped_curves_match_mat(shared_data, crfs):
    s = load_crfs(shared_data / "crf")
    assert np.array_equal(crfs.B, s.B)  # both float32 values
    assert np.array_equal(crfs.saturated, s.saturated)
    assert crfs.names == s.names
    assert crfs.names[59] == "dorf059:agfa-scala-200xCDPush3"
    assert crfs.names[60] == "dorf060:agfa-scala-200xCDPush2"


def test_saturated_mask_analytic():
    g = np.arange(1024) / 1023
    B = np.stack([g, g**2, g**0.5, np.minimum(1.0, 1.2 * g)])
    assert saturated_mask(B).tolist() == [False, False, True, True]


@pytest.mark.parametrize("row", [0, 59, 60, 118, 124, 155, 159, 184, 193, 200])
def test_round_trip(crfs, row):
    c = crfs[row]
    g = c.grid
    # Exact on the grid.
    assert np.array_equal(c.forward(g), c.samples)
    # forward(inverse(y)) == y everywhere in [0, 1].
    y = np.linspace(0, 1, 20001)
    assert np.max(np.abs(c.forward(c.inverse(y)) - y)) < 1e-12
    # inverse(forward(x)) == x wherever f is strictly increasing around x.
    x = np.linspace(0, 1, 5001)
    k = np.clip(np.floor(x * 1023).astype(int), 0, 1022)
    strict = np.diff(c.samples)[k] > 0
    strict &= np.diff(c.samples)[np.clip(k - 1, 0, 1022)] > 0
    assert np.max(np.abs(c.inverse(c.forward(x))[strict] - x[strict])) < 1e-9
    # Monotone.
    assert np.all(np.diff(c.inverse(y)) >= 0)
    assert np.all(np.diff(c.forward(x)) >= 0)


def test_flat_run_inverse_is_midpoint():
    g = np.arange(1024) / 1023
    s = np.where(g < 100 / 1023, 0.0, (g - 100 / 1023) / (1 - 100 / 1023))
    s[100] = 0.0
    c = CRF("flat", -1, s)
    # Samples 0..100 are all 0: the run [0, 100/1023] maps to its midpoint.
    assert c.inverse(0.0) == pytest.approx(50 / 1023)
    # Just above the flat value we are at the run's right end.
    assert c.inverse(1e-9) == pytest.approx(100 / 1023, abs=1e-6)
    assert np.all(np.diff(c.inverse(np.linspace(0, 1, 1001))) >= 0)
    y = np.linspace(0, 1, 1001)
    assert np.allclose(c.forward(c.inverse(y)), y, atol=1e-12)


def test_out_of_range_inputs_are_clipped(crfs):
    c = crfs[59]
    assert c.forward(-0.5) == c.forward(0.0) == 0.0
    assert c.forward(1.5) == c.forward(1.0)
    assert c.inverse(-1.0) == c.inverse(0.0)
    assert c.inverse(2.0) == 1.0
    assert np.isfinite(c.forward([np.inf, -np.inf])).all()


def test_parametric_curves():
    g = CRF.gamma(2.2)
    x = np.array([0.1, 0.25, 0.5, 0.9])
    assert np.allclose(g.forward(x), x ** (1 / 2.2), atol=2e-3)
    assert np.allclose(g.inverse(g.forward(x)), x, atol=1e-12)
    assert np.allclose(g.derivative(x), (1 / 2.2) * x ** (1 / 2.2 - 1), rtol=1e-3)
    lin = CRF.linear()
    assert np.allclose(lin.forward(x), x)
    assert np.allclose(lin.inverse(x), x)
    assert np.allclose(lin.derivative(x), 1.0)
    assert saturated_mask(g.samples)[0]
    assert not saturated_mask(lin.samples)[0]
    assert get_crf("gamma2.2").name == "gamma2.2"
    assert get_crf("linear").index == -1
    assert get_crf("59").index == 59


def test_derivative_matches_finite_difference(crfs):
    c = crfs[60]
    x = np.linspace(0.05, 0.95, 50)
    h = 1e-3
    fd = (c.forward(x + h) - c.forward(x - h)) / (2 * h)
    assert np.allclose(c.derivative(x), fd, rtol=0.05, atol=0.02)
    assert np.all(c.derivative(np.linspace(0, 1, 999)) >= 0)


def test_bad_arguments(crfs):
    with pytest.raises(InvalidInputError, match="out of range"):
        crfs[201]
    with pytest.raises(InvalidInputError, match="0-based DoRF row"):
        get_crf(1.5)
    with pytest.raises(InvalidInputError, match="int"):
        get_crf(True)
    with pytest.raises(InvalidInputError, match="unknown CRF"):
        get_crf("sRGB")
    with pytest.raises(InvalidInputError, match="monotone"):
        CRF("bad", -1, np.linspace(1, 0, 1024))
    with pytest.raises(InvalidInputError, match="shape"):
        CRF("bad", -1, np.linspace(0, 1, 10))
    with pytest.raises(InvalidInputError, match="gamma"):
        CRF.gamma(0)
    with pytest.raises(ReadError, match="not found"):
        load_crfs("/nonexistent/crf/dir")


def test_samples_are_read_only(crfs):
    c = crfs[0]
    with pytest.raises(ValueError, match="read-only"):
        c.samples[0] = 0.5
    with pytest.raises(ValueError, match="read-only"):
        crfs.B[0, 0] = 0.5


def test_module_documents_attribution():
    assert "Grossberg" in crfmod.__doc__
    assert "Nayar" in crfmod.__doc__


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_flat=st.integers(0, 6),
)
def test_inverse_properties_random_curves(seed, n_flat):
    # Random non-decreasing curves from 0 to 1 with up to n_flat flat runs.
    g = np.random.default_rng(seed)
    steps = g.exponential(size=1023)
    for _ in range(n_flat):
        a = int(g.integers(0, 1023))
        steps[a : a + int(g.integers(1, 40))] = 0.0
    if steps.sum() == 0:
        steps[0] = 1.0
    s = np.r_[0.0, np.cumsum(steps)]
    s /= s[-1]
    c = CRF("random", -1, s)
    y = np.r_[np.linspace(0, 1, 2001), np.unique(s)]
    x = c.inverse(y)
    assert np.all((x >= 0) & (x <= 1))
    assert np.max(np.abs(c.forward(x) - y)) < 1e-12
    order = np.argsort(y, kind="stable")
    assert np.all(np.diff(x[order]) >= -1e-15)
