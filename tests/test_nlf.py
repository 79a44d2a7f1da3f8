import json

import numpy as np
import pytest

from camnoise.errors import InvalidInputError
from camnoise.nlf import (
    N_BINS,
    NLF,
    NoiseSamples,
    PosteriorNLF,
    StackNLF,
    bin_centers,
    bin_index,
)


def _nlf(c=3):
    x = bin_centers()
    sigma = np.stack([0.01 + 0.02 * x * (i + 1) for i in range(c)])
    valid = np.ones((c, N_BINS), bool)
    valid[:, :10] = False
    return NLF(x, sigma, valid, channels="RGB"[:c] if c == 3 else ("Y",), method="test",
               params={"h": 0.5}, diagnostics={"nan": float("nan")})


def test_grid_centres_and_index_round_trip():
    x = bin_centers()
    assert x.shape == (256,)
    assert x[0] == pytest.approx(0.5 / 256)
    assert x[-1] == pytest.approx(255.5 / 256)
    np.testing.assert_array_equal(bin_index(x), np.arange(256))
    np.testing.assert_array_equal(bin_index(np.array([-1.0, 0.0, 1.0, 2.0])), [0, 0, 255, 255])


def test_nlf_json_round_trip_and_frozen_arrays():
    n = _nlf()
    text = n.to_json()
    d = json.loads(text)
    assert d["diagnostics"]["nan"] is None  # NaN never reaches JSON
    m = NLF.from_json(text)
    np.testing.assert_array_equal(m.sigma, n.sigma)
    np.testing.assert_array_equal(m.valid, n.valid)
    assert m.channels == ("R", "G", "B")
    assert m.method == "test"
    with pytest.raises(ValueError, match="read-only"):
        n.sigma[0, 0] = 1.0


def test_nlf_call_interpolates_and_names_channels():
    n = _nlf()
    x = n.intensity
    np.testing.assert_allclose(n(x[5:9], "G"), n.sigma[1, 5:9])
    mid = 0.5 * (x[3] + x[4])
    assert n(mid, 2) == pytest.approx(0.5 * (n.sigma[2, 3] + n.sigma[2, 4]))
    with pytest.raises(InvalidInputError, match="unknown channel"):
        n(0.5, "Q")
    with pytest.raises(InvalidInputError, match="out of range"):
        n(0.5, 3)


def test_nlf_rejects_bad_shapes_and_values():
    x = bin_centers()
    with pytest.raises(InvalidInputError, match="shape"):
        NLF(x, np.ones((2, 256)), np.ones((2, 256), bool), channels="RGB")
    with pytest.raises(InvalidInputError, match="finite"):
        NLF(x, np.full((1, 256), np.nan), np.ones((1, 256), bool))
    with pytest.raises(InvalidInputError, match="finite"):
        NLF(x, -np.ones((1, 256)), np.ones((1, 256), bool))


def test_nested_samples_round_trip():
    s = NoiseSamples(np.array([0.2, 0.5]), np.array([0.01, 0.0]), np.array([100.0, 50.0]),
                     np.array([0, 1]), np.array([50.0, 25.0]), channels=("R", "G"),
                     image_shape=(10, 20))
    x = bin_centers()
    n = NLF(x, np.zeros((2, 256)), np.zeros((2, 256), bool), channels=("R", "G"), samples=s)
    m = NLF.from_dict(json.loads(n.to_json()))
    assert m.samples is not None
    assert len(m.samples) == 2
    np.testing.assert_array_equal(m.samples.channel, [0, 1])
    assert m.samples.image_shape == (10, 20)
    with pytest.raises(InvalidInputError, match=r"channel must index channels \('R', 'G'\)"):
        NoiseSamples(s.intensity, s.sigma, s.count, np.array([0, 2]), s.k_eff,
                     channels=("R", "G"))
    with pytest.raises(InvalidInputError, match=r"NoiseSamples.k_eff must have shape \(2,\)"):
        NoiseSamples(s.intensity, s.sigma, s.count, s.channel, np.ones(3))


def test_stack_to_nlf_fills_empty_bins_and_round_trips_nan():
    x = bin_centers()
    sig = np.full((1, 256), np.nan)
    sig[0, 100:200] = 0.02
    valid = np.isfinite(sig)
    s = StackNLF(x, sig, sig * 0.9, sig * 1.1, valid.astype(int) * 500, valid, n_frames=8)
    n = s.to_nlf()
    assert np.all(np.isfinite(n.sigma))
    assert n.sigma[0, 0] == pytest.approx(0.02)
    s2 = StackNLF.from_json(s.to_json())
    assert np.isnan(s2.sigma[0, 0])
    assert s2.sigma[0, 150] == pytest.approx(0.02)
    assert s2.n_frames == 8


def test_posterior_band_from_draws():
    rng = np.random.default_rng(5)
    draws = rng.normal(0.05, 0.01, size=(4000, 1, 256))
    m = _nlf(1)
    p = PosteriorNLF(m.intensity, np.median(draws, 0), *np.quantile(draws, [0.05, 0.95], 0),
                     credibility=0.9, map=m, draws=draws)
    lo, hi = p.band(0.5)
    np.testing.assert_allclose(hi - lo, 2 * 0.6745 * 0.01, rtol=0.1)
    q = PosteriorNLF.from_json(p.to_json())
    assert q.map.method == "test"
    assert q.draws.shape == (4000, 1, 256)
    with pytest.raises(InvalidInputError, match="credibility"):
        p.band(1.5)


def test_from_dict_rejects_wrong_type_and_future_schema():
    d = _nlf().to_dict()
    with pytest.raises(InvalidInputError, match="StackNLF"):
        StackNLF.from_dict(d)
    d["schema_version"] = 999
    with pytest.raises(InvalidInputError, match="upgrade"):
        NLF.from_dict(d)


def _stack(c=1, n=256, **kw):
    x = bin_centers(n)
    s = np.full((c, n), 0.02)
    return StackNLF(x, s, 0.9 * s, 1.1 * s, np.full(s.shape, 500), s > 0,
                    channels=("R", "G", "B")[:c] if c > 1 else ("Y",), **kw)


def test_results_check_their_shapes_grid_and_fields():
    """A result that exists is well formed: users of it need not check again."""
    st = _stack(3, fpn_sigma=np.zeros((3, 256)))
    assert st.count.dtype == np.int64
    with pytest.raises(InvalidInputError, match=r"StackNLF.intensity must have shape \(256,\)"):
        _stack(1, 64)
    with pytest.raises(InvalidInputError, match=r"StackNLF.lower must have shape \(1, 256\)"):
        StackNLF(st.intensity, st.sigma[:1], st.lower[:2], st.upper[:1], st.count[:1],
                 st.valid[:1])
    with pytest.raises(InvalidInputError, match=r"fpn_sigma must have shape \(3, 256\)"):
        _stack(3, fpn_sigma=np.zeros((1, 256)))
    with pytest.raises(InvalidInputError, match="confidence"):
        _stack(1, confidence=0.0)
    with pytest.raises(InvalidInputError, match="n_frames"):
        _stack(1, n_frames=-1)
    with pytest.raises(InvalidInputError, match="count must be array-like of int64"):
        StackNLF(st.intensity, st.sigma, st.lower, st.upper, [["x"] * 256] * 3, st.valid,
                 channels=st.channels)
    with pytest.raises(InvalidInputError, match=r"NLF\.intensity must be the shared grid"):
        NLF(np.linspace(0, 1, 256), np.zeros((1, 256)), np.ones((1, 256), bool))
    m = _nlf(3)
    with pytest.raises(InvalidInputError, match=r"map must be an NLF with channels \('Y',\)"):
        PosteriorNLF(m.intensity, m.sigma[:1], m.sigma[:1], m.sigma[:1], 0.9, m)
    with pytest.raises(InvalidInputError, match=r"credibility must be in \(0, 1\)"):
        PosteriorNLF(m.intensity, m.sigma, m.sigma, m.sigma, 1.0, m, channels=m.channels)
    with pytest.raises(InvalidInputError, match=r"draws must have shape \(5, 3, 256\)"):
        PosteriorNLF(m.intensity, m.sigma, m.sigma, m.sigma, 0.9, m, channels=m.channels,
                     draws=np.zeros((5, 1, 256)))
