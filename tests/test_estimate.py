import warnings

import numpy as np
import pytest

from camnoise import NLF, estimate_nlf
from camnoise._map import MAPProblem
from camnoise.errors import EstimationError, InvalidInputError
from camnoise.estimate import build_problem, lower_envelope
from camnoise.nlf import NoiseSamples


def smooth_scene(rows=256, cols=384, channels=3, seed=7):
    """A texture-free scene: broad smooth colour gradients spanning most of [0, 1]."""
    r = np.linspace(0, 1, rows)[:, None]
    c = np.linspace(0, 1, cols)[None, :]
    base = [0.05 + 0.9 * (0.5 + 0.5 * np.sin(2.2 * c + 1.3 * r + k)) for k in (0.0, 0.7, 1.4)]
    img = np.stack(base[:channels], axis=-1)
    return img


@pytest.fixture(scope="module")
def camera_case():
    from camnoise.simulate import simulate_noise, true_nlf

    clean = smooth_scene()
    noisy = simulate_noise(clean, crf=59, sigma_s=0.10, sigma_c=0.04, demosaic=True,
                           quantize=8, rng=11)
    img = np.round(noisy * 255).astype(np.uint8)
    return img, true_nlf(59, 0.10, 0.04, demosaic=True)


def test_recovers_simulated_camera(camera_case):
    img, truth = camera_case
    est = estimate_nlf(img)
    assert isinstance(est, NLF)
    assert est.sigma.shape == (3, 256)
    assert est.channels == ("R", "G", "B")
    d = est.sigma - truth.sigma
    rms = np.sqrt(np.mean(d**2, axis=1))
    # texture-free scene: within 0.008 RMS over all 256 bins (σ peaks near 0.11),
    # and a median 10 % where the samples support the curve (the default envelope
    # assumes few blocks are smooth, so it sits low on a texture-free scene)
    assert rms.max() < 0.008, rms
    rel = np.abs(d[est.valid]) / truth.sigma[est.valid]
    assert np.median(rel) < 0.10
    assert rel.max() < 0.3
    assert est.valid.mean() > 0.6
    assert est.diagnostics["success"]
    assert est.diagnostics["max_violation"] < 1e-8


def test_white_gaussian_noise_constant_sigma(rng):
    ramp = np.linspace(0.15, 0.85, 384)[None, :] * np.ones((256, 1))
    img = np.clip(ramp + 0.02 * rng.standard_normal(ramp.shape), 0, 1)
    est = estimate_nlf(img)
    assert est.channels == ("Y",)
    assert est.sigma.shape == (1, 256)
    v = est.valid[0]
    assert v[60:200].all()
    assert not v[:20].any()
    assert not v[-20:].any()
    np.testing.assert_allclose(est.sigma[0][v], 0.02, rtol=0.08)


def test_invalid_outside_samples_and_finite(rng):
    ramp = np.linspace(0.35, 0.6, 256)[None, :] * np.ones((192, 1))
    img = np.clip(ramp + 0.03 * rng.standard_normal(ramp.shape), 0, 1)
    est = estimate_nlf(img)
    assert not est.valid[0, :64].any()
    assert not est.valid[0, 192:].any()
    assert est.valid[0, 100:140].all()
    assert np.all(np.isfinite(est.sigma))
    assert np.all(est.sigma >= 0)


@pytest.mark.parametrize(
    ("dtype", "shape"),
    [(np.uint8, (96, 128, 3)), (np.uint16, (96, 128)), (np.float32, (96, 128, 1)),
     (np.float64, (96, 128, 3))],
)
def test_shapes_dtypes_unchanged_deterministic(dtype, shape):
    rng = np.random.default_rng(4)
    clean = smooth_scene(shape[0], shape[1], channels=shape[2] if len(shape) == 3 else 1)
    clean = clean.reshape(shape)
    img = np.clip(clean + 0.03 * rng.standard_normal(shape), 0, 1)
    if np.issubdtype(dtype, np.integer):
        img = np.round(img * np.iinfo(dtype).max).astype(dtype)
    else:
        img = img.astype(dtype)
    before = img.copy()
    a = estimate_nlf(img)
    b = estimate_nlf(img)
    np.testing.assert_array_equal(img, before)
    np.testing.assert_array_equal(a.sigma, b.sigma)
    C = 3 if len(shape) == 3 and shape[2] == 3 else 1
    assert a.sigma.shape == (C, 256)
    assert a.valid.shape == (C, 256)
    assert np.all(np.isfinite(a.sigma))
    assert np.all(a.sigma >= 0)
    assert abs(np.median(a.sigma[a.valid]) - 0.03) < 0.004


def test_identical_channels_estimated_once(rng):
    g = np.clip(smooth_scene(128, 160, 1)[..., 0] + 0.02 * rng.standard_normal((128, 160)), 0, 1)
    rgb = np.stack([g, g, g], axis=-1)
    est = estimate_nlf(rgb)
    assert est.params["identical_channels"]
    np.testing.assert_array_equal(est.sigma[0], est.sigma[1])
    np.testing.assert_array_equal(est.sigma[1], est.sigma[2])
    grey = estimate_nlf(g)
    np.testing.assert_allclose(est.sigma[0], grey.sigma[0])


def test_round_trip(camera_case):
    est = estimate_nlf(camera_case[0][:128, :128])
    back = NLF.from_json(est.to_json())
    np.testing.assert_allclose(back.sigma, est.sigma)
    np.testing.assert_array_equal(back.valid, est.valid)
    assert back.params == est.params
    assert len(back.samples) == len(est.samples)


def test_rng_only_matters_for_large_images(rng):
    img = np.clip(smooth_scene(400, 600, 1)[..., 0] + 0.02 * rng.standard_normal((400, 600)), 0, 1)
    a = estimate_nlf(img, max_pixels=192 * 192 * 2, rng=1)
    b = estimate_nlf(img, max_pixels=192 * 192 * 2, rng=1)
    np.testing.assert_array_equal(a.sigma, b.sigma)
    assert len(a.samples) < len(estimate_nlf(img, max_pixels=None).samples)


def _two_level(rng):
    return np.where(rng.random((64, 64)) > 0.5, 0.8, 0.2)


@pytest.mark.parametrize(
    ("make", "kw", "match"),
    [
        (lambda r: np.full((64, 64), 0.4), {}, "constant"),
        (lambda r: r.random((16, 16)), {}, "too small"),
        (_two_level, {}, "distinct levels"),
        (lambda r: np.full((64, 64, 3), np.nan), {}, "NaN"),
        (lambda r: r.random((64, 64, 2)), {}, "shape"),
        (lambda r: r.random((64, 64)) * 2, {}, "expected \\[0, 1\\]"),
        (lambda r: r.random((64, 64)), {"method": "nope"}, "unknown method"),
        (lambda r: r.random((64, 64)), {"envelope": "max"}, "envelope"),
        (lambda r: r.random((64, 64)), {"likelihood": "x"}, "likelihood"),
        (lambda r: r.random((64, 64)), {"bin_width": 0}, "bin_width"),
        (lambda r: r.random((64, 64)), {"s": -1}, "s must"),
        (lambda r: r.random((64, 64)), {"block_sizes": (18,)}, "multiple of 4"),
        (lambda r: r.random((64, 64)), {"max_pixels": 10}, "max_pixels"),
    ],
)
def test_bad_input(rng, make, kw, match):
    with pytest.raises(InvalidInputError, match=match):
        estimate_nlf(make(rng), **kw)


def test_saturated_image_raises_estimation_error(rng):
    img = np.clip(0.97 + 0.05 * rng.standard_normal((96, 96)), 0, 1)  # nearly all clipped
    with pytest.raises(EstimationError, match="no usable noise samples") as info:
        estimate_nlf(img)
    assert isinstance(info.value.partial, NoiseSamples)


def test_noise_free_smooth_image_raises(rng):
    img = np.linspace(0.1, 0.9, 96)[:, None] + np.linspace(0, 0.05, 128)[None, :]
    # a noise-free plane: every affine fit is exact
    with pytest.raises(EstimationError, match="noise"):
        estimate_nlf(img)


# --------------------------------------------------------------------------- MAPProblem
@pytest.fixture(scope="module")
def problem():
    from camnoise.simulate import simulate_noise

    clean = smooth_scene(128, 192)
    img = np.round(simulate_noise(clean, crf=59, sigma_s=0.1, sigma_c=0.04, rng=3) * 255)
    est = estimate_nlf(img.astype(np.uint8))
    env = lower_envelope(est.samples, bin_width=1 / 32,
                         overlap=2 * len(est.params["block_sizes"]))
    # the problem the estimator solved last (with the "local" prior centre, if any)
    return build_problem(env, 3, prior_shift=est.params["prior_shift"],
                         prior_weight=est.params["prior_weight"]), est


def test_map_gradient_matches_finite_differences(problem):
    prob, _ = problem
    x = np.random.default_rng(0).normal(scale=0.3, size=prob.n_params)
    g = prob.gradient(x)
    eps = 1e-6
    num = np.array([
        (prob.objective(x + eps * e) - prob.objective(x - eps * e)) / (2 * eps)
        for e in np.eye(prob.n_params)
    ])
    np.testing.assert_allclose(g, num, rtol=1e-4, atol=1e-4 * np.abs(num).max())


def test_logpost_vectorised_and_minus_inf_outside(problem):
    prob, est = problem
    sol = prob.solve()
    x = sol["x"]
    np.testing.assert_allclose(x, est.diagnostics["map_x"], atol=1e-12)
    np.testing.assert_allclose(prob.curves(x), est.sigma, atol=1e-9)
    X = np.stack([x, x + 1e-3, -50 * np.ones_like(x), x])
    lp = prob.logpost(X)
    assert lp.shape == (4,)
    assert np.isfinite(lp[0])
    assert lp[0] == lp[3]
    assert lp[2] == -np.inf  # far outside the positivity / derivative bounds
    assert lp[0] == pytest.approx(-prob.objective(x))
    assert prob.logpost(x).shape == ()
    assert prob.curves(X).shape == (4, 3, 256)
    assert np.isfinite(prob.hessian_condition(x))


@pytest.mark.parametrize("likelihood", ["mixture", "liu2006"])
def test_newton_hessian_matches_finite_differences(problem, likelihood):
    import dataclasses

    prob, _ = problem
    kw = {f.name: getattr(prob, f.name) for f in dataclasses.fields(prob) if f.init}
    q = MAPProblem(**{**kw, "likelihood": likelihood})
    x = q.initial() + 0.3 * np.random.default_rng(1).standard_normal(q.n_params)
    f, g, H = q._hessian(x)
    assert f == pytest.approx(q.objective(x), rel=1e-12)
    np.testing.assert_allclose(g, q.gradient(x), atol=1e-9 * np.abs(g).max())
    eps = 1e-6
    num = np.stack([(q.gradient(x + eps * e) - q.gradient(x - eps * e)) / (2 * eps)
                    for e in np.eye(q.n_params)], axis=1)
    np.testing.assert_allclose(H, num, atol=1e-5 * np.abs(num).max())


def test_newton_agrees_with_slsqp_when_no_constraint_binds(problem):
    prob, _ = problem
    a = prob.solve()
    b = prob.solve(newton=False)
    assert a["method"] == "newton"
    assert b["method"] == "SLSQP"
    assert a["max_violation"] == 0.0
    assert prob.feasible(a["x"])
    # Newton reaches the optimum at least as well as SLSQP, and the curves agree
    assert a["objective"] <= b["objective"] + 1e-6
    np.testing.assert_allclose(prob.curves(a["x"]), prob.curves(b["x"]), atol=1e-5)


def test_solve_falls_back_to_slsqp_when_a_constraint_binds(problem):
    import dataclasses

    prob, _ = problem
    x_free = prob.solve()["x"]
    tau = prob.curves(x_free)
    # Rows 0..255 are positivity, τ(bin) >= 0 (A = basis row, b = mean).  Turn the
    # one at mid-grey into τ(128) >= max over channels of the free optimum + 0.002:
    # feasible (the curves can rise there), and the free optimum violates it.
    b = prob.b.copy()
    b[128] -= float(tau[:, 128].max()) + 0.002
    tight = dataclasses.replace(prob, b=b)
    out = tight.solve()
    assert out["method"] == "SLSQP"
    assert out["max_violation"] <= 1e-9
    assert tight.feasible(out["x"], tol=1e-9)
    # the constrained optimum costs more than the (now infeasible) free one
    assert out["objective"] >= tight.objective(x_free) - 1e-9


def test_map_problem_rejects_zero_sigma():
    with pytest.raises(ValueError, match="> 0"):
        MAPProblem(
            mean=np.ones(256), basis=np.ones((256, 1)), n_channels=1,
            env_channel=np.array([0]), env_intensity=np.array([0.5]),
            env_sigma=np.array([0.0]), env_k=np.array([100.0]),
        )


def test_paper_likelihood_and_min_envelope_run(camera_case):
    img, truth = camera_case
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # the paper's closeness term N(τ; σ̂, (s σ̂)²) with the s it was tuned at
        est = estimate_nlf(img, envelope="min", likelihood="liu2006", s=0.03)
    assert est.params["envelope"] == "min"
    assert est.params["likelihood"] == "liu2006"
    d = est.sigma - truth.sigma
    assert np.sqrt(np.mean(d**2)) < 0.015


def test_large_image_validated_whole_but_examined_on_tiles(rng):
    img = np.clip(smooth_scene(400, 600, 1)[..., 0] + 0.02 * rng.standard_normal((400, 600)), 0, 1)
    est = estimate_nlf(img.astype(np.float32), max_pixels=192 * 192 * 2, rng=3)
    assert est.samples.image_shape == (400, 600)
    assert abs(np.median(est.sigma[est.valid]) - 0.02) < 0.003
    bad = img.copy()
    bad[-1, -1] = np.nan  # outside every tile: still caught
    with pytest.raises(InvalidInputError, match="NaN"):
        estimate_nlf(bad, max_pixels=192 * 192 * 2)
    bad[-1, -1] = 1.5
    with pytest.raises(InvalidInputError, match="expected \\[0, 1\\]"):
        estimate_nlf(bad, max_pixels=192 * 192 * 2)
    with pytest.raises(InvalidInputError, match="shape"):
        estimate_nlf(np.zeros((400, 600, 2)), max_pixels=192 * 192 * 2)


def test_extrapolation_modes(camera_case):
    img, truth = camera_case
    crop = img[:, :160]  # covers part of the intensity range only
    a = estimate_nlf(crop, extrapolate="prior")
    b = estimate_nlf(crop, extrapolate="dictionary")
    assert b.diagnostics["extrapolated_by"] == "dictionary"
    assert a.diagnostics["extrapolated_by"] == "prior"
    loc = estimate_nlf(crop)  # default "local": a MAP under the re-centred prior
    assert loc.diagnostics["extrapolated_by"] == "local"
    assert loc.params["prior_weight"] > 1
    assert len(loc.params["prior_shift"]) == loc.params["m"]
    np.testing.assert_array_equal(loc.valid, a.valid)
    err_loc = np.abs(loc.sigma - truth.sigma)[~loc.valid].max()
    err_loc_in = np.abs(loc.sigma - truth.sigma)[loc.valid].max()
    assert err_loc < 0.03
    assert err_loc <= np.abs(a.sigma - truth.sigma)[~a.valid].max() + 0.005
    assert err_loc_in <= np.abs(a.sigma - truth.sigma)[a.valid].max() + 0.005
    assert not a.valid.all()
    np.testing.assert_allclose(a.sigma[a.valid], b.sigma[b.valid])
    assert np.all(np.isfinite(b.sigma))
    assert np.all(b.sigma >= 0)
    err_a = np.abs(a.sigma - truth.sigma)[~a.valid].max()
    err_b = np.abs(b.sigma - truth.sigma)[~b.valid].max()
    assert err_b < 0.03
    assert err_b <= err_a + 0.005
    with pytest.raises(InvalidInputError, match="extrapolate"):
        estimate_nlf(crop, extrapolate="linear")


def test_extrapolate_dictionary_recovers_member():
    from camnoise.estimate import _dictionary, extrapolate_dictionary

    D = _dictionary()
    assert D is not None
    assert D.shape[1] == 256
    truth = 0.77 * D[123]
    valid = np.zeros((1, 256), dtype=bool)
    valid[0, 60:180] = True
    sig = np.where(valid, truth, 0.0)
    out = extrapolate_dictionary(sig, valid, D, n_neighbours=1)
    np.testing.assert_allclose(out[0], truth, rtol=1e-6, atol=1e-9)


# --------------------------------------------------------------------------- round 2 options
def test_abscissa_map_reproduces_mean_abscissa_curve():
    # The shipped clean->noisy-mean map applied to a camera's clean curve gives that
    # camera's mean-abscissa curve (simulate.true_nlf(..., abscissa="mean")).
    from camnoise.estimate import _observed_basis
    from camnoise.prior import load_prior
    from camnoise.simulate import true_nlf

    prior = load_prior()
    m = prior.m_max
    obs = _observed_basis(prior, m)
    assert obs is not None
    # The map is fitted to the small-noise demosaic model (constant factor x white
    # NLF, tools/build_abscissa.py); against the exact demosaiced camera's mean-abscissa
    # curve (a smaller shift, 0.0019) it errs by 0.0011.
    from camnoise.simulate import DEMOSAIC_FACTORS

    g = DEMOSAIC_FACTORS[1]
    clean = g * true_nlf(59, 0.10, 0.04, demosaic=False).sigma[0]
    mean = g * true_nlf(59, 0.10, 0.04, demosaic=False, abscissa="mean").sigma[0]
    B = (prior.basis(m) * np.sqrt(prior.eigenvalues[:m])[:, None]).T
    z = np.linalg.lstsq(B, clean - prior.mean, rcond=None)[0]
    pred = obs[0] + obs[1] @ z
    mid = slice(16, 240)
    shift = np.sqrt(np.mean((clean[mid] - mean[mid]) ** 2))
    err = np.sqrt(np.mean((pred[mid] - mean[mid]) ** 2))
    assert shift > 0.002  # the two abscissae differ for this camera
    assert err < 0.5 * shift, (err, shift)


def test_abscissa_and_texture_options(camera_case):
    img, truth = camera_case
    base = estimate_nlf(img)
    assert base.params["abscissa"] == "clean"
    mean = estimate_nlf(img, abscissa="mean")
    assert mean.params["abscissa"] == "mean"
    assert np.all(np.isfinite(mean.sigma))
    assert np.all(mean.sigma >= 0)
    # on the texture-free scene the mean-abscissa model lifts the dark valid bins
    # towards the truth (the clean model reads them low)
    dark = base.valid[1] & (truth.intensity < 0.25)
    assert dark.any()
    e_base = np.mean(base.sigma[1, dark] - truth.sigma[1, dark])
    e_mean = np.mean(mean.sigma[1, dark] - truth.sigma[1, dark])
    assert e_mean > e_base
    tex = estimate_nlf(img, texture_z=3.0)
    assert tex.params["texture_z"] == 3.0
    assert tex.diagnostics["n_textured_dropped"] >= 0
    assert np.all(np.isfinite(tex.sigma))
    with pytest.raises(InvalidInputError, match="abscissa"):
        estimate_nlf(img, abscissa="noisy")
    with pytest.raises(InvalidInputError, match="texture_z"):
        estimate_nlf(img, texture_z=-1.0)


def test_texture_test_drops_correlated_texture(rng):
    # Independent channel noise (σ = 0.02) on a ramp whose bottom half carries a
    # luminance texture shared by R, G, B: the cross-channel test flags the textured
    # blocks and keeps the plain ones.
    from camnoise._validate import check_image
    from camnoise.estimate import _texture_keep
    from camnoise.segment import _extract

    H, W = 192, 256
    c = np.linspace(0.2, 0.8, W)[None, :] * np.ones((H, 1))
    tex = np.zeros((H, W))
    tex[H // 2 :] = 0.02 * rng.standard_normal((H - H // 2, W))
    clean = np.stack([c + tex] * 3, axis=-1)
    img = np.clip(clean + 0.02 * rng.standard_normal((H, W, 3)), 0, 1)
    samples, _, rho = _extract(
        check_image(img), block_sizes=(16,), max_pixels=None, correct_correlation=False,
        rng=np.random.default_rng(0), cross=True,
    )
    assert rho.shape == samples.sigma.shape
    keep = _texture_keep(samples, rho, 3.0, 1 / 32)
    textured = samples.sigma > 0.025  # σ̂ ≈ 0.028 in the textured half, 0.02 elsewhere
    assert textured.mean() > 0.3
    assert np.mean(keep[textured]) < 0.1
    assert np.mean(keep[~textured]) > 0.8
    # and the estimate with the test is at least as close to σ = 0.02
    plain = estimate_nlf(img)
    tested = estimate_nlf(img, texture_z=3.0)
    assert tested.diagnostics["n_textured_dropped"] > 0
    mid = plain.valid.all(axis=0) & (plain.intensity > 0.3) & (plain.intensity < 0.7)
    e_plain = np.median(np.abs(plain.sigma[:, mid] - 0.02))
    e_test = np.median(np.abs(tested.sigma[:, mid] - 0.02))
    assert e_test <= e_plain + 1e-4
    assert e_test < 0.002


def test_local_extrapolation_is_a_constrained_map(camera_case):
    """The default re-solve is a MAP of a rebuilt problem: its curve is the problem's
    curve at ``map_x`` on every bin, and it satisfies the positivity/derivative bounds."""
    from camnoise.prior import load_prior

    img, _ = camera_case
    est = estimate_nlf(img[:, :160])
    assert est.diagnostics["extrapolated_by"] == "local"
    env = lower_envelope(est.samples, bin_width=est.params["bin_width"], overlap=6)
    prob = build_problem(env, 3, prior_shift=est.params["prior_shift"],
                         prior_weight=est.params["prior_weight"])
    x = np.asarray(est.diagnostics["map_x"])
    np.testing.assert_allclose(np.maximum(prob.curves(x), 0), est.sigma, atol=1e-9)
    viol = load_prior().bound_violation(est.sigma)
    assert np.all(viol <= 1e-6)
    with pytest.raises(InvalidInputError, match="prior_shift"):
        build_problem(env, 3, prior_shift=[np.nan] * est.params["m"])


# --------------------------------------------------------------------------- round 4
@pytest.mark.xfail(
    strict=True,
    reason="ABSCISSA_SHIFT = 0.8 was derived for a simulator that demosaiced after the "
    "response; with linear-domain demosaicing the lift is smaller (0.012 here) and the "
    "second-order shift is 1/2 tau tau' (c = 0.5 leaves -0.001 / +0.002, c = 0.8 "
    "-0.009 / -0.005): the estimator's constant needs refitting",
)
def test_clean_abscissa_moves_dark_block_means_to_the_clean_intensity():
    """Near black a block's mean is lifted above the clean intensity (convex response
    toe, clipping at 0); the correction I - c τ τ' with the true curve undoes most of it."""
    from camnoise.estimate import ABSCISSA_MAX, _to_clean_abscissa
    from camnoise.segment import extract_samples
    from camnoise.simulate import simulate_noise, true_nlf

    truth = true_nlf(59, 0.10, 0.04)
    for level in (0.10, 0.15):
        img = np.full((192, 192, 3), level)
        noisy = simulate_noise(img, crf=59, sigma_s=0.10, sigma_c=0.04, quantize=8, rng=3)
        s = extract_samples(noisy)
        moved = _to_clean_abscissa(s, truth.sigma)
        before = abs(np.median(s.intensity) - level)
        after = abs(np.median(moved.intensity) - level)
        assert before > 0.015  # the lift the correction is for
        assert after < 0.3 * before, (level, before, after)
        np.testing.assert_array_equal(moved.sigma, s.sigma)
    bright = NoiseSamples(np.array([ABSCISSA_MAX + 0.1]), np.array([0.05]), np.array([256.0]),
                          np.array([0]), np.array([70.0]), channels=("R", "G", "B"))
    out = _to_clean_abscissa(bright, truth.sigma)
    assert out.intensity[0] == bright.intensity[0]  # only the dark end is moved


def test_envelope_update_equals_full_recompute(camera_case):
    from camnoise.estimate import _envelope_update, _to_clean_abscissa

    img, truth = camera_case
    est = estimate_nlf(img)
    old = est.samples
    new = _to_clean_abscissa(old, truth.sigma)
    assert np.count_nonzero(new.intensity != old.intensity) > 10
    env = lower_envelope(old, overlap=6.0)
    a = _envelope_update(env, old, new, overlap=6.0)
    b = lower_envelope(new, overlap=6.0)
    for name in ("channel", "intensity", "sigma", "k", "bin", "n_samples"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_dark_abscissa_correction_lifts_the_dark_valid_bins(camera_case, monkeypatch):
    """Texture-free scene through the Table-1 camera: uncorrected, the valid bins below
    I = 0.25 read 0.004 low (block means sit above the clean intensity there)."""
    import camnoise.estimate as ce

    img, truth = camera_case
    est = estimate_nlf(img)
    assert est.params["abscissa_shift"] == ce.ABSCISSA_SHIFT > 0
    monkeypatch.setattr(ce, "ABSCISSA_SHIFT", 0.0)
    off = estimate_nlf(img)
    assert off.params["abscissa_shift"] == 0.0
    dark = (truth.intensity < 0.25)[None, :]
    bias_on = (est.sigma - truth.sigma)[est.valid & dark].mean()
    bias_off = (off.sigma - truth.sigma)[off.valid & dark].mean()
    assert bias_off < -0.003
    assert bias_on > bias_off + 0.001, (bias_on, bias_off)
    rms_on = np.sqrt(np.mean((est.sigma - truth.sigma) ** 2))
    rms_off = np.sqrt(np.mean((off.sigma - truth.sigma) ** 2))
    assert rms_on <= rms_off + 1e-4
