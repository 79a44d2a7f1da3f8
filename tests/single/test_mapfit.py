"""The MAP problem (eqs. 9–13) and the fit the estimator returns with its result."""

import dataclasses

import numpy as np
import pytest

from camnoise import estimate_nlf
from camnoise.errors import InvalidInputError
from camnoise.single.mapfit import ENVELOPE_CLOSENESS, LIKELIHOOD_METHODS, MapFit, MAPProblem
from camnoise.single.options import LIKELIHOODS, EstimateOptions
from camnoise.single.problem import build_problem


def smooth_scene(rows=128, cols=192):
    r = np.linspace(0, 1, rows)[:, None]
    c = np.linspace(0, 1, cols)[None, :]
    return np.stack([0.05 + 0.9 * (0.5 + 0.5 * np.sin(2.2 * c + 1.3 * r + k))
                     for k in (0.0, 0.7, 1.4)], axis=-1)


@pytest.fixture(scope="module")
def estimate():
    from camnoise.model.simulate import simulate_noise

    img = np.round(simulate_noise(smooth_scene(), crf=59, sigma_s=0.1, sigma_c=0.04, rng=3) * 255)
    return estimate_nlf(img.astype(np.uint8))


@pytest.fixture(scope="module")
def problem(estimate):
    return estimate.fit.problem


def test_fit_is_the_problem_the_estimator_solved(estimate):
    fit = estimate.fit
    assert isinstance(fit, MapFit)
    # the options it solved with: the defaults, the RGB similarity resolved for this noise
    assert fit.options == EstimateOptions().for_noise(estimate.diagnostics["correlation_area"])
    assert list(fit.options.rgb_similarity) == estimate.params["rgb_similarity_used"]
    np.testing.assert_array_equal(fit.x, estimate.diagnostics["map_x"])
    # the reported curve is the problem's curve at its solution, on every bin
    np.testing.assert_array_equal(fit.curves(), estimate.sigma)
    assert fit.envelope.sigma.size == estimate.diagnostics["n_envelope"]
    np.testing.assert_array_equal(fit.problem.env_sigma, fit.envelope.sigma)
    # the solution is the optimum of that problem: the solver finds it again
    again = fit.problem.solve()
    np.testing.assert_allclose(again["x"], fit.x, atol=1e-12)
    assert not fit.x.flags.writeable


def test_local_extrapolation_is_a_constrained_map(estimate):
    from camnoise.model.prior import load_prior

    assert estimate.diagnostics["extrapolated_by"] == "local"
    assert estimate.params["prior_weight"] > 1
    assert estimate.fit.problem.prior_weight == estimate.params["prior_weight"]
    viol = load_prior().bound_violation(estimate.sigma)
    assert np.all(viol <= 1e-6)
    assert bool(estimate.fit.problem.feasible(estimate.fit.x))


def test_gradient_matches_finite_differences(problem):
    x = np.random.default_rng(0).normal(scale=0.3, size=problem.n_params)
    g = problem.gradient(x)
    eps = 1e-6
    num = np.array([
        (problem.objective(x + eps * e) - problem.objective(x - eps * e)) / (2 * eps)
        for e in np.eye(problem.n_params)
    ])
    np.testing.assert_allclose(g, num, rtol=1e-4, atol=1e-4 * np.abs(num).max())


def test_likelihood_plus_prior_is_minus_the_objective(problem, estimate):
    x = estimate.fit.x
    X = np.stack([x, x + 1e-3, -50 * np.ones_like(x), x])
    parts = problem.log_likelihood(X) + problem.log_prior(X)
    assert parts.shape == (4,)
    assert parts[0] == parts[3]
    assert parts[0] == pytest.approx(-problem.objective(x))
    ok = problem.feasible(X, tol=1e-12)
    np.testing.assert_array_equal(ok, [True, True, False, True])  # far outside the bounds
    # the prior is the quadratic -½‖z‖² w plus the RGB similarity: ≤ 0, 0 at the centre
    assert problem.log_prior(np.zeros((1, x.size)))[0] == 0.0
    assert np.all(problem.log_prior(X) <= 0)
    assert problem.curves(X).shape == (4, 3, 256)


@pytest.mark.parametrize("likelihood", ["mixture", "liu2006"])
def test_newton_hessian_matches_finite_differences(problem, likelihood):
    q = dataclasses.replace(problem, likelihood=likelihood)
    x = q.initial() + 0.3 * np.random.default_rng(1).standard_normal(q.n_params)
    f, g, H = q._hessian(x)
    assert f == pytest.approx(q.objective(x), rel=1e-12)
    np.testing.assert_allclose(g, q.gradient(x), atol=1e-9 * np.abs(g).max())
    eps = 1e-6
    num = np.stack([(q.gradient(x + eps * e) - q.gradient(x - eps * e)) / (2 * eps)
                    for e in np.eye(q.n_params)], axis=1)
    np.testing.assert_allclose(H, num, atol=1e-5 * np.abs(num).max())


def test_newton_agrees_with_the_active_set_when_no_constraint_binds(problem):
    a = problem.solve()
    b = problem.solve(newton=False)
    assert a["method"] == "newton"
    assert b["method"] == "active-set"
    assert b["success"]
    assert b["n_constraints_used"] == 0
    assert a["max_violation"] == 0.0
    assert problem.feasible(a["x"])
    # both reach the same optimum
    assert abs(a["objective"] - b["objective"]) <= 1e-9
    np.testing.assert_allclose(problem.curves(a["x"]), problem.curves(b["x"]), atol=1e-7)


def test_solve_uses_the_active_set_when_a_constraint_binds(problem):
    from scipy.optimize import minimize

    x_free = problem.solve()["x"]
    tau = problem.curves(x_free)
    # Rows 0..255 are positivity, τ(bin) >= 0 (A = basis row, b = mean).  Turn the
    # one at mid-grey into τ(128) >= max over channels of the free optimum + 0.002:
    # feasible (the curves can rise there), and the free optimum violates it.
    b = problem.b.copy()
    b[128] -= float(tau[:, 128].max()) + 0.002
    tight = dataclasses.replace(problem, b=b)
    assert not tight.feasible(x_free)
    out = tight.solve()
    assert out["method"] == "active-set"
    assert out["success"]
    assert out["max_violation"] <= 1e-12
    assert tight.feasible(out["x"], tol=1e-12)
    # the constrained optimum costs more than the (now infeasible) free one
    assert out["objective"] >= tight.objective(x_free) - 1e-9
    # and no more than an independent solver's (SLSQP at a tight tolerance)
    A, bb = tight.constraint_matrix()
    ref = minimize(lambda v: (tight.objective(v), tight.gradient(v)), out["x"] * 0.9, jac=True,
                   method="SLSQP", options={"ftol": 1e-12, "maxiter": 500},
                   constraints=[{"type": "ineq", "fun": lambda v: A @ v + bb,
                                 "jac": lambda v: A}])
    assert out["objective"] <= ref.fun + 1e-9
    np.testing.assert_allclose(tight.curves(out["x"]), tight.curves(ref.x), atol=1e-5)


def _quadratic(A, b, origin, m=2):
    """A prior-only problem (no envelope points): objective ½‖x‖², constraints A x + b ≥ 0."""
    none = np.zeros(0)
    return MAPProblem(mean=np.full(256, 0.01), basis=np.full((256, m), 1e-3), n_channels=1,
                      env_channel=none.astype(int), env_intensity=none, env_sigma=none,
                      env_k=none, A=np.asarray(A, float), b=np.asarray(b, float),
                      origin=np.asarray(origin, float))


def test_active_set_finds_the_projection_onto_a_half_plane():
    # min ½‖x‖² s.t. a·x ≥ 1: x* = a / ‖a‖², the constraint active
    a = np.array([1.0, 2.0])
    out = _quadratic([a], [-1.0], 2 * a).solve()
    assert out["method"] == "active-set"
    assert out["success"]
    assert out["n_constraints_used"] == 1
    np.testing.assert_allclose(out["x"], a / (a @ a), atol=1e-10)


def test_active_set_releases_a_constraint_with_a_negative_multiplier():
    # x0 ≥ 1 (active at the optimum (1, 0)); x1 ≥ −3 and x1 ≤ 5 inactive.  Started on
    # x1 = −3, that constraint is active at first and must be released.
    A = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    b = np.array([-1.0, 3.0, 5.0])
    q = _quadratic(A, b, [2.0, -3.0])
    x, conv, _, _, n_act = q._active_set(np.array([2.0, -3.0]), A, b)
    assert conv
    assert n_act == 1
    np.testing.assert_allclose(x, [1.0, 0.0], atol=1e-10)


def test_every_likelihood_option_has_its_method():
    assert tuple(LIKELIHOOD_METHODS) == LIKELIHOODS


def test_map_problem_rejects_zero_sigma_and_bad_likelihood():
    kw = {"mean": np.ones(256), "basis": np.ones((256, 1)), "n_channels": 1,
          "env_channel": np.array([0]), "env_intensity": np.array([0.5]),
          "env_k": np.array([100.0])}
    with pytest.raises(ValueError, match="> 0"):
        MAPProblem(**kw, env_sigma=np.array([0.0]))
    with pytest.raises(InvalidInputError, match="likelihood must be one of"):
        MAPProblem(**kw, env_sigma=np.array([0.01]), likelihood="gauss")


def test_build_problem_follows_the_options(estimate):
    env = estimate.fit.envelope
    o = EstimateOptions(likelihood="liu2006", rgb_similarity=(0.0, 5.0), components=3)
    prob = build_problem(env, 3, options=o)
    assert (prob.likelihood, prob.rgb_similarity, prob.m) == ("liu2006", (0.0, 5.0), 3)
    assert prob.envelope_closeness == ENVELOPE_CLOSENESS
    with pytest.raises(InvalidInputError, match="prior_shift"):
        build_problem(env, 3, prior_shift=[np.nan] * estimate.params["components"])


def test_map_fit_checks_its_coefficients(problem, estimate):
    with pytest.raises(ValueError, match="coefficients"):
        MapFit(problem=problem, x=np.zeros(problem.n_params + 1),
               envelope=estimate.fit.envelope, options=EstimateOptions())
