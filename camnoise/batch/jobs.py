"""What one batch task does inside a worker: hash, read, measure, summarise as a row.

A bad input never raises: its error becomes the row's, so one corrupt file cannot
stop a batch.  Nothing here imports Dask.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import socket
import time
import traceback
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from camnoise._registry import sha256_file
from camnoise._version import __version__
from camnoise.batch.inputs import InputSpec, frame_paths
from camnoise.batch.table import FLAT_CHANNELS, SIGMA_AT, sigma_column
from camnoise.errors import CamnoiseError, InvalidInputError
from camnoise.io import read_image, read_stack
from camnoise.nlf import NLF
from camnoise.outputs import repeat
from camnoise.single.estimate import estimate_nlf
from camnoise.single.options import EstimateOptions
from camnoise.single.posterior import PosteriorOptions, sample_posterior
from camnoise.stacks.measure import measure_stack_nlf
from camnoise.stacks.session import measure_session

__all__ = ["JOBS", "BatchOptions", "hash_input", "new_row", "read_metadata", "row_failed",
           "run_task", "run_tasks", "warm_up"]

JOBS = ("estimate", "posterior", "stack")
"""Batch jobs: single-image MAP, posterior bands, exposure stacks (sessions or frame folders)."""


@dataclass(frozen=True)
class BatchOptions:
    """What every task of a batch computes; its hash keys the results table.

    Parameters
    ----------
    job : {"estimate", "posterior", "stack"}
        :func:`camnoise.estimate_nlf` or :func:`camnoise.sample_posterior` per image,
        or :func:`camnoise.measure_session` / :func:`camnoise.measure_stack_nlf` per folder.
    seed : int
        Seed of every estimate (the same seed gives the same rows).
    estimate : mapping
        Fields of :class:`camnoise.EstimateOptions`, e.g. ``{"components": 6}``.
    credibility : float
        Credible band mass of the posterior job, in (0, 1).
    max_steps : int
        Step budget of the posterior chain.
    split_half : bool
        Also store the distance between each image's halves' estimates
        (thresholds for groups of 2–4 shots), at twice the cost.
    raw_mode : {"rgb", "cfa"}
        Camera raw files: develop to linear RGB or keep the CFA sites.
    bit_depth : int or None
        Declared bit depth of integer images (None: the container's).

    Raises
    ------
    InvalidInputError
        Unknown job, keyword or value.
    """

    job: str = "estimate"
    seed: int = 0
    estimate: Mapping[str, Any] = field(default_factory=dict)
    credibility: float = 0.9
    max_steps: int = 5000
    split_half: bool = False
    raw_mode: str = "rgb"
    bit_depth: int | None = None

    def __post_init__(self) -> None:
        if self.job not in JOBS:
            msg = f"unknown job {self.job!r}; valid jobs: {list(JOBS)}"
            raise InvalidInputError(msg)
        valid = {f.name for f in fields(EstimateOptions)}
        unknown = sorted(set(self.estimate) - valid)
        if unknown:
            msg = f"unknown estimate options {unknown}; valid ones: {sorted(valid)}"
            raise InvalidInputError(msg)
        try:
            est = json.loads(json.dumps(dict(self.estimate), sort_keys=True))
        except (TypeError, ValueError):
            msg = f"estimate options must be plain JSON values, got {dict(self.estimate)!r}"
            raise InvalidInputError(msg) from None
        object.__setattr__(self, "estimate", est)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer):
            msg = f"seed must be an int, got {self.seed!r}"
            raise InvalidInputError(msg)
        if not 0 < float(self.credibility) < 1:
            msg = f"credibility must be in (0, 1), got {self.credibility!r}"
            raise InvalidInputError(msg)
        if int(self.max_steps) < 1:
            msg = f"max_steps must be >= 1, got {self.max_steps!r}"
            raise InvalidInputError(msg)
        if self.raw_mode not in ("rgb", "cfa"):
            msg = f"raw_mode must be 'rgb' or 'cfa', got {self.raw_mode!r}"
            raise InvalidInputError(msg)
        if self.bit_depth is not None and not 1 <= int(self.bit_depth) <= 32:
            msg = f"bit_depth must be None or in 1..32, got {self.bit_depth!r}"
            raise InvalidInputError(msg)

    def to_dict(self) -> dict[str, Any]:
        """Return the options that decide the result (JSON-compatible)."""
        d: dict[str, Any] = {"job": self.job, "seed": int(self.seed)}
        if self.job == "stack":
            d["bit_depth"] = self.bit_depth
            return d
        d.update(estimate=dict(self.estimate), raw_mode=self.raw_mode,
                 bit_depth=self.bit_depth, split_half=bool(self.split_half))
        if self.job == "posterior":
            d.update(credibility=float(self.credibility), max_steps=int(self.max_steps))
        return d

    def estimator_options(self) -> EstimateOptions:
        """Return the estimator's options (JSON lists become the tuples the options take)."""
        kw: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v
                              for k, v in self.estimate.items()}
        return EstimateOptions(**kw)

    def options_hash(self) -> str:
        """SHA-256 (16 hex digits) of :meth:`to_dict` as canonical JSON.

        Without the camnoise version, so a re-run after an upgrade skips finished inputs.
        """
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


# --------------------------------------------------------------------------- hashing
def hash_input(spec: InputSpec) -> str:
    """SHA-256 of a file, or of a folder's visible files by name and content (not ``results/``)."""
    p = Path(spec.path)
    if spec.kind == "image":
        return sha256_file(p)
    h = hashlib.sha256()
    files = sorted(q for q in p.rglob("*") if q.is_file()
                   and not any(s.startswith(".") for s in q.relative_to(p).parts)
                   and q.relative_to(p).parts[0] != "results")
    if not files:
        msg = f"{p}: folder holds no files"
        raise InvalidInputError(msg)
    for q in files:
        h.update(q.relative_to(p).as_posix().encode("utf-8") + b"\0")
        h.update(sha256_file(q).encode("ascii") + b"\n")
    return h.hexdigest()


# --------------------------------------------------------------------------- metadata
def _clean_text(v: Any) -> str | None:
    if v is None:
        return None
    if isinstance(v, bytes):
        v = v.decode("utf-8", "replace")
    s = str(v).replace("\x00", "").strip()
    return s or None


def read_metadata(path: str | os.PathLike[str], frame_meta: Mapping[str, Any] | None = None
                  ) -> dict[str, Any]:
    """Return the camera ``maker``, ``model``, ``iso`` and ``exposure`` (s) of an image file.

    From the EXIF (Pillow), ``frame_meta`` first; None where missing, never an error.
    """
    from PIL import Image, UnidentifiedImageError

    out: dict[str, Any] = {"maker": None, "model": None, "iso": None, "exposure": None}
    try:
        with Image.open(path) as im:
            # Pillow decodes every pixel of a PNG to look for an eXIf chunk behind the
            # image data; the PNG specification places eXIf before IDAT, so a header
            # without it is taken as no EXIF.
            if im.format != "PNG" or "exif" in im.info:
                _exif_fields(im.getexif(), out)
    except (OSError, ValueError, SyntaxError, TypeError, ZeroDivisionError,
            UnidentifiedImageError):
        pass  # no readable EXIF: the columns stay null
    for key in ("iso", "exposure"):
        v = (frame_meta or {}).get(key)
        if v is not None:
            out[key] = float(v)
    return out


def _exif_fields(exif: Any, out: dict[str, Any]) -> None:
    """Fill maker, model, ISO and exposure of ``out`` from a Pillow ``Exif``."""
    sub = exif.get_ifd(0x8769)
    out["maker"] = _clean_text(exif.get(0x010F))
    out["model"] = _clean_text(exif.get(0x0110))
    iso = sub.get(0x8827, exif.get(0x8827))
    if isinstance(iso, tuple | list):
        iso = iso[0] if iso else None
    exposure = sub.get(0x829A, exif.get(0x829A))
    for key, v in (("iso", iso), ("exposure", exposure)):
        if v is not None and np.isfinite(float(v)) and float(v) > 0:
            out[key] = float(v)


# --------------------------------------------------------------------------- rows
def _now() -> _dt.datetime:
    return _dt.datetime.now(_dt.UTC)


def _flat_sigma(row: dict[str, Any], nlf: NLF) -> None:
    """σ at :data:`SIGMA_AT` per channel; null where the nearest bin is not supported."""
    k = np.clip(np.round(np.asarray(SIGMA_AT) * nlf.intensity.size - 0.5).astype(int), 0,
                nlf.intensity.size - 1)
    for c, name in enumerate(nlf.channels):
        if name not in FLAT_CHANNELS:
            continue
        values = np.interp(SIGMA_AT, nlf.intensity, nlf.sigma[c])
        for x, v, b in zip(SIGMA_AT, values, k, strict=True):
            row[sigma_column(name, x)] = float(v) if bool(nlf.valid[c, b]) else None


_LABELS = ("high", "medium", "low")


def _confidence(success: bool, valid_fraction: float, uncertainty: float | None,
                measured: str | None = None) -> str:
    """Return the row's confidence: the lower of the solver/support/spread rule and ``measured``.

    Low: solver failed or < 20 % of cells supported; high: ≥ 50 % and uncertainty < 10 %.
    """
    if not success or valid_fraction < 0.2:
        rule = "low"
    elif valid_fraction >= 0.5 and (uncertainty is None or uncertainty < 0.1):
        rule = "high"
    else:
        rule = "medium"
    if measured not in _LABELS:
        return rule
    return max(rule, str(measured), key=_LABELS.index)


def _curves(row: dict[str, Any], nlf: NLF) -> None:
    row["channels"] = list(nlf.channels)
    row["sigma"] = np.asarray(nlf.sigma, dtype=np.float64).tolist()
    row["valid"] = np.asarray(nlf.valid, dtype=bool).tolist()
    row["valid_fraction"] = float(np.mean(nlf.valid))
    row["n_channels"] = len(nlf.channels)
    _flat_sigma(row, nlf)


def _band_uncertainty(median: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                      valid: np.ndarray) -> float | None:
    """Median over supported bins of the band's half width relative to the median."""
    m = valid & np.isfinite(lower) & np.isfinite(upper) & (median > 0)
    if not m.any():
        return None
    return float(np.median(0.5 * (upper[m] - lower[m]) / median[m]))


def _estimate_image(spec: InputSpec, options: BatchOptions, row: dict[str, Any]) -> None:
    t = time.perf_counter()
    frame = read_image(spec.path, bit_depth=options.bit_depth, raw_mode=options.raw_mode)
    image = frame.array
    row.update(read_metadata(spec.path, frame.meta))
    row["height"], row["width"] = int(image.shape[0]), int(image.shape[1])
    row["t_read_s"] = time.perf_counter() - t
    t = time.perf_counter()
    est = options.estimator_options()
    uncertainty = None
    source = None
    if options.job == "posterior":
        post = sample_posterior(image, credibility=options.credibility, rng=options.seed,
                                options=est, sampler=PosteriorOptions(max_steps=options.max_steps))
        nlf = post.map
        _curves(row, nlf)
        # The table's curve is the posterior median; its validity is the MAP's.
        row["sigma"] = np.asarray(post.median, dtype=np.float64).tolist()
        row["lower"] = np.asarray(post.lower, dtype=np.float64).tolist()
        row["upper"] = np.asarray(post.upper, dtype=np.float64).tolist()
        uncertainty = _band_uncertainty(post.median, post.lower, post.upper, nlf.valid)
        source = f"posterior {100 * options.credibility:g}% band half width / median"
    else:
        nlf = estimate_nlf(image, rng=options.seed, options=est)
        _curves(row, nlf)
    if options.split_half:
        d = repeat.split_half_distances(image, estimate=estimate_nlf,
                                        splits=("columns",), rng=options.seed, options=est)
        row["split_half"] = [float(v) for v in d]
        if d and uncertainty is None:
            # Two half images differ by √2 times the full-image spread (outputs.repeat).
            uncertainty = float(d[0] / np.sqrt(2.0))
            source = "split-half relative distance / sqrt(2)"
    row["method"] = nlf.method
    success = bool(nlf.diagnostics.get("success", True))
    row["solver_success"] = success
    n = nlf.diagnostics.get("n_samples")
    row["n_samples"] = None if n is None else int(n)
    row["uncertainty"] = uncertainty
    row["uncertainty_source"] = source
    measured = (nlf.confidence or {}).get("label")
    row["confidence"] = _confidence(success, row["valid_fraction"], uncertainty, measured)
    row["t_compute_s"] = time.perf_counter() - t


def _measure_stack(spec: InputSpec, options: BatchOptions, row: dict[str, Any]) -> None:
    t = time.perf_counter()
    if spec.kind == "session":
        # write=False: the session folder is an input and stays as it is (the stack
        # measurement keeps its own resumable checkpoint there while it runs).
        res = measure_session(spec.path, write=False)
        st = res.stack
        sess = res.session
        row.update(maker=None, model=_clean_text(sess.camera), iso=sess.iso,
                   exposure=sess.exposure)
    else:
        paths = frame_paths(spec.path)
        st = measure_stack_nlf(read_stack(paths, bit_depth=options.bit_depth, raw_mode="cfa"))
        row.update(read_metadata(paths[0]))
    nlf = st.to_nlf()
    _curves(row, nlf)
    row["lower"] = np.asarray(st.lower, dtype=np.float64).tolist()
    row["upper"] = np.asarray(st.upper, dtype=np.float64).tolist()
    row["method"] = "stack"
    row["solver_success"] = True
    row["n_samples"] = int(st.n_frames)
    row["uncertainty"] = _band_uncertainty(np.nan_to_num(np.asarray(st.sigma)),
                                           np.asarray(st.lower), np.asarray(st.upper),
                                           np.asarray(st.valid))
    row["uncertainty_source"] = f"stack {100 * st.confidence:g}% chi-square interval"
    row["confidence"] = _confidence(True, row["valid_fraction"], row["uncertainty"])
    row["t_compute_s"] = time.perf_counter() - t


def run_task(spec: InputSpec, options: BatchOptions, known: np.ndarray | None = None
             ) -> dict[str, Any]:
    """Process one input (read here from its path) and return its table row.

    An input whose hash is in ``known`` (sorted ``S64`` hex) comes back ``"skipped"``.
    """
    t0 = time.perf_counter()
    row = new_row(spec, options)
    try:
        t = time.perf_counter()
        row["sha256"] = hash_input(spec)
        row["t_hash_s"] = time.perf_counter() - t
        if known is not None and known.size:
            i = int(np.searchsorted(known, row["sha256"].encode("ascii")))
            if i < known.size and known[i] == row["sha256"].encode("ascii"):
                row["status"] = "skipped"
                return row
        if options.job == "stack":
            _measure_stack(spec, options, row)
        else:
            _estimate_image(spec, options, row)
    except Exception as exc:  # a batch records any failure and goes on
        row_failed(row, exc)
    row["finished_at"] = _now()
    row["t_task_s"] = time.perf_counter() - t0
    return row


def run_tasks(specs: Sequence[InputSpec], options: BatchOptions,
              known: np.ndarray | None = None) -> list[dict[str, Any]]:
    """Process several inputs in one task (:func:`run_task` on each, rows in order)."""
    return [run_task(spec, options, known) for spec in specs]


def new_row(spec: InputSpec, options: BatchOptions) -> dict[str, Any]:
    """Return the columns of a row that are known before the input is read."""
    return {
        **spec.to_dict(), "job": options.job, "options_hash": options.options_hash(),
        "options": json.dumps(options.to_dict(), sort_keys=True),
        "camnoise_version": __version__, "started_at": _now(),
        "worker": f"{socket.gethostname()}:{os.getpid()}", "status": "ok",
    }


def row_failed(row: dict[str, Any], exc: BaseException) -> None:
    """Turn ``row`` into an error row for ``exc`` (naming its line unless a data error)."""
    row["status"] = "error"
    row["error_type"] = type(exc).__name__
    text = " ".join(str(exc).split()) or type(exc).__name__
    tb = traceback.extract_tb(exc.__traceback__)
    if tb and not isinstance(exc, CamnoiseError | OSError | MemoryError | ValueError):
        text += f" (at {Path(tb[-1].filename).name}:{tb[-1].lineno})"
    row["error"] = text


def warm_up() -> None:
    """Pin native threads to one and load what the first estimate would (once per worker)."""
    import cv2

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    cv2.setNumThreads(1)
    threadpool_limits(1)
    rng = np.random.default_rng(5)
    ramp = np.linspace(0.2, 0.8, 96)[None, :, None] * np.ones((96, 1, 3))
    img = np.clip(ramp + 0.02 * rng.standard_normal(ramp.shape), 0, 1)
    estimate_nlf(img, rng=0)
