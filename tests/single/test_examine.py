"""Adaptive examination of large images (camnoise.single.examine, issue 8).

The scenes are tiles of gentle affine ramps plus Gaussian noise of a known
σ(I) = A + B·I, so the true NLF is known wherever nothing clips.  Sizes are
chosen so the image holds many more 192×192 tiles than the first round (8).
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from camnoise.errors import EstimationError, InvalidInputError
from camnoise.nlf import bin_centers
from camnoise.single import examine as _examine
from camnoise.single.estimate import estimate_nlf
from camnoise.single.options import DEFAULT_TOL, EstimateOptions

A_SIG, B_SIG = 0.01, 0.02
TILE2 = 192 * 192


def ramps(rng: np.random.Generator, rows: int, cols: int, lo: float, hi: float,
          tile: int = 48) -> np.ndarray:
    """Clean RGB scene of ``tile``-px squares at random levels in [lo, hi], gentle ramps."""
    nr, nc = rows // tile, cols // tile
    base = rng.uniform(lo, hi, (nr, nc, 1, 1, 1)) + rng.uniform(-0.02, 0.02, (nr, nc, 1, 1, 3))
    g = rng.uniform(-0.02, 0.02, (nr, nc, 2, 1, 1))
    t = (np.arange(tile) / tile - 0.5)[None, None, :, None, None]
    rr = base + g[:, :, :1] * t + g[:, :, 1:] * t.transpose(0, 1, 3, 2, 4)
    return np.clip(rr.transpose(0, 2, 1, 3, 4).reshape(nr * tile, nc * tile, 3), 0.0, 1.0)


def add_noise(clean: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    sig = A_SIG + B_SIG * clean
    return np.clip(clean + sig * rng.standard_normal(clean.shape), 0.0, 1.0)


@pytest.fixture(scope="module")
def stationary() -> np.ndarray:
    # 1536 x 1920: 8 x 10 = 80 tiles; every tile sees the whole intensity range.
    rng = np.random.default_rng(80801)
    return add_noise(ramps(rng, 1536, 1920, 0.1, 0.9), rng)


def rel_err(nlf, lo: float, hi: float) -> float:
    x = bin_centers()
    sel = nlf.valid & ((x > lo) & (x < hi))[None, :]
    truth = np.broadcast_to(A_SIG + B_SIG * x, nlf.sigma.shape)
    return float(np.mean(np.abs(nlf.sigma[sel] - truth[sel]) / truth[sel]))


def test_stops_early_on_stationary_image_and_matches_truth(stationary):
    budget = 64 * TILE2
    nlf = estimate_nlf(stationary, options=EstimateOptions(max_pixels=budget), rng=3)
    d = nlf.diagnostics
    assert d["examine_stop"] == "converged"
    assert d["examine_of_tiles"] == 80
    assert d["examine_budget_tiles"] == 64
    assert d["examine_tiles"] < 64  # stopped before the budget
    assert d["examine_rounds"] == len(d["examine_history"]) >= 2
    assert d["examine_change"] <= nlf.params["examine_tol"]
    assert d["examine_support_change"] <= _examine.support_tol(nlf.params["examine_tol"])
    assert nlf.samples is not None
    assert nlf.samples.image_shape == (1536, 1920)
    # the truth, inside the scene's range (measured: about 1 %)
    assert rel_err(nlf, 0.15, 0.85) < 0.05
    # and as good as the whole image examined
    full = estimate_nlf(stationary, options=EstimateOptions(max_pixels=None))
    assert rel_err(nlf, 0.15, 0.85) < rel_err(full, 0.15, 0.85) + 0.02


def test_examines_more_when_support_is_sparse():
    # Every tile holds one narrow intensity band (a different one per tile), so
    # each new tile adds support: the examination must not stop after two rounds.
    rng = np.random.default_rng(80802)
    nr, nc = 8, 10
    clean = np.empty((nr * 192, nc * 192, 3))
    levels = rng.permutation(np.linspace(0.08, 0.92, nr * nc))
    for k, lvl in enumerate(levels):
        i, j = divmod(k, nc)
        clean[i * 192:(i + 1) * 192, j * 192:(j + 1) * 192] = ramps(rng, 192, 192, lvl, lvl)
    img = add_noise(clean, rng)
    budget = 64 * TILE2
    nlf = estimate_nlf(img, options=EstimateOptions(max_pixels=budget), rng=3)
    d = nlf.diagnostics
    assert d["examine_tiles"] >= 32
    assert d["examine_rounds"] >= 3
    # the support kept growing between the rounds it examined
    grew = [h[2] for h in d["examine_history"][1:]]
    assert grew[0] > _examine.support_tol(nlf.params["examine_tol"])
    assert rel_err(nlf, 0.1, 0.9) < 0.1


def test_mostly_clipped_image_keeps_looking():
    # 7 of 8 tiles saturated: a round may hold too few usable blocks; more tiles are
    # examined instead of failing.
    rng = np.random.default_rng(80803)
    img = np.ones((1536, 1920, 3))
    noisy_tiles = rng.choice(80, size=10, replace=False)
    for k in noisy_tiles:
        i, j = divmod(int(k), 10)
        img[i * 192:(i + 1) * 192, j * 192:(j + 1) * 192] = add_noise(
            ramps(rng, 192, 192, 0.2, 0.8), rng)
    nlf = estimate_nlf(img, options=EstimateOptions(max_pixels=64 * TILE2), rng=5)
    assert nlf.diagnostics["examine_tiles"] >= 16
    assert rel_err(nlf, 0.25, 0.75) < 0.1


def test_nothing_usable_raises_the_estimators_error():
    img = np.ones((1536, 1920, 3))
    img[:, :, 1] = 0.999  # not constant, but every block is clipped in R and B
    img[::2, ::2, 1] = 0.998
    with pytest.raises((EstimationError, InvalidInputError)):
        estimate_nlf(img, options=EstimateOptions(max_pixels=16 * TILE2), rng=0)


def test_the_same_for_every_seed(stationary):
    # The tiles are a property of the image's grid, not of the generator.
    img = stationary[:1152, :1536]  # 6 x 8 tiles
    opts = EstimateOptions(max_pixels=40 * TILE2)
    a = estimate_nlf(img, options=opts, rng=11)
    b = estimate_nlf(img, options=opts, rng=12)
    c = estimate_nlf(img.copy(), options=opts)
    for other in (b, c):
        np.testing.assert_array_equal(a.sigma, other.sigma)
        np.testing.assert_array_equal(a.valid, other.valid)
        assert a.diagnostics["examine_tiles"] == other.diagnostics["examine_tiles"]
    fixed = dataclasses.replace(opts, examine_tol=None)  # one round of max_pixels
    np.testing.assert_array_equal(estimate_nlf(img, options=fixed, rng=1).sigma,
                                  estimate_nlf(img, options=fixed, rng=2).sigma)


@pytest.mark.parametrize(("rows", "cols"), [(6, 8), (19, 14), (1, 5), (30, 40)])
def test_spread_order_covers_the_grid_and_spreads_every_prefix(rows, cols):
    order = _examine.spread_order(rows, cols)
    assert sorted(order.tolist()) == list(range(rows * cols))
    r, c = np.divmod(order, cols)
    for n in (8, 16, 32):
        if n > rows * cols // 2:
            continue
        # every prefix falls in every half of the rows and of the columns, in proportion
        for pos, size in ((r[:n], rows), (c[:n], cols)):
            if size >= 2:
                low = np.count_nonzero(pos < size / 2) / n
                assert 0.3 < low < 0.7


def test_uint8_and_memmap_input(tmp_path, stationary):
    img8 = np.round(stationary[:1152, :1536] * 255).astype(np.uint8)
    path = tmp_path / "img.u8"
    mm = np.memmap(path, dtype=np.uint8, mode="w+", shape=img8.shape)
    mm[:] = img8
    mm.flush()
    ro = np.memmap(path, dtype=np.uint8, mode="r", shape=img8.shape)
    a = estimate_nlf(img8, options=EstimateOptions(max_pixels=40 * TILE2), rng=2)
    b = estimate_nlf(ro, options=EstimateOptions(max_pixels=40 * TILE2), rng=2)
    np.testing.assert_array_equal(a.sigma, b.sigma)
    assert "examine_tiles" in a.diagnostics
    assert rel_err(a, 0.15, 0.85) < 0.05


@pytest.mark.parametrize("shape", [(321, 481), (600, 800)])
def test_small_images_unaffected(shape):
    # At most max_pixels (default 2 MP): the whole image in one go, whatever the tolerance.
    rng = np.random.default_rng(80804)
    img = add_noise(ramps(rng, 672, 864, 0.1, 0.9), rng)[: shape[0], : shape[1]]
    a = estimate_nlf(img, rng=0)
    b = estimate_nlf(img, options=EstimateOptions(examine_tol=None), rng=0)
    np.testing.assert_array_equal(a.sigma, b.sigma)
    assert not any(k.startswith("examine_") for k in a.diagnostics)
    assert a.params["examine_tol"] == DEFAULT_TOL
    assert b.params["examine_tol"] is None


def test_budget_of_one_round_is_the_fixed_path(stationary):
    # A budget of at most START_TILES tiles is one round: the fixed budget exactly.
    img = stationary[:1152, :1536]
    one_round = EstimateOptions(max_pixels=_examine.START_TILES * TILE2)
    a = estimate_nlf(img, options=one_round, rng=4)
    b = estimate_nlf(img, options=dataclasses.replace(one_round, examine_tol=None), rng=4)
    np.testing.assert_array_equal(a.sigma, b.sigma)
    assert "examine_tiles" not in a.diagnostics


def test_tolerance_controls_the_work(stationary):
    img = stationary[:1152, :1536]
    budget = EstimateOptions(max_pixels=40 * TILE2)
    loose = estimate_nlf(img, options=dataclasses.replace(budget, examine_tol=0.5), rng=6)
    tight = estimate_nlf(img, options=dataclasses.replace(budget, examine_tol=1e-6), rng=6)
    assert loose.diagnostics["examine_tiles"] <= tight.diagnostics["examine_tiles"]
    assert tight.diagnostics["examine_stop"] == "budget"
    assert tight.diagnostics["examine_tiles"] == 40


def test_no_warnings_leak(stationary):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        estimate_nlf(stationary[:1152, :1536], options=EstimateOptions(max_pixels=40 * TILE2),
                     rng=1)


@pytest.mark.parametrize("bad", [0, -0.1, 1.0, 2, float("nan"), "0.1"])
def test_bad_tolerance(bad):
    with pytest.raises(InvalidInputError, match="examine_tol"):
        EstimateOptions(examine_tol=bad)


def test_change_measure():
    from camnoise.nlf import NLF

    x = bin_centers()
    valid = np.zeros((1, 256), dtype=bool)
    valid[0, 100:200] = True
    a = NLF(x, np.full((1, 256), 0.02), valid)
    v2 = valid.copy()
    v2[0, 200:210] = True
    b = NLF(x, np.full((1, 256), 0.021), v2)
    curve, support = _examine.change(a, b)
    assert curve == pytest.approx(0.05)
    assert support == pytest.approx(0.1)
    none = NLF(x, np.full((1, 256), 0.02), np.zeros((1, 256), dtype=bool))
    assert _examine.change(none, b)[0] == float("inf")
