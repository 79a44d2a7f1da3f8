"""Single-image noise level function by Bayesian MAP (Liu et al. 2006, §4).

Pipeline: :mod:`camnoise.single.segment` cuts the image into blocks and fits a
polynomial to each (noise samples, with correlation-corrected degrees of
freedom and effective counts; :mod:`camnoise.single.texture` removes texture
shared by the colour channels) → :mod:`camnoise.single.envelope` takes the lower
envelope per channel and intensity bin (§4.2) → :mod:`camnoise.single.problem`
builds the MAP problem under the PCA prior with derivative bounds and RGB
similarity (§4.3, eqs. 10–13), which :mod:`camnoise.single.mapfit` solves
(Newton's method; SLSQP when a constraint binds) → outside the data, the
nearest simulated camera curves centre a local prior for a second solve
(:mod:`camnoise.single.extrapolate`).  The result is an :class:`~camnoise.nlf.NLF`
whose ``fit`` is the :class:`~camnoise.single.mapfit.MapFit` the posterior
samples.

The settings are one :class:`~camnoise.single.options.EstimateOptions`; the
measured reasons for each default are in ``docs/single-image-estimator.md``.

Units: intensities and σ in normalized units of full scale, [0, 1].

References
----------
C. Liu, W. T. Freeman, R. Szeliski and S. B. Kang, "Noise Estimation from a
Single Image", CVPR 2006, doi:10.1109/CVPR.2006.207.
"""

from __future__ import annotations

import functools
import importlib
import time
import warnings
from typing import Any

import numpy as np

from camnoise._typing import RNGLike
from camnoise._validate import as_rng
from camnoise.errors import CamnoiseWarning, EstimationError, InvalidInputError
from camnoise.io import Frame
from camnoise.model.prior import load_prior
from camnoise.nlf import NLF, bin_centers
from camnoise.single import envelope, extrapolate, problem
from camnoise.single import examine as _examine
from camnoise.single.abscissa import ABSCISSA_SHIFT, to_clean_abscissa
from camnoise.single.bands import measured_bins
from camnoise.single.confidence import assess_confidence
from camnoise.single.envelope import FLAT_SIGMA, update_envelope, weak_texture_for
from camnoise.single.extrapolate import LOCAL_PRIOR_WEIGHT, dictionary
from camnoise.single.finescale import quantization_variance
from camnoise.single.mapfit import MapFit
from camnoise.single.options import EstimateOptions, legacy_options
from camnoise.single.processed import processed_noise
from camnoise.single.segment import TILE, check_block_sizes, extract, prepare_image, subset
from camnoise.single.texture import texture_keep
from camnoise.single.threads import single_threaded_blas

__all__ = ["estimate_nlf"]

_MOVED = {
    "lower_envelope": "camnoise.single.envelope",
    "Envelope": "camnoise.single.envelope",
    "build_problem": "camnoise.single.problem",
    "extrapolate_dictionary": "camnoise.single.extrapolate",
    "EXTRAPOLATIONS": "camnoise.single.options",
    "ENVELOPES": "camnoise.single.options",
    "ABSCISSAE": "camnoise.single.options",
    "DEFAULT_MAX_PIXELS": "camnoise.single.options",
}
"""Names that lived here before the estimator was split by job, and their new modules."""


def __getattr__(name: str) -> Any:
    new = _MOVED.get(name)
    if new is None:
        msg = f"module {__name__!r} has no attribute {name!r}"
        raise AttributeError(msg)
    warnings.warn(
        f"camnoise.single.estimate.{name} moved to {new}.{name}; import it from there "
        "(the old location goes in the next release)",
        DeprecationWarning, stacklevel=2,
    )
    return getattr(importlib.import_module(new), name)

_FLAT_LEVELS = 3
"""An image is taken as noise-free (over 40 % of its blocks fitted exactly) only if
its exactly-fitted blocks span more than this many 1/32 intensity bins (or make
over 95 % of the blocks): a flat border or overlay is not a noise-free image."""

def _few_levels(f: np.ndarray, min_levels: int = 8) -> int:
    """Largest number of distinct values in any channel (on a pixel subsample).

    A count of at least ``min_levels`` may come from a smaller subsample (it is
    a lower bound then): callers only compare it with ``min_levels``.
    """
    if f.ndim == 4:
        f = f.reshape(-1, f.shape[2], f.shape[3])
    step = max(1, int(np.sqrt(f.shape[0] * f.shape[1] / 40_000)))
    sub = f[::step, ::step]
    # Cheap first: a few hundred pixels of every channel with min_levels distinct
    # values already answer "enough levels" (the count is a lower bound then).
    quick = sub[:: max(1, sub.shape[0] // 16), :: max(1, sub.shape[1] // 16)]
    n_quick = max(int(np.unique(quick[..., c]).size) for c in range(f.shape[2]))
    if n_quick >= min_levels:
        return n_quick
    return max(int(np.unique(sub[..., c]).size) for c in range(f.shape[2]))



def _estimate(
    f: np.ndarray, o: EstimateOptions, prior: Any, rng: np.random.Generator,
    image_shape: tuple[int, int] | None,
) -> NLF:
    """Return the estimate of a validated float image (M, N, C) or tiles (n, 192, 192, C)."""
    t0 = time.perf_counter()
    C_in = f.shape[-1]
    same = C_in == 3 and np.array_equal(f[..., 0], f[..., 1]) and np.array_equal(
        f[..., 1], f[..., 2]
    )
    work = f[..., :1] if same else f
    C = work.shape[-1]
    samples, corr, rho = extract(
        work, block_sizes=o.block_sizes, max_pixels=o.max_pixels, correct_correlation=True,
        rng=rng, fit_order=o.fit_order, image_shape=image_shape, cross=True,
        cross_moments=o.texture_test is not None or o.texture_subtraction is not None,
        texture_subtract=o.texture_subtraction, fine=o.fine_scale_samples,
        quant_var=quantization_variance(work) if o.remove_quantization else 0.0,
        weak_correlation=o.weak_texture_correlation,
    )
    if prior is None:
        prior = load_prior()
    t_seg = time.perf_counter()
    is_flat = samples.sigma < FLAT_SIGMA
    n_flat = int(np.count_nonzero(is_flat))
    # A noise-free border or overlay is one or a few levels; a noise-free scene
    # (synthetic, denoised) is fitted exactly over its whole intensity range.
    flat_levels = np.unique(np.round(samples.intensity[is_flat] * 32).astype(np.int64)).size
    if len(samples) and n_flat > 0.4 * len(samples) and (
        flat_levels > _FLAT_LEVELS or n_flat > 0.95 * len(samples)
    ):
        msg = (
            f"the image looks noise-free: {n_flat} of {len(samples)} unclipped blocks are "
            "fitted exactly (a synthetic or denoised image); there is no noise to measure"
        )
        raise EstimationError(msg, partial=samples)
    env_samples, n_textured = samples, 0
    if o.texture_test is not None and rho is not None:
        keep = texture_keep(samples, rho, o.texture_test, o.envelope_bin_width)
        n_textured = int(np.count_nonzero(~keep))
        if n_textured:
            env_samples = subset(samples, keep)
    weak = weak_texture_for(work, corr.rho, o)  # a second estimator family, optional
    env = envelope.lower_envelope(env_samples, o, weak=weak)
    if env.sigma.size == 0:
        msg = (
            "no usable noise samples: every block is clipped or noise-free "
            f"({len(samples)} samples); the image carries no noise information"
        )
        raise EstimationError(msg, partial=samples)
    make_problem = functools.partial(problem.build_problem, n_channels=C, prior=prior, options=o)
    prob = make_problem(env)
    valid = env.support(C)
    how = "prior"
    shift = None
    sol = None
    shifted = False
    if o.extrapolation == "local" and not valid.all() and valid.any():
        D = dictionary()
        if D is not None:
            # Empirical-Bayes local prior: centre the PCA prior on the nearest simulated
            # cameras, fitted to the valid bins of a first MAP (exact when Newton's
            # unconstrained optimum is feasible, as usual; otherwise a coarse SLSQP solve:
            # ftol 1e-3, <= 25 iterations, no L-BFGS-B fallback — the neighbours need the
            # curve's shape, not the exact optimum; measured in
            # docs/single-image-estimator.md), and solve under it.  The result is a MAP
            # curve of the prior's family (constraints hold).  The first MAP's problem
            # comes from extrapolate.coarse_problem (the same problem by default).
            prob_c = extrapolate.coarse_problem(prob)
            coarse = prob_c.solve(ftol=1e-3, maxiter=25, fallback=False)
            tau0 = np.maximum(prob_c.curves(coarse["x"]), 1e-6)
            if ABSCISSA_SHIFT > 0 and o.abscissa == "clean":
                # the dark-end abscissa correction needs a first curve: the coarse MAP
                shifted = True
                moved = to_clean_abscissa(env_samples, tau0)
                env = update_envelope(env, env_samples, moved, o, weak=weak)
                env_samples = moved
                valid = env.support(C)
            tt = extrapolate.extrapolate_dictionary(tau0, valid, D, targets_only=True)
            target = tt[valid.any(axis=1)].mean(axis=0)
            shift, *_ = np.linalg.lstsq(prob.basis, target - prob.mean, rcond=None)
            prob2 = make_problem(env, prior_shift=shift, prior_weight=LOCAL_PRIOR_WEIGHT)
            sol2 = prob2.solve()
            if np.all(np.isfinite(prob2.curves(sol2["x"]))):
                prob, sol, how = prob2, sol2, "local"
            else:
                shift = None
                if shifted:  # the plain MAP on the moved samples' envelope
                    prob = make_problem(env)
    if sol is None:
        sol = prob.solve()
    t_map = time.perf_counter()
    tau = np.maximum(prob.curves(sol["x"]), 0.0)
    if not np.all(np.isfinite(tau)):
        msg = "the MAP solver produced a non-finite curve"
        raise EstimationError(msg, partial=samples)
    if o.extrapolation == "dictionary" and not valid.all():
        D = dictionary()
        if D is not None and valid.any():
            tau = extrapolate.extrapolate_dictionary(tau, valid, D)
            how = "dictionary"
    if not sol["success"]:
        warnings.warn(
            f"MAP solver did not converge ({sol['message']}); the curve is the best "
            f"point found (max constraint violation {sol['max_violation']:.2g})",
            CamnoiseWarning, stacklevel=4,  # _estimate <- run <- estimate_nlf <- caller
        )
    # Reported support: bins measured by envelope points of a few blocks at least (a
    # bin with one or two blocks is a bound, and the curve there is the prior's).
    valid = valid & measured_bins(env, C)
    channels = ("R", "G", "B") if C_in == 3 else ("Y",)
    conf = assess_confidence(samples, env_samples, tau, valid, channels[:C],
                             block_sizes=o.block_sizes, rho=rho)
    # the envelope reads the quietest blocks; processed noise averages higher (the fit
    # keeps the envelope curve, the posterior carries the same factor)
    proc = processed_noise(corr.area) if o.processed_noise else None
    if proc is not None:
        tau = tau * proc.ratio()
    if same:
        tau = np.repeat(tau, 3, axis=0)
        valid = np.repeat(valid, 3, axis=0)
        conf = conf.repeated(channels)
    params = {
        **o.to_dict(), "components": int(prob.m), "identical_channels": bool(same),
        "prior_shift": None if shift is None else [float(v) for v in shift],
        "prior_weight": float(prob.prior_weight),
        "abscissa_shift": float(ABSCISSA_SHIFT) if shifted else 0.0,
    }
    diagnostics = {
        "solver": sol["method"], "success": sol["success"], "status": sol["status"],
        "message": sol["message"], "objective": sol["objective"],
        "iterations": sol["iterations"], "n_evals": sol["n_evals"],
        "max_violation": sol["max_violation"], "start": sol["start"],
        "extrapolated_by": how, "map_x": [float(v) for v in sol["x"]],
        "n_constraints_used": sol["n_constraints_used"], "n_samples": len(samples),
        "n_textured_dropped": n_textured,
        "n_envelope": int(env.sigma.size),
        "processed_noise": None if proc is None else proc.to_dict(),
        "correlation_area": corr.area.tolist(), "correlation_area2": corr.area2.tolist(),
        "time_segment_s": t_seg - t0, "time_envelope_map_s": t_map - t_seg,
        "time_total_s": time.perf_counter() - t0,
    }
    fit = MapFit(problem=prob, x=sol["x"], envelope=env, options=o,
                 channel_repeat=3 if same else 1)
    return NLF(
        bin_centers(), tau, valid, channels=channels, method="liu2006", params=params,
        diagnostics=diagnostics, samples=env_samples, fit=fit, confidence=conf.to_dict(),
    )



def estimate_nlf(
    image: np.ndarray | Frame,
    *,
    rng: RNGLike = None,
    prior: Any = None,
    options: EstimateOptions | None = None,
    **deprecated: Any,
) -> NLF:
    """Estimate the noise level function from a single image (Liu et al. 2006).

    Parameters
    ----------
    image : ndarray of shape (M, N), (M, N, 1) or (M, N, 3), or Frame
        Float in [0, 1], or uint8/uint16 scaled by the dtype's maximum; RGB
        order; at least 32×32 pixels.  A :class:`camnoise.io.Frame` (from
        :func:`camnoise.io.read_image`) is read through its ``array``, i.e.
        normalized by its bit depth or white level.
    rng : int, Generator or None
        Only used to pick tiles when the image exceeds ``options.max_pixels``;
        the result is otherwise deterministic.
    prior : NLFPrior or None
        Default :func:`camnoise.model.prior.load_prior`.
    options : EstimateOptions or None
        Every other setting (:class:`~camnoise.single.options.EstimateOptions`);
        default ``EstimateOptions()``.
    **deprecated
        The keyword names of the former signature (``s``, ``m``, ``gamma1``,
        ``bin_width``, ``extrapolate``, ...) are accepted for one release with a
        :class:`DeprecationWarning` naming the option to use instead.

    Returns
    -------
    NLF
        σ of shape (C, 256) on the bin centres (C = 3 for RGB, 1 for grey),
        ``valid`` where envelope points support the curve (elsewhere the prior
        extrapolates), ``samples`` (those the envelope used), ``params`` (the
        options and what the fit derived: ``components``, ``prior_shift``...),
        solver ``diagnostics`` and ``fit``, the
        :class:`~camnoise.single.mapfit.MapFit` (not serialized).

    Raises
    ------
    InvalidInputError
        Wrong shape or dtype, NaN/Inf, out of [0, 1], smaller than 32×32,
        constant, or fewer than 8 distinct levels in every channel.
    EstimationError
        No usable noise samples (everything clipped), or the image looks
        noise-free (over 40 % of the blocks fitted exactly, σ̂ < 1e-5); the
        samples are in ``partial``.
    TypeError
        A keyword that is neither an option nor a former keyword name.

    Warns
    -----
    CamnoiseWarning
        The solver did not converge (the best point is returned).

    Notes
    -----
    An RGB image whose three channels are identical is estimated once.  Images
    above ``options.max_pixels`` are examined on random tiles in rounds until
    the curve stops moving (:mod:`camnoise.single.examine`).

    References
    ----------
    C. Liu, W. T. Freeman, R. Szeliski and S. B. Kang, "Noise Estimation from
    a Single Image", CVPR 2006, eqs. 9–13, doi:10.1109/CVPR.2006.207.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> ramp = np.linspace(0.2, 0.8, 256)[None, :] * np.ones((128, 1))
    >>> img = np.clip(ramp + 0.02 * rng.standard_normal(ramp.shape), 0, 1)
    >>> nlf = estimate_nlf(img)
    >>> bool(abs(nlf(0.5) - 0.02) < 0.003)
    True
    """
    o = legacy_options(options, deprecated, caller="estimate_nlf")
    if isinstance(image, Frame):
        image = image.array
    g = as_rng(rng)
    plan = _examine.plan(image, o.max_pixels, o.examine_tol, g)
    if plan is None:
        f, image_shape = prepare_image(image, o.max_pixels, g)
        shape = f.shape[-3:]
    else:
        image_shape, shape = plan.image_shape, (TILE, TILE, plan.n_channels)
    check_block_sizes(o.block_sizes, shape)

    def run(tiles: np.ndarray) -> NLF:
        _check_levels(tiles)
        with single_threaded_blas():  # small matrices: BLAS threads cost more than they save
            return _estimate(tiles, o, prior, g, image_shape)

    if plan is not None and o.examine_tol is not None:
        return _examine.examine(plan, run, tol=o.examine_tol)
    return _examine.with_examine(run(f), o.examine_tol)


def _check_levels(f: np.ndarray) -> None:
    levels = _few_levels(f)
    if levels < 8:
        msg = (
            f"image has only {levels} distinct levels per channel (a binary or posterized "
            "image): it carries no noise information"
        )
        raise InvalidInputError(msg)
