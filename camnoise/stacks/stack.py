"""Ground-truth NLFs from exposure stacks: streaming per-pixel mean and variance.

:func:`measure_stack_nlf` reads N frames of a static scene one at a time,
keeps float64 Welford accumulators (mean and sum of squared deviations) per
pixel and channel, and pools the per-pixel unbiased variances into the
256-bin NLF grid by the intensity of each pixel's mean.  Memory does not grow
with N; frames are processed in row tiles.

References
----------
C. Liu, W. T. Freeman, R. Szeliski and S. B. Kang, "Noise Estimation from a
Single Image", CVPR 2006, doi:10.1109/CVPR.2006.207 (§5: 29 exposures).
B. P. Welford, "Note on a method for calculating corrected sums of squares
and products", Technometrics 4 (1962); T. F. Chan, G. H. Golub and R. J.
LeVeque, "Updating formulae and a pairwise algorithm for computing sample
variances" (1979).
EMVA Standard 1288, Release 3.0 (temporal variance from a pair: var(A − B)/2).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import queue
import threading
import warnings
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from camnoise._atomic import atomic_path
from camnoise._typing import PathLike
from camnoise.errors import CamnoiseWarning, InvalidInputError, StackMismatchError
from camnoise.nlf import N_BINS, StackNLF, bin_centers

__all__ = ["M2_DTYPE", "StackInterrupted", "measure_stack_nlf"]

_REGISTRATION = ("none", "phase")
_DRIFT = ("none", "measure", "correct")
_CORR_LAG = 3  # noise correlation measured over lags |dr|, |dc| <= 3
_CORR_CROP = 256  # ... on a central crop of this many rows and columns
_CORR_FRAMES = 8  # ... from the deviations of frames 2..9 (enough for the lags that matter)
_CKPT_VERSION = 1
M2_DTYPE = np.float32  # storage of the per-pixel sum of squared deviations (see _Accumulator)
_INT_MAX_FRAMES = 60000  # integer sums stay exact (uint32 Σx, uint64 n·Σx² − (Σx)²) up to here
_FPN_SAMPLES = 8_000_000  # values used for the fixed-pattern statistics of large frames
_DRIFT_SAMPLES = 1_000_000  # samples (whole rows) used to measure a frame's brightness
_INT_CHUNK = 16  # rows per integer-sum step (keeps the squares buffer in cache)
_DRIFT_TOL = 1e-4  # drift ratios closer to 1 than this are not corrected (integer path kept)


# --------------------------------------------------------------------------- accumulators
@dataclass
class _Accumulator:
    """Per-pixel Welford/Chan accumulator in stored units (before normalization).

    The mean is float64.  The sum of squared deviations ``m2`` is stored as
    :data:`M2_DTYPE` (float32) while every increment is computed in float64:
    its relative rounding error stays below ~1e-7·√N, five orders of magnitude
    under the statistical error of any variance, and a 24 MP RGB stack then
    fits in 1.5 GB (two float64 planes alone would take 1.15 GB).

    ``count`` is a scalar when every pixel saw every frame, else an int32
    array (outlier rejection).  ``merge`` combines two accumulators (tiles,
    processes, partial stacks) exactly as one pass over all frames would, up
    to rounding.

    Integer frames (uint8/uint16) start in an exact *integer* mode: per-pixel
    sums ``s1 = Σx`` (uint32) and ``s2 = Σx²`` (uint64), from which the mean
    and ``m2 = (n·s2 − s1²)/n`` follow exactly (integer arithmetic) — half the
    memory traffic of the float update, and no rounding at all.  The first
    time a frame needs a non-integer correction (drift), more than
    :data:`_INT_MAX_FRAMES` frames, or outlier rejection, the accumulator is
    converted in place (``to_float``: the uint64 plane becomes the float64
    mean, the uint32 plane the float32 m2) and continues with Welford updates.
    """

    mean: np.ndarray | None
    m2: np.ndarray | None
    count: Any  # int or ndarray of int32
    s1: np.ndarray | None = None
    s2: np.ndarray | None = None

    @property
    def is_int(self) -> bool:
        """True in the exact integer-sum mode."""
        return self.s1 is not None

    @classmethod
    def empty_int(cls, shape: tuple[int, ...]) -> _Accumulator:
        """Integer-sum accumulator for uint8/uint16 frames."""
        return cls(None, None, 0, np.zeros(shape, np.uint32), np.zeros(shape, np.uint64))

    def mean_rows(self, rows: Any = slice(None), cols: Any = slice(None)) -> np.ndarray:
        """Per-pixel mean (float64) of a row (and column) range."""
        if self.s1 is not None:
            n = max(int(self.count), 1)
            return self.s1[rows, cols].astype(np.float64) / n
        assert self.mean is not None
        return self.mean[rows, cols]

    def m2_rows(self, rows: Any = slice(None)) -> np.ndarray:
        """Per-pixel sum of squared deviations (float64) of a row range."""
        if self.s1 is not None and self.s2 is not None:
            n = int(self.count)
            if n == 0:
                return np.zeros(self.s1[rows].shape)
            a = self.s1[rows].astype(np.uint64)
            num = self.s2[rows] * np.uint64(n) - a * a  # exact: n Σx² − (Σx)² >= 0
            return num.astype(np.float64) / n
        assert self.m2 is not None
        return self.m2[rows].astype(np.float64)

    def to_float(self, tile_rows: int = 128) -> None:
        """Convert integer sums to (mean, m2) in place, reusing their memory."""
        if self.s1 is None or self.s2 is None:
            return
        s1, s2 = self.s1, self.s2
        mean = s2.view(np.float64)
        m2 = s1.view(np.float32)
        for r0 in range(0, s1.shape[0], tile_rows):
            sl = slice(r0, min(r0 + tile_rows, s1.shape[0]))
            mt = self.mean_rows(sl).copy()
            qt = self.m2_rows(sl)
            mean[sl] = mt
            m2[sl] = qt
        self.mean, self.m2, self.s1, self.s2 = mean, m2, None, None

    @classmethod
    def empty(cls, shape: tuple[int, ...], *, per_pixel: bool = False) -> _Accumulator:
        n: Any = np.zeros(shape, dtype=np.int32) if per_pixel else 0
        return cls(np.zeros(shape), np.zeros(shape, dtype=M2_DTYPE), n)

    def merge(self, other: _Accumulator) -> _Accumulator:
        """Return the Chan et al. combination of ``self`` and ``other``."""
        if self.is_int and other.is_int:
            assert self.s1 is not None
            assert self.s2 is not None
            assert other.s1 is not None
            assert other.s2 is not None
            return _Accumulator(
                None,
                None,
                int(self.count) + int(other.count),
                self.s1 + other.s1,
                self.s2 + other.s2,
            )
        if self.is_int or other.is_int:
            a, b = _Accumulator(*vars(self).values()), _Accumulator(*vars(other).values())
            for x in (a, b):
                if x.is_int:
                    x.s1, x.s2 = x.s1.copy(), x.s2.copy()  # type: ignore[union-attr]
                    x.to_float()
            return a.merge(b)
        assert self.mean is not None
        assert other.mean is not None
        assert self.m2 is not None
        assert other.m2 is not None
        if self.mean.shape != other.mean.shape:
            msg = f"cannot merge accumulators of shapes {self.mean.shape} and {other.mean.shape}"
            raise InvalidInputError(msg)
        na = np.asarray(self.count, dtype=np.float64)
        nb = np.asarray(other.count, dtype=np.float64)
        n = na + nb
        with np.errstate(invalid="ignore", divide="ignore"):
            delta = other.mean - self.mean
            w = np.where(n > 0, nb / np.where(n > 0, n, 1), 0.0)
            mean = self.mean + delta * w
            m2 = self.m2 + other.m2 + delta**2 * na * w
        count: Any
        if np.ndim(self.count) == 0 and np.ndim(other.count) == 0:
            count = int(self.count) + int(other.count)
        else:
            count = (np.asarray(self.count) + np.asarray(other.count)).astype(np.int32)
        return _Accumulator(mean, m2, count)

    def variance(self) -> np.ndarray:
        """Unbiased per-pixel variance (N − 1); NaN where fewer than 2 samples."""
        n = np.asarray(self.count, dtype=np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n >= 2, self.m2_rows() / np.maximum(n - 1, 1), np.nan)


# --------------------------------------------------------------------------- frame source
@dataclass
class _Item:
    ident: str
    data: np.ndarray  # (H, W, C) stored samples
    offset: np.ndarray  # (C,)
    scale: np.ndarray  # (C,)
    clip: tuple[float | None, float | None]
    meta: dict[str, Any]
    channels: tuple[str, ...]


def _ident_of(obj: Any, k: int) -> str:
    if isinstance(obj, str | os.PathLike):
        return os.fspath(obj)
    meta = getattr(obj, "meta", None)
    if isinstance(meta, dict) and meta.get("path"):
        return str(meta["path"])
    return f"#{k}"


def _to_item(obj: Any, k: int) -> _Item:
    from camnoise.io.readers import Frame, read_image

    if isinstance(obj, str | os.PathLike):
        reader = getattr(obj, "read", None)
        obj = reader() if callable(reader) else read_image(obj)
    if isinstance(obj, Frame):
        data = obj.data
        c = obj.n_channels
        offset = np.broadcast_to(obj.offset, (c,)).astype(np.float64)
        scale = np.broadcast_to(obj.scale, (c,)).astype(np.float64)
        clip = (obj.meta.get("clip_low"), obj.meta.get("clip_high"))
        meta = dict(obj.meta)
        channels = obj.channels
    else:
        data = np.asarray(obj)
        if data.dtype == np.bool_ or not (
            np.issubdtype(data.dtype, np.unsignedinteger) or np.issubdtype(data.dtype, np.floating)
        ):
            msg = f"frame {k} has dtype {data.dtype}; expected uint8/uint16 or float in [0, 1]"
            raise InvalidInputError(msg)
        c = 1 if data.ndim == 2 else (data.shape[2] if data.ndim == 3 else 0)
        if np.issubdtype(data.dtype, np.integer):
            full = float(np.iinfo(data.dtype).max)
            scale = np.full(c, 1.0 / full)
            clip = (0.0, full)
        else:
            scale = np.ones(c)
            clip = (0.0, 1.0)
        offset = np.zeros(c)
        meta = {}
        channels = {1: ("Y",), 3: ("R", "G", "B"), 4: ("R", "G1", "G2", "B")}.get(
            c, tuple(f"C{i}" for i in range(c))
        )
    if data.ndim == 2:
        data = data[:, :, None]
    if data.ndim != 3 or data.shape[0] < 2 or data.shape[1] < 2:
        msg = (
            f"frame {k} ({_ident_of(obj, k)}) must have shape (M, N), (M, N, C) or CFA planes "
            f"(M/2, N/2, 4) with M, N >= 2; got {np.shape(data)}"
        )
        raise InvalidInputError(msg)
    return _Item(_ident_of(obj, k), data, offset, scale, clip, meta, tuple(channels))


def _prefetch(it: Iterator[Any], enabled: bool) -> Iterator[Any]:
    """Run ``it`` one item ahead in a background thread (decoding overlaps the update).

    At most two items are alive: the one the consumer holds and the one being
    decoded (a token is handed to the worker only when the consumer takes an
    item), so a 24 MP frame costs two frame buffers, not three.
    """
    if not enabled:
        yield from it
        return
    q: queue.Queue[Any] = queue.Queue(maxsize=1)
    tokens = threading.Semaphore(1)
    stop = threading.Event()
    done = object()

    def worker() -> None:
        try:
            while True:
                tokens.acquire()
                if stop.is_set():
                    return
                try:
                    x = next(it)
                except StopIteration:
                    q.put((True, done))
                    return
                q.put((True, x))
                del x
        except BaseException as exc:  # re-raised in the consumer
            q.put((False, exc))

    t = threading.Thread(target=worker, daemon=True)
    t.start()
    try:
        while True:
            ok, x = q.get()
            if not ok:
                raise x
            if x is done:
                return
            tokens.release()  # decode the next item while this one is processed
            yield x
            x = None
    finally:
        stop.set()
        tokens.release()
        while t.is_alive():
            try:
                q.get_nowait()
            except queue.Empty:
                t.join(timeout=0.05)


# --------------------------------------------------------------------------- the state
@dataclass
class _State:
    """Everything a run needs to continue; saved whole in checkpoints."""

    shape: tuple[int, int, int]  # accumulator shape (after registration crop)
    margin: int
    offset: np.ndarray
    scale: np.ndarray
    clip: tuple[float | None, float | None]
    channels: tuple[str, ...]
    acc: _Accumulator
    bad: np.ndarray  # bool (H, W, C): clipped / non-finite in some frame
    corr: np.ndarray  # (C, 2, 2, 2L+1, 2L+1) per-frame mean of d(p) d(p+lag) by 2x2 site
    corr_n: int = 0
    ref_level: float | None = None
    ref_patch: np.ndarray | None = None
    dtype: str = ""
    pass_no: int = 1
    n_done: int = 0
    idents: list[str] = field(default_factory=list)
    ratios: list[float] = field(default_factory=list)
    ratio_se: list[float] = field(default_factory=list)
    corrected: list[int] = field(default_factory=list)
    ref_sub: np.ndarray | None = None  # every 8th row of the first frame (drift reference)
    shifts: list[list[float]] = field(default_factory=list)
    rejected: int = 0
    considered: int = 0
    pass1_mean: np.ndarray | None = None  # float32, outlier pass 2
    pass1_sigma: np.ndarray | None = None  # (C, N_BINS) robust σ in stored units
    pmin: np.ndarray | None = None  # float32 per-pixel extremes (outlier pass 1)
    pmax: np.ndarray | None = None
    bufs: tuple[np.ndarray, ...] | None = None  # tile work buffers (not saved)
    float_from: int | None = None  # frame at which integer sums became float Welford
    exposure: Any = None
    meta0: dict[str, Any] = field(default_factory=dict)

    # -- checkpoint I/O
    def save(self, path: Path, config_key: str) -> None:
        acc = self.acc
        acc_arrays = (
            {"s1": acc.s1, "s2": acc.s2} if acc.is_int else {"mean": acc.mean, "m2": acc.m2}
        )
        arrays: dict[str, Any] = {
            **acc_arrays,
            "count": np.asarray(self.acc.count),
            "bad": self.bad,
            "corr": self.corr,
            "offset": self.offset,
            "scale": self.scale,
        }
        for name in ("ref_patch", "pass1_mean", "pass1_sigma", "pmin", "pmax", "ref_sub"):
            v = getattr(self, name)
            if v is not None:
                arrays[name] = v
        info = {
            "version": _CKPT_VERSION,
            "config": config_key,
            "shape": list(self.shape),
            "margin": self.margin,
            "clip": list(self.clip),
            "channels": list(self.channels),
            "ref_level": self.ref_level,
            "dtype": self.dtype,
            "pass_no": self.pass_no,
            "n_done": self.n_done,
            "float_from": self.float_from,
            "corr_n": self.corr_n,
            "idents": self.idents,
            "ratios": self.ratios,
            "ratio_se": self.ratio_se,
            "corrected": self.corrected,
            "shifts": self.shifts,
            "rejected": self.rejected,
            "considered": self.considered,
            "exposure": self.exposure,
            "meta0": _plain(self.meta0),
            "per_pixel": bool(np.ndim(self.acc.count)),
        }
        arrays["info"] = np.frombuffer(json.dumps(info).encode("utf-8"), dtype=np.uint8)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp, tmp.open("wb") as fh:
            np.savez(fh, **arrays)

    @classmethod
    def load(cls, path: Path, config_key: str) -> _State | None:
        try:
            with np.load(path, allow_pickle=False) as z:
                info = json.loads(bytes(z["info"]).decode("utf-8"))
                arr = {k: z[k] for k in z.files if k != "info"}
        except (OSError, ValueError, KeyError) as exc:
            msg = f"checkpoint {path} is unreadable ({exc}); delete it to start over"
            raise InvalidInputError(msg) from None
        if info.get("version") != _CKPT_VERSION or info.get("config") != config_key:
            msg = (
                f"checkpoint {path} was written with different settings or frames; delete it "
                "or pass resume=False to start over"
            )
            raise InvalidInputError(msg)
        count: Any = arr["count"] if info["per_pixel"] else int(arr["count"])
        st = cls(
            shape=tuple(info["shape"]),
            margin=info["margin"],
            offset=arr["offset"],
            scale=arr["scale"],
            clip=tuple(info["clip"]),
            channels=tuple(info["channels"]),
            acc=_Accumulator(arr.get("mean"), arr.get("m2"), count, arr.get("s1"), arr.get("s2")),
            bad=arr["bad"],
            corr=arr["corr"],
            corr_n=info["corr_n"],
            float_from=info.get("float_from"),
            ref_level=info["ref_level"],
            ref_patch=arr.get("ref_patch"),
            dtype=info["dtype"],
            pass_no=info["pass_no"],
            n_done=info["n_done"],
            idents=list(info["idents"]),
            ratios=list(info["ratios"]),
            shifts=[list(s) for s in info["shifts"]],
            rejected=info["rejected"],
            considered=info["considered"],
            pass1_mean=arr.get("pass1_mean"),
            pass1_sigma=arr.get("pass1_sigma"),
            ratio_se=list(info["ratio_se"]),
            corrected=list(info["corrected"]),
            ref_sub=arr.get("ref_sub"),
            pmin=arr.get("pmin"),
            pmax=arr.get("pmax"),
            exposure=info["exposure"],
            meta0=info["meta0"],
        )
        return st


def _plain(d: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        try:
            json.dumps(v)
        except TypeError:
            v = str(v)
        out[str(k)] = v
    return out


# --------------------------------------------------------------------------- public API
def measure_stack_nlf(
    frames: Iterable[Any],
    *,
    confidence: float = 0.95,
    min_count: int = 50,
    registration: str = "none",
    max_shift: int = 16,
    drift: str = "correct",
    reject_outliers: float | None = None,
    max_clipped_fraction: float = 0.001,
    stop_rel_width: float | None = None,
    check_every: int = 4,
    min_frames: int = 2,
    tile_rows: int = 128,
    prefetch: bool = True,
    progress: bool = False,
    checkpoint: PathLike | None = None,
    checkpoint_every: int = 4,
    resume: bool = True,
    stop_after: int | None = None,
) -> StackNLF:
    """Measure the temporal NLF of a static scene from repeated exposures.

    Parameters
    ----------
    frames : iterable
        Frames of one static scene, consumed once and one at a time: ndarrays
        of shape (M, N) or (M, N, C) (uint8/uint16 scaled by the dtype's
        maximum, float in [0, 1]), :class:`camnoise.io.readers.Frame` objects (e.g.
        from :func:`camnoise.read_stack`, normalized by their bit depth and
        black/white levels), or file paths (read as needed).  CFA planes of
        shape (M/2, N/2, 4) work like any 4-channel frame.  With
        ``reject_outliers`` it must be a sequence (it is read twice).
    confidence : float
        Level of the per-bin χ² interval ``lower``/``upper``.
    min_count : int
        Bins with fewer unclipped pixels are ``valid=False``.
    registration : {"none", "phase"}
        ``"phase"``: measure each frame's shift against the first one by phase
        correlation (sub-pixel) and undo it by the nearest whole-pixel shift
        (interpolating would low-pass the noise), cropping ``max_shift`` pixels
        from each border.  Shifts are reported.
    max_shift : int
        Largest shift in pixels that registration accepts.
    drift : {"correct", "measure", "none"}
        Global brightness drift: the ratio of each frame's mean (unclipped,
        above black, from ~1e6 samples in whole rows) to the first frame's
        is measured with its standard error and, with ``"correct"``, divided
        out when it differs from 1 by more than max(1e-4, 4 standard errors)
        (smaller ratios are the measurement's own noise).  Skipped for
        frames too dark to measure (mean below 2 % of full scale).  Integer
        frames are accumulated as exact integer sums until a frame needs a
        correction (``corrections["accumulator_float_from_frame"]``).
    reject_outliers : float, optional
        Reject samples more than this many σ from the pixel's mean (moving
        objects, flicker, cosmic hits).  Uses two passes over ``frames``: the
        first measures the per-pixel mean and a robust (median) per-bin σ,
        the second accumulates only samples within the threshold.  Costs
        three extra float32 planes (pass-1 reference, per-pixel extremes) and
        an int32 count plane: budget ~2.4 GB for a 24 MP RGB stack.
    max_clipped_fraction : float
        Pixels at 0 or full scale in any frame are excluded; a bin where more
        than this fraction of the pixels was excluded is ``valid=False``
        (the survivors are biased low near clipping).
    stop_rel_width : float, optional
        Stop early once every valid bin's relative interval width
        ``(upper - lower) / sigma`` is below this (checked every
        ``check_every`` frames).
    min_frames : int
        Fewest frames accepted (at least 2).
    tile_rows : int
        Rows per processing tile (bounds temporary memory).
    prefetch : bool
        Decode the next frame in a background thread while accumulating.
    progress : bool
        Show a tqdm progress bar on stderr (no-op without tqdm).
    checkpoint : str or Path, optional
        ``.npz`` file where the accumulators and the list of consumed frames
        are saved (atomically) every ``checkpoint_every`` frames.  With
        ``resume=True`` an existing checkpoint is loaded, the frames it
        already consumed are skipped (their identities are checked) and the
        run continues; the result is identical to an uninterrupted run.  The
        checkpoint is deleted after success.
    checkpoint_every : int
        Frames between checkpoints.
    resume : bool
        Continue from ``checkpoint`` if it exists.
    stop_after : int, optional
        Stop (after writing the checkpoint) once this many frames have been
        consumed in total (both passes count), without producing a result,
        by raising :class:`StackInterrupted`.  For tests and for splitting
        long runs.

    Returns
    -------
    StackNLF
        ``sigma`` (C, 256): root of the pooled unbiased variance per bin,
        NaN where empty; ``lower``/``upper``: χ² interval with degrees of
        freedom ``Σ(n_i − 1) / F`` where F (``corrections["correlation_factor"]``)
        corrects for spatially correlated noise; ``count``: pixels per bin;
        ``fpn_sigma``: fixed-pattern σ per bin from the mean image's
        pixel-to-pixel residual minus its temporal part (scene texture
        inflates it; exact on flat fields); ``corrections``: drift ratios,
        shifts, outliers, clipped and non-finite pixels, early stop;
        ``meta``: frames, shapes, EMVA-style spatial statistics (DSNU/PRNU,
        meaningful on flat fields).

    Raises
    ------
    InvalidInputError
        Bad options, fewer than ``min_frames`` frames, unusable frames.
    StackMismatchError
        Frames differ in shape, channels, bit depth, dtype, black/white
        level or exposure, or a shift exceeds ``max_shift``.

    Notes
    -----
    Intensities and σ are in normalized units of full scale ([0, 1] for
    8/16-bit data and for raw data after black/white normalization).  The
    per-bin σ has relative standard error ≈ 1/√(2 n (N − 1)) for n
    independent pixels.  With N = 2 the per-pixel variance is the EMVA 1288
    pair estimate (A − B)²/2.  The inputs are never modified.

    Memory: two accumulator planes of 12 bytes per sample (exact uint32 Σx and
    uint64 Σx² for integer frames, or float64 mean and float32 M2), a bool
    clip mask, and at most two frames in flight; 29 frames of 24 MP RGB
    16-bit PNG peak at about 1.3 GiB (``tools/bench_stack.py``).  Frames given
    as paths are read with :func:`camnoise.read_image` defaults (float data
    with NaN/Inf raise; pass Frames read with ``nonfinite="keep"`` to have
    those samples excluded instead).

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> scene = np.tile(np.linspace(0.1, 0.9, 64), (64, 1))
    >>> frames = [scene + rng.normal(0, 0.01, scene.shape) for _ in range(8)]
    >>> res = measure_stack_nlf(frames, min_count=10, drift="none")
    >>> bool(abs(np.nanmedian(res.sigma) - 0.01) < 0.001)
    True
    """
    opts = _check_options(
        confidence=confidence,
        min_count=min_count,
        registration=registration,
        max_shift=max_shift,
        drift=drift,
        reject_outliers=reject_outliers,
        max_clipped_fraction=max_clipped_fraction,
        stop_rel_width=stop_rel_width,
        check_every=check_every,
        min_frames=min_frames,
        tile_rows=tile_rows,
        checkpoint_every=checkpoint_every,
    )
    if reject_outliers is not None and not isinstance(frames, Sequence):
        msg = (
            "reject_outliers needs two passes over the frames: pass a sequence (list of "
            "paths, Frames or arrays), not a one-shot iterator"
        )
        raise InvalidInputError(msg)
    keyed = {k: v for k, v in opts.items() if k not in ("tile_rows", "checkpoint_every")}
    config_key = hashlib.sha256(json.dumps(keyed, sort_keys=True).encode()).hexdigest()[:16]
    ckpt = None if checkpoint is None else Path(checkpoint)
    state: _State | None = None
    if ckpt is not None and resume and ckpt.exists():
        state = _State.load(ckpt, config_key)

    passes = 2 if reject_outliers is not None else 1
    stopped_early = None
    bar = _progress_bar(progress, passes * len(frames) if isinstance(frames, Sequence) else None)
    try:
        while True:
            pass_no = 1 if state is None else state.pass_no
            state, stopped_early = _run_pass(
                frames,
                state,
                opts,
                pass_no=pass_no,
                ckpt=ckpt,
                config_key=config_key,
                stop_after=stop_after,
                bar=bar,
                prefetch=prefetch,
            )
            if state.n_done < min_frames:
                msg = f"need at least {min_frames} frames for a noise estimate, got {state.n_done}"
                raise InvalidInputError(msg)
            if pass_no < passes:
                _start_pass2(state, opts)
                if ckpt is not None:
                    state.save(ckpt, config_key)
                continue
            break
    finally:
        if bar is not None:
            bar.close()
    result = _finish(state, opts, stopped_early)
    if ckpt is not None and ckpt.exists():
        ckpt.unlink()
    return result


class StackInterrupted(Exception):
    """Raised by ``stop_after``: the run stopped after checkpointing, on request."""

    def __init__(self, n_done: int) -> None:
        super().__init__(f"stopped after {n_done} frames (checkpoint written)")
        self.n_done = n_done


def _check_options(**o: Any) -> dict[str, Any]:
    if not 0 < float(o["confidence"]) < 1:
        msg = f"confidence must be in (0, 1), got {o['confidence']}"
        raise InvalidInputError(msg)
    if o["registration"] not in _REGISTRATION:
        msg = f"registration must be one of {_REGISTRATION}, got {o['registration']!r}"
        raise InvalidInputError(msg)
    if o["drift"] not in _DRIFT:
        msg = f"drift must be one of {_DRIFT}, got {o['drift']!r}"
        raise InvalidInputError(msg)
    for name in ("min_count", "max_shift", "check_every", "tile_rows", "checkpoint_every"):
        v = o[name]
        if not isinstance(v, int | np.integer) or v < (0 if name == "max_shift" else 1):
            msg = f"{name} must be a positive integer, got {v!r}"
            raise InvalidInputError(msg)
    if not isinstance(o["min_frames"], int | np.integer) or o["min_frames"] < 2:
        msg = (
            "min_frames must be an integer >= 2 (a variance needs two frames), "
            f"got {o['min_frames']!r}"
        )
        raise InvalidInputError(msg)
    r = o["reject_outliers"]
    if r is not None and not (np.isfinite(r) and r > 0):
        msg = f"reject_outliers must be a positive number of σ or None, got {r!r}"
        raise InvalidInputError(msg)
    if not 0 <= float(o["max_clipped_fraction"]) <= 1:
        msg = f"max_clipped_fraction must be in [0, 1], got {o['max_clipped_fraction']}"
        raise InvalidInputError(msg)
    s = o["stop_rel_width"]
    if s is not None and not (np.isfinite(s) and s > 0):
        msg = f"stop_rel_width must be a positive number or None, got {s!r}"
        raise InvalidInputError(msg)
    return {
        k: (None if v is None else (float(v) if isinstance(v, float) else v)) for k, v in o.items()
    }


def _progress_bar(enabled: bool, total: int | None) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", desc="stack")


# --------------------------------------------------------------------------- one pass
def _init_state(item: _Item, opts: dict[str, Any]) -> _State:
    H, W, C = item.data.shape
    m = int(opts["max_shift"]) if opts["registration"] == "phase" else 0
    if H <= 2 * m + 2 or W <= 2 * m + 2:
        msg = f"frames of {H}x{W} pixels are too small for registration with max_shift={m}"
        raise InvalidInputError(msg)
    shape = (H - 2 * m, W - 2 * m, C)
    L = 2 * _CORR_LAG + 1
    exposure = item.meta.get("exposure")
    track = opts["reject_outliers"] is not None
    return _State(
        pmin=np.full(shape, np.inf, dtype=np.float32) if track else None,
        pmax=np.full(shape, -np.inf, dtype=np.float32) if track else None,
        shape=shape,
        margin=m,
        offset=item.offset.copy(),
        scale=item.scale.copy(),
        clip=item.clip,
        channels=item.channels,
        acc=(
            _Accumulator.empty_int(shape)
            if item.data.dtype in (np.uint8, np.uint16)
            else _Accumulator.empty(shape, per_pixel=False)
        ),
        bad=np.zeros(shape, dtype=bool),
        corr=np.zeros((C, 2, 2, L, L)),
        dtype=str(item.data.dtype),
        exposure=exposure,
        meta0={k: v for k, v in item.meta.items() if k not in ("path", "index", "sha256")},
    )


def _check_match(state: _State, item: _Item, k: int) -> None:
    H, W, C = item.data.shape
    m = state.margin
    want = (state.shape[0] + 2 * m, state.shape[1] + 2 * m, state.shape[2])
    problems = []
    if (H, W, C) != want:
        problems.append(f"shape {(H, W, C)} != {want}")
    if str(item.data.dtype) != state.dtype:
        problems.append(f"dtype {item.data.dtype} != {state.dtype}")
    if not np.allclose(item.offset, state.offset) or not np.allclose(item.scale, state.scale):
        problems.append(
            "black/white level or bit depth differ "
            f"(offset {item.offset.tolist()} vs {state.offset.tolist()}, "
            f"scale {item.scale.tolist()} vs {state.scale.tolist()})"
        )
    exp = item.meta.get("exposure")
    if (
        exp is not None
        and state.exposure is not None
        and not math.isclose(float(exp), float(state.exposure), rel_tol=1e-6)
    ):
        problems.append(f"exposure {exp} != {state.exposure}")
    if problems:
        msg = f"frame {k} ({item.ident}) does not match the first frame: " + "; ".join(problems)
        raise StackMismatchError(msg)


def _drift(state: _State, data: np.ndarray) -> tuple[float, float]:
    """Brightness ratio of a frame to the first one, and its standard error.

    Uses every 8th row (whole rows: cheap to read), normalized, with clipped or
    non-finite samples of either frame left out.  The standard error comes from
    the spread of the difference to the (ratio-scaled) first frame, in which
    the scene cancels.
    """
    H, W, C = data.shape
    step = max(1, math.ceil(H * W * C / _DRIFT_SAMPLES))  # whole rows, ~1e6 samples
    sub = data[::step].astype(np.float32)
    ok = np.isfinite(sub)
    lo, hi = state.clip
    if lo is not None:
        ok &= sub > lo
    if hi is not None:
        ok &= sub < hi
    norm = (sub - state.offset.astype(np.float32)) * state.scale.astype(np.float32)
    norm[~ok] = np.nan
    if state.ref_sub is None:
        state.ref_sub = norm
        good = ok
        state.ref_level = float(np.mean(norm[good], dtype=np.float64)) if good.any() else 0.0
        return 1.0, 0.0
    ref = state.ref_sub
    good = ok & np.isfinite(ref)
    if not good.any():
        return 1.0, 0.0
    level = float(np.mean(norm[good], dtype=np.float64))
    base = float(np.mean(ref[good], dtype=np.float64))
    if base < 0.02 or level <= 0:  # too dark to measure a gain
        return 1.0, 0.0
    r = level / base
    d = norm[good].astype(np.float64) - r * ref[good]
    se = float(np.std(d)) / math.sqrt(d.size) / base
    return r, se


def _register(state: _State, data: np.ndarray, k: int) -> tuple[int, int, float, float]:
    import cv2

    H, W = data.shape[:2]
    ch, cw = min(H, 1024), min(W, 1024)
    r0, c0 = (H - ch) // 2, (W - cw) // 2
    patch = data[r0 : r0 + ch, c0 : c0 + cw].astype(np.float32).mean(axis=2)
    patch = np.nan_to_num(patch, nan=0.0, posinf=0.0, neginf=0.0)
    if state.ref_patch is None:
        state.ref_patch = patch
        return 0, 0, 0.0, 0.0
    win = cv2.createHanningWindow((cw, ch), cv2.CV_32F)
    (dx, dy), _resp = cv2.phaseCorrelate(state.ref_patch, patch, win)
    if abs(dx) > state.margin + 0.5 or abs(dy) > state.margin + 0.5:
        msg = (
            f"frame {k} is shifted by ({dy:.1f}, {dx:.1f}) pixels (rows, columns), more than "
            f"max_shift={state.margin}; raise max_shift or check the stack"
        )
        raise StackMismatchError(msg)
    return round(dy), round(dx), float(dy), float(dx)


def _run_pass(
    frames: Iterable[Any],
    state: _State | None,
    opts: dict[str, Any],
    *,
    pass_no: int,
    ckpt: Path | None,
    config_key: str,
    stop_after: int | None,
    bar: Any,
    prefetch: bool,
) -> tuple[_State, str | None]:
    n_skip = 0 if state is None else state.n_done
    skipped: list[str] = []

    def items() -> Iterator[tuple[int, _Item]]:
        for k, obj in enumerate(frames):
            if k < n_skip:
                skipped.append(_ident_of(obj, k))
                continue
            yield k, _to_item(obj, k)

    stopped = None
    for k, item in _prefetch(items(), prefetch):
        if state is None:
            state = _init_state(item, opts)
        if skipped:
            done = state.idents[: len(skipped)]
            if skipped != done:
                msg = (
                    "the frames do not match the checkpoint: it consumed "
                    f"{done[:3]}... but the stack starts with {skipped[:3]}...; delete the "
                    "checkpoint or pass resume=False"
                )
                raise InvalidInputError(msg)
            skipped.clear()
        _check_match(state, item, k)
        _update(state, item, k, opts, pass_no)
        state.n_done += 1
        if pass_no == 1:
            state.idents.append(item.ident)
        del item  # free the frame before the next one is taken (peak memory)
        if bar is not None:
            bar.update(1)
        if ckpt is not None and state.n_done % opts["checkpoint_every"] == 0:
            state.save(ckpt, config_key)
        if stop_after is not None and _total_done(state) >= stop_after:
            if ckpt is not None:
                state.save(ckpt, config_key)
            raise StackInterrupted(state.n_done)
        if (
            opts["stop_rel_width"] is not None
            and pass_no == (2 if opts["reject_outliers"] else 1)
            and state.n_done >= opts["min_frames"]
            and state.n_done % opts["check_every"] == 0
        ):
            binned = _bin(state, opts)
            w = binned["rel_width"][binned["valid"]]
            if w.size and float(w.max()) <= opts["stop_rel_width"]:
                stopped = (
                    f"relative interval width {float(w.max()):.4g} <= "
                    f"{opts['stop_rel_width']} after {state.n_done} frames"
                )
                break
    if state is None:
        msg = "the stack is empty: no frames were given"
        raise InvalidInputError(msg)
    if skipped:
        msg = (
            f"the checkpoint has consumed {n_skip} frames but only {len(skipped)} were given; "
            "delete the checkpoint or pass resume=False"
        )
        raise InvalidInputError(msg)
    return state, stopped


def _total_done(state: _State) -> int:
    return state.n_done if state.pass_no == 1 else len(state.idents) + state.n_done


def _update(state: _State, item: _Item, k: int, opts: dict[str, Any], pass_no: int) -> None:
    data = item.data
    m = state.margin
    # registration
    if opts["registration"] == "phase":
        if pass_no == 2:
            dy, dx = (round(v) for v in state.shifts[state.n_done][:2])
        else:
            dy, dx, fy, fx = _register(state, data, k)
            state.shifts.append([fy, fx])
        data = data[m + dy : data.shape[0] - m + dy, m + dx : data.shape[1] - m + dx]
    # drift
    ratio = 1.0
    if opts["drift"] != "none":
        if pass_no == 2:
            ratio = state.ratios[state.n_done]
        else:
            ratio, se = _drift(state, data)
            state.ratios.append(ratio)
            state.ratio_se.append(se)
    corr_gain = 1.0
    if opts["drift"] == "correct" and abs(ratio - 1.0) > max(
        _DRIFT_TOL, 4.0 * state.ratio_se[state.n_done]
    ):
        # significant: corrected (smaller drifts are within the ratio's own noise, and
        # keep integer frames on the exact integer path)
        corr_gain = 1.0 / ratio
        if pass_no == 1:
            state.corrected.append(state.n_done)
    acc = state.acc
    if acc.is_int and (corr_gain != 1.0 or int(acc.count) + 1 > _INT_MAX_FRAMES):
        acc.to_float(opts["tile_rows"])
        state.float_from = state.n_done
    H, W, C = state.shape
    lo, hi = state.clip
    is_float = np.issubdtype(data.dtype, np.floating)
    off = state.offset
    per_pixel = np.ndim(acc.count) > 0
    n_new = 0 if per_pixel else int(acc.count) + 1
    # correlation of the deviations from the running mean, on a central crop
    if not per_pixel and n_new >= 2 and state.corr_n < _CORR_FRAMES:
        _accumulate_corr(state, data, corr_gain)
    thr = opts["reject_outliers"]
    rows = opts["tile_rows"]
    if state.bufs is None or state.bufs[0].shape != (min(rows, H), W, C):
        shp = (min(rows, H), W, C)
        state.bufs = (np.empty(shp), np.empty(shp), np.empty(shp, np.uint32))
    xbuf, tbuf, ibuf = state.bufs
    has_off = bool(np.any(off != 0))
    # clip levels in the data's own type (a float scalar would promote the comparisons)
    lo_t = data.dtype.type(lo) if lo is not None else None
    hi_t = data.dtype.type(hi) if hi is not None else None
    for r0 in range(0, H, rows):
        sl = slice(r0, min(r0 + rows, H))
        xt = data[sl]
        bad = state.bad[sl]
        # clipped samples: test the tile's extremes first (most tiles have none)
        if lo is not None and xt.min() <= lo_t:
            bad |= xt <= lo_t
        if hi is not None and xt.max() >= hi_t:
            bad |= xt >= hi_t
        if acc.is_int:  # exact integer sums: Σx, Σx²
            assert acc.s1 is not None
            assert acc.s2 is not None
            for c0 in range(0, xt.shape[0], _INT_CHUNK):
                cs = slice(c0, min(c0 + _INT_CHUNK, xt.shape[0]))
                xc = xt[cs]
                s1t, s2t = acc.s1[sl][cs], acc.s2[sl][cs]
                np.add(s1t, xc, out=s1t, casting="unsafe")
                sq = ibuf[: xc.shape[0]]
                np.copyto(sq, xc, casting="unsafe")
                np.multiply(sq, sq, out=sq)
                np.add(s2t, sq, out=s2t, casting="unsafe")
            if state.pmin is not None and state.pmax is not None and state.pass_no == 1:
                np.minimum(state.pmin[sl], xt, out=state.pmin[sl], casting="unsafe")
                np.maximum(state.pmax[sl], xt, out=state.pmax[sl], casting="unsafe")
            continue
        x = xbuf[: xt.shape[0]]
        tmp = tbuf[: xt.shape[0]]
        np.copyto(x, xt, casting="unsafe")
        if is_float:
            fin = np.isfinite(x)
            if not fin.all():
                bad |= ~fin
                x[~fin] = off[np.nonzero(~fin)[2]]
        if corr_gain != 1.0:  # off + (x - off) * gain
            x *= corr_gain
            if has_off:
                x += off * (1.0 - corr_gain)
        assert acc.mean is not None
        assert acc.m2 is not None
        mean = acc.mean[sl]
        if state.pmin is not None and state.pmax is not None and state.pass_no == 1:
            np.minimum(state.pmin[sl], x, out=state.pmin[sl], casting="unsafe")
            np.maximum(state.pmax[sl], x, out=state.pmax[sl], casting="unsafe")
        if not per_pixel:
            x -= mean  # delta
            np.multiply(x, 1.0 / n_new, out=tmp)
            mean += tmp
            x *= x
            x *= (n_new - 1) / n_new
            acc.m2[sl] += x
        else:
            ok = _inliers(state, x, sl, thr)
            state.considered += int(ok.size)
            state.rejected += int(ok.size - np.count_nonzero(ok))
            cnt = acc.count[sl]
            cnt += ok
            x -= mean
            x[~ok] = 0.0
            nf = np.maximum(cnt, 1).astype(np.float64)
            mean += x / nf
            x *= x
            x *= (nf - 1) / nf
            acc.m2[sl] += x
    if not per_pixel:
        acc.count = n_new


def _inliers(state: _State, x: np.ndarray, sl: slice, thr: float) -> np.ndarray:
    from camnoise.nlf import bin_index

    if state.pass1_mean is None or state.pass1_sigma is None:  # pragma: no cover - internal
        msg = "outlier pass 2 started without pass-1 statistics"
        raise RuntimeError(msg)
    ref = state.pass1_mean[sl].astype(np.float64)
    norm = (ref - state.offset) * state.scale
    b = bin_index(norm)
    sig = state.pass1_sigma[np.arange(state.shape[2])[None, None, :], b]
    n1 = max(len(state.idents), 2)
    lim = thr * sig * math.sqrt((n1 - 1) / n1)
    return np.abs(x - ref) <= lim


def _accumulate_corr(state: _State, data: np.ndarray, gain: float) -> None:
    H, W, C = state.shape
    L = _CORR_LAG
    ch, cw = min(H, _CORR_CROP), min(W, _CORR_CROP)
    r0, c0 = (H - ch) // 2, (W - cw) // 2
    x = data[r0 : r0 + ch, c0 : c0 + cw].astype(np.float64)
    if gain != 1.0:
        x = (x - state.offset) * gain + state.offset
    import cv2

    d = x - state.acc.mean_rows(slice(r0, r0 + ch), slice(c0, c0 + cw))
    ok = ~state.bad[r0 : r0 + ch, c0 : c0 + cw] & np.isfinite(d)
    d = np.where(ok, d, 0.0)
    # Normalize by a local (15x15) noise level so that the scene's intensity range does
    # not pass for heteroscedasticity; keep the 2x2 phases apart (a demosaiced image has
    # a different variance at each site of the Bayer pattern).
    for c in range(C):
        dc = d[:, :, c]
        loc = cv2.blur(dc * dc, (15, 15), borderType=cv2.BORDER_REFLECT)
        dc = np.where(loc > 0, dc / np.sqrt(np.where(loc > 0, loc, 1.0)), 0.0)
        for i in range(-L, L + 1):
            for j in range(-L, L + 1):
                a = dc[max(0, i) : ch + min(0, i), max(0, j) : cw + min(0, j)]
                b = dc[max(0, -i) : ch + min(0, -i), max(0, -j) : cw + min(0, -j)]
                prod = a * b
                for p in range(2):
                    for q in range(2):
                        blk = prod[(p - max(0, i)) % 2 :: 2, (q - max(0, j)) % 2 :: 2]
                        if blk.size:
                            state.corr[c, p, q, i + L, j + L] += float(blk.mean())
    state.corr_n += 1


def _start_pass2(state: _State, opts: dict[str, Any]) -> None:
    """Freeze pass-1 mean and a robust per-bin σ; reset the accumulators for pass 2."""
    from camnoise.nlf import bin_index

    state.acc.to_float(opts["tile_rows"])  # pass 2 needs the pass-1 mean as an array
    var = state.acc.variance()
    C = state.shape[2]
    sig = np.zeros((C, N_BINS))
    n = int(state.acc.count)
    # median of χ²_{n-1}/(n-1): the median per-pixel variance under-estimates σ² by this
    from scipy.special import chdtri  # inverse upper-tail χ² (light import)

    med_factor = float(chdtri(n - 1, 0.5) / (n - 1))
    for c in range(C):
        norm = (state.acc.mean_rows()[:, :, c] - state.offset[c]) * state.scale[c]
        b = bin_index(norm).ravel()
        v = var[:, :, c].ravel()
        okm = ~state.bad[:, :, c].ravel() & np.isfinite(v)
        order = np.argsort(b[okm], kind="stable")
        bs, vs = b[okm][order], v[okm][order]
        edges = np.searchsorted(bs, np.arange(N_BINS + 1))
        for k in range(N_BINS):
            seg = vs[edges[k] : edges[k + 1]]
            if seg.size:
                sig[c, k] = math.sqrt(float(np.median(seg)) / med_factor)
        # empty bins: nearest non-empty value; zero-σ bins get a floor of 1 stored unit
        filled = sig[c] > 0
        if filled.any():
            idx = np.arange(N_BINS)
            sig[c] = np.interp(idx, idx[filled], sig[c][filled])
        sig[c] = np.maximum(sig[c], 1e-3 / state.scale[c])  # floor: 0.1 % of full scale
    # Reference per pixel: the mean, or, where the pixel's variance is implausibly high for
    # its bin, the mean without its most extreme sample (a passing object contaminates it).
    ref = state.acc.mean_rows().copy()
    lim = chdtri(n - 1, 0.001) / (n - 1)
    if state.pmin is not None and state.pmax is not None and n > 2:
        for c in range(C):
            norm = (state.acc.mean_rows()[:, :, c] - state.offset[c]) * state.scale[c]
            s_ref = sig[c][bin_index(norm)]
            sus = var[:, :, c] > lim * s_ref**2
            mx = state.pmax[:, :, c].astype(np.float64)
            mn = state.pmin[:, :, c].astype(np.float64)
            m = state.acc.mean_rows()[:, :, c]
            ext = np.where(mx - m > m - mn, mx, mn)
            ref[:, :, c] = np.where(sus, (n * m - ext) / (n - 1), m)
    state.pass1_mean = ref.astype(np.float32)
    state.pass1_sigma = sig
    state.pmin = state.pmax = None
    state.acc = _Accumulator.empty(state.shape, per_pixel=True)
    state.bad = np.zeros(state.shape, dtype=bool)
    state.pass_no = 2
    state.n_done = 0
    state.ref_patch = None


# --------------------------------------------------------------------------- binning
def _correlation_factor(state: _State) -> tuple[np.ndarray, np.ndarray]:
    """Variance inflation F of a pooled sample variance, per channel.

    For Gaussian noise with covariances c_ij, Var(Σ s_i²) = 2/(N−1) Σ_ij c_ij²,
    against 2/(N−1) (Σ c_ii)² / n for independent, equal-variance pixels, so
    F = n Σ_ij c_ij² / (Σ c_ii)².  The covariances are measured per site of
    the 2x2 pattern and lag (|dr|, |dc| <= 3) from the frames' deviations from
    the running mean, normalized by the local noise level; this covers the
    correlation and the site-to-site variance pattern of demosaiced data.

    Also returns h, the squared relative spread of the noise variance over the
    four sites: a bin holds a random mix of sites, which adds ``h / n`` to the
    relative variance of its pooled variance (a floor that does not shrink
    with N; zero for white noise and for raw CFA planes).
    """
    C = state.shape[2]
    F = np.ones(C)
    h = np.zeros(C)
    L = _CORR_LAG
    if state.corr_n < 1:
        return F, h
    n_pix = min(state.shape[0], _CORR_CROP) * min(state.shape[1], _CORR_CROP) / 4
    noise = 3.0 / math.sqrt(n_pix * state.corr_n)
    for c in range(C):
        cov = state.corr[c] / state.corr_n  # (2, 2, 2L+1, 2L+1)
        c0 = float(cov[:, :, L, L].mean())
        if c0 <= 0:
            continue
        keep = np.abs(cov) > noise * c0  # drop lags within sampling noise (positive bias)
        keep[:, :, L, L] = True
        F[c] = max(1.0, float(np.sum(np.where(keep, cov, 0.0) ** 2) / 4.0) / c0**2)
        site = cov[:, :, L, L].ravel()
        spread = float(site.std()) / c0
        h[c] = spread**2 if spread > noise * math.sqrt(2) else 0.0
    return F, h


def _bin(state: _State, opts: dict[str, Any], *, fpn: bool = False) -> dict[str, Any]:
    from camnoise.nlf import bin_index

    H, _W, C = state.shape
    acc = state.acc
    per_pixel = np.ndim(acc.count) > 0
    sum_m2 = np.zeros((C, N_BINS))
    sum_dof: np.ndarray = np.zeros((C, N_BINS))
    count = np.zeros((C, N_BINS), dtype=np.int64)
    n_bad = np.zeros((C, N_BINS), dtype=np.int64)
    sum_fpn = np.zeros((C, N_BINS))
    sum_var = np.zeros((C, N_BINS))
    fpn_cnt = np.zeros((C, N_BINS))
    sp = np.zeros((C, 4))  # n, Σmean, Σmean², Σvar  (normalized units) for spatial stats
    nframes = int(np.max(acc.count)) if per_pixel else int(acc.count)
    rows = opts["tile_rows"]
    NB = C * N_BINS
    chan_off = (np.arange(C) * N_BINS)[None, None, :]
    off = state.offset[None, None, :]
    sc = state.scale[None, None, :]

    def flat_bins(values: np.ndarray) -> np.ndarray:
        # normalized value -> bin index + channel offset, one bincount for all channels
        return bin_index((values - off) * sc) + chan_off

    def add(acc_: np.ndarray, idx: np.ndarray, w: np.ndarray | None = None) -> None:
        acc_ += np.bincount(
            idx.ravel(), weights=None if w is None else w.ravel(), minlength=NB + 1
        )[:NB].reshape(C, N_BINS)

    sum_norm = np.zeros((C, N_BINS))
    sum_norm2 = np.zeros((C, N_BINS))
    sum_ownvar = np.zeros((C, N_BINS))
    # FPN and spatial statistics from about _FPN_SAMPLES values (every k-th tile) on big
    # frames: plenty for per-bin σ, and the final pass stays cheap.
    fpn_every = max(1, math.ceil(H * _W * C / _FPN_SAMPLES))
    for ti, r0 in enumerate(range(0, H, rows)):
        r1 = min(r0 + rows, H)
        mean_t = acc.mean_rows(slice(r0, r1))
        m2_t = acc.m2_rows(slice(r0, r1))
        bad_t = state.bad[r0:r1]
        b = flat_bins(mean_t)
        if per_pixel:
            nn = acc.count[r0:r1].astype(np.float64)
            good = ~bad_t & (nn >= 2)
        else:
            nn = None
            good = ~bad_t if int(acc.count) >= 2 else np.zeros_like(bad_t)
        bg = np.where(good, b, NB)  # bad pixels go to a dump bin
        add(sum_m2, bg, m2_t)
        add(count, bg)
        add(n_bad, np.where(good, NB, b))
        if per_pixel:
            add(sum_dof, bg, nn - 1)
        if fpn and ti % fpn_every == 0:
            h0, h1 = max(r0 - 1, 0), min(r1 + 1, H)
            resid_t, local_t = (
                a[r0 - h0 : r0 - h0 + (r1 - r0)] for a in _highpass(acc.mean_rows(slice(h0, h1)))
            )
            n_used = nn if per_pixel else float(acc.count)
            v_over_n = m2_t / (np.maximum(n_used, 2) - 1) / n_used  # stored units²
            # binned by the neighbours' mean, not the pixel's own (which selects on r)
            bl = np.where(good, flat_bins(local_t), NB)
            add(sum_fpn, bl, resid_t * resid_t)
            add(sum_var, bl, v_over_n)
            add(fpn_cnt, bl)
            norm = (mean_t - off) * sc
            add(sum_norm, bg, norm)
            add(sum_norm2, bg, norm * norm)
            add(sum_ownvar, bg, v_over_n)
    s2 = (state.scale**2)[:, None]
    sum_m2 *= s2
    sum_fpn *= s2
    sum_var *= s2
    sum_ownvar *= s2
    if not per_pixel:
        sum_dof = count * float(int(acc.count) - 1)
    if fpn:
        sp[:, 0] = fpn_cnt.sum(axis=1)
        sp[:, 1] = sum_norm.sum(axis=1)
        sp[:, 2] = sum_norm2.sum(axis=1)
        sp[:, 3] = sum_ownvar.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        var = np.where(sum_dof > 0, sum_m2 / sum_dof, np.nan)
    sigma = np.sqrt(var)
    F, h = _correlation_factor(state)
    with np.errstate(invalid="ignore", divide="ignore"):
        # relative variance of the pooled variance: χ² part (inflated by F) + site mix
        rel_var = 2.0 * F[:, None] / sum_dof + h[:, None] / np.maximum(count, 1)
        dof = np.where(sum_dof > 0, 2.0 / rel_var, 0.0)
    from scipy.special import chdtri  # inverse upper-tail χ² (light import)

    a = 1.0 - float(opts["confidence"])
    with np.errstate(invalid="ignore", divide="ignore"):
        lo_q = chdtri(np.maximum(dof, 1e-9), a / 2)
        hi_q = chdtri(np.maximum(dof, 1e-9), 1 - a / 2)
        lower = np.where(dof > 0, np.sqrt(var * dof / lo_q), np.nan)
        upper = np.where(dof > 0, np.sqrt(var * dof / hi_q), np.nan)
        frac_bad = n_bad / np.maximum(n_bad + count, 1)
    valid = (
        (count >= opts["min_count"])
        & np.isfinite(sigma)
        & (frac_bad <= opts["max_clipped_fraction"])
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        rel_width = np.where(sigma > 0, (upper - lower) / sigma, np.inf)
    out: dict[str, Any] = {
        "sigma": sigma,
        "lower": lower,
        "upper": upper,
        "count": count,
        "valid": valid,
        "rel_width": rel_width,
        "n_bad": n_bad,
        "F": F,
        "h": h,
        "dof": dof,
        "n_frames": nframes,
    }
    if fpn:
        # residual m - mean of its 8 neighbours: variance gain 9/8 on independent values
        with np.errstate(invalid="ignore", divide="ignore"):
            fvar = (sum_fpn / (9.0 / 8.0) - sum_var) / np.maximum(fpn_cnt, 1)
        fpn_ok = fpn_cnt >= opts["min_count"]
        fpn_sigma = np.where(fpn_ok, np.sqrt(np.maximum(fvar, 0.0)), np.nan)
        spatial = {}
        for c, name in enumerate(state.channels):
            n_, s1, s2_, sv = sp[c]
            if n_ > 1:
                mu = s1 / n_
                svar = (s2_ - n_ * mu * mu) / (n_ - 1) - sv / n_
                spatial[name] = {
                    "mean": mu,
                    "spatial_sigma": math.sqrt(max(svar, 0.0)),
                    "prnu_percent": 100.0 * math.sqrt(max(svar, 0.0)) / mu if mu > 0 else None,
                }
        out["fpn_sigma"] = fpn_sigma
        out["spatial"] = spatial
    return out


def _highpass(mean: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per channel: pixel minus the mean of its 8 neighbours, and that mean (reflected borders)."""
    import cv2

    resid = np.empty_like(mean)
    local = np.empty_like(mean)
    for c in range(mean.shape[2]):
        box = cv2.blur(mean[:, :, c], (3, 3), borderType=cv2.BORDER_REFLECT_101)
        local[:, :, c] = (9.0 * box - mean[:, :, c]) / 8.0
        resid[:, :, c] = mean[:, :, c] - local[:, :, c]
    return resid, local


def _finish(state: _State, opts: dict[str, Any], stopped: str | None) -> StackNLF:
    binned = _bin(state, opts, fpn=True)
    n_frames = binned["n_frames"]
    per_pixel = np.ndim(state.acc.count) > 0
    H, W, C = state.shape
    n_bad_total = int(np.count_nonzero(state.bad))
    corrections: dict[str, Any] = {
        "clipped_or_nonfinite_pixels": n_bad_total,
        "clipped_fraction": n_bad_total / float(H * W * C),
        "correlation_factor": [float(f) for f in binned["F"]],
        "site_variance_spread": [float(v) for v in binned["h"]],
        "registration": opts["registration"],
        "drift": opts["drift"],
    }
    if opts["drift"] != "none" and state.ratios:
        r = np.array(state.ratios)
        corrections["drift_ratios"] = [float(v) for v in r]
        corrections["drift_max_abs"] = float(np.max(np.abs(r - 1.0)))
        corrections["drift_ratio_stderr"] = [float(v) for v in state.ratio_se]
        corrections["drift_corrected_frames"] = list(state.corrected)
        corrections["drift_note"] = (
            "ratios differing from 1 by more than max(1e-4, 4 standard errors) are divided out"
            if opts["drift"] == "correct"
            else "measured only"
        )
        if state.ref_level is not None and state.ref_level < 0.02:
            corrections["drift_note"] = "first frame too dark (< 2 % of full scale): not corrected"
    if opts["registration"] == "phase":
        corrections["shifts"] = state.shifts
        corrections["max_shift_measured"] = float(
            max((max(abs(a), abs(b)) for a, b in state.shifts), default=0.0)
        )
    if state.float_from is not None:
        corrections["accumulator_float_from_frame"] = state.float_from
    if per_pixel:
        corrections["outlier_threshold_sigma"] = opts["reject_outliers"]
        corrections["outliers_rejected"] = state.rejected
        corrections["outlier_fraction"] = state.rejected / max(state.considered, 1)
    if stopped:
        corrections["stopped_early"] = stopped
    meta = dict(state.meta0)
    meta.update(
        frames=list(state.idents),
        shape=[H, W, C],
        margin=state.margin,
        spatial=binned["spatial"],
        spatial_note="spatial_sigma/PRNU are EMVA-style fixed-pattern figures; meaningful "
        "only for a uniformly lit (flat) or dark scene",
    )
    if n_frames < 2:  # pragma: no cover - guarded earlier
        msg = "need at least 2 frames"
        raise InvalidInputError(msg)
    if not binned["valid"].any():
        warnings.warn(
            "no intensity bin has enough unclipped pixels; every bin is valid=False "
            f"(min_count={opts['min_count']})",
            CamnoiseWarning,
            stacklevel=3,
        )
    return StackNLF(
        bin_centers(),
        binned["sigma"],
        binned["lower"],
        binned["upper"],
        binned["count"],
        binned["valid"],
        channels=state.channels,
        n_frames=n_frames,
        confidence=float(opts["confidence"]),
        fpn_sigma=binned["fpn_sigma"],
        corrections=corrections,
        meta=meta,
    )
