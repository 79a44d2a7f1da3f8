"""Single-image noise level function by Bayesian MAP (Liu et al. 2006, §4).

:func:`estimate_nlf` runs samples (:mod:`~camnoise.single.segment`), envelope
(:mod:`~camnoise.single.envelope`), extrapolation (:mod:`~camnoise.single.extrapolate`)
and the processed-noise correction (:mod:`~camnoise.single.processed`).

References
----------
C. Liu, W. T. Freeman, R. Szeliski and S. B. Kang, "Noise Estimation from a
Single Image", CVPR 2006, doi:10.1109/CVPR.2006.207.
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np

from camnoise._typing import RNGLike
from camnoise._validate import as_rng
from camnoise.errors import CamnoiseWarning, EstimationError, InvalidInputError
from camnoise.io import Frame
from camnoise.model.prior import load_prior
from camnoise.nlf import NLF, NoiseSamples, bin_centers
from camnoise.single import examine
from camnoise.single.bands import measured_bins
from camnoise.single.confidence import assess_confidence
from camnoise.single.envelope import FLAT_SIGMA, select_envelope
from camnoise.single.extrapolate import MapResult, fit_map
from camnoise.single.mapfit import MapFit, single_threaded_blas
from camnoise.single.options import EstimateOptions, is_white
from camnoise.single.processed import ProcessedNoise, processed_noise, processing_note
from camnoise.single.raw import estimate_raw, is_raw
from camnoise.single.segment import BlockSamples, extract

__all__ = ["estimate_nlf"]

MIN_LEVELS = 8
"""An image with fewer distinct values in every channel carries no noise information."""

NOISE_FREE_FRACTION = 0.4
"""An image whose blocks are fitted exactly (σ̂ < FLAT_SIGMA) in over this fraction is
taken as noise-free (synthetic or denoised) ..."""

NOISE_FREE_LEVELS = 3
"""... if those blocks span more than this many 1/32 intensity bins (a flat border or
overlay is one or a few levels, not a noise-free image) ..."""

NOISE_FREE_ALL = 0.95
"""... or make over this fraction of the blocks."""


def estimate_nlf(
    image: np.ndarray | Frame,
    *,
    rng: RNGLike = None,
    prior: Any = None,
    options: EstimateOptions | None = None,
) -> NLF:
    """Estimate the noise level function from a single image (Liu et al. 2006).

    Parameters
    ----------
    image : ndarray of shape (M, N), (M, N, 1) or (M, N, 3), or Frame
        Float in [0, 1], or uint8/uint16; at least 32×32. Raw CFA Frames are
        fitted per colour (:func:`camnoise.single.raw.estimate_raw`).
    rng : int, Generator or None
        Not used by the estimate; validated so callers may pass one generator.
    prior : NLFPrior or None
        Default :func:`camnoise.model.prior.load_prior`.
    options : EstimateOptions or None
        Every other setting; default ``EstimateOptions()``.

    Returns
    -------
    NLF
        σ of shape (C, 256), ``valid``, ``samples``, ``params``,
        ``diagnostics`` and ``fit`` (not serialized).

    Raises
    ------
    InvalidInputError
        Wrong shape or dtype, NaN/Inf, out of [0, 1], smaller than 32×32,
        constant, or fewer than 8 distinct levels in every channel.
    EstimationError
        No usable noise samples (everything clipped), or the image looks
        noise-free (over 40 % of the blocks fitted exactly, σ̂ < 1e-5); the
        samples are in ``partial``.

    Warns
    -----
    CamnoiseWarning
        The solver did not converge (the best point is returned).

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
    o = EstimateOptions() if options is None else options
    if is_raw(image, o):
        return estimate_raw(image, options=o, rng=as_rng(rng))
    if isinstance(image, Frame):
        image = image.array
    p = load_prior() if prior is None else prior

    def run(data: np.ndarray, image_shape: tuple[int, int], origins: np.ndarray) -> NLF:
        _check_levels(data)
        with single_threaded_blas():  # small matrices: BLAS threads cost more than they save
            return _estimate(data, o, p, image_shape, origins)

    as_rng(rng)  # validated only: the estimate is a property of the image
    return examine.estimate_image(image, o, run)


def _estimate(
    f: np.ndarray, options: EstimateOptions, prior: Any, image_shape: tuple[int, int],
    origins: np.ndarray,
) -> NLF:
    """Return the estimate of a validated float image (M, N, C) or tiles (n, 192, 192, C)."""
    t0 = time.perf_counter()
    o = options
    same = _identical_channels(f)
    work = f[..., :1] if same else f
    C = work.shape[-1]
    blocks, o, selection, fit, t_seg = _measure(work, options, prior, image_shape, origins)
    small = options
    if is_white(blocks.correlation.area):  # no bin measured: again on smaller blocks?
        small = options.for_support(blocks.correlation.area,
                                    fit.support & measured_bins(fit.envelope, C),
                                    _shared(blocks, C))
    if small is not options:
        blocks, o, selection, fit, t_seg = _measure(work, small, prior, image_shape, origins)
    t_map = time.perf_counter()
    tau = np.maximum(fit.curves(), 0.0)
    if not np.all(np.isfinite(tau)):
        msg = "the MAP solver produced a non-finite curve"
        raise EstimationError(msg, partial=blocks.samples)
    sol = fit.solution
    if not sol["success"]:
        warnings.warn(
            f"MAP solver did not converge ({sol['message']}); the curve is the best "
            f"point found (max constraint violation {sol['max_violation']:.2g})",
            CamnoiseWarning, stacklevel=5,  # _estimate, run, estimate_image, estimate_nlf, caller
        )
    # Reported support: bins measured by envelope points of a few blocks at least (a
    # bin with one or two blocks is a bound, and the curve there is the prior's).
    valid = fit.support & measured_bins(fit.envelope, C)
    channels = ("R", "G", "B") if f.shape[-1] == 3 else ("Y",)
    # the envelope reads the quietest blocks; processed noise averages higher (the fit
    # keeps the envelope curve, the posterior carries the same factor)
    proc = processed_noise(blocks.correlation.area) if o.processed_noise else None
    note = processing_note(proc, blocks.correlation.area)
    conf = assess_confidence(blocks.samples, fit.samples, tau, valid, channels[:C],
                             block_sizes=o.block_sizes, rho=blocks.cross_channel,
                             notes=() if note is None else (note,))
    if proc is not None:
        tau = tau * proc.ratio()
    repeat = 3 if same else 1
    if same:
        tau = np.repeat(tau, 3, axis=0)
        valid = np.repeat(valid, 3, axis=0)
        conf = conf.repeated(channels)
    times = {"time_segment_s": t_seg - t0, "time_envelope_map_s": t_map - t_seg,
             "time_total_s": time.perf_counter() - t0}
    return NLF(
        bin_centers(), tau, valid, channels=channels, method="liu2006",
        params=_params(options, o, fit, same),
        diagnostics=_diagnostics(blocks, selection.n_textured, fit, proc, times),
        samples=fit.samples, confidence=conf.to_dict(),
        fit=MapFit(problem=fit.problem, x=sol["x"], envelope=fit.envelope, options=o,
                   channel_repeat=repeat),
    )


def _measure(work: np.ndarray, o: EstimateOptions, prior: Any, image_shape: tuple[int, int],
             origins: np.ndarray) -> tuple[BlockSamples, EstimateOptions, Any, MapResult,
                                           float]:
    """Return blocks, options for their noise, envelope, MAP fit, time blocks were ready."""
    blocks = extract(work, o, image_shape=image_shape, origins=origins)
    _check_noise(blocks.samples)
    o = o.for_noise(blocks.correlation.area)  # white noise: channels fitted apart
    t_seg = time.perf_counter()
    selection = select_envelope(blocks, o)
    return blocks, o, selection, fit_map(selection, work.shape[-1], prior=prior, options=o), t_seg


def _shared(blocks: BlockSamples, C: int) -> float:
    """Return the confidence's ``shared`` measure, median over the channels (1 if none)."""
    rho, ch = blocks.cross_channel, blocks.samples.channel
    if rho is None or C < 2:
        return 1.0
    per = [np.percentile(rho[ch == c], 10) for c in range(C) if np.any(ch == c)]
    return float(np.median(per)) if per else 1.0


def _params(options: EstimateOptions, o: EstimateOptions, fit: MapResult,
            same: bool) -> dict[str, Any]:
    """Return the options given, and what the fit derived (``o``: the options used)."""
    shift = fit.prior_shift
    return {
        **options.to_dict(), "rgb_similarity_used": [float(v) for v in o.rgb_similarity],
        "block_sizes_used": [int(b) for b in o.block_sizes],
        "components": int(fit.problem.m), "identical_channels": bool(same),
        "prior_shift": None if shift is None else [float(v) for v in shift],
        "prior_weight": float(fit.problem.prior_weight),
        "abscissa_shift": float(fit.abscissa_shift),
    }


def _diagnostics(
    blocks: BlockSamples, n_textured: int, fit: MapResult, proc: ProcessedNoise | None,
    times: dict[str, float],
) -> dict[str, Any]:
    sol = fit.solution
    corr = blocks.correlation
    return {
        "solver": sol["method"], "success": sol["success"], "status": sol["status"],
        "message": sol["message"], "objective": sol["objective"],
        "iterations": sol["iterations"], "n_evals": sol["n_evals"],
        "max_violation": sol["max_violation"], "start": sol["start"],
        "extrapolated_by": fit.extrapolated_by, "map_x": [float(v) for v in sol["x"]],
        "n_constraints_used": sol["n_constraints_used"], "n_samples": len(blocks.samples),
        "n_textured_dropped": n_textured, "n_envelope": int(fit.envelope.sigma.size),
        "processed_noise": None if proc is None else proc.to_dict(),
        "correlation_area": corr.area.tolist(), "correlation_area2": corr.area2.tolist(),
        **times,
    }


def _identical_channels(f: np.ndarray) -> bool:
    return f.shape[-1] == 3 and np.array_equal(f[..., 0], f[..., 1]) and np.array_equal(
        f[..., 1], f[..., 2])


def _check_noise(samples: NoiseSamples) -> None:
    """Raise EstimationError when the image looks noise-free (see :data:`NOISE_FREE_FRACTION`)."""
    is_flat = samples.sigma < FLAT_SIGMA
    n_flat = int(np.count_nonzero(is_flat))
    flat_levels = np.unique(np.round(samples.intensity[is_flat] * 32).astype(np.int64)).size
    if len(samples) and n_flat > NOISE_FREE_FRACTION * len(samples) and (
        flat_levels > NOISE_FREE_LEVELS or n_flat > NOISE_FREE_ALL * len(samples)
    ):
        msg = (
            f"the image looks noise-free: {n_flat} of {len(samples)} unclipped blocks are "
            f"fitted exactly (σ < {FLAT_SIGMA:.1g} of full scale): a synthetic or denoised "
            "image, or compression (e.g. a low-quality JPEG) removed the noise; there is no "
            "noise left to measure"
        )
        raise EstimationError(msg, partial=samples)


def _check_levels(f: np.ndarray) -> None:
    levels = _few_levels(f)
    if levels < MIN_LEVELS:
        step = float(np.min(np.diff(np.unique(f[::7, ::7]).astype(np.float64)), initial=1.0))
        msg = (
            f"image has only {levels} distinct levels per channel: a binary or posterized "
            "image, or noise at or below the quantization step (σ below about "
            f"{step / 2:.2g} of full scale, half a step); it carries no noise to measure"
        )
        raise InvalidInputError(msg)


def _few_levels(f: np.ndarray, min_levels: int = MIN_LEVELS) -> int:
    """Return the largest number of distinct values in any channel, on a pixel subsample.

    At least ``min_levels`` may be a lower bound (callers only compare with it).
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
