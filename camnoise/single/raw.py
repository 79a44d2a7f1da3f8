"""Single-image noise of linear sensor data: σ²(x) = a·x + b + (p·x)² per colour plane.

Fits :mod:`camnoise.single.rawsamples` points: a the inverse gain, b the variance at
black, p a fixed sensitivity pattern; MAP by Newton's method, intervals by the Laplace
approximation.  Figures: ``tools/results/raw-profile.md``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.special import log_ndtr, ndtr, ndtri

from camnoise.errors import InvalidInputError
from camnoise.io import Frame
from camnoise.nlf import NLF, PosteriorNLF, bin_centers
from camnoise.single.mapfit import LIKELIHOOD_TEXTURE_RANGE, LOG_SQRT_2PI
from camnoise.single.options import EstimateOptions
from camnoise.single.rawsamples import envelope_points, raw_blocks

__all__ = ["PRNU_SCALE", "RAW_A_SYSTEMATIC", "RAW_CLOSENESS", "RAW_SMOOTH_FRACTION", "RawFit",
           "combine_fits", "estimate_raw", "is_raw", "sample_raw_posterior"]

RAW_CLOSENESS = 0.03
"""s of the envelope likelihood (model error in σ̂ units), calibrated on synthetic raws."""
RAW_SMOOTH_FRACTION = 0.9
"""w of the envelope likelihood: the weight of "this point is on the curve"."""
PRNU_SCALE = 0.01
"""p's scale: the prior on p² is exponential with mean PRNU_SCALE² (a 1 % pattern)."""
RAW_A_SYSTEMATIC = 0.03
"""sd of ln a added to the Laplace approximation's: texture the tests let through (fitted on
synthetic raws, held-out cameras in ``tools/results/raw-profile.md``)."""


def is_raw(image: Any, options: EstimateOptions) -> bool:
    """Whether ``image`` is fitted with the Poisson–Gaussian model (``options.noise_model``)."""
    if options.noise_model != "auto":
        return bool(options.noise_model == "poisson-gaussian")
    return isinstance(image, Frame) and bool(image.meta.get("cfa_pattern"))


@dataclass(frozen=True, eq=False)
class RawFit:
    """The Poisson–Gaussian fit of one image or several shots, for the posterior to sample.

    Per colour c: envelope points ``x[c]``, ``sigma[c]``, ``k[c]`` and clip levels ``lo[c]``,
    ``hi[c]``; ``site_colour`` maps channels to colours; ``theta`` (3C,) the MAP of
    (ln a, b / b_scale, (p / PRNU_SCALE)²); ``n_blocks``, ``shots``; ``hess`` the Hessian.
    """

    colours: tuple[str, ...]
    channels: tuple[str, ...]
    site_colour: tuple[int, ...]
    x: tuple[np.ndarray, ...]
    sigma: tuple[np.ndarray, ...]
    k: tuple[np.ndarray, ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    b_scale: np.ndarray
    theta: np.ndarray
    n_blocks: tuple[int, ...]
    shots: int = 1
    hess: np.ndarray | None = None

    def abp(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return a, b, p, each (n, C), of parameters X (n, 3C)."""
        X = np.atleast_2d(X)
        return (np.exp(np.clip(X[:, 0::3], -60, 5)), X[:, 1::3] * self.b_scale,
                np.sqrt(np.maximum(X[:, 2::3], 0.0)) * PRNU_SCALE)

    def _variances(self, X: np.ndarray) -> list[np.ndarray]:
        a, b, p = self.abp(X)
        return [a[:, c, None] * np.maximum(x, 0) + b[:, c, None] + (p[:, c, None] * x) ** 2
                for c, x in enumerate(self.x)]

    def feasible(self, X: np.ndarray) -> np.ndarray:
        """Rows of X (n, 3C) with p² >= 0 and a positive variance at every point."""
        X = np.atleast_2d(X)
        ok = np.all(X[:, 2::3] >= 0, axis=1)
        return np.asarray(ok & np.all([np.all(v > 0, axis=1) for v in self._variances(X)], 0))

    def log_likelihood(self, X: np.ndarray) -> np.ndarray:
        """Envelope log-likelihood (n,) of parameters (n, 3C); -inf where infeasible."""
        w, R = RAW_SMOOTH_FRACTION, LIKELIHOOD_TEXTURE_RANGE
        out = np.where(self.feasible(X), 0.0, -np.inf)
        for c, v in enumerate(self._variances(X)):
            x, s = self.x[c], self.sigma[c]
            tau = np.sqrt(np.maximum(v, 1e-300))
            near = ((x - self.lo[c]) < 6 * tau) | ((self.hi[c] - x) < 6 * tau)
            if near.any():
                tau = np.where(near, tau * _clip_factor(x, tau, self.lo[c], self.hi[c]), tau)
            e = s * np.sqrt(1.0 / (2.0 * self.k[c]) + RAW_CLOSENESS**2)
            u = (s - tau) / e
            la = np.log(w) - LOG_SQRT_2PI - np.log(e) - 0.5 * u * u
            lb = np.log1p(-w) - np.log(R * s) + log_ndtr(u)
            out = out + np.sum(np.logaddexp(la, lb), axis=1)
        return np.asarray(out)

    def curves(self, X: np.ndarray) -> np.ndarray:
        """σ on the 256-bin grid per output channel, (n, channels, 256), unclipped."""
        a, b, p = self.abp(X)
        g = bin_centers()
        v = a[..., None] * g + b[..., None] + (p[..., None] * g) ** 2
        return np.sqrt(np.maximum(v, 0.0))[:, list(self.site_colour)]

    def objective(self, X: np.ndarray) -> np.ndarray:
        """Minus the log posterior (n,), inf where infeasible."""
        # the prior: flat in ln a and b, exponential in the third parameter (p / PRNU_SCALE)²
        v = -(self.log_likelihood(X) - np.sum(np.atleast_2d(X)[:, 2::3], axis=1))
        return np.where(np.isfinite(v), v, np.inf)


def _clip_factor(x: np.ndarray, sig: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """σ ratio of a normal truncated to [lo, hi]: blocks with a clipped pixel are left out."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        al, be = (lo - x) / sig, (hi - x) / sig
        z = np.maximum(ndtr(be) - ndtr(al), 1e-300)
        pa, pb = np.exp(-0.5 * al * al - LOG_SQRT_2PI), np.exp(-0.5 * be * be - LOG_SQRT_2PI)
        m = (pa - pb) / z
        f = 1.0 + (np.nan_to_num(al * pa) - np.nan_to_num(be * pb)) / z - m * m
    return np.sqrt(np.clip(f, 1e-6, 1.0))


_H = 1e-3  # finite-difference step in the (ln a, b / b_scale, (p / 1 %)²) coordinates
_N_DRAWS = 4000


def _derivatives(fit: RawFit, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gradient and Hessian (block diagonal by colour) of the objective by central differences."""
    d = x.size
    E = np.eye(d) * _H
    pairs = [(i, j) for i in range(d) for j in range(i + 1, d) if i // 3 == j // 3]
    rows = [x, *(x + E[i] for i in range(d)), *(x - E[i] for i in range(d))]
    rows += [x + s * E[i] + t * E[j] for i, j in pairs for s in (1, -1) for t in (1, -1)]
    f = fit.objective(np.array(rows))
    f0, fp, fm = f[0], f[1 : d + 1], f[d + 1 : 2 * d + 1]
    with np.errstate(invalid="ignore"):  # inf - inf outside the feasible set: masked below
        g = (fp - fm) / (2 * _H)
        H = np.diag((fp - 2 * f0 + fm) / _H**2)
        for n, (i, j) in enumerate(pairs):
            q = f[2 * d + 1 + 4 * n : 2 * d + 5 + 4 * n]
            H[i, j] = H[j, i] = (q[0] - q[1] - q[2] + q[3]) / (4 * _H * _H)
    bad = ~np.isfinite(H)
    return np.where(np.isfinite(g), g, 0.0), np.where(bad, 0.0, H) + np.diag(bad.any(1) * 1e6)


def _newton(fit: RawFit) -> RawFit:
    """Return the fit at its MAP (damped Newton, p held at 0 where it pushes below), with H."""
    x = np.array(fit.theta, dtype=np.float64)
    fx = float(fit.objective(x)[0])
    for _ in range(60):
        c = x.copy()
        c[2::3] = np.maximum(c[2::3], _H)  # differences stay inside p >= 0
        g, H = _derivatives(fit, c)
        free = ~((x <= 0) & (np.arange(x.size) % 3 == 2) & (g > 0))
        w, V = np.linalg.eigh(H[np.ix_(free, free)])
        step = np.zeros_like(x)
        step[free] = -V @ ((V.T @ g[free]) / np.maximum(np.abs(w), 1e-8 * max(w.max(), 1e-8)))
        t, done = 1.0, True
        while t > 1e-6:
            xn = x + t * step
            xn[2::3] = np.maximum(xn[2::3], 0.0)
            fn = float(fit.objective(xn)[0])
            if fn < fx:
                done = fx - fn < 1e-9
                x, fx = xn, fn
                break
            t *= 0.5
        if done:
            break
    return replace(fit, theta=x, hess=H)


def _summary(fit: RawFit, credibility: float) -> dict[str, Any]:
    """Return a, b, p per colour with their Laplace intervals at ``credibility``."""
    half = ndtri((1 + credibility) / 2) * np.sqrt(np.diag(_cov(fit)))
    Z = np.maximum(fit.theta + np.array([[-1.0], [1.0]]) * half, [-np.inf, -np.inf, 0.0] * (
        fit.theta.size // 3))  # (2, 3C): lower, upper, p² >= 0
    ends = [np.sort(v, axis=0) for v in fit.abp(Z)]
    a0, b0, p0 = (v[0] for v in fit.abp(fit.theta))
    out = {name: {"a": float(a0[c]), "b": float(b0[c]), "p": float(p0[c]),
                  **{f"{n}_interval": [float(v[0, c]), float(v[1, c])]
                     for n, v in zip("abp", ends, strict=True)},
                  "n_blocks": int(fit.n_blocks[c]), "n_points": int(fit.x[c].size),
                  "range": [float(fit.x[c].min()), float(fit.x[c].max())]}
           for c, name in enumerate(fit.colours)}
    return {"noise_model": "poisson-gaussian", "credibility": credibility, "shots": fit.shots,
            "interval_method": "laplace", "colours": out}


def _cov(fit: RawFit) -> np.ndarray:
    """Return the Laplace covariance of the parameters, :data:`RAW_A_SYSTEMATIC` on ln a."""
    w, V = np.linalg.eigh(fit.hess if fit.hess is not None else np.eye(fit.theta.size))
    C = (V / np.maximum(w, 1e-12)) @ V.T
    C[0::3, 0::3] += np.eye(len(fit.colours)) * RAW_A_SYSTEMATIC**2
    return C


def _fit(fit: RawFit) -> RawFit:
    """Start from a weighted line σ̂² = a x + b per colour, then Newton."""
    theta = []
    for x, s, bs in zip(fit.x, fit.sigma, fit.b_scale, strict=True):
        A = np.stack([np.maximum(x, 0), np.ones_like(x)], axis=1) / (s * s)[:, None]
        a, b = np.linalg.lstsq(A, np.ones_like(x), rcond=None)[0]
        a = a if a > 0 else float(np.median(s * s / np.maximum(x, 1e-6)))
        b = max(b, 0.5 * float(np.min(s * s)))
        theta += [np.log(max(a, 1e-12)), b / bs, 0.0]
    return _newton(replace(fit, theta=np.array(theta)))


def estimate_raw(image: Any, *, options: EstimateOptions, rng: np.random.Generator,
                 credibility: float = 0.9) -> NLF:
    """Estimate σ²(x) = a·x + b + (p·x)² per colour of a raw Frame or linear sensor array.

    ``image`` as :func:`~camnoise.single.rawsamples.raw_blocks` takes it.  Returns an NLF
    (method ``"poisson-gaussian"``, ``params["raw"]`` a, b, p per colour with intervals,
    ``fit`` the :class:`RawFit`); InvalidInputError for non-numeric or small planes,
    EstimationError for a colour with fewer than 2 intensity levels.
    """
    t0 = time.perf_counter()
    blocks = raw_blocks(image, options.max_pixels, rng)
    x, s, k = envelope_points(blocks)
    b_scale = np.array([max(float(np.min(v)) ** 2, 1e-16) for v in s])
    fit = _fit(RawFit(blocks.colours, blocks.channels, blocks.site_colour, x, s, k,
                         blocks.lo, blocks.hi, b_scale, np.zeros(3 * len(blocks.colours)),
                         tuple(v.shape[1] for v in blocks.smp)))
    # second pass: each bin's edge relative to the fitted curve's shape across it
    x, s, k = envelope_points(blocks, tuple(v[0] for v in fit.abp(fit.theta)))
    fit = _fit(replace(fit, x=x, sigma=s, k=k))
    g = bin_centers()
    valid = np.array([(g >= fit.x[c].min()) & (g <= fit.x[c].max()) for c in fit.site_colour])
    raw = _summary(fit, credibility)
    return NLF(g, fit.curves(fit.theta)[0], valid, channels=fit.channels,
               method="poisson-gaussian", params={**options.to_dict(), "raw": raw},
               diagnostics={"time_total_s": time.perf_counter() - t0,
                            "n_envelope": int(sum(v.size for v in fit.x))}, fit=fit)


def combine_fits(fits: list[RawFit], credibility: float = 0.9) -> tuple[RawFit, dict[str, Any]]:
    """One fit of several shots of one camera and ISO (their envelope points together).

    Returns the fit and its summary (Laplace intervals); InvalidInputError when the shots'
    colours differ.
    """
    if len({f.colours for f in fits}) != 1:
        msg = f"shots with different colour planes: {sorted({f.colours for f in fits})}"
        raise InvalidInputError(msg)
    cols = range(len(fits[0].colours))

    def cat(name: str, how: Any = np.concatenate) -> tuple[Any, ...]:
        return tuple(how([getattr(f, name)[c] for f in fits]) for c in cols)

    fit = _fit(replace(fits[0], x=cat("x"), sigma=cat("sigma"), k=cat("k"),
                          b_scale=np.min([f.b_scale for f in fits], axis=0), lo=cat("lo", min),
                          hi=cat("hi", max), n_blocks=cat("n_blocks", sum),
                          shots=sum(f.shots for f in fits)))
    return fit, _summary(fit, credibility)


def sample_raw_posterior(nlf: NLF, *, credibility: float, rng: np.random.Generator,
                         sampler: Any, progress: bool = False) -> PosteriorNLF:
    """Draw the posterior of a raw estimate's :class:`RawFit` from its Laplace approximation.

    A normal at the MAP with the inverse Hessian, p² folded at 0 (see
    ``tools/results/raw-profile.md``); ``diagnostics["raw"]`` a, b, p with intervals;
    ``sampler`` a :class:`~camnoise.single.posterior.PosteriorOptions`.
    """
    fit, t0 = nlf.fit, time.perf_counter()
    X = fit.theta + rng.standard_normal((_N_DRAWS, fit.theta.size)) @ np.linalg.cholesky(
        _cov(fit)).T
    X[:, 2::3] = np.abs(X[:, 2::3])
    X = X[fit.feasible(X)]
    curves = fit.curves(X)
    lo, med, hi = np.quantile(curves, [(1 - credibility) / 2, 0.5, (1 + credibility) / 2],
                              axis=0)
    keep = np.linspace(0, len(curves) - 1, min(len(curves), sampler.n_draws)).astype(np.int64)
    diag = {"raw": _summary(fit, credibility), "n_draws": len(X),
            "time_total_s": time.perf_counter() - t0}
    return PosteriorNLF(nlf.intensity, med, lo, hi, credibility, nlf, channels=nlf.channels,
                        diagnostics=diag, draws=curves[keep] if sampler.keep_draws else None)
