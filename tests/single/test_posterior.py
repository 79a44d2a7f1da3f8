"""The posterior: the sampler on analytic targets, then the MAP fit of real images."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from camnoise import estimate_nlf
from camnoise.errors import EstimationError, InvalidInputError
from camnoise.nlf import N_BINS, NLF
from camnoise.single.options import EstimateOptions
from camnoise.single.posterior import PosteriorOptions, _sample_target, sample_posterior
from camnoise.single.sampler import Target, _initial_walkers

# Seeds drawn at random once, then fixed.
SEED_TARGET = 5205
SEED_CHAIN = 73911


def _gaussian_target(d: int = 6, *, bound: float | None = None, laplace: bool = False
                     ) -> tuple[Target, dict]:
    """A Gaussian log likelihood and a linear map to 256-bin curves (analytic answers)."""
    g = np.random.default_rng(SEED_TARGET)
    A = g.normal(size=(d, d))
    C = A @ A.T / d + 0.2 * np.eye(d)
    P = np.linalg.inv(C)
    mu = g.normal(size=d)
    W = g.normal(size=(N_BINS, d)) * 0.01
    base = np.full(N_BINS, 0.2)

    def loglik(X: np.ndarray) -> np.ndarray:
        R = X - mu
        return -0.5 * np.einsum("ij,jk,ik->i", R, P, R)

    def logprior(X: np.ndarray) -> np.ndarray:
        out = np.zeros(X.shape[0])
        if bound is not None:
            out[X[:, 0] < bound] = -np.inf
        return out

    # laplace: the exact Hessian, but of a density 1.5x wider (a rough start to improve on)
    target = Target(
        loglik=loglik, logprior=logprior, x_map=mu.copy(), scale=np.full(d, 0.5),
        curves=lambda X: (base + X @ W.T)[:, None, :],
        hess_lik=P / 1.5**2 if laplace else None, hess_prior=np.zeros((d, d)) if laplace else None,
    )
    truth = {"mean": base + W @ mu, "sd": np.sqrt(np.einsum("bi,ij,bj->b", W, C, W)),
             "mu": mu, "C": C}
    return target, truth


def _run(target: Target, *, seed: int = SEED_CHAIN, credibility: float = 0.9, **kw):
    opts = {"n_walkers": None, "max_steps": 20000, "max_seconds": 60.0,
            "min_tau_multiple": 50.0, "keep_draws": True, "inflation": 1.0}
    opts.update(kw)
    return _sample_target(
        target, credibility=credibility, rng=np.random.default_rng(seed),
        options=PosteriorOptions(**opts), progress=False,
        band_model=lambda curves, median: curves,  # the raw posterior
    )


def test_quantiles_match_analytic_gaussian():
    target, truth = _gaussian_target()
    med, lo, hi, draws, diag = _run(target)
    m, sd = truth["mean"], truth["sd"]
    z = stats.norm.ppf(0.95)
    assert diag["converged"]
    assert diag["n_tau"] >= 50
    # Monte Carlo error of a 5 % quantile with ESS ~ 1500 is ~0.05 sd; max over bins.
    assert np.max(np.abs(med[0] - m) / sd) < 0.15
    assert np.max(np.abs(lo[0] - (m - z * sd)) / sd) < 0.25
    assert np.max(np.abs(hi[0] - (m + z * sd)) / sd) < 0.25
    # Probability mass of the true marginal inside the band: 0.90 per bin.
    mass = stats.norm.cdf((hi[0] - m) / sd) - stats.norm.cdf((lo[0] - m) / sd)
    assert abs(float(np.mean(mass)) - 0.90) < 0.03
    assert draws is not None
    assert draws.shape[1:] == (1, N_BINS)


@pytest.mark.parametrize("walkers", [None, 8])
def test_importance_started_chain_matches_analytic_gaussian(walkers):
    # With a Laplace covariance the walkers start from an importance sample and the
    # proposal is the importance fit: a short burn-in, and still the right quantiles.
    target, truth = _gaussian_target(laplace=True)
    med, lo, hi, _, diag = _run(target, n_walkers=walkers)
    m, sd = truth["mean"], truth["sd"]
    z = stats.norm.ppf(0.95)
    assert diag["converged"]
    assert diag["burn_in"] <= 20
    assert diag["importance_ess"] > 1000  # of 4096 draws: the fit found the posterior
    assert diag["acceptance_fraction"] > 0.6
    # Within five Monte Carlo standard errors of a quantile (in units of sd) given the
    # chain's effective sample size: the worst of 256 correlated bins stays inside.
    def se(p: float) -> float:
        return float(np.sqrt(p * (1 - p) / diag["ess"]) / stats.norm.pdf(stats.norm.ppf(p)))

    assert np.max(np.abs(med[0] - m) / sd) < 5 * se(0.5)
    assert np.max(np.abs(lo[0] - (m - z * sd)) / sd) < 5 * se(0.95)
    assert np.max(np.abs(hi[0] - (m + z * sd)) / sd) < 5 * se(0.95)


def test_autocorrelation_time_is_sokals_windowed_estimate():
    from camnoise.single.sampler import _tau

    g = np.random.default_rng(SEED_CHAIN)
    x = np.zeros((400, 6, 2))
    x[:, :, 1] = g.normal(size=(400, 6))
    for t in range(1, 400):  # AR(1) with ρ = 0.8 in the first parameter: τ = 9
        x[t, :, 0] = 0.8 * x[t - 1, :, 0] + g.normal(size=6)
    # the definition, one walker at a time (each normalized by its own variance)
    want = []
    for p in range(2):
        f = np.zeros(400)
        for w in range(6):
            v = x[:, w, p] - x[:, w, p].mean()
            acf = np.array([np.dot(v[: 400 - k], v[k:]) for k in range(400)])
            f += acf / acf[0]
        taus = 2.0 * np.cumsum(f / 6) - 1.0
        inside = np.arange(400) < 5.0 * taus
        want.append(taus[np.argmin(inside)])
    np.testing.assert_allclose(_tau(x), want, rtol=1e-10)
    assert 6.0 < want[0] < 13.0
    assert want[1] < 1.5
    x[:, :, 1] = 1.0  # a parameter that never moves counts as correlated over the chain
    assert _tau(x)[1] == 400.0


def test_fifty_percent_band_matches_gaussian():
    target, truth = _gaussian_target()
    _, lo, hi, _, _ = _run(target, credibility=0.5)
    m, sd = truth["mean"], truth["sd"]
    mass = stats.norm.cdf((hi[0] - m) / sd) - stats.norm.cdf((lo[0] - m) / sd)
    assert abs(float(np.mean(mass)) - 0.50) < 0.04


def test_kept_draws_follow_n_draws():
    target, _ = _gaussian_target()
    assert _run(target, n_draws=17, max_steps=1000)[3].shape == (17, 1, N_BINS)
    assert _run(target, keep_draws=False, max_steps=1000)[3] is None


def test_seeded_reproducible_and_seed_matters():
    target, _ = _gaussian_target()
    a = _run(target, seed=11)
    b = _run(target, seed=11)
    c = _run(target, seed=12)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert a[4]["n_steps"] == b[4]["n_steps"]
    assert not np.array_equal(a[1], c[1])


def test_does_not_touch_global_numpy_state():
    target, _ = _gaussian_target()
    np.random.seed(1)  # noqa: NPY002 -- the legacy global state is what must stay untouched
    before = np.random.get_state()[1].copy()  # noqa: NPY002
    _run(target)
    np.testing.assert_array_equal(np.random.get_state()[1], before)  # noqa: NPY002


def test_walkers_feasible_near_a_constraint():
    # MAP sits just inside the boundary x0 >= bound: a wide ball would put half outside.
    target, truth = _gaussian_target(bound=0.0)
    x_map = truth["mu"].copy()
    x_map[0] = 1e-4
    logp = target.logpost()
    pos, _ = _initial_walkers(logp, x_map, np.full(6, 1.0), 64, np.random.default_rng(3))
    assert np.all(np.isfinite(logp(pos)))
    assert len(np.unique(pos[:, 0])) == 64  # not collapsed onto one point
    assert np.std(pos[:, 1]) > 0.5  # the ball keeps its size where no constraint binds


def test_walkers_shrink_into_a_narrow_slab():
    def logp(X):
        out = -0.5 * np.sum(X**2, axis=1)
        out[np.abs(X[:, 0]) > 0.01] = -np.inf
        return out

    pos, halvings = _initial_walkers(logp, np.zeros(4), np.ones(4), 40, np.random.default_rng(4))
    assert np.all(np.isfinite(logp(pos)))
    assert halvings > 0
    assert len(np.unique(pos[:, 0])) == 40


def test_constrained_chain_stays_feasible_and_finite():
    target, _ = _gaussian_target(bound=float(_gaussian_target()[1]["mu"][0]))
    med, lo, hi, draws, diag = _run(target)
    for arr in (med, lo, hi, draws):
        assert np.all(np.isfinite(arr))
    # Half-Gaussian in x0: band shifts up relative to the unconstrained one.
    assert diag["converged"]
    assert np.all(lo <= med)
    assert np.all(med <= hi)


def test_infeasible_map_raises():
    target, truth = _gaussian_target(bound=10.0)
    logp = target.logpost()
    with pytest.raises(EstimationError, match="MAP point"):
        _initial_walkers(logp, truth["mu"], np.ones(6), 32, np.random.default_rng(0))


def test_budget_stop_is_reported():
    target, _ = _gaussian_target()
    *_, diag = _run(target, max_steps=400, min_tau_multiple=1000.0)
    assert diag["stop_reason"] == "max_steps"
    assert not diag["converged"]
    assert diag["n_steps"] == 400


def test_time_budget_stop_is_reported():
    target, _ = _gaussian_target()
    *_, diag = _run(target, max_seconds=1e-3, min_tau_multiple=1000.0)
    assert diag["stop_reason"] == "max_seconds"


def test_bad_walker_count():
    target, _ = _gaussian_target()
    with pytest.raises(InvalidInputError, match="n_walkers"):
        _run(target, n_walkers=7)


# --------------------------------------------------------------------------- real images
A_SIG, B_SIG = 0.01, 0.03  # σ(I) = A + B·I of the synthetic scenes (normalized units)
SEED_SCENE = 48213


def _scene(rows: int = 192, cols: int = 256, tile: int = 32) -> np.ndarray:
    """Piecewise-affine RGB scene plus white noise of known σ(I) = A + B·I."""
    g = np.random.default_rng(SEED_SCENE)
    nr, nc = rows // tile, cols // tile
    r, c = np.mgrid[0:tile, 0:tile] / tile
    clean = np.empty((rows, cols, 3))
    for i in range(nr):
        for j in range(nc):
            for ch in range(3):
                lvl = g.uniform(0.05, 0.9)
                ramp = lvl + 0.05 * (g.uniform(-1, 1) * r + g.uniform(-1, 1) * c)
                clean[i * tile:(i + 1) * tile, j * tile:(j + 1) * tile, ch] = ramp
    noisy = clean + (A_SIG + B_SIG * clean) * g.standard_normal(clean.shape)
    return np.clip(noisy, 0.0, 1.0)


@pytest.fixture(scope="module")
def scene() -> np.ndarray:
    return _scene()


@pytest.fixture(scope="module")
def posterior(scene):
    return sample_posterior(scene, rng=SEED_CHAIN)


def test_posterior_shapes_finite_and_ordered(posterior):
    from camnoise.nlf import PosteriorNLF

    p = posterior
    assert isinstance(p, PosteriorNLF)
    assert p.channels == ("R", "G", "B")
    for a in (p.median, p.lower, p.upper):
        assert a.shape == (3, N_BINS)
        assert np.all(np.isfinite(a))
        assert np.all(a >= 0)
    assert np.all(p.lower <= p.median)
    assert np.all(p.median <= p.upper)
    assert p.draws is not None
    assert p.draws.shape[1:] == (3, N_BINS)
    assert np.all(np.isfinite(p.draws))
    assert p.credibility == 0.9


def test_posterior_diagnostics(posterior):
    d = posterior.diagnostics
    for key in ("tau", "tau_max", "n_tau", "acceptance_fraction", "ess", "burn_in",
                "n_steps", "stop_reason", "converged", "seconds"):
        assert key in d
    assert d["stop_reason"] == "converged"
    assert d["n_tau"] >= 50
    assert 0.05 < d["acceptance_fraction"] < 1.0
    assert d["ess"] > 500
    assert d["n_params"] == 3 * posterior.map.params["components"]
    # the chain samples the problem the MAP solved: its solution is that problem's
    # optimum (a converged Newton solve: decrement ≪ 1 posterior sd)
    assert d["map_newton_decrement"] < 1e-3


def test_posterior_of_an_image_is_the_posterior_of_its_fit(scene, posterior):
    est = estimate_nlf(scene)
    from_fit = sample_posterior(est, rng=SEED_CHAIN)
    np.testing.assert_array_equal(from_fit.median, posterior.median)
    np.testing.assert_array_equal(from_fit.lower, posterior.lower)
    np.testing.assert_array_equal(from_fit.upper, posterior.upper)
    np.testing.assert_array_equal(from_fit.draws, posterior.draws)
    np.testing.assert_array_equal(from_fit.map.sigma, posterior.map.sigma)
    assert from_fit.map is est  # nothing refitted


def test_posterior_of_a_large_image_and_its_fit_share_the_generator(scene):
    # above max_pixels the fit draws its tiles from rng: the same generator, passed on
    big = np.tile(scene, (2, 2, 1))
    opts = EstimateOptions(max_pixels=192 * 192 * 2, examine_tol=None)
    run = PosteriorOptions(max_steps=1500)
    a = sample_posterior(big, rng=21, options=opts, sampler=run)
    g = np.random.default_rng(21)
    b = sample_posterior(estimate_nlf(big, rng=g, options=opts), rng=g, sampler=run)
    np.testing.assert_array_equal(a.lower, b.lower)
    np.testing.assert_array_equal(a.upper, b.upper)


def test_deserialized_estimate_needs_the_image(scene):
    est = estimate_nlf(scene[:128, :192])
    back = NLF.from_json(est.to_json())
    with pytest.raises(InvalidInputError, match=r"carries no MAP fit.*pass the image"):
        sample_posterior(back, rng=1)
    # the recorded options refit the same estimate, hence the same posterior
    run = PosteriorOptions(max_steps=1500)
    again = sample_posterior(scene[:128, :192], rng=1, sampler=run,
                             options=EstimateOptions.from_params(back.params))
    direct = sample_posterior(est, rng=1, sampler=run)
    np.testing.assert_array_equal(again.upper, direct.upper)


def test_fit_options_cannot_be_changed_at_sampling(scene):
    est = estimate_nlf(scene[:128, :192])
    with pytest.raises(InvalidInputError, match="fitted already"):
        sample_posterior(est, options=EstimateOptions(envelope="min"))


def test_noise_samples_are_refused_with_the_reason(scene):
    from camnoise.single.segment import extract

    with pytest.raises(InvalidInputError, match="needs the image"):
        sample_posterior(extract(scene[:96, :128], EstimateOptions()).samples)


def test_raw_band_contains_the_map_on_valid_bins(scene):
    raw = sample_posterior(scene, rng=SEED_CHAIN, sampler=PosteriorOptions(
        inflation=1.0, discrepancy_gain=0.0, extrapolation_growth=0.0))
    v = raw.map.valid
    assert v.sum() > 100
    inside = (raw.map.sigma >= raw.lower) & (raw.map.sigma <= raw.upper)
    assert inside[v].all()


def test_raw_draws_satisfy_constraints_and_inflation_is_exact(scene):
    from camnoise.model.prior import load_prior

    img = scene[:128, :192]
    off = {"discrepancy_gain": 0.0, "extrapolation_growth": 0.0}  # the other band terms
    raw = sample_posterior(img, rng=5, sampler=PosteriorOptions(inflation=1.0, **off))
    viol = load_prior().bound_violation(raw.draws)
    assert float(viol.max()) < 1e-9
    wide = sample_posterior(img, rng=5, sampler=PosteriorOptions(inflation=3.0, **off))
    np.testing.assert_allclose(wide.median, raw.median, rtol=1e-12)
    free = raw.median - 3.0 * (raw.median - raw.lower) > 0
    np.testing.assert_allclose((wide.upper - wide.median), 3.0 * (raw.upper - raw.median),
                               rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose((wide.median - wide.lower)[free],
                               3.0 * (raw.median - raw.lower)[free], rtol=1e-9, atol=1e-15)
    assert np.all(wide.lower[~free] == 0.0)
    assert wide.diagnostics["inflation"] == 3.0


def test_fast_feasibility_and_quantiles_are_exact(scene):
    from camnoise.single.posterior import _quantiles, _target

    nlf = estimate_nlf(scene, rng=1)
    prob = nlf.fit.problem
    target = _target(nlf, None, 0.15)
    L = np.linalg.cholesky(target.laplace_cov())
    g = np.random.default_rng(SEED_CHAIN)
    share = []
    for spread in (0.5, 1.0, 1.5, 2.0, 3.0, 6.0):  # inside and beyond the checked radius
        X = target.x_map + spread * g.standard_normal((3000, target.ndim)) @ L.T
        got = target.feasible(X)
        np.testing.assert_array_equal(got, prob.feasible(X, tol=1e-12))
        share.append(got.mean())
    assert share[0] > 0.95  # mostly inside the checked radius, where few constraints bind
    assert share[-1] < 0.5 < max(share[1:])  # both outcomes near and far are exercised
    draws = g.random((1001, 3, 256))
    for q in (0.05, 0.25, 0.5, 0.95):
        np.testing.assert_array_equal(_quantiles(draws, [q])[0], np.quantile(draws, q, axis=0))


def test_a_map_on_its_bound_is_feasible(shared_data):
    # A 10 MP JPEG whose MAP lies on a constraint, 1e-12 inside the tolerance: the fast
    # test's rounding said infeasible, and the posterior refused the image.
    from camnoise.io import read_image
    from camnoise.single.posterior import DEFAULT_ERROR_CORRELATION, _target

    img = read_image(shared_data / "stacks" / "jpeg_burst_canon_s95_iso3200" / "IMG_6880.JPG")
    nlf = estimate_nlf(img.data, rng=0)
    target = _target(nlf, None, DEFAULT_ERROR_CORRELATION)
    x = target.x_map[None]
    assert nlf.fit.problem.feasible(x, tol=1e-12)[0]
    assert target.feasible(x)[0]


def test_narrower_band_at_lower_credibility(posterior):
    lo50, hi50 = posterior.band(0.5)
    w50 = (hi50 - lo50)[posterior.map.valid]
    w90 = (posterior.upper - posterior.lower)[posterior.map.valid]
    assert np.all(w50 <= w90 + 1e-12)
    assert np.median(w50 / w90) < 0.7


def test_seeded_reproducible_on_an_image(scene, posterior):
    before = scene.copy()
    again = sample_posterior(scene, rng=SEED_CHAIN)
    np.testing.assert_array_equal(again.median, posterior.median)
    np.testing.assert_array_equal(again.lower, posterior.lower)
    np.testing.assert_array_equal(again.upper, posterior.upper)
    np.testing.assert_array_equal(scene, before)  # input unchanged


def test_json_round_trip(posterior):
    from camnoise.nlf import PosteriorNLF

    back = PosteriorNLF.from_json(posterior.to_json())
    np.testing.assert_allclose(back.lower, posterior.lower)
    np.testing.assert_allclose(back.map.sigma, posterior.map.sigma)
    assert back.diagnostics["stop_reason"] == posterior.diagnostics["stop_reason"]


def test_progress_bar_on_stderr(scene, capsys):
    sample_posterior(scene[:96, :128], rng=4, sampler=PosteriorOptions(min_tau_multiple=10),
                     progress=True)
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "posterior" in captured.err


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"max_steps": 10}, "max_steps must be an integer >= 100"),
        ({"n_draws": 0}, "n_draws must be an integer >= 1"),
        ({"max_seconds": float("nan")}, "max_seconds must be finite"),
        ({"n_walkers": 7}, "n_walkers must be None or an even integer"),
        ({"inflation": 0.5}, "inflation must be a finite number >= 1"),
        ({"model_error": -1.0}, "model_error must be finite and >= 0"),
    ],
)
def test_bad_sampler_options(kwargs, match):
    with pytest.raises(InvalidInputError, match=match):
        PosteriorOptions(**kwargs)


@pytest.mark.parametrize("credibility", [1.5, 0, "0.9"])
def test_bad_credibility(scene, credibility):
    with pytest.raises(InvalidInputError, match="credibility"):
        sample_posterior(scene, credibility=credibility)


def test_bad_image():
    img = np.full((64, 64, 3), 0.5)
    img[3, 3, 0] = np.nan
    with pytest.raises(InvalidInputError, match="NaN"):
        sample_posterior(img)
    with pytest.raises(InvalidInputError, match="too small"):
        sample_posterior(np.zeros((10, 10)))


def test_short_chain_warns_at_the_caller(scene, monkeypatch):
    import warnings

    import camnoise.single.posterior as cp
    from camnoise.errors import CamnoiseWarning

    # Any budget stop counts as "too short" with this threshold.
    monkeypatch.setattr(cp, "_WARN_TAU", 1e9)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        p = cp.sample_posterior(scene[:96, :128], rng=6,
                                sampler=PosteriorOptions(max_steps=200, min_tau_multiple=1e6))
    hits = [x for x in w if issubclass(x.category, CamnoiseWarning)]
    assert p.diagnostics["stop_reason"] == "max_steps"
    assert len(hits) == 1
    assert "autocorrelation times" in str(hits[0].message)
    assert hits[0].filename == __file__


def test_grey_image_given_as_identical_rgb_uint8(scene):
    grey = np.rint(scene[:128, :192, 1] * 255).astype(np.uint8)
    rgb = np.repeat(grey[:, :, None], 3, axis=2)
    p = sample_posterior(rgb, rng=9)
    assert p.channels == ("R", "G", "B")
    assert p.diagnostics["n_params"] == p.map.params["components"]  # estimated once
    np.testing.assert_array_equal(p.lower[0], p.lower[2])
    np.testing.assert_array_equal(p.upper[1], p.upper[2])
    mono = sample_posterior(grey, rng=9)
    assert mono.channels == ("Y",)
    np.testing.assert_allclose(mono.median[0], p.median[0], rtol=1e-12)


def _eval_coverage():
    import importlib
    import sys
    from pathlib import Path

    tools = Path(__file__).resolve().parents[2] / "tools"
    sys.path.insert(0, str(tools))
    try:
        return importlib.import_module("eval_coverage")
    finally:
        sys.path.remove(str(tools))


def _held_out_coverage(cases, seed: int) -> tuple[float, float, int]:
    """The 50 % and 90 % bands' share of the valid bins holding the true σ, as
    ``tools/eval_coverage.py`` scores them (2000 draws for the ranks), and the bin count."""
    ev = _eval_coverage()
    fine_ranks = PosteriorOptions(n_draws=2000)  # finer ranks of the truth, as the tool
    hits = {0.5: 0, 0.9: 0}
    n_bins = 0
    for k, (_, img, truth, _) in enumerate(cases):
        post = sample_posterior(img, rng=seed + k, sampler=fine_ranks)
        v = post.map.valid
        u = ev._pit(post, truth.sigma)[v]
        n_bins += int(v.sum())
        for level in hits:
            hits[level] += int(ev._coverage_of(u, level).sum())
    return hits[0.5] / n_bins, hits[0.9] / n_bins, n_bins


@pytest.mark.slow
@pytest.mark.shared_data
def test_calibrated_coverage_on_held_out_images(shared_data):
    """The claimed calibration on the 32 BSDS500 *test* images of the coverage protocol
    (simulated cameras of known NLF, never fitted on; `tools/eval_coverage.py --split test
    --n-images 32 --seed 7`): the 90 % band holds the true σ in 80–97 % of the valid bins,
    the 50 % band in 35–65 %.  Wider than nominal because these photographs carry
    0.85–10 DN of grain of their own, which the estimate measures and the truth omits
    (the misses fall below the band): the nominal claim is the grain-free test's below."""
    from lab.protocols import coverage_cases

    seed = 7
    c50, c90, n_bins = _held_out_coverage(coverage_cases(shared_data, "test", 32, seed), seed)
    assert n_bins > 5000
    assert 0.80 <= c90 <= 0.97, c90
    assert 0.35 <= c50 <= 0.65, c50


@pytest.mark.slow
@pytest.mark.shared_data
def test_calibrated_coverage_on_grain_free_held_out_scenes(shared_data):
    """On grain-free scenes whose truth is the whole noise (the Nam sources, never fitted
    on: the inflation is fitted on the CC60 ones; `tools/eval_coverage.py --split clean
    --n-images 32 --seed 7`), the 90 % band holds the true σ in 85–95 % of the valid
    bins and the 50 % band in 40–60 %."""
    seed = 7
    cases = _eval_coverage().clean_cases(shared_data, 32, seed, "nam")
    c50, c90, n_bins = _held_out_coverage(cases, seed)
    assert n_bins > 5000
    assert 0.85 <= c90 <= 0.95, c90
    assert 0.40 <= c50 <= 0.60, c50
