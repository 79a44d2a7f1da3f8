"""Posterior NLF bands by Markov chain Monte Carlo (emcee).

:func:`sample_posterior` is the one public function.  It builds the MAP problem
of Liu et al. (2006) for an image (or for noise samples already extracted),
starts an :class:`emcee.EnsembleSampler` in a feasible ball around the MAP
coefficients, adapts an independence proposal during burn-in, runs it in chunks
until the chain is at least ``min_tau_multiple`` integrated autocorrelation
times long (or a step/time budget is hit), and returns a
:class:`~camnoise.nlf.PosteriorNLF` with the median and a calibrated
equal-tailed credible band per channel and bin.

Units
-----
Intensities and σ are in normalized units of the input's full scale ([0, 1]).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from camnoise._typing import RNGLike
from camnoise._validate import as_rng
from camnoise.errors import CamnoiseWarning, EstimationError, InvalidInputError
from camnoise.nlf import NLF, NoiseSamples, PosteriorNLF

__all__ = ["DEFAULT_INFLATION", "DEFAULT_MODEL_ERROR", "DEFAULT_TEMPERATURE", "sample_posterior"]

#: Tempering factor applied to the log likelihood by default: 1, i.e. none.  Tempering
#: was tried as the calibration and rejected (see Notes of :func:`sample_posterior`);
#: the band is calibrated by :data:`DEFAULT_INFLATION` instead.
DEFAULT_TEMPERATURE = 1.0

#: Calibration factor of the band: draws' deviations from the posterior median are
#: scaled by it (see Notes of :func:`sample_posterior`).  Fitted by
#: ``tools/eval_coverage.py --split train --n-images 24 --seed 101 --inflation 1
#: --calibrate`` on BSDS500 *train* images only, as the c closest to calibrated over
#: the 50/68/80/90/95 % bands (mean |coverage − level|; refit 2026-12-16 for the
#: round-3 estimator: 4.47, predicted 54 % / 84 % for the 50 % / 90 % bands; the c that
#: calibrates the 90 % band alone, 5.83, over-covers the 50 % band, 64 %); validated on
#: BSDS500 *test* (tools/results/posterior-coverage.md).  Refit whenever the estimator changes.
DEFAULT_INFLATION = 4.5

#: Relative model-error floor of an envelope point in the sampled likelihood
#: (None: the estimator's ``s``, the posterior of the MAP's own problem).
DEFAULT_MODEL_ERROR: float | None = None

_MAX_DRAWS = 200
_MAX_SUMMARY_DRAWS = 3000
_WARN_TAU = 10  # warn when a budget stopped the chain before this many τ


# --------------------------------------------------------------------------- target
@dataclass(frozen=True)
class _Target:
    """What the sampler needs from a problem (private; built by :func:`_build_target`).

    ``loglik`` and ``logprior`` take X of shape (n, d) and return (n,), with
    ``-inf`` outside the constraints (either may carry the constraints).
    ``curves`` maps X of shape (n, d) to σ curves of shape (n, C, 256).
    ``hess_lik`` and ``hess_prior``, when known, are the Hessians of minus
    the log likelihood and minus the log prior at ``x_map`` (Laplace
    approximation, constraints ignored); they shape the starting ensemble.
    """

    loglik: Callable[[np.ndarray], np.ndarray]
    logprior: Callable[[np.ndarray], np.ndarray]
    x_map: np.ndarray
    scale: np.ndarray
    curves: Callable[[np.ndarray], np.ndarray]
    hess_lik: np.ndarray | None = None
    hess_prior: np.ndarray | None = None
    feasible: Callable[[np.ndarray], np.ndarray] | None = None
    info: dict[str, Any] = field(default_factory=dict)

    def laplace_cov(self, temperature: float) -> np.ndarray | None:
        """Covariance of the tempered Laplace approximation (None when unknown)."""
        if self.hess_lik is None:
            return None
        H = self.hess_lik / float(temperature)
        if self.hess_prior is not None:
            H = H + self.hess_prior
        H = 0.5 * (H + H.T)
        w, V = np.linalg.eigh(H)
        if not np.all(np.isfinite(w)) or w.max() <= 0:
            return None
        # Directions where the likelihood curves the wrong way (a mixture is not
        # log-concave) get at most the prior's own variance.
        floor = 1e-8 * w.max()
        if self.hess_prior is not None:
            floor = max(floor, float(np.linalg.eigvalsh(self.hess_prior).min()))
        w = np.maximum(w, floor)
        return (V / w) @ V.T

    @property
    def ndim(self) -> int:
        return int(self.x_map.shape[0])

    def tempered(self, temperature: float) -> Callable[[np.ndarray], np.ndarray]:
        """Return ``X -> loglik(X) / temperature + logprior(X)``, never NaN."""
        beta = 1.0 / float(temperature)
        loglik, logprior = self.loglik, self.logprior

        def logp(X: np.ndarray) -> np.ndarray:
            X = np.atleast_2d(X)
            lp = np.asarray(logprior(X), dtype=np.float64)
            ll = np.asarray(loglik(X), dtype=np.float64)
            out = beta * ll + lp
            out[~np.isfinite(out)] = -np.inf
            return out

        return logp


@dataclass(frozen=True)
class _ChainResult:
    samples: np.ndarray  # (n_samples, d) after burn-in, thinned
    diagnostics: dict[str, Any]


# --------------------------------------------------------------------------- walkers
def _initial_walkers(
    logp: Callable[[np.ndarray], np.ndarray],
    x0: np.ndarray,
    scale: np.ndarray,
    n_walkers: int,
    rng: np.random.Generator,
    *,
    max_halvings: int = 40,
) -> tuple[np.ndarray, int]:
    """Draw walkers in a Gaussian ball around ``x0``; shrink each infeasible one.

    ``scale`` is a per-coordinate standard deviation (shape (d,)) or a
    covariance (shape (d, d)).  Infeasible draws are first redrawn a few times
    (a truncated Gaussian keeps its spread), then mirrored through ``x0``,
    then pulled toward ``x0`` by halving.  Returns the (n_walkers, d)
    positions and the number of halvings used.  Raises
    :class:`EstimationError` when ``x0`` itself is infeasible.
    """
    x0 = np.asarray(x0, dtype=np.float64)
    lp0 = logp(x0[None])[0]
    if not np.isfinite(lp0):
        msg = (
            "the MAP point has zero posterior density (it violates the constraints), so "
            "no feasible starting ball exists; check the estimate's diagnostics"
        )
        raise EstimationError(msg, partial=x0)
    scale = np.asarray(scale, dtype=np.float64)
    d = x0.shape[0]
    if scale.ndim == 2:
        L = np.linalg.cholesky(scale)

        def draw(n: int) -> np.ndarray:
            return rng.standard_normal((n, d)) @ L.T
    else:

        def draw(n: int) -> np.ndarray:
            return rng.standard_normal((n, d)) * scale

    eps = draw(n_walkers)
    f = np.ones(n_walkers)
    pos = x0 + eps
    bad = ~np.isfinite(logp(pos))
    for _ in range(5):
        if not bad.any():
            break
        eps[bad] = draw(int(bad.sum()))
        pos[bad] = x0 + eps[bad]
        bad[bad] = ~np.isfinite(logp(pos[bad]))
    halvings = 0
    while bad.any():
        if halvings >= max_halvings:
            # The ball has collapsed onto x0 (e.g. x0 on a corner of the feasible set).
            pos[bad] = x0
            break
        # First try the mirror image through x0 (a half-space boundary through x0 then
        # always passes), then halve the radius.
        eps[bad] = -eps[bad]
        pos[bad] = x0 + f[bad, None] * eps[bad]
        bad[bad] = ~np.isfinite(logp(pos[bad]))
        if not bad.any():
            break
        f[bad] *= 0.5
        pos[bad] = x0 + f[bad, None] * eps[bad]
        bad[bad] = ~np.isfinite(logp(pos[bad]))
        halvings += 1
    return pos, halvings


def _curvature_scale(
    logp: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, h: np.ndarray
) -> np.ndarray:
    """Per-coordinate Laplace standard deviation by central finite differences.

    Falls back to ``h`` for coordinates where the curvature is not negative
    and finite (for example at an active constraint).
    """
    d = x0.shape[0]
    X = np.repeat(x0[None], 2 * d + 1, axis=0)
    idx = np.arange(d)
    X[1 + idx, idx] += h
    X[1 + d + idx, idx] -= h
    v = logp(X)
    curv = (v[1 : d + 1] + v[d + 1 :] - 2 * v[0]) / h**2
    ok = np.isfinite(curv) & (curv < 0)
    out = np.array(h, dtype=np.float64, copy=True)
    out[ok] = 1.0 / np.sqrt(-curv[ok])
    return out


# --------------------------------------------------------------------------- chain
_ADAPT_DE_STEPS = 200  # phase A: differential-evolution exploration from the ball
_ADAPT_IND_STEPS = 300  # phase B: independence moves, to re-estimate the proposal
_ADAPT_ROUNDS = 3  # phase B refits the proposal this many times
_PROPOSAL_INFLATION = 1.0  # proposal scale relative to the posterior covariance
_P_INDEPENDENCE = 0.9  # weight of the independence move in phases B and C
_TRUNCATION_TRIES = 8  # redraw rounds for infeasible independence proposals


def _tau(chain: np.ndarray) -> np.ndarray:
    """Integrated autocorrelation time per parameter of a (steps, walkers, d) chain."""
    import emcee

    with np.errstate(invalid="ignore", divide="ignore"):
        tau = np.asarray(emcee.autocorr.integrated_time(chain, tol=0), dtype=np.float64)
    # A parameter that never moved has no autocorrelation estimate (NaN): count it as
    # correlated over the whole chain, so the run goes on and then reports it.
    return np.where(np.isfinite(tau), tau, float(chain.shape[0]))


def _gaussian_fit(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and a positive-definite covariance of (n, d) samples."""
    mean = samples.mean(axis=0)
    cov = np.atleast_2d(np.cov(samples, rowvar=False))
    w, V = np.linalg.eigh(0.5 * (cov + cov.T))
    floor = max(float(w.max()), 1e-300) * 1e-10
    w = np.maximum(w, floor)
    return mean, (V * w) @ V.T


def _independence_move(
    mean: np.ndarray, cov: np.ndarray,
    feasible: Callable[[np.ndarray], np.ndarray] | None = None,
) -> Any:
    """Return an emcee Metropolis–Hastings move proposing from a fixed N(mean, cov).

    The proposal does not depend on the current point, so the move's log
    factor is ``log q(x) - log q(x')``; it updates every walker with one
    vectorised log-probability call.  With ``feasible`` (X -> bool per row)
    the proposal is the Gaussian truncated to the feasible set, drawn by
    rejection: its normalisation is a constant, so the factor is unchanged.
    Draws still infeasible after :data:`_TRUNCATION_TRIES` rounds propose the
    current point (a move that stays put, with a probability independent of
    the current point, keeps detailed balance).  When the posterior leans on
    an active constraint, this turns most would-be rejections into moves.
    """
    import emcee

    d = mean.shape[0]
    L = np.linalg.cholesky(cov)
    Linv = np.linalg.inv(L)

    def logq(X: np.ndarray) -> np.ndarray:
        r = (X - mean) @ Linv.T
        return -0.5 * np.sum(r * r, axis=1)

    def proposal(coords: np.ndarray, random: Any) -> tuple[np.ndarray, np.ndarray]:
        n = coords.shape[0]
        new = mean + random.randn(n, d) @ L.T
        if feasible is not None:
            bad = ~feasible(new)
            for _ in range(_TRUNCATION_TRIES):
                if not bad.any():
                    break
                idx = np.flatnonzero(bad)
                new[idx] = mean + random.randn(idx.size, d) @ L.T
                bad[idx] = ~feasible(new[idx])
            if bad.any():
                new[bad] = coords[bad]
        factor = logq(coords) - logq(new)
        if feasible is not None and bad.any():
            factor[bad] = 0.0
        return new, factor

    return emcee.moves.MHMove(proposal, ndim=d)


def _production_moves(
    mean: np.ndarray, cov: np.ndarray,
    feasible: Callable[[np.ndarray], np.ndarray] | None = None,
) -> list[tuple[Any, float]]:
    import emcee

    move = _independence_move(mean, cov * _PROPOSAL_INFLATION**2, feasible)
    return [(move, _P_INDEPENDENCE), (emcee.moves.DEMove(), 1.0 - _P_INDEPENDENCE)]


def _thread_limit() -> Any:
    """Limit BLAS to one thread while sampling (small matrices; threads only contend)."""
    import contextlib

    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional: without it BLAS keeps its own setting
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def _run_chain(
    target: _Target,
    *,
    temperature: float,
    rng: np.random.Generator,
    n_walkers: int,
    max_steps: int,
    max_seconds: float,
    min_tau_multiple: float,
    min_steps: int = 100,
    progress: bool = False,
) -> _ChainResult:
    """Adapt a proposal, then sample in chunks until ≥ ``min_tau_multiple`` τ or a budget.

    Phase A runs emcee's differential-evolution and stretch moves from the
    feasible ball; phase B uses an independence proposal fitted to A's second
    half and refits it; phase C (production, the only one kept) mixes that
    fixed proposal with differential-evolution moves.  Phases A and B are the
    burn-in; τ, ESS and the band come from phase C alone.
    """
    import emcee

    t_start = time.perf_counter()
    logp = target.tempered(temperature)
    d = target.ndim
    # The bar's total starts at the burn-in plus one chunk and follows the estimate of
    # the steps the chain needs (50 τ), capped by the step budget.
    bar = _progress_bar(progress, min(max_steps, _ADAPT_IND_STEPS + 4 * d + _ADAPT_DE_STEPS))
    with _thread_limit():
        cov0 = target.laplace_cov(temperature)
        start = target.scale if cov0 is None else cov0
        p0, halvings = _initial_walkers(logp, target.x_map, start, n_walkers, rng)
        seed = int(rng.integers(2**32 - 1))
        state = emcee.State(p0, random_state=np.random.RandomState(seed).get_state())
        n_b = min(_ADAPT_IND_STEPS, max_steps // 4)
        if cov0 is None:
            # No Laplace approximation: explore with differential evolution first.
            n_a = min(_ADAPT_DE_STEPS, max_steps // 4)
            explore = [(emcee.moves.DEMove(), 0.9), (emcee.moves.StretchMove(), 0.1)]
            sa = emcee.EnsembleSampler(n_walkers, d, logp, vectorize=True, moves=explore)
            state = sa.run_mcmc(state, n_a, progress=False, skip_initial_state_check=True)
            mean, cov = _gaussian_fit(sa.get_chain()[n_a // 2 :].reshape(-1, d))
            acc_a = float(np.mean(sa.acceptance_fraction))
        else:
            n_a, acc_a = 0, float("nan")
            mean, cov = np.array(target.x_map, dtype=np.float64), cov0
        if bar is not None:
            bar.update(n_a)
        # Phase B: rounds of independence moves, each refitting the Gaussian to the
        # last two rounds (the fit sharpens as the acceptance rises).
        acc_b: list[float] = []
        kept: list[np.ndarray] = []
        per_round = max(n_b // _ADAPT_ROUNDS, 1)
        for _ in range(_ADAPT_ROUNDS):
            sb = emcee.EnsembleSampler(n_walkers, d, logp, vectorize=True,
                                       moves=_production_moves(mean, cov, target.feasible))
            state = sb.run_mcmc(state, per_round, progress=False,
                                skip_initial_state_check=True)
            acc_b.append(float(np.mean(sb.acceptance_fraction)))
            kept = [*kept[-1:], sb.get_chain().reshape(-1, d)]
            mean, cov = _gaussian_fit(np.vstack(kept))
            if bar is not None:
                bar.update(per_round)
        burn = n_a + per_round * _ADAPT_ROUNDS
        sampler = emcee.EnsembleSampler(n_walkers, d, logp, vectorize=True,
                                        moves=_production_moves(mean, cov, target.feasible))
        budget = max_steps - burn
        chunk = min(max(min_steps, 4 * d), budget)
        stop_reason = "max_steps"
        tau = np.full(d, np.nan)
        try:
            while True:
                t0 = time.perf_counter()
                state = sampler.run_mcmc(state, chunk, progress=False,
                                         skip_initial_state_check=True)
                step_time = (time.perf_counter() - t0) / chunk
                n = sampler.iteration
                if bar is not None:
                    bar.update(chunk)
                tau = _tau(sampler.get_chain())
                needed = math.ceil(min_tau_multiple * float(np.max(tau)))
                if bar is not None:
                    bar.total = int(min(max(burn + needed, burn + n), max_steps))
                    bar.refresh()
                if n >= needed and n >= min_steps:
                    stop_reason = "converged"
                    break
                if n >= budget:
                    stop_reason = "max_steps"
                    break
                left = max_seconds - (time.perf_counter() - t_start)
                # Aim a little past the estimate (τ grows as the chain lengthens).
                want = max(int(1.1 * needed) - n, 20)
                afford = (budget if not np.isfinite(left)
                          else int(min(left / max(step_time, 1e-7), budget)))
                if left <= 0 or afford < 10:
                    stop_reason = "max_seconds"
                    break
                chunk = int(min(want, budget - n, afford))
        finally:
            if bar is not None:
                bar.close()

    chain = sampler.get_chain()
    n_post = chain.shape[0]
    tau_max = float(np.max(tau))
    ess = n_walkers * n_post / np.maximum(tau, 1.0)
    thin = max(1, int(np.floor(np.min(tau) / 2)))
    flat = chain[::thin].reshape(-1, d)
    if flat.shape[0] > _MAX_SUMMARY_DRAWS:
        keep = np.linspace(0, flat.shape[0] - 1, _MAX_SUMMARY_DRAWS).round().astype(np.int64)
        flat = flat[keep]
    diagnostics: dict[str, Any] = {
        "sampler": (
            "emcee.EnsembleSampler(vectorize=True): burn-in DEMove+StretchMove, then "
            f"independence MHMove (Gaussian fitted to the burn-in, scale "
            f"{_PROPOSAL_INFLATION}) {_P_INDEPENDENCE} + DEMove {1 - _P_INDEPENDENCE:.1f}"
        ),
        "n_walkers": int(n_walkers),
        "n_params": int(d),
        "n_steps": int(burn + n_post),
        "burn_in": int(burn),
        "n_production": int(n_post),
        "thin": int(thin),
        "tau": tau,
        "tau_max": tau_max,
        "n_tau": float(n_post / tau_max) if tau_max > 0 else float(n_post),
        "min_tau_multiple": float(min_tau_multiple),
        "acceptance_fraction": float(np.mean(sampler.acceptance_fraction)),
        "acceptance_burn_in": [acc_a, *acc_b],
        "ess": float(np.min(ess)),
        "ess_per_param": ess,
        "stop_reason": stop_reason,
        "converged": stop_reason == "converged",
        "temperature": float(temperature),
        "init_halvings": int(halvings),
        "seconds": time.perf_counter() - t_start,
    }
    return _ChainResult(samples=flat, diagnostics=diagnostics)


def _progress_bar(progress: bool, total: int) -> Any:
    """Return a tqdm bar on stderr, or None when disabled or tqdm is missing."""
    if not progress:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:  # the bar is optional
        return None
    import sys

    return tqdm(total=total, desc="posterior", unit="step", file=sys.stderr, leave=False)


def _summarize(
    curves: np.ndarray, credibility: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Median and equal-tailed band of (n, C, B) curve draws."""
    a = (1.0 - credibility) / 2.0
    lo, med, hi = np.quantile(curves, [a, 0.5, 1.0 - a], axis=0)
    return med, lo, hi


def _sample_target(
    target: _Target,
    *,
    credibility: float,
    rng: np.random.Generator,
    n_walkers: int | None,
    max_steps: int,
    max_seconds: float,
    min_tau_multiple: float,
    keep_draws: bool,
    progress: bool,
    temperature: float,
    inflation: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, dict[str, Any]]:
    """Sample ``target`` and summarize its curves (the emcee-facing core).

    ``inflation`` c scales every curve draw's deviation from the per-bin
    posterior median by c (then clips at 0) before the band is taken.
    """
    d = target.ndim
    nw = _default_walkers(d) if n_walkers is None else int(n_walkers)
    if nw < 2 * d or nw % 2:
        msg = f"n_walkers must be even and >= 2 * n_params = {2 * d}; got {n_walkers}"
        raise InvalidInputError(msg)
    res = _run_chain(
        target, temperature=temperature, rng=rng, n_walkers=nw, max_steps=max_steps,
        max_seconds=max_seconds, min_tau_multiple=min_tau_multiple, progress=progress,
    )
    curves = np.maximum(np.asarray(target.curves(res.samples), dtype=np.float64), 0.0)
    if not np.all(np.isfinite(curves)):
        msg = "posterior draws produced non-finite NLF curves"
        raise EstimationError(msg, partial=res.diagnostics)
    med, lo, hi = _summarize(curves, credibility)
    draws = None
    if keep_draws:
        n = curves.shape[0]
        keep = np.linspace(0, n - 1, min(n, _MAX_DRAWS)).round().astype(np.int64)
        draws = curves[keep]
    if inflation != 1.0:
        # Quantiles commute with the monotone map x -> max(0, med + c (x - med)), so the
        # band of the inflated draws is the inflated band (no second pass over the draws).
        lo = np.maximum(med + inflation * (lo - med), 0.0)
        hi = med + inflation * (hi - med)
        if draws is not None:
            draws = np.maximum(med + inflation * (draws - med), 0.0)
    diag = dict(res.diagnostics)
    diag["n_draws_summarized"] = int(curves.shape[0])
    diag["inflation"] = float(inflation)
    return med, lo, hi, draws, diag


def _default_walkers(d: int) -> int:
    n = max(32, 2 * d + 2)
    return n + (n % 2)


# --------------------------------------------------------------------------- public
def _check_params(
    credibility: float, max_steps: int, max_seconds: float | None, min_tau_multiple: float,
    temperature: float,
) -> None:
    if not isinstance(credibility, int | float) or not 0.0 < float(credibility) < 1.0:
        msg = f"credibility must be a number in (0, 1), e.g. 0.9; got {credibility!r}"
        raise InvalidInputError(msg)
    if not isinstance(max_steps, int | np.integer) or max_steps < 100:
        msg = f"max_steps must be an integer >= 100; got {max_steps!r}"
        raise InvalidInputError(msg)
    checks = [("min_tau_multiple", min_tau_multiple), ("temperature", temperature)]
    if max_seconds is not None:
        checks.append(("max_seconds", max_seconds))
    for name, v in checks:
        if not isinstance(v, int | float) or not np.isfinite(v) or v <= 0:
            msg = f"{name} must be a finite number > 0; got {v!r}"
            raise InvalidInputError(msg)


def sample_posterior(
    image_or_samples: Any,
    *,
    credibility: float = 0.9,
    rng: RNGLike = None,
    n_walkers: int | None = None,
    max_steps: int = 5000,
    max_seconds: float | None = None,
    min_tau_multiple: float = 50.0,
    keep_draws: bool = True,
    progress: bool = False,
    temperature: float | None = None,
    model_error: float | None = None,
    inflation: float | None = None,
    **estimate_kwargs: Any,
) -> PosteriorNLF:
    """Sample the posterior over NLFs of one image and return credible bands.

    Parameters
    ----------
    image_or_samples : ndarray of shape (M, N) or (M, N, 3), or NoiseSamples
        The image (float in [0, 1] or uint8/uint16), or noise samples already
        extracted with :func:`camnoise.single.segment.extract_samples`.
    credibility : float
        Probability mass of the equal-tailed band, in (0, 1).
    rng : int, Generator or None
        Seeds the MAP fit's randomness, the starting ball and emcee's moves.
        The same seed gives the same result, bit for bit, unless ``max_seconds``
        stops the chain (wall-clock time is not reproducible).
    n_walkers : int, optional
        Number of walkers (even, at least twice the number of parameters);
        default ``max(32, 2 d + 2)``.
    max_steps : int
        Step budget of the chain, burn-in included (5000 is about 5–15 s; a
        481×321 image typically converges in about 400 steps).
    max_seconds : float or None
        Wall-clock budget of the chain (the MAP fit is not counted); None, the
        default, keeps the result reproducible.
    min_tau_multiple : float
        The chain stops once its post-burn-in length is at least this many
        integrated autocorrelation times τ (of the slowest parameter).
    keep_draws : bool
        Keep up to 200 thinned draws of the curves in ``draws`` (for
        :meth:`PosteriorNLF.band` at other credibilities).
    progress : bool
        Show a tqdm progress bar on stderr (a no-op without tqdm).
    temperature : float, optional
        Likelihood tempering factor T: the chain samples
        ``loglik / T + logprior``.  Default :data:`DEFAULT_TEMPERATURE` (1:
        the calibration is done by ``inflation``, see Notes).
    model_error : float, optional
        Relative model-error floor ``s`` of each envelope point in the sampled
        likelihood (``e = σ̂ sqrt(1/(2k) + s²)``, see
        :class:`camnoise.single.mapfit.MAPProblem`); the MAP keeps the estimator's.
        Default :data:`DEFAULT_MODEL_ERROR`.
    inflation : float, optional
        Calibration factor c >= 1: each draw's deviation from the per-bin
        posterior median is multiplied by c before the band is taken (see
        Notes).  Default :data:`DEFAULT_INFLATION`; 1 gives the raw posterior.
    **estimate_kwargs
        Passed to the MAP estimator (see :func:`camnoise.estimate_nlf`).

    Returns
    -------
    PosteriorNLF
        Median, lower and upper band of shape (C, 256), the MAP NLF, the
        diagnostics (τ per parameter, acceptance fraction, ESS, burn-in, steps,
        ``stop_reason`` in ``{"converged", "max_steps", "max_seconds"}``) and
        the thinned draws.

    Raises
    ------
    InvalidInputError
        Bad image or options.
    EstimationError
        The MAP problem could not be built or its solution is infeasible.

    Warns
    -----
    CamnoiseWarning
        When the chain stopped on a budget shorter than 10 τ (the band is then
        a rough estimate).

    Notes
    -----
    The sampled density is minus the objective of eq. 10 of Liu et al.: the
    lower-envelope likelihood (eq. 9), the PCA prior and the RGB coupling, with
    the constraints (eqs. 11–13: σ ≥ 0 and the derivative bounds) giving
    ``-inf``.

    Calibration.  The lower envelope is a bound, not a sampling model: each
    envelope point claims ``k_eff`` independent samples and a 3 % model error,
    while in practice neighbouring points share texture, JPEG and demosaicing
    errors.  The raw posterior is therefore overconfident: on simulated
    BSDS500 *train* images its 90 % band covers the true NLF in 28 % of the
    valid bins.  Three calibrations were tried on *train* images only
    (``tools/eval_coverage.py``, figures in ``tools/results/posterior-coverage.md``):

    - tempering the likelihood by T: coverage rises to 86 % at T = 18 and falls
      again (82 % at T = 32), because the envelope likelihood is one-sided (flat
      below σ̂), so tempering spreads the posterior downward only; the chain
      then also mixes slowly (τ ≈ 90–180 steps);
    - a larger model-error floor ``model_error``: 42 % at s = 0.2;
    - inflation (the default): the chain samples the untempered posterior,
      which mixes fast (τ ≈ 3–10 steps), and each draw's deviation from the
      per-bin median is multiplied by c = :data:`DEFAULT_INFLATION` (for a
      near-Gaussian posterior, tempering by c² in the Gaussian
      approximation).  c = 4.5 was fitted on 24 train images and validated
      on different images (BSDS500 *test*, figures in
      ``tools/results/posterior-coverage.md``).

    The inflated band is clipped at σ = 0; the raw draws (``inflation=1``)
    satisfy the prior's derivative bounds, inflated ones need not.

    Intensities and σ are in normalized units of the input's full scale.

    References
    ----------
    C. Liu, W. T. Freeman, R. Szeliski, S. B. Kang, "Noise Estimation from a
    Single Image", CVPR 2006, eqs. 9–13. doi:10.1109/CVPR.2006.207.
    D. Foreman-Mackey et al., "emcee: The MCMC Hammer", PASP 125, 2013.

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
    T = DEFAULT_TEMPERATURE if temperature is None else temperature
    c = DEFAULT_INFLATION if inflation is None else inflation
    if not isinstance(c, int | float) or not np.isfinite(c) or c < 1:
        msg = f"inflation must be a finite number >= 1; got {inflation!r}"
        raise InvalidInputError(msg)
    s_post = DEFAULT_MODEL_ERROR if model_error is None else model_error
    _check_params(credibility, max_steps, max_seconds, min_tau_multiple, T)
    if s_post is not None and (not isinstance(s_post, int | float) or not np.isfinite(s_post)
                               or s_post <= 0):
        msg = f"model_error must be a finite number > 0 (or None); got {s_post!r}"
        raise InvalidInputError(msg)
    gen = as_rng(rng)
    t0 = time.perf_counter()
    with _thread_limit():
        target, map_nlf = _build_target(image_or_samples, gen, estimate_kwargs, s_post)
        t_map = time.perf_counter() - t0
        med, lo, hi, draws, diag = _sample_target(
            target, credibility=float(credibility), rng=gen, n_walkers=n_walkers,
            max_steps=int(max_steps),
            max_seconds=float("inf") if max_seconds is None else float(max_seconds),
            min_tau_multiple=float(min_tau_multiple), keep_draws=keep_draws,
            progress=progress, temperature=float(T), inflation=float(c),
        )
    diag.update(target.info)
    diag["time_map_s"] = t_map
    diag["time_total_s"] = time.perf_counter() - t0
    if not diag["converged"] and diag["n_tau"] < _WARN_TAU:
        msg = (
            f"posterior chain stopped on {diag['stop_reason']} after {diag['n_steps']} steps, "
            f"only {diag['n_tau']:.1f} autocorrelation times; the band is rough "
            "(raise max_seconds or max_steps)"
        )
        warnings.warn(msg, CamnoiseWarning, stacklevel=2)
    return PosteriorNLF(
        map_nlf.intensity, med, lo, hi, float(credibility), map_nlf,
        channels=map_nlf.channels, diagnostics=diag, draws=draws,
    )


# --------------------------------------------------------------------------- MAP glue
def _build_target(
    image_or_samples: Any, rng: np.random.Generator, estimate_kwargs: dict[str, Any],
    model_error: float | None = None,
) -> tuple[_Target, NLF]:
    """Fit the MAP (camnoise.single.estimate), rebuild its problem, wrap it as a sampling target.

    ``model_error`` replaces the estimator's relative model-error floor ``s``
    in the likelihood that is sampled (None keeps the estimator's).
    """
    from camnoise.single import estimate as est

    if isinstance(image_or_samples, NoiseSamples):
        map_nlf, _ = _map_from_samples(image_or_samples, estimate_kwargs)
    else:
        map_nlf = est.estimate_nlf(image_or_samples, rng=rng, **estimate_kwargs)
    prob_map, repeat = _problem_for(map_nlf, estimate_kwargs)
    # The solver's coefficients when the estimator records them (its curve may have been
    # extrapolated outside the data); otherwise the projection of its curve.
    x_rec = map_nlf.diagnostics.get("map_x")
    if x_rec is not None and np.size(x_rec) == prob_map.n_params:
        x_map = _map_coefficients(prob_map, prob_map.curves(np.asarray(x_rec, dtype=float)))
    else:
        x_map = _map_coefficients(prob_map, map_nlf.sigma[: prob_map.n_channels])
    # The MAP should be a stationary point of the rebuilt problem (no constraint is
    # active in practice); a large gradient means estimate and posterior disagree.
    grad = np.asarray(prob_map.gradient(x_map), dtype=np.float64)
    s_map = float(map_nlf.params["s"])
    if model_error is None or float(model_error) == s_map:
        prob = prob_map
    else:
        prob, _ = _problem_for(map_nlf, estimate_kwargs, s=float(model_error))
    loglik, logprior, mode = _split_logpost(prob, x_map)
    h = 1e-3 * np.maximum(np.abs(x_map), 1e-3)
    scale = 0.5 * _curvature_scale(lambda X: loglik(X) + logprior(X), x_map, h)

    # Outside the valid bins the estimate may be extrapolated by other means than the
    # prior (``extrapolate="dictionary"``): every draw carries the same correction, so
    # the band is centred on the reported curve there (zero offset on valid bins).
    sig = np.asarray(map_nlf.sigma, dtype=np.float64)[::repeat]  # one row per solved channel
    offset = np.zeros_like(sig)
    if map_nlf.diagnostics.get("extrapolated_by") not in (None, "prior"):
        c_map = np.maximum(prob.curves(x_map), 0.0)
        if c_map.shape == sig.shape:
            invalid = ~np.asarray(map_nlf.valid, dtype=bool)[::repeat]
            offset = np.where(invalid, sig - c_map, 0.0)

    def curves(X: np.ndarray) -> np.ndarray:
        c = prob.curves(X) + offset
        return np.repeat(c, repeat, axis=-2) if repeat > 1 else c

    hess_lik, hess_prior = _hessians(prob, logprior, x_map)
    # Newton decrement sqrt(gᵀ H⁻¹ g): the distance from the MAP to the optimum of the
    # rebuilt problem in posterior standard deviations (≪ 1 when they agree).
    decrement = float("nan")
    if prob is prob_map and hess_lik is not None and hess_prior is not None:
        try:
            quad = float(grad @ np.linalg.solve(hess_lik + hess_prior, grad))
            decrement = float(np.sqrt(max(quad, 0.0)))
        except np.linalg.LinAlgError:
            decrement = float("nan")
    info = {"map_gradient_norm": float(np.linalg.norm(grad)), "map_newton_decrement": decrement,
            "n_envelope": int(prob.env_sigma.size),
            "tempering": mode, "model_error": float(prob.s), "model_error_map": s_map}
    feasible = _feasibility(prob)

    target = _Target(loglik=loglik, logprior=logprior, x_map=x_map, scale=scale, curves=curves,
                     hess_lik=hess_lik, hess_prior=hess_prior, feasible=feasible, info=info)
    return target, map_nlf


def _feasibility(prob: Any) -> Callable[[np.ndarray], np.ndarray]:
    """``X -> bool per row``: every constraint ``A z_c + b >= 0`` holds (as in the loglik)."""
    n_ch, m = int(prob.n_channels), int(prob.m)
    A_t = np.ascontiguousarray(np.asarray(prob.A).T)
    b = np.asarray(prob.b)
    buffers: dict[int, np.ndarray] = {}

    def feasible(X: np.ndarray) -> np.ndarray:
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        if A_t.shape[0] != m or not A_t.shape[1]:
            return np.ones(X.shape[0], dtype=bool)
        rows = X.shape[0] * n_ch
        buf = buffers.get(rows)
        if buf is None:
            buf = buffers[rows] = np.empty((rows, A_t.shape[1]))
        np.matmul(X.reshape(rows, m), A_t, out=buf)
        np.add(buf, b, out=buf)
        return (buf.min(axis=1) >= -1e-12).reshape(-1, n_ch).all(axis=1)

    return feasible


def _hessians(
    prob: Any, logprior: Callable[[np.ndarray], np.ndarray], x: np.ndarray
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Hessians of minus the log likelihood and minus the log prior at ``x``.

    The prior is quadratic, so unit-step second differences are exact; the
    whole objective's Hessian comes from central differences of the analytic
    gradient (``prob.gradient``); the likelihood's is their difference.
    Returns (None, None) if either is not finite.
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


def _problem_for(nlf: NLF, kw: dict[str, Any], *, s: float | None = None) -> tuple[Any, int]:
    """Rebuild the MAPProblem that :func:`~camnoise.single.estimate.estimate_nlf` solved.

    With ``s``, the relative model-error floor is replaced.  Returns the
    problem and how many times its channels repeat (3 for a grey image given
    as identical RGB channels, else 1).
    """
    from camnoise.single import estimate as est

    p = nlf.params
    samples = nlf.samples
    if samples is None:
        msg = "the MAP estimate carries no noise samples; cannot build its posterior"
        raise EstimationError(msg, partial=nlf)
    env = est.lower_envelope(
        samples, bin_width=p["bin_width"], kind=p["envelope"],
        overlap=2.0 * len(set(p["block_sizes"])),
    )
    n_env = nlf.diagnostics.get("n_envelope")
    if n_env is not None and int(n_env) != env.sigma.size:
        msg = (
            f"rebuilt envelope has {env.sigma.size} points but the MAP used {n_env}; "
            "camnoise.single.posterior and camnoise.single.estimate are out of step"
        )
        raise EstimationError(msg, partial=nlf)
    identical = bool(p.get("identical_channels", False))
    C = 1 if identical else nlf.n_channels
    # Every recorded parameter build_problem accepts (m, likelihood, s, gamma1, gamma2,
    # w_smooth, texture_range, ...), so the rebuilt likelihood is the one the MAP used.
    import inspect

    accepted = set(inspect.signature(est.build_problem).parameters) - {"envelope", "n_channels",
                                                                       "prior"}
    opts = {k: v for k, v in p.items() if k in accepted and v is not None}
    if s is not None:
        opts["s"] = s
    prob = est.build_problem(env, C, prior=kw.get("prior"), **opts)
    return prob, (nlf.n_channels if identical else 1)


def _map_from_samples(samples: NoiseSamples, kw: dict[str, Any]) -> tuple[NLF, Any]:
    """MAP estimate from noise samples (the envelope and solver of camnoise.single.estimate)."""
    from camnoise.nlf import bin_centers
    from camnoise.single import estimate as est

    allowed = {"bin_width", "s", "gamma1", "gamma2", "m", "envelope", "likelihood", "prior",
               "block_sizes"}
    bad = sorted(set(kw) - allowed)
    if bad:
        msg = f"options {bad} do not apply to NoiseSamples input; valid: {sorted(allowed)}"
        raise InvalidInputError(msg)
    if len(samples) == 0:
        msg = "no noise samples: the posterior needs at least one sample"
        raise EstimationError(msg, partial=samples)
    import inspect

    # The estimator's own defaults, so that samples and images give the same MAP.
    defaults = {
        k: v.default for k, v in inspect.signature(est.estimate_nlf).parameters.items()
        if v.default is not inspect.Parameter.empty
    }
    kw = {**{k: defaults[k] for k in allowed if k in defaults}, **kw}
    bw = float(kw["bin_width"])
    kind = kw["envelope"]
    block_sizes = tuple(kw["block_sizes"])
    env = est.lower_envelope(samples, bin_width=bw, kind=kind,
                             overlap=2.0 * len(set(block_sizes)))
    if env.sigma.size == 0:
        msg = "no usable noise samples (all σ̂ are zero or non-finite)"
        raise EstimationError(msg, partial=samples)
    C = len(samples.channels)
    opts = {k: kw[k] for k in ("m", "likelihood", "s", "gamma1", "gamma2", "prior")
            if kw.get(k) is not None}
    prob = est.build_problem(env, C, **opts)
    sol = prob.solve()
    tau = np.maximum(prob.curves(sol["x"]), 0.0)
    valid = env.support(C)
    nlf = NLF(
        bin_centers(), tau, valid, channels=samples.channels, method="liu2006",
        params={"bin_width": bw, "envelope": kind, "m": int(prob.m), "from": "samples",
                "block_sizes": [int(v) for v in block_sizes], "s": float(prob.s),
                "gamma1": float(prob.gamma1), "gamma2": float(prob.gamma2),
                "likelihood": str(prob.likelihood)},
        diagnostics={"solver": sol["method"], "success": sol["success"], "message": sol["message"],
                     "n_envelope": int(env.sigma.size)},
        samples=samples,
    )
    return nlf, prob


def _map_coefficients(prob: Any, sigma: np.ndarray) -> np.ndarray:
    """Whitened coefficients of the MAP curves, moved just inside the constraints.

    The solver's optimum can violate a constraint by rounding (~1e-12); the
    point is pulled toward the prior mean (z = 0, strictly feasible) until it
    is feasible.
    """
    B = np.asarray(prob.basis)
    mean = np.asarray(prob.mean)
    z = np.linalg.lstsq(B, (np.asarray(sigma) - mean).T, rcond=None)[0].T  # (C, m)
    x = z.reshape(-1)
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


def _split_logpost(
    prob: Any, x_ref: np.ndarray
) -> tuple[Callable[[np.ndarray], np.ndarray], Callable[[np.ndarray], np.ndarray], str]:
    """Split ``prob.logpost`` into the envelope log likelihood and the log prior.

    The prior part is eq. 11's ``-½ w ‖z‖²`` plus the RGB coupling of eq. 12;
    the likelihood is eq. 9 at the envelope points; the constraints (eq. 13)
    give ``-inf`` in the likelihood.  Evaluating the value only (no gradient)
    is about twice as fast as ``prob.logpost``.  The split is checked against
    ``prob.logpost``; if it does not reproduce it, the whole log posterior is
    returned as the likelihood (tempering then also widens the prior).
    """
    n_ch, m = int(prob.n_channels), int(prob.m)
    H = np.asarray(prob._H)  # prior (½ w ‖z‖²) and RGB coupling as one quadratic

    def logprior(X: np.ndarray) -> np.ndarray:
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        return -0.5 * np.sum((X @ H) * X, axis=1)

    G_t = np.asarray(prob._Gfull).T
    a = np.asarray(prob._a)
    A_t = np.ascontiguousarray(np.asarray(prob.A).T)
    b = np.asarray(prob.b)
    buffers: dict[int, np.ndarray] = {}

    def loglik(X: np.ndarray) -> np.ndarray:
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        tau = a + X @ G_t
        ll = np.sum(prob._loglik_tau(tau)[0], axis=1)
        if A_t.shape[0] == m and A_t.shape[1]:
            # One 2-D product into a reused buffer: fresh megabyte-sized temporaries
            # cost more in page faults than the product itself.
            rows = X.shape[0] * n_ch
            buf = buffers.get(rows)
            if buf is None:
                buf = buffers[rows] = np.empty((rows, A_t.shape[1]))
            np.matmul(X.reshape(rows, m), A_t, out=buf)
            np.add(buf, b, out=buf)
            ok = (buf.min(axis=1) >= -1e-12).reshape(-1, n_ch).all(axis=1)
            ll = np.where(ok, ll, -np.inf)
        return ll

    try:
        g = np.random.default_rng(0)
        X = x_ref + 1e-3 * g.standard_normal((8, x_ref.size))
        X = np.vstack([x_ref, X])
        ref = np.asarray(prob.logpost(X), dtype=np.float64)
        mine = loglik(X) + logprior(X)
        fin = np.isfinite(ref)
        same = bool(np.array_equal(fin, np.isfinite(mine)))
        close = bool(np.all(np.abs(mine[fin] - ref[fin]) <= 1e-8 * (1 + np.abs(ref[fin]))))
        if same and close and fin[0]:
            return loglik, logprior, "likelihood"
    except (AttributeError, TypeError, ValueError, IndexError):  # _map internals changed
        pass
    warnings.warn(
        "MAP internals changed: tempering the whole log posterior instead of the "
        "likelihood alone (slower, and the calibration may not hold)",
        CamnoiseWarning, stacklevel=4,
    )

    def whole(X: np.ndarray) -> np.ndarray:
        return np.asarray(prob.logpost(np.atleast_2d(X)), dtype=np.float64)

    return whole, lambda X: np.zeros(np.atleast_2d(X).shape[0]), "posterior"
