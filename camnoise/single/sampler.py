"""The Markov chain behind the posterior bands: emcee with an adapted independence proposal.

:func:`run_chain` samples a :class:`Target` with ``emcee.EnsembleSampler`` until the
chain is ``min_tau_multiple`` τ long or a budget is hit; walkers start from an
importance fit of the Laplace approximation, which also gives the proposal.

References
----------
D. Foreman-Mackey, D. W. Hogg, D. Lang and J. Goodman, "emcee: The MCMC
Hammer", PASP 125 (2013) 306, doi:10.1086/670067.
J. Goodman and J. Weare, "Ensemble samplers with affine invariance", CAMCoS 5 (2010) 65,
doi:10.2140/camcos.2010.5.65.
C. J. F. ter Braak, "A Markov Chain Monte Carlo version of the genetic algorithm
Differential Evolution", Stat. Comput. 16 (2006) 239, doi:10.1007/s11222-006-8769-1.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from camnoise.errors import EstimationError

__all__ = ["ChainResult", "Target", "curvature_scale", "laplace_cov", "run_chain"]

_MAX_SUMMARY_DRAWS = 3000  # draws kept for the band (evenly spaced over the thinned chain)


@dataclass(frozen=True)
class Target:
    """What the sampler needs from a problem; X is (n, d), curves (n, C, 256).

    ``loglik`` and ``logprior`` return (n,), ``-inf`` outside the constraints (either
    may carry them); ``hess_lik`` and ``hess_prior``, when known, are the Hessians of
    their negatives at ``x_map`` (Laplace approximation, for the starting ensemble).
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

    def laplace_cov(self) -> np.ndarray | None:
        """Covariance of the Laplace approximation (None when unknown)."""
        return laplace_cov(self.hess_lik, self.hess_prior)

    @property
    def ndim(self) -> int:
        """Number of parameters d."""
        return int(self.x_map.shape[0])

    def logpost(self) -> Callable[[np.ndarray], np.ndarray]:
        """Return ``X -> loglik(X) + logprior(X)``, never NaN."""
        loglik, logprior = self.loglik, self.logprior

        def logp(X: np.ndarray) -> np.ndarray:
            X = np.atleast_2d(X)
            lp = np.asarray(logprior(X), dtype=np.float64)
            out = np.asarray(loglik(X), dtype=np.float64) + lp
            out[~np.isfinite(out)] = -np.inf
            return out

        return logp


def laplace_cov(hess_lik: np.ndarray | None, hess_prior: np.ndarray | None
                ) -> np.ndarray | None:
    """Covariance of the Laplace approximation from the two Hessians (None when unknown)."""
    if hess_lik is None:
        return None
    H = hess_lik if hess_prior is None else hess_lik + hess_prior
    H = 0.5 * (H + H.T)
    w, V = np.linalg.eigh(H)
    if not np.all(np.isfinite(w)) or w.max() <= 0:
        return None
    # Directions where the likelihood curves the wrong way (a mixture is not
    # log-concave) get at most the prior's own variance.
    floor = 1e-8 * w.max()
    if hess_prior is not None:
        floor = max(floor, float(np.linalg.eigvalsh(hess_prior).min()))
    w = np.maximum(w, floor)
    return (V / w) @ V.T


@dataclass(frozen=True)
class ChainResult:
    """The kept draws of a chain and its diagnostics."""

    samples: np.ndarray  # (n_samples, d) after burn-in, thinned
    diagnostics: dict[str, Any]


def _initial_walkers(logp: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, scale: np.ndarray,
                     n_walkers: int, rng: np.random.Generator, *, max_halvings: int = 40
                     ) -> tuple[np.ndarray, int]:
    """Return (n_walkers, d) positions in a Gaussian ball around ``x0`` and the halvings used.

    ``scale`` is a per-coordinate std (d,) or a covariance (d, d).  Infeasible draws are
    redrawn a few times, then mirrored through ``x0``, then halved toward it;
    EstimationError when ``x0`` itself is infeasible.
    """
    x0 = np.asarray(x0, dtype=np.float64)
    lp0 = logp(x0[None])[0]
    if not np.isfinite(lp0):
        msg = ("the MAP point has zero posterior density (it violates the constraints), so "
               "no feasible starting ball exists; check the estimate's diagnostics")
        raise EstimationError(msg, partial=x0)
    scale = np.asarray(scale, dtype=np.float64)
    d = x0.shape[0]
    L = np.linalg.cholesky(scale) if scale.ndim == 2 else None

    def draw(n: int) -> np.ndarray:
        z = rng.standard_normal((n, d))
        return z * scale if L is None else z @ L.T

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


def curvature_scale(logp: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, h: np.ndarray
                    ) -> np.ndarray:
    """Return the per-coordinate Laplace std by central differences (``h`` where not concave)."""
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


_ADAPT_DE_STEPS = 200  # phase A: differential-evolution exploration from the ball
_ADAPT_IND_STEPS = 300  # phase B: independence moves, to re-estimate the proposal
_ADAPT_ROUNDS = 3  # phase B refits the proposal this many times
_P_INDEPENDENCE = 0.9  # weight of the independence move in phases B and C
_TRUNCATION_TRIES = 8  # redraw rounds for infeasible independence proposals
_IS_DRAWS = 4096  # draws per round of the importance fit of the proposal
_IS_ROUNDS = 2  # rounds of the importance fit
_IS_MAX_ROUNDS = 8  # with tempered rounds, at most
_IS_BURN = 20  # burn-in steps after an importance start


def _emcee() -> Any:
    """Return emcee, imported without the scipy.stats (0.5 s) its unused KDEMove imports.

    The KDEMove's ``gaussian_kde`` then imports scipy.stats when it is first called.
    """
    if "emcee" not in sys.modules and "scipy.stats" not in sys.modules:
        sys.modules["scipy.stats"] = None  # type: ignore[assignment]  # -> ImportError
        try:
            import emcee.moves.kde as kde
        finally:
            del sys.modules["scipy.stats"]

        def gaussian_kde(*args: Any, **kwargs: Any) -> Any:
            from scipy.stats import gaussian_kde as kde_

            return kde_(*args, **kwargs)

        kde.gaussian_kde = gaussian_kde
    import emcee

    return emcee


def _tau(chain: np.ndarray) -> np.ndarray:
    """Integrated autocorrelation time per parameter of a (steps, walkers, d) chain."""
    emcee = _emcee()

    with np.errstate(invalid="ignore", divide="ignore"):
        tau = np.asarray(emcee.autocorr.integrated_time(chain, tol=0), dtype=np.float64)
    # A parameter that never moved has no autocorrelation estimate (NaN): count it as
    # correlated over the whole chain, so the run goes on and then reports it.
    return np.where(np.isfinite(tau), tau, float(chain.shape[0]))


def _gaussian_fit(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and a positive-definite covariance of (n, d) samples."""
    return samples.mean(axis=0), _positive(np.atleast_2d(np.cov(samples, rowvar=False)))


def _importance_fit(logp: Callable[[np.ndarray], np.ndarray], mean: np.ndarray, cov: np.ndarray,
                    n_walkers: int, rng: np.random.Generator
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float] | None:
    """Fit the independence proposal by importance sampling, and draw the walkers' start.

    Rounds of :data:`_IS_DRAWS` weighted draws from N(mean, cov), tempered when the ESS
    is low, until one has an ESS of :data:`_IS_DRAWS` / 8 (at most :data:`_IS_MAX_ROUNDS`).
    Returns (mean, cov, start (n_walkers, d), ESS of the last round), or None.
    """
    d = mean.shape[0]
    # feasible draws a round needs, and the ESS under which it is tempered; once a round
    # was tempered, every later one is held to the target ESS
    need, target = max(2 * d, n_walkers), _IS_DRAWS // 8
    for k in range(_IS_MAX_ROUNDS):
        L = np.linalg.cholesky(cov)
        z = rng.standard_normal((_IS_DRAWS, d))
        X = mean + z @ L.T
        lw = logp(X) + 0.5 * np.sum(z * z, axis=1)
        ok = np.isfinite(lw)
        if int(ok.sum()) < need:
            return None
        lw = np.where(ok, lw - np.max(lw[ok]), -np.inf)
        beta = 1.0
        if _ess(lw) < need:  # tempered: the largest β (bisected) with the target ESS
            need, lo, hi = target, 2.0**-20, 1.0
            for _ in range(20):
                beta = 0.5 * (lo + hi)
                lo, hi = (beta, hi) if _ess(beta * lw) >= target else (lo, beta)
            beta = lo
        w = np.exp(beta * lw)
        w /= w.sum()
        ess = float(1.0 / np.sum(w * w))
        mean = w @ X
        R = X - mean
        cov = _positive((R * w[:, None]).T @ R / (1.0 - np.sum(w * w)))
        start = X[rng.choice(_IS_DRAWS, size=n_walkers, replace=False, p=w)]
        if beta == 1.0 and k + 1 >= _IS_ROUNDS and (ess >= target or k + 1 == _IS_MAX_ROUNDS):
            return mean, cov, start, ess
    return None


def _ess(lw: np.ndarray) -> float:
    """Effective sample size of importance weights ``exp(lw)`` (max(lw) = 0)."""
    w = np.exp(lw)
    return float(w.sum() ** 2 / np.sum(w * w))


def _positive(cov: np.ndarray) -> np.ndarray:
    """Return a symmetric positive-definite version of a covariance (eigenvalues floored)."""
    w, V = np.linalg.eigh(0.5 * (cov + cov.T))
    w = np.maximum(w, max(float(w.max()), 1e-300) * 1e-10)
    return (V * w) @ V.T


def _independence_move(mean: np.ndarray, cov: np.ndarray,
                       feasible: Callable[[np.ndarray], np.ndarray] | None = None) -> Any:
    """Return an emcee Metropolis–Hastings move proposing from a fixed N(mean, cov).

    The log factor is ``log q(x) − log q(x')``; with ``feasible`` the Gaussian is truncated
    by rejection (after :data:`_TRUNCATION_TRIES` rounds, the current point is proposed).
    """
    emcee = _emcee()

    d = mean.shape[0]
    L = np.linalg.cholesky(cov)
    Linv = np.linalg.inv(L)

    def logq(X: np.ndarray) -> np.ndarray:
        r = (X - mean) @ Linv.T
        return -0.5 * np.sum(r * r, axis=1)

    def proposal(coords: np.ndarray, random: Any) -> tuple[np.ndarray, np.ndarray]:
        n = coords.shape[0]
        new = mean + random.randn(n, d) @ L.T
        bad = np.zeros(n, dtype=bool)
        if feasible is not None:
            bad = ~feasible(new)
            for _ in range(_TRUNCATION_TRIES):
                if not bad.any():
                    break
                idx = np.flatnonzero(bad)
                new[idx] = mean + random.randn(idx.size, d) @ L.T
                bad[idx] = ~feasible(new[idx])
            new[bad] = coords[bad]
        factor = logq(coords) - logq(new)
        factor[bad] = 0.0
        return new, factor

    return emcee.moves.MHMove(proposal, ndim=d)


def _production_moves(mean: np.ndarray, cov: np.ndarray,
                      feasible: Callable[[np.ndarray], np.ndarray] | None = None
                      ) -> list[tuple[Any, float]]:
    emcee = _emcee()

    # Fewer walkers than 2d are allowed (emcee warns against it for red-blue moves): the
    # independence move carries the mixing, and 32 walkers gave the bands of 56
    # (tools/results/speed.md, "The posterior").
    return [(_independence_move(mean, cov, feasible), _P_INDEPENDENCE),
            (emcee.moves.DEMove(live_dangerously=True), 1.0 - _P_INDEPENDENCE)]


def _run(state: Any, logp: Callable[[np.ndarray], np.ndarray], moves: list[tuple[Any, float]],
         n_steps: int) -> tuple[Any, Any]:
    """Advance the emcee ``state`` by ``n_steps`` with ``moves``; (new state, sampler)."""
    emcee = _emcee()

    n_walkers, d = state.coords.shape
    sampler = emcee.EnsembleSampler(n_walkers, d, logp, vectorize=True, moves=moves)
    state = sampler.run_mcmc(state, n_steps, progress=False, skip_initial_state_check=True)
    return state, sampler


def run_chain(target: Target, *, rng: np.random.Generator, n_walkers: int, max_steps: int,
              max_seconds: float, min_tau_multiple: float, min_steps: int = 100,
              progress: bool = False, fallback_walkers: int = 0) -> ChainResult:
    """Adapt a proposal, then sample in chunks until ≥ ``min_tau_multiple`` τ or a budget.

    Phase A explores (differential evolution, stretch moves), phase B fits an independence
    proposal, phase C (the only one kept) mixes it with differential-evolution moves.
    Without an importance-fitted start there are at least ``fallback_walkers`` walkers.
    """
    t_start = time.perf_counter()
    logp = target.logpost()
    d = target.ndim
    # The bar's total starts at the burn-in plus one chunk and follows the estimate of
    # the steps the chain needs (50 τ), capped by the step budget.
    bar = _progress_bar(progress, min(max_steps, _ADAPT_IND_STEPS + 4 * d + _ADAPT_DE_STEPS))
    cov0 = target.laplace_cov()
    x_map = np.array(target.x_map, dtype=np.float64)
    fitted = None if cov0 is None else _importance_fit(logp, x_map, cov0, n_walkers, rng)
    n_a, acc_a, halvings, is_ess = 0, float("nan"), 0, float("nan")
    if fitted is not None:
        mean, cov, p0, is_ess = fitted
    else:
        n_walkers = max(n_walkers, fallback_walkers)
        start = target.scale if cov0 is None else cov0
        p0, halvings = _initial_walkers(logp, target.x_map, start, n_walkers, rng)
    emcee = _emcee()

    seed = int(rng.integers(2**32 - 1))
    state = emcee.State(p0, random_state=np.random.RandomState(seed).get_state())
    # Started near the posterior with a fitted proposal: a short burn-in suffices.
    n_b = min(_ADAPT_IND_STEPS if fitted is None else _IS_BURN, max_steps // 4)
    if cov0 is None:
        # No Laplace approximation: explore with differential evolution first.
        n_a = min(_ADAPT_DE_STEPS, max_steps // 4)
        explore = [(emcee.moves.DEMove(live_dangerously=True), 0.9),
                   (emcee.moves.StretchMove(live_dangerously=True), 0.1)]
        state, sa = _run(state, logp, explore, n_a)
        mean, cov = _gaussian_fit(sa.get_chain()[n_a // 2:].reshape(-1, d))
        acc_a = float(np.mean(sa.acceptance_fraction))
    elif fitted is None:
        mean, cov = x_map, cov0
    if bar is not None:
        bar.update(n_a)
    # Phase B: rounds of independence moves, each refitting the Gaussian to the
    # last two rounds (the fit sharpens as the acceptance rises).
    acc_b: list[float] = []
    kept: list[np.ndarray] = []
    rounds = 1 if fitted is not None else _ADAPT_ROUNDS
    per_round = max(n_b // rounds, 1)
    for _ in range(rounds):
        state, sb = _run(state, logp, _production_moves(mean, cov, target.feasible), per_round)
        acc_b.append(float(np.mean(sb.acceptance_fraction)))
        if fitted is None:
            kept = [*kept[-1:], sb.get_chain().reshape(-1, d)]
            mean, cov = _gaussian_fit(np.vstack(kept))
        if bar is not None:
            bar.update(per_round)
    burn = n_a + per_round * rounds
    sampler = emcee.EnsembleSampler(n_walkers, d, logp, vectorize=True,
                                    moves=_production_moves(mean, cov, target.feasible))
    budget = max_steps - burn
    chunk = min(max(min_steps, 4 * d), budget)
    stop_reason = "max_steps"
    try:
        while True:
            t0 = time.perf_counter()
            state = sampler.run_mcmc(state, chunk, progress=False,
                                     skip_initial_state_check=True)
            step_time = (time.perf_counter() - t0) / chunk
            n = sampler.iteration
            tau = _tau(sampler.get_chain())
            needed = math.ceil(min_tau_multiple * float(np.max(tau)))
            if bar is not None:
                bar.update(chunk)
                bar.total = int(min(max(burn + needed, burn + n), max_steps))
                bar.refresh()
            if n >= needed and n >= min_steps:
                stop_reason = "converged"
                break
            if n >= budget:
                break  # stop_reason stays "max_steps"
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
        "sampler": ("emcee.EnsembleSampler(vectorize=True): independence MHMove (Gaussian "
                    "fitted by importance sampling, or to a DEMove+StretchMove burn-in) "
                    f"{_P_INDEPENDENCE} + DEMove {1 - _P_INDEPENDENCE:.1f}"),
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
        "init_halvings": int(halvings),
        "importance_ess": is_ess,
        "seconds": time.perf_counter() - t_start,
    }
    return ChainResult(samples=flat, diagnostics=diagnostics)


def _progress_bar(progress: bool, total: int) -> Any:
    """Return a tqdm bar on stderr, or None when disabled."""
    if not progress:
        return None
    from tqdm.auto import tqdm  # with asyncio, 50 ms to import: only for a bar

    return tqdm(total=total, desc="posterior", unit="step", file=sys.stderr, leave=False)
