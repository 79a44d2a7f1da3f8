"""tools/eval_coverage.py: the offline calibration recovers known band parameters."""

import json

import numpy as np
import pytest

from camnoise.nlf import N_BINS


@pytest.fixture
def tool(load_tool):
    return load_tool("eval_coverage")


def _cache(tmp_path, *, n_cases=12, sd=0.05, c_true=3.0, seed=0):
    """Synthetic cases whose raw draws are c_true times too narrow: the truth's log
    deviation from the median is N(0, (c_true sd)²), the draws' N(0, sd²)."""
    g = np.random.default_rng(seed)
    paths = []
    for k in range(n_cases):
        med = np.full((1, N_BINS), 0.02)
        draws = med * np.exp(sd * g.standard_normal((400, 1, N_BINS)))
        truth = med[0] * np.exp(c_true * sd * g.standard_normal(N_BINS))
        valid = np.ones((1, N_BINS), dtype=bool)
        p = tmp_path / f"syn_train_0_{k:02d}_case.npz"
        np.savez(p, draws=draws, valid=valid, truth=truth[None], cnt=np.zeros(0),
                 correlation_area=np.array([5.0]), bits=-1,
                 meta=json.dumps({"kind": "syn"}))
        paths.append(p)
    return paths


def test_inflation_fit_recovers_a_known_underdispersion(tool, tmp_path):
    cases = [tool.Cached(p) for p in _cache(tmp_path, c_true=3.0)]
    base = {"c": 1.0, "gain": 0.0, "reference": 8.0, "g": 0.0}
    raw = tool._score(cases, base)
    assert raw["0.9"] < 0.6  # the raw band is far too narrow
    c = tool._fit_inflation(cases, base)
    # deviations are small (sd 0.05), so the exp map is nearly linear: c ≈ 3
    assert c == pytest.approx(3.0, rel=0.08)
    fitted = tool._score(cases, {**base, "c": c})
    assert fitted["0.9"] == pytest.approx(0.9, abs=0.02)
    assert fitted["0.5"] == pytest.approx(0.5, abs=0.03)


def test_score_cache_groups_by_kind(tool, tmp_path):
    _cache(tmp_path, n_cases=3)
    out = tool.score_cache(tmp_path, {"c": 3.0, "gain": 0.0, "reference": 8.0, "g": 0.0})
    assert out["syn_train_0"]["n"] == 3
    assert 0.8 < out["syn_train_0"]["0.9"] < 0.97
