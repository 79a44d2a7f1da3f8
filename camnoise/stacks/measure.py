"""Ground-truth NLFs from exposure stacks: :func:`measure_stack_nlf`, one frame at a time."""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from camnoise._typing import PathLike
from camnoise.errors import CamnoiseWarning, InvalidInputError
from camnoise.nlf import StackNLF, bin_centers
from camnoise.stacks.binning import bin_stack, level_scale
from camnoise.stacks.checkpoint import StackState
from camnoise.stacks.corrections import DRIFT_TOL, DRIFT_Z, level_is_measurable, mean_level
from camnoise.stacks.frames import StackItem, ident_of, to_item
from camnoise.stacks.frames import prefetch as prefetch_items
from camnoise.stacks.options import StackOptions
from camnoise.stacks.run import StackRun

__all__ = ["StackInterrupted", "measure_stack_nlf"]


class StackInterrupted(Exception):
    """Raised by ``stop_after``: the run stopped after checkpointing, on request."""

    def __init__(self, n_done: int) -> None:
        super().__init__(f"stopped after {n_done} frames (checkpoint written)")
        self.n_done = n_done


def measure_stack_nlf(
    frames: Iterable[Any],
    options: StackOptions | Mapping[str, Any] | None = None,
    *,
    progress: bool = False,
    prefetch: bool = True,
    checkpoint: PathLike | None = None,
    resume: bool = True,
    stop_after: int | None = None,
) -> StackNLF:
    """Measure the temporal NLF of a static scene from repeated exposures.

    Parameters
    ----------
    frames : iterable
        Frames of one static scene, consumed once: ndarrays (M, N) or (M, N, C),
        :class:`camnoise.io.readers.Frame` objects or file paths; a sequence
        when outliers are rejected (it is read twice).
    options : StackOptions or mapping, optional
        Validated into :class:`StackOptions`. Default: ``StackOptions()``.
    progress : bool
        Show a progress bar on stderr.
    prefetch : bool
        Decode the next frame in a background thread while accumulating.
    checkpoint : str or Path, optional
        ``.npz`` saved every ``options.checkpoint_every`` frames, deleted after
        success; a resumed run gives the uninterrupted result.
    resume : bool
        Continue from ``checkpoint`` if it exists.
    stop_after : int, optional
        Raise :class:`StackInterrupted` (after checkpointing) once this many
        frames were consumed in total; for tests and splitting long runs.

    Returns
    -------
    StackNLF
        ``sigma`` (C, 256), NaN where empty; ``lower``/``upper`` χ² interval
        corrected for correlated noise; ``count``; ``fpn_sigma``;
        ``corrections``; ``meta`` (frames, shapes, DSNU/PRNU).

    Raises
    ------
    InvalidInputError
        Bad options, fewer than ``min_frames`` frames, unusable frames, a
        checkpoint of other frames or options.
    StackMismatchError
        Frames differ in shape, channels, bit depth, dtype, black/white
        level or exposure, or a shift exceeds ``max_shift``.

    Warns
    -----
    CamnoiseWarning
        Every bin invalid, or a zero temporal variance everywhere (the same
        frame given twice).

    Notes
    -----
    Each pixel's unbiased variance is pooled into the bin of its mean intensity (the EMVA
    1288 pair estimate for N = 2); memory does not grow with N.

    References
    ----------
    C. Liu, W. T. Freeman, R. Szeliski and S. B. Kang, "Noise Estimation from
    a Single Image", CVPR 2006, doi:10.1109/CVPR.2006.207 (§5).
    EMVA Standard 1288, Release 3.0.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> scene = np.tile(np.linspace(0.1, 0.9, 64), (64, 1))
    >>> frames = [scene + rng.normal(0, 0.01, scene.shape) for _ in range(8)]
    >>> res = measure_stack_nlf(frames, StackOptions(min_pixels_per_bin=10, drift="none"))
    >>> bool(abs(np.nanmedian(res.sigma) - 0.01) < 0.001)
    True
    """
    opts = _as_options(options)
    if opts.passes == 2 and not isinstance(frames, Sequence):
        msg = (
            "outlier rejection needs two passes over the frames: pass a sequence (list of "
            "paths, Frames or arrays), not a one-shot iterator"
        )
        raise InvalidInputError(msg)
    key = opts.checkpoint_key()
    ckpt = None if checkpoint is None else Path(checkpoint)
    made_dir = ckpt is not None and not ckpt.parent.exists()  # removed again after success
    run: StackRun | None = None
    if ckpt is not None and resume and ckpt.exists():
        run = StackRun(StackState.load(ckpt, key), opts)
    stopped_early = None
    total = opts.passes * len(frames) if isinstance(frames, Sequence) else None
    bar = _progress_bar(progress, total)
    try:
        while True:
            pass_no = 1 if run is None else run.state.pass_no
            run, stopped_early = _run_pass(frames, run, opts, ckpt=ckpt, stop_after=stop_after,
                                           bar=bar, prefetch=prefetch)
            if run.state.n_done < opts.min_frames:
                msg = (
                    f"need at least {opts.min_frames} frames for a noise estimate, "
                    f"got {run.state.n_done}"
                )
                raise InvalidInputError(msg)
            if pass_no < opts.passes:
                run.start_outlier_pass()
                if ckpt is not None:
                    run.state.save(ckpt, key)
                continue
            break
    finally:
        if bar is not None:
            bar.close()
    result = _result(run.state, opts, stopped_early)
    if ckpt is not None and ckpt.exists():
        ckpt.unlink()
    if made_dir and ckpt is not None:
        with contextlib.suppress(OSError):  # not empty: another file was written there
            ckpt.parent.rmdir()
    return result


def _as_options(options: StackOptions | Mapping[str, Any] | None) -> StackOptions:
    if isinstance(options, StackOptions | None):
        return options or StackOptions()
    if isinstance(options, Mapping):
        return StackOptions.from_dict(options)
    msg = f"options must be a StackOptions, a mapping or None; got {type(options).__name__}"
    raise InvalidInputError(msg)


def _progress_bar(enabled: bool, total: int | None) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", desc="stack")


def _run_pass(frames: Iterable[Any], run: StackRun | None, opts: StackOptions, *,
              ckpt: Path | None, stop_after: int | None, bar: Any, prefetch: bool,
              ) -> tuple[StackRun, str | None]:
    """One pass over ``frames`` (skipping those a resumed checkpoint already consumed)."""
    n_skip = 0 if run is None else run.state.n_done
    skipped: list[str] = []
    key = opts.checkpoint_key()

    def items() -> Iterator[tuple[int, StackItem]]:
        for k, obj in enumerate(frames):
            if k < n_skip:
                skipped.append(ident_of(obj, k))
                continue
            yield k, to_item(obj, k)

    stopped = None
    for k, item in prefetch_items(items(), prefetch):
        if run is None:
            run = StackRun.start(item, opts)
        st = run.state
        if skipped:
            done = st.idents[: len(skipped)]
            if skipped != done:
                msg = (
                    "the frames do not match the checkpoint: it consumed "
                    f"{done[:3]}... but the stack starts with {skipped[:3]}...; delete the "
                    "checkpoint or pass resume=False"
                )
                raise InvalidInputError(msg)
            skipped.clear()
        run.check_match(item, k)
        run.add_frame(item, k)
        del item  # free the frame before the next one is taken (peak memory)
        if bar is not None:
            bar.update(1)
        if ckpt is not None and st.n_done % opts.checkpoint_every == 0:
            st.save(ckpt, key)
        if stop_after is not None and run.total_done >= stop_after:
            if ckpt is not None:
                st.save(ckpt, key)
            raise StackInterrupted(st.n_done)
        if (
            opts.stop_relative_width is not None
            and st.pass_no == opts.passes
            and st.n_done >= opts.min_frames
            and st.n_done % opts.stop_check_every == 0
        ):
            binned = bin_stack(st, opts)
            w = binned.rel_width[binned.valid]
            if w.size and float(w.max()) <= opts.stop_relative_width:
                stopped = (
                    f"relative interval width {float(w.max()):.4g} <= "
                    f"{opts.stop_relative_width} after {st.n_done} frames"
                )
                break
    if run is None:
        msg = "the stack is empty: no frames were given"
        raise InvalidInputError(msg)
    if skipped:
        msg = (
            f"the checkpoint has consumed {n_skip} frames but only {len(skipped)} were given; "
            "delete the checkpoint or pass resume=False"
        )
        raise InvalidInputError(msg)
    return run, stopped


def _result(state: StackState, opts: StackOptions, stopped: str | None) -> StackNLF:
    """Build the StackNLF of a finished run, with its corrections and metadata."""
    binned = bin_stack(state, opts, fpn=True)
    per_pixel = np.ndim(state.acc.count) > 0
    H, W, C = state.shape
    n_bad_total = int(np.count_nonzero(state.bad))
    corrections: dict[str, Any] = {
        "clipped_or_nonfinite_pixels": n_bad_total,
        "clipped_fraction": n_bad_total / float(H * W * C),
        "correlation_factor": [float(f) for f in binned.correlation_factor],
        "variance_heterogeneity": [float(np.median(h[v])) if v.any() else 0.0
                                   for h, v in zip(binned.heterogeneity, binned.valid,
                                                   strict=True)],
        "registration": opts.registration,
        "drift": opts.drift,
    }
    if opts.drift != "none" and state.ratios:
        r = np.array(state.ratios)
        corrections["drift_ratios"] = [float(v) for v in r]
        corrections["drift_max_abs"] = float(np.max(np.abs(r - 1.0)))
        corrections["drift_ratio_stderr"] = [float(v) for v in state.ratio_se]
        corrections["drift_corrected_frames"] = list(state.corrected)
        corrections["drift_level_scale"] = level_scale(state)
        corrections["drift_black_level"] = 0.0 if opts.black_level is None else opts.black_level
        corrections["drift_note"] = (
            f"ratios of the signal above black differing from 1 by more than "
            f"max({DRIFT_TOL:g}, {DRIFT_Z:g} standard errors) are divided out"
            if opts.drift == "correct"
            else "measured only"
        )
        if state.ref_sub is not None and not level_is_measurable(*mean_level(state.ref_sub)):
            corrections["drift_note"] = (
                "first frame has no measurable signal above black (dark frame): the ratios "
                "are undefined and nothing was corrected"
            )
    if opts.registration == "phase":
        corrections["shifts"] = state.shifts
        corrections["max_shift_measured"] = float(
            max((max(abs(a), abs(b)) for a, b in state.shifts), default=0.0)
        )
    if state.float_from is not None:
        corrections["accumulator_float_from_frame"] = state.float_from
    if per_pixel:
        corrections["outlier_threshold_sigma"] = opts.outlier_sigma
        corrections["outliers_rejected"] = state.rejected
        corrections["outlier_fraction"] = state.rejected / max(state.considered, 1)
    if stopped:
        corrections["stopped_early"] = stopped
    meta = dict(state.meta0)
    meta.update(
        frames=list(state.idents), shape=[H, W, C], margin=state.margin, spatial=binned.spatial,
        bin_mean=[[float(v) if np.isfinite(v) else None for v in row]
                  for row in binned.mean_intensity],
        spatial_note="spatial_sigma/PRNU are EMVA-style fixed-pattern figures; meaningful "
        "only for a uniformly lit (flat) or dark scene",
    )
    if not binned.valid.any():
        warnings.warn("no intensity bin has enough unclipped pixels; every bin is valid=False "
                      f"(min_pixels_per_bin={opts.min_pixels_per_bin})", CamnoiseWarning,
                      stacklevel=3)
    _warn_if_no_temporal_noise(binned.sigma, binned.count, state.idents)
    return StackNLF(
        bin_centers(), binned.sigma, binned.lower, binned.upper, binned.count, binned.valid,
        channels=state.channels, n_frames=binned.n_frames, confidence=opts.confidence,
        fpn_sigma=binned.fpn_sigma, corrections=corrections, meta=meta,
    )


def _warn_if_no_temporal_noise(sigma: np.ndarray, count: np.ndarray, idents: list[str]) -> None:
    """Warn when every populated bin has σ = 0: the frames carry no temporal noise."""
    filled = (count > 0) & np.isfinite(sigma)
    if filled.any() and not np.any(sigma[filled] > 0):
        same = ", ".join(idents[:3]) + (", ..." if len(idents) > 3 else "")
        warnings.warn(
            f"the temporal variance is zero in every bin: the frames ({same}) are identical "
            "(saturated, synthetic, or copies of one frame); a stack needs separate "
            "exposures of a noisy sensor", CamnoiseWarning, stacklevel=4)
