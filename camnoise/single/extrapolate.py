"""The MAP fit, and σ outside the data: the PCA prior, or a prior centred on the nearest cameras.

:data:`EXTRAPOLATION_METHODS`: ``"prior"`` (the paper's) or ``"local"``, re-solved under
a prior centred on :func:`nearest_cameras`.  Reasons: ``docs/single-image-estimator.md``.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from camnoise._registry import DATA_DIR
from camnoise.nlf import N_BINS, NoiseSamples, bin_centers
from camnoise.single.envelope import Envelope, EnvelopeSelection, update_envelope
from camnoise.single.mapfit import MAPProblem
from camnoise.single.options import EstimateOptions
from camnoise.single.problem import build_problem

__all__ = [
    "ABSCISSA_MAX",
    "ABSCISSA_SHIFT",
    "EXTRAPOLATION_METHODS",
    "LOCAL_PRIOR_WEIGHT",
    "MapResult",
    "dictionary",
    "fit_map",
    "nearest_cameras",
    "to_clean_abscissa",
]

LOCAL_PRIOR_WEIGHT = 10.0
"""Weight of the prior term in the ``"local"`` re-solve: the prior centred on the nearest
simulated cameras is trusted 10× the training spread's prior."""

ABSCISSA_SHIFT = 0.5
"""c of the dark-end abscissa correction δ = c · τ τ′ (:func:`to_clean_abscissa`): a block
mean sits ½ f″ σ_d² above the clean intensity, which is ½ τ τ′ to second order."""

ABSCISSA_MAX = 0.3
"""Only samples below this intensity are moved: above it δ changes sign and the τ τ′
approximation is poor."""

BRIGHT_FROM = 0.5
"""Above this intensity, where the curve falls (the response's shoulder), samples are moved
to the clean abscissa and their σ̂ dispersion is widened (:func:`to_clean_abscissa`)."""

SKEW_DISPERSION = 10.0
"""K of the shoulder's σ̂ dispersion 1 + K τ′²: the response compresses the noise's upper
side, its skew ≈ 3 τ′ and its σ̂ scatter more than the Gaussian model's (flat fields of a
simulated camera: (D² − 1) / τ′² 8–11 at I 0.8–0.95)."""

N_NEIGHBOURS = 20
"""Nearest camera curves averaged per channel."""

_DICTIONARY_NAME = "nlf_dictionary.json"


@dataclass(frozen=True)
class MapResult:
    """The estimator's third step: the MAP fit, carried outside the data.

    ``problem`` was solved last, to ``solution``; ``envelope``, ``samples``, ``support``
    (C, 256); ``prior_shift`` (m,) the local prior's centre; ``abscissa_shift`` the c applied.
    """

    problem: MAPProblem
    solution: dict[str, Any]
    envelope: Envelope
    samples: NoiseSamples
    support: np.ndarray
    extrapolated_by: str
    prior_shift: np.ndarray | None = None
    abscissa_shift: float = 0.0

    def curves(self) -> np.ndarray:
        """Return the MAP curves (C, 256), not clipped."""
        return self.problem.curves(self.solution["x"])


def fit_map(
    selection: EnvelopeSelection, n_channels: int, *, prior: Any, options: EstimateOptions,
) -> MapResult:
    """Solve the MAP problem of ``selection``, carried outside the data by ``extrapolation``."""
    problem = build_problem(selection.envelope, n_channels, prior=prior, options=options)
    return EXTRAPOLATION_METHODS[options.extrapolation](problem, selection, prior, options)


def _fit_prior(
    problem: MAPProblem, selection: EnvelopeSelection, prior: Any, options: EstimateOptions,
) -> MapResult:
    """Solve the MAP once under the PCA prior, which also extrapolates (the paper's)."""
    env = selection.envelope
    return MapResult(problem, problem.solve(), env, selection.samples,
                     env.support(problem.n_channels), "prior")


def _fit_local(
    problem: MAPProblem, selection: EnvelopeSelection, prior: Any, options: EstimateOptions,
) -> MapResult:
    """Solve the MAP, move the samples to the clean abscissa, re-solve under a local prior.

    The PCA prior's fit when the envelope supports every bin or none or there is no
    dictionary, or (on the moved samples) when the local solve is not finite.
    """
    env, samples = selection.envelope, selection.samples
    C = problem.n_channels
    support = env.support(C)
    D = dictionary()
    if support.all() or not support.any() or D is None:
        return _fit_prior(problem, selection, prior, options)
    coarse = problem.solve()
    tau0 = np.maximum(problem.curves(coarse["x"]), 1e-6)
    moved = to_clean_abscissa(samples, tau0)
    env = update_envelope(env, samples, moved, options)
    support = env.support(C)
    target = nearest_cameras(tau0, support, D)[support.any(axis=1)].mean(axis=0)
    shift, *_ = np.linalg.lstsq(problem.basis, target - problem.mean, rcond=None)
    local = build_problem(env, C, prior=prior, options=options, prior_shift=shift,
                          prior_weight=LOCAL_PRIOR_WEIGHT)
    solution = local.solve()
    if np.all(np.isfinite(local.curves(solution["x"]))):
        return MapResult(local, solution, env, moved, support, "local", shift, ABSCISSA_SHIFT)
    plain = build_problem(env, C, prior=prior, options=options)
    return MapResult(plain, plain.solve(), env, moved, support, "prior", None, ABSCISSA_SHIFT)


EXTRAPOLATION_METHODS: dict[str, Callable[..., MapResult]] = {
    "local": _fit_local,
    "prior": _fit_prior,
}
"""The ways of ``EstimateOptions.extrapolation``, by name."""


def to_clean_abscissa(samples: NoiseSamples, tau: np.ndarray) -> NoiseSamples:
    """Return the samples moved from the noisy block mean to the clean intensity.

    Where the response is curved: ``I ← I − c τ(I) τ′(I)`` (:data:`ABSCISSA_SHIFT`, toe and
    shoulder), and falling samples' k_eff divided by 1 + :data:`SKEW_DISPERSION` τ′².
    ``tau`` (C, 256) is a first estimate of the curve.
    """
    grid = bin_centers()
    I = samples.intensity.copy()
    k = samples.k_eff.copy()
    for c in np.unique(samples.channel).tolist():
        t = tau[c]
        slope = np.gradient(t, grid)
        sel = samples.channel == c
        Ic = I[sel]
        s_i = np.interp(Ic, grid, slope)
        fall = (Ic > BRIGHT_FROM) & (s_i < 0)
        shift = np.interp(Ic, grid, ABSCISSA_SHIFT * t * slope)
        I[sel] = np.where((Ic < ABSCISSA_MAX) | fall, np.clip(Ic - shift, 0.0, 1.0), Ic)
        k[sel] = np.where(fall, k[sel] / (1.0 + SKEW_DISPERSION * s_i * s_i), k[sel])
    return NoiseSamples(
        I, samples.sigma, samples.count, samples.channel, k,
        channels=samples.channels, image_shape=samples.image_shape, block=samples.block,
    )


@functools.lru_cache(maxsize=1)
def _dictionary_factors() -> tuple[np.ndarray, ...] | None:
    """Return the dictionary's curves ``max(μ + F P, 0)``, μ, F (N, 16), P and the clipped rows."""
    p = DATA_DIR / _DICTIONARY_NAME
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
        mu, F, P = (np.asarray(doc[k], dtype=np.float64)
                    for k in ("mean", "coefficients", "components"))
        D = mu + F @ P
    except (OSError, ValueError, KeyError):
        return None
    keep = np.all(np.isfinite(D), axis=1) & (np.maximum(D, 0.0).max(axis=1) > 0)
    D, F = D[keep], F[keep]
    clipped = np.flatnonzero((D < 0).any(axis=1))
    D = np.maximum(D, 0.0)
    if D.shape[1] != N_BINS or not D.shape[0]:
        return None
    D.flags.writeable = False
    return D, mu, F, P, clipped


def dictionary() -> np.ndarray | None:
    """Curves (N, 256) of ``camnoise/data/nlf_dictionary.json`` (None if absent)."""
    f = _dictionary_factors()
    return None if f is None else f[0]


def _weighted_sums(curves: np.ndarray, w: np.ndarray, wt: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Return ``Σ_b wt d`` and ``Σ_b w d²`` (C, N) of the ``curves`` d (the dictionary's: by F)."""
    f = _dictionary_factors()
    if f is None or curves is not f[0]:
        return (curves @ wt.T).T, ((curves * curves) @ w.T).T
    D, mu, F, P, clipped = f
    s_dt = (F @ (P @ wt.T)).T + (wt @ mu)[:, None]
    s_dd = np.empty_like(s_dt)
    for c in range(w.shape[0]):  # Σ w (μ + F P)² = w·μ² + 2 F P (w μ) + rows of F (P w Pᵀ) Fᵀ
        s_dd[c] = (w[c] @ mu**2) + 2.0 * (F @ (P @ (w[c] * mu)))
        s_dd[c] += np.einsum("nk,nk->n", F @ ((P * w[c]) @ P.T), F)
    if clipped.size:
        s_dt[:, clipped] = (D[clipped] @ wt.T).T
        s_dd[:, clipped] = ((D[clipped] ** 2) @ w.T).T
    return s_dt, s_dd


def nearest_cameras(
    sigma: np.ndarray, valid: np.ndarray, curves: np.ndarray, n_neighbours: int = N_NEIGHBOURS,
) -> np.ndarray:
    """Return per channel the mean of the ``curves`` (N, 256) nearest ``sigma`` on its valid bins.

    Each curve is scaled to the channel's σ on the valid bins (least squares, weights
    1/σ²); the ``n_neighbours`` of least residual are averaged.  (C, 256), ≥ 0; a channel
    without valid bins keeps ``sigma``.
    """
    out = np.array(sigma, dtype=np.float64, copy=True)
    w = np.where(valid, 1.0 / np.maximum(sigma, 1e-4) ** 2, 0.0)  # (C, 256)
    t0 = np.where(valid, sigma, 0.0)
    wt = w * t0
    # best scale a = Σ w d t / Σ w d², residual Σ w t² − (Σ w d t)² / Σ w d²
    s_dt, s_dd = _weighted_sums(curves, w, wt)
    s_dd = np.maximum(s_dd, 1e-30)
    for c in range(sigma.shape[0]):
        if not valid[c].any():
            continue
        scale = s_dt[c] / s_dd[c]
        resid = float(np.sum(wt[c] * t0[c])) - s_dt[c] * s_dt[c] / s_dd[c]
        n = min(n_neighbours, resid.size)
        best = np.argpartition(resid, n - 1)[:n]
        best = best[np.lexsort((best, resid[best]))]  # the order of a stable argsort
        out[c] = (scale[best, None] * curves[best]).mean(axis=0)
    return np.maximum(np.nan_to_num(out, nan=0.0, posinf=0.0), 0.0)
