"""Posterior NLF bands by Markov chain Monte Carlo, calibrated on held-out images.

:func:`sample_posterior` samples the MAP problem's posterior with
:mod:`camnoise.single.sampler` and maps every draw through :mod:`camnoise.single.bands`.
Calibration of the ``DEFAULT_*`` constants: ``docs/single-image-estimator.md``.

References
----------
C. Liu, W. T. Freeman, R. Szeliski and S. B. Kang, "Noise Estimation from a
Single Image", CVPR 2006, eqs. 9–13, doi:10.1109/CVPR.2006.207.
D. Foreman-Mackey et al., "emcee: The MCMC Hammer", PASP 125, 2013,
doi:10.1086/670067.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from camnoise._typing import RNGLike
from camnoise._validate import as_rng, check_positive
from camnoise.errors import CamnoiseWarning, EstimationError, InvalidInputError
from camnoise.io import Frame
from camnoise.nlf import N_BINS, NLF, NoiseSamples, PosteriorNLF
from camnoise.single import bands
from camnoise.single.estimate import estimate_nlf
from camnoise.single.mapfit import MapFit, MAPProblem, as_rows, single_threaded_blas
from camnoise.single.options import EstimateOptions
from camnoise.single.processed import ratio_of
from camnoise.single.raw import RawFit, sample_raw_posterior
from camnoise.single.sampler import Target, curvature_scale, laplace_cov, run_chain

__all__ = [
    "DEFAULT_DISCREPANCY_GAIN", "DEFAULT_DISCREPANCY_REFERENCE", "DEFAULT_DISCREPANCY_SKEW",
    "DEFAULT_ERROR_CORRELATION", "DEFAULT_EXTRAPOLATION_GROWTH", "DEFAULT_INFLATION",
    "DEFAULT_MODEL_ERROR", "DEFAULT_WALKERS", "PosteriorOptions", "sample_posterior",
]

DEFAULT_INFLATION = 1.45
"""c: the calibrated scale of each draw's deviation from the per-bin median."""
DEFAULT_ERROR_CORRELATION = 0.15
"""ℓ: intensity range over which envelope points share their model error."""
DEFAULT_DISCREPANCY_GAIN = 0.5
"""λ₁ of the processing discrepancy ``λ = λ₁ max(0, ln(A / A₀))``."""
DEFAULT_DISCREPANCY_REFERENCE = 7.24
"""A₀: the correlation area of demosaiced, otherwise unprocessed noise, where the
processed-noise correction starts (``exp(processed.AREA_START)``)."""
DEFAULT_DISCREPANCY_SKEW = 3.0
"""κ: the upper half of the discrepancy has scale κλ."""
DEFAULT_EXTRAPOLATION_GROWTH = 12.0
"""g: outside the measured bins deviations are scaled by ``1 + g d``."""
DEFAULT_MODEL_ERROR: float | None = None
"""s of the sampled likelihood; None: the MAP problem's own ``envelope_closeness``."""

_WARN_TAU = 10  # warn when a budget stopped the chain before this many τ

DEFAULT_WALKERS = 32
"""Walkers of the chain: started by importance sampling near the posterior, with an
independence proposal fitted there (``tools/results/speed.md``), 32 give the 3,000
summary draws in the 100 steps the stop rule asks at least.  When that fit fails (a MAP on
a constraint, a Laplace approximation far off) the chain adapts from a ball with
``max(32, 2 d + 2)`` walkers, enough for the differential-evolution moves."""


@dataclass(frozen=True)
class PosteriorOptions:
    """Settings of the posterior sampler, validated once.

    Attributes
    ----------
    n_walkers : int or None
        Walkers (even, at least 8); None: :data:`DEFAULT_WALKERS`.
    max_steps : int
        Step budget of the chain, burn-in included (≥ 100).
    max_seconds : float or None
        Wall-clock budget; None (default) keeps the result reproducible.
    min_tau_multiple : float
        Stop once the post-burn-in length is this many τ of the slowest parameter.
    keep_draws : bool
        Keep ``n_draws`` curve draws (for :meth:`PosteriorNLF.band`).
    n_draws : int
        Curve draws kept (evenly spaced), ≥ 1; more for finer quantiles.
    model_error : float or None
        s of the likelihood, ``e = σ̂ sqrt(1/(2k) + s²)``; None: the estimator's.
    inflation : float
        c ≥ 1: each draw's deviation from the per-bin median is multiplied by c.
    error_correlation : float
        ℓ ≥ 0: model-error variance scaled by the channel's points within ℓ.
    discrepancy_gain, discrepancy_reference : float
        λ₁ ≥ 0 and A₀ > 0: draws scaled by ``exp(λ z)``,
        ``λ = λ₁ max(0, ln(A / A₀))``, A the noise correlation area.
    discrepancy_skew : float
        κ ≥ 1: z > 0 is scaled by κ (the band reaches further up than down).
    extrapolation_growth : float
        g ≥ 0: deviations scaled by ``1 + g d`` at distance d from measured bins.
    bit_depth : int or None
        Bit depth for the band's quantization floor; None: from the image.

    Raises
    ------
    InvalidInputError
        A value of the wrong type or out of range.

    Examples
    --------
    >>> PosteriorOptions(max_steps=2000).inflation
    1.45
    """

    n_walkers: int | None = None
    max_steps: int = 5000
    max_seconds: float | None = None
    min_tau_multiple: float = 50.0
    keep_draws: bool = True
    n_draws: int = 200
    model_error: float | None = DEFAULT_MODEL_ERROR
    inflation: float = DEFAULT_INFLATION
    error_correlation: float = DEFAULT_ERROR_CORRELATION
    discrepancy_gain: float = DEFAULT_DISCREPANCY_GAIN
    discrepancy_reference: float = DEFAULT_DISCREPANCY_REFERENCE
    discrepancy_skew: float = DEFAULT_DISCREPANCY_SKEW
    extrapolation_growth: float = DEFAULT_EXTRAPOLATION_GROWTH
    bit_depth: int | None = None

    def __post_init__(self) -> None:
        def integer(v: object) -> bool:
            return isinstance(v, int | np.integer) and not isinstance(v, bool)

        def number(v: object) -> bool:
            return isinstance(v, int | float | np.floating | np.integer) and not isinstance(
                v, bool)

        nw = self.n_walkers
        if nw is not None and (not integer(nw) or nw < 8 or nw % 2):
            msg = f"n_walkers must be None or an even integer >= 8; got {nw!r}"
            raise InvalidInputError(msg)
        for name, least in (("max_steps", 100), ("n_draws", 1)):
            v = getattr(self, name)
            if not integer(v) or v < least:
                msg = f"{name} must be an integer >= {least}; got {v!r}"
                raise InvalidInputError(msg)
        names = ["min_tau_multiple", "discrepancy_reference"]
        names += [n for n in ("max_seconds", "model_error") if getattr(self, n) is not None]
        for name in names:
            v = getattr(self, name)
            if not number(v):
                msg = f"{name} must be a finite number > 0; got {v!r}"
                raise InvalidInputError(msg)
            check_positive(float(v), name)
        for name, least in (("inflation", 1), ("discrepancy_skew", 1), ("error_correlation", 0),
                            ("discrepancy_gain", 0), ("extrapolation_growth", 0)):
            v = getattr(self, name)
            if not number(v) or not np.isfinite(v) or v < least:
                msg = f"{name} must be a finite number >= {least}, e.g. {least}; got {v!r}"
                raise InvalidInputError(msg)
        b = self.bit_depth
        if b is not None and (not integer(b) or not 1 <= b <= 32):
            msg = f"bit_depth must be None or an integer in 1..32, e.g. 8; got {b!r}"
            raise InvalidInputError(msg)


def sample_posterior(estimate_or_image: Any, *, credibility: float = 0.9, rng: RNGLike = None,
                     prior: Any = None, options: EstimateOptions | None = None,
                     sampler: PosteriorOptions | None = None, progress: bool = False
                     ) -> PosteriorNLF:
    """Sample the posterior over NLFs of one image and return credible bands.

    Parameters
    ----------
    estimate_or_image : NLF, ndarray or Frame
        An estimate from :func:`camnoise.estimate_nlf` (its ``fit`` is
        sampled), or an image, first fitted by :func:`camnoise.estimate_nlf`.
    credibility : float
        Probability mass of the equal-tailed band, in (0, 1).
    rng : int, Generator or None
        Seeds the MAP fit, the starting draws and the chain; the same seed gives
        the same result unless ``sampler.max_seconds`` stops the chain.
    prior, options : NLFPrior, EstimateOptions, optional
        For image input (see :func:`camnoise.estimate_nlf`).
    sampler : PosteriorOptions, optional
        Chain and calibration settings; default ``PosteriorOptions()``.
    progress : bool
        Show a progress bar on stderr.

    Returns
    -------
    PosteriorNLF
        Median, lower and upper band (C, 256), the MAP NLF, diagnostics
        (``stop_reason`` ...) and the thinned draws.

    Raises
    ------
    InvalidInputError
        Bad image or options; an NLF without a fit (deserialized: pass the
        image, with ``options=EstimateOptions.from_params(nlf.params)``);
        ``prior`` or ``options`` with an estimate; :class:`~camnoise.nlf.NoiseSamples`.
    EstimationError
        The MAP fit failed or its solution is infeasible.

    Warns
    -----
    CamnoiseWarning
        The chain stopped on a budget shorter than 10 τ (the band is rough).

    Examples
    --------
    >>> import numpy as np
    >>> g = np.random.default_rng(0)
    >>> ramp = np.linspace(0.2, 0.8, 256)[None, :] * np.ones((128, 1))
    >>> img = np.clip(ramp + 0.02 * g.standard_normal(ramp.shape), 0, 1)
    >>> post = sample_posterior(img, rng=1)
    >>> post.median.shape, post.diagnostics["stop_reason"]
    ((1, 256), 'converged')
    >>> lo, hi = post.lower[0, 128], post.upper[0, 128]
    >>> bool(lo < 0.02 < hi)
    True
    """
    sopts = PosteriorOptions() if sampler is None else sampler
    if not isinstance(credibility, int | float) or not 0.0 < float(credibility) < 1.0:
        msg = f"credibility must be a number in (0, 1), e.g. 0.9; got {credibility!r}"
        raise InvalidInputError(msg)
    gen = as_rng(rng)
    t0 = time.perf_counter()
    map_nlf = _estimate_of(estimate_or_image, gen, prior, options)
    bits = sopts.bit_depth if sopts.bit_depth is not None else _input_bits(estimate_or_image)
    t_map = time.perf_counter() - t0
    if isinstance(map_nlf.fit, RawFit):
        return sample_raw_posterior(map_nlf, credibility=float(credibility), rng=gen,
                                    sampler=sopts, progress=progress)
    with single_threaded_blas():
        target = _target(map_nlf, sopts.model_error, sopts.error_correlation)
        model, band_info = bands.band_model(
            map_nlf, inflation=float(sopts.inflation), gain=float(sopts.discrepancy_gain),
            reference=float(sopts.discrepancy_reference),
            growth=float(sopts.extrapolation_growth), bits=bits,
            seed=int(gen.integers(2**63 - 1)), skew=float(sopts.discrepancy_skew))
        med, lo, hi, draws, diag = _sample_target(
            target, credibility=float(credibility), rng=gen, options=sopts, progress=progress,
            band_model=model)
    diag.update(target.info)
    diag.update(band_info)
    diag["time_map_s"] = t_map
    diag["time_total_s"] = time.perf_counter() - t0
    if not diag["converged"] and diag["n_tau"] < _WARN_TAU:
        msg = (f"posterior chain stopped on {diag['stop_reason']} after {diag['n_steps']} "
               f"steps, only {diag['n_tau']:.1f} autocorrelation times; the band is rough "
               "(raise max_seconds or max_steps)")
        warnings.warn(msg, CamnoiseWarning, stacklevel=2)
    return PosteriorNLF(map_nlf.intensity, med, lo, hi, float(credibility), map_nlf,
                        channels=map_nlf.channels, diagnostics=diag, draws=draws)


def _estimate_of(x: Any, rng: np.random.Generator, prior: Any, options: EstimateOptions | None
                 ) -> NLF:
    """Return the estimate whose fit is sampled: ``x`` itself, or the fit of the image ``x``."""
    if isinstance(x, NLF):
        if x.fit is None or not isinstance(x.fit, MapFit | RawFit):
            msg = ("this NLF carries no MAP fit (NLF.fit is None: it was read back from JSON, "
                   "or it is not a single-image estimate); pass the image instead, e.g. "
                   "sample_posterior(image, options=EstimateOptions.from_params(nlf.params))")
            raise InvalidInputError(msg)
        if prior is not None or options is not None:
            msg = ("prior and options apply when an image is fitted; this estimate was fitted "
                   "already (its options are in nlf.fit.options): pass the image to refit")
            raise InvalidInputError(msg)
        return x
    if isinstance(x, NoiseSamples):
        msg = ("sample_posterior needs the image (or its estimate_nlf result): the "
               "estimator's texture test and dark-end correction work on the image, not on "
               "NoiseSamples")
        raise InvalidInputError(msg)
    return estimate_nlf(x, rng=rng, prior=prior, options=options)


def _target(nlf: NLF, model_error: float | None, correlation: float = 0.0) -> Target:
    """Return the sampling target of an estimate's MAP fit.

    ``model_error`` replaces its s; ``correlation`` ℓ lowers each envelope point's count.
    """
    fit: MapFit = nlf.fit
    prob_map = fit.problem
    repeat = fit.channel_repeat
    x_map = _inside(prob_map, fit.x)
    # The MAP should be a stationary point of its problem (no constraint is active in
    # practice); the gradient and Newton decrement below report how far off it is.
    grad = np.asarray(prob_map.gradient(x_map), dtype=np.float64)
    s_map = float(prob_map.envelope_closeness)
    prob = prob_map
    if model_error is not None and float(model_error) != s_map:
        prob = dataclasses.replace(prob, envelope_closeness=float(model_error))
    n_corr = np.ones(prob.env_k.shape)
    if correlation > 0:
        k_eff, n_corr = bands.effective_counts(prob.env_channel, prob.env_intensity, prob.env_k,
                                               float(prob.envelope_closeness), float(correlation))
        prob = dataclasses.replace(prob, env_k=k_eff)

    logprior = prob.log_prior
    hess_lik, hess_prior = _hessians(prob, logprior, x_map)
    feasible = _feasibility(prob, x_map, laplace_cov(hess_lik, hess_prior))

    def loglik(X: np.ndarray) -> np.ndarray:
        X = as_rows(X)
        ok = feasible(X)
        out = np.full(X.shape[0], -np.inf)
        if ok.any():
            out[ok] = prob.log_likelihood(X[ok])
        return out

    h = 1e-3 * np.maximum(np.abs(x_map), 1e-3)
    scale = 0.5 * curvature_scale(lambda X: loglik(X) + logprior(X), x_map, h)

    # Outside the valid bins of a "local" estimate every draw carries the reported curve's
    # difference from the MAP curve of x_map (the rounding of the processed-noise factor,
    # or x_map moved inside the constraints), so the band is centred on the reported curve.
    sig = np.asarray(nlf.sigma, dtype=np.float64)[::repeat]  # one row per solved channel
    # the estimate is the envelope curve times its processed-noise factor; so are the draws
    ratio = ratio_of(nlf, sig.shape[0])
    sig = sig / ratio
    offset = np.zeros_like(sig)
    if nlf.diagnostics.get("extrapolated_by") not in (None, "prior"):
        c_map = np.maximum(prob.curves(x_map), 0.0)
        if c_map.shape == sig.shape:
            invalid = ~np.asarray(nlf.valid, dtype=bool)[::repeat]
            offset = np.where(invalid, sig - c_map, 0.0)

    def curves(X: np.ndarray) -> np.ndarray:
        # one (n·C, m) × (m, 256) product (a stack of n small ones is several times slower)
        Z = as_rows(X).reshape(-1, prob.m)
        c = ((Z @ prob.basis.T).reshape(-1, prob.n_channels, N_BINS) + prob.mean + offset)
        c *= ratio
        return np.repeat(c, repeat, axis=-2) if repeat > 1 else c

    # Newton decrement sqrt(gᵀ H⁻¹ g): the distance from the MAP to the optimum of
    # its problem in posterior standard deviations (≪ 1 at a converged solve).
    decrement = float("nan")
    h_map = (hess_lik, hess_prior) if prob is prob_map else _hessians(
        prob_map, prob_map.log_prior, x_map)
    if h_map[0] is not None and h_map[1] is not None:
        try:
            quad = float(grad @ np.linalg.solve(h_map[0] + h_map[1], grad))
            decrement = float(np.sqrt(max(quad, 0.0)))
        except np.linalg.LinAlgError:
            decrement = float("nan")
    info = {"map_gradient_norm": float(np.linalg.norm(grad)), "map_newton_decrement": decrement,
            "n_envelope": int(prob.env_sigma.size),
            "model_error": float(prob.envelope_closeness), "model_error_map": s_map,
            "error_correlation": float(correlation),
            "envelope_points_per_correlation": float(np.median(n_corr)) if n_corr.size else 1.0}
    return Target(loglik=loglik, logprior=logprior, x_map=x_map, scale=scale, curves=curves,
                  hess_lik=hess_lik, hess_prior=hess_prior, feasible=feasible, info=info)


_SAFE_RADIUS_Z = 4.0
"""Constraints that no point within ``√(d + z √(2d))`` Laplace standard deviations of the
MAP can violate are not checked there (``z`` this; beyond, all are)."""


def _feasibility(prob: MAPProblem, x0: np.ndarray, cov: np.ndarray | None
                 ) -> Callable[[np.ndarray], np.ndarray]:
    """Return ``X -> prob.feasible(X, tol=1e-12)``, exactly, checking few constraints near ``x0``.

    A constraint ``a·x + b ≥ 0`` with slack ``g`` at ``x0`` holds for every x within
    Mahalanobis radius R of ``x0`` (covariance ``cov = L Lᵀ``) when ``g > R ‖Lᵀ a‖``: only
    the others are evaluated for rows within R, every constraint for the rest.
    """
    tol = 1e-12
    A, b = prob.constraint_matrix()
    if cov is None or not A.shape[0]:
        return lambda X: prob.feasible(np.atleast_2d(X), tol=tol)
    try:
        L = np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        return lambda X: prob.feasible(np.atleast_2d(X), tol=tol)
    d = x0.size
    R = float(np.sqrt(d + _SAFE_RADIUS_Z * np.sqrt(2.0 * d)))
    slack = A @ x0 + b
    reach = R * np.linalg.norm(A @ L, axis=1)
    risky = slack + tol <= reach * (1.0 + 1e-9) + 1e-12
    A_r, b_r = np.ascontiguousarray(A[risky]), b[risky]
    W = np.linalg.inv(L)

    def feasible(X: np.ndarray) -> np.ndarray:
        X = np.atleast_2d(X)
        r = (X - x0) @ W.T
        near = np.einsum("ij,ij->i", r, r) <= R * R
        out = np.empty(X.shape[0], dtype=bool)
        if near.any():
            low = (X[near] @ A_r.T + b_r).min(axis=1, initial=np.inf)
            out[near] = low >= -tol
            # on a constraint (a MAP on its bound) the rounding of this product and
            # of the problem's may differ: the problem decides
            edge = np.flatnonzero(near)[np.abs(low + tol) <= 1e-9]
            if edge.size:
                out[edge] = prob.feasible(X[edge], tol=tol)
        if not near.all():
            out[~near] = prob.feasible(X[~near], tol=tol)
        return out

    return feasible


def _quantiles(curves: np.ndarray, qs: list[float]) -> list[np.ndarray]:
    """``np.quantile(curves, q, axis=0)`` (linear method) for each q, from one sort.

    Sorting the draws of each bin along a contiguous axis is several times faster than
    ``np.quantile`` over the first axis of (n, C, 256) draws.
    """
    n = curves.shape[0]
    srt = np.sort(np.ascontiguousarray(np.moveaxis(curves, 0, -1)), axis=-1)
    out = []
    for q in qs:
        pos = q * (n - 1)
        i = min(int(np.floor(pos)), n - 1)
        t = pos - i
        below, above = srt[..., i], srt[..., min(i + 1, n - 1)]
        diff = above - below
        # numpy's _lerp: from below for t < 1/2, from above otherwise
        out.append(below + diff * t if t < 0.5 else above - diff * (1.0 - t))
    return out


def _sample_target(target: Target, *, credibility: float, rng: np.random.Generator,
                   options: PosteriorOptions, progress: bool,
                   band_model: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> tuple[
                       np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, dict[str, Any]]:
    """Sample ``target``; return the median, band, kept draws and diagnostics.

    ``band_model(curves, median)`` maps draws (n, C, 256) to the band's; its terms are
    median-zero, so the median stays the envelope posterior's.
    """
    o = options
    nw = DEFAULT_WALKERS if o.n_walkers is None else int(o.n_walkers)
    res = run_chain(
        target, rng=rng, n_walkers=nw, max_steps=int(o.max_steps),
        max_seconds=float("inf") if o.max_seconds is None else float(o.max_seconds),
        min_tau_multiple=float(o.min_tau_multiple), progress=progress,
        fallback_walkers=0 if o.n_walkers is not None else max(nw, 2 * target.ndim + 2))
    curves = np.maximum(np.asarray(target.curves(res.samples), dtype=np.float64), 0.0)
    if not np.all(np.isfinite(curves)):
        msg = "posterior draws produced non-finite NLF curves"
        raise EstimationError(msg, partial=res.diagnostics)
    a = (1.0 - credibility) / 2.0
    (med,) = _quantiles(curves, [0.5])
    curves = band_model(curves, med)
    lo, hi = _quantiles(curves, [a, 1.0 - a])
    med = np.clip(med, lo, hi)
    draws = None
    if o.keep_draws:
        n = curves.shape[0]
        draws = curves[np.linspace(0, n - 1, min(n, o.n_draws)).round().astype(np.int64)]
    diag = dict(res.diagnostics)
    diag["n_draws_summarized"] = int(curves.shape[0])
    diag["inflation"] = float(o.inflation)
    return med, lo, hi, draws, diag


def _input_bits(x: Any) -> int | None:
    """Bit depth of an image input (Frame metadata, dtype, or the grid a float lies on)."""
    if isinstance(x, NLF):
        return None
    if isinstance(x, Frame):
        b = x.meta.get("bit_depth")
        if isinstance(b, int | np.integer) and not isinstance(b, bool):
            return int(b)
        x = x.array
    return bands.bit_depth_of(np.asarray(x))


def _hessians(prob: MAPProblem, logprior: Callable[[np.ndarray], np.ndarray], x: np.ndarray
              ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Return the Hessians of minus the log likelihood and minus the log prior at ``x``.

    The quadratic prior's from unit-step second differences (exact), the objective's from
    central differences of ``prob.gradient``; (None, None) if either is not finite.
    """
    d = x.size
    E = np.eye(d)
    f0 = logprior(x[None])[0]
    fi = logprior(x + E)
    fij = logprior((x + E[:, None, :] + E[None, :, :]).reshape(-1, d)).reshape(d, d)
    Hp = -(fij - fi[:, None] - fi[None, :] + f0)
    h = 1e-5 * np.maximum(1.0, np.abs(x))
    Ho = np.empty((d, d))
    for i in range(d):
        Ho[:, i] = (prob.gradient(x + h[i] * E[i]) - prob.gradient(x - h[i] * E[i])) / (2 * h[i])
    Ho = 0.5 * (Ho + Ho.T)
    Hp = 0.5 * (Hp + Hp.T)
    if not (np.all(np.isfinite(Ho)) and np.all(np.isfinite(Hp))):
        return None, None
    return Ho - Hp, Hp


def _inside(prob: MAPProblem, x: np.ndarray) -> np.ndarray:
    """Return the MAP coefficients ``x`` pulled toward z = 0 until strictly feasible.

    The solver's optimum can violate a constraint by rounding (~1e-12).
    """
    x = np.array(x, dtype=np.float64)
    if bool(prob.feasible(x[None], tol=1e-12)[0]):
        return x
    if not bool(prob.feasible(np.zeros((1, x.size)), tol=1e-12)[0]):
        msg = "the prior mean violates the prior's own constraints; rebuild the prior"
        raise EstimationError(msg)
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if bool(prob.feasible((mid * x)[None], tol=1e-12)[0]):
            lo = mid
        else:
            hi = mid
    return lo * x
