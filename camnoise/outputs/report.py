"""Rendering of results: JSON documents, text tables, PNG plots and HTML reports.

Everything the command line shows or writes is produced here, so that
``cli.py`` only parses arguments, calls the library and hands the results to
these functions.

* :func:`make_document` / :func:`write_json` -- a reproducible JSON document:
  schema version, camnoise version, the inputs' SHA-256, the method and its
  parameters, and the result itself.
* :func:`format_nlf_table`, :func:`format_stack_table`,
  :func:`format_comparison_table`, :func:`format_repeatability` -- plain-text
  tables for stdout.
* :func:`plot_nlf`, :func:`plot_samples`, :func:`plot_stack_vs_single`,
  :func:`plot_repeatability` -- PNG plots (matplotlib, Agg backend, imported
  inside the functions).
* :func:`render_html` -- one self-contained HTML file with the images inline
  (base64), for a session or a batch of images.

Units
-----
Intensities and σ are in normalized units of the input's full scale ([0, 1]);
multiply by 255 for 8-bit code values.  Outputs are written atomically
(:mod:`camnoise._atomic`), and an output path that is one of the inputs is
refused.
"""

from __future__ import annotations

import base64
import datetime as _dt
import hashlib
import html
import io
import platform
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from camnoise._atomic import atomic_write_bytes, atomic_write_json, atomic_write_text
from camnoise._registry import sha256_file
from camnoise._typing import PathLike
from camnoise._version import __version__
from camnoise.errors import InvalidInputError, ReadError
from camnoise.nlf import NLF, PosteriorNLF, StackNLF, jsonable

__all__ = [
    "REPORT_SCHEMA",
    "REPORT_SCHEMA_VERSION",
    "Figure",
    "Section",
    "encode_png",
    "file_sha256",
    "format_comparison_table",
    "format_nlf_table",
    "format_repeatability",
    "format_stack_table",
    "input_record",
    "load_result",
    "make_document",
    "plot_nlf",
    "plot_repeatability",
    "plot_samples",
    "plot_stack_vs_single",
    "render_html",
    "valid_ranges",
    "write_json",
    "write_png",
]

REPORT_SCHEMA = "camnoise.outputs.report"
REPORT_SCHEMA_VERSION = 1

_CHANNEL_COLOURS = {
    "R": "#d62728",
    "G": "#2ca02c",
    "G1": "#2ca02c",
    "G2": "#17becf",
    "Gr": "#2ca02c",
    "Gb": "#17becf",
    "B": "#1f77b4",
    "Y": "#333333",
    "L": "#333333",
}


def _colour(name: str, i: int) -> str:
    return _CHANNEL_COLOURS.get(name, f"C{i % 10}")


# --------------------------------------------------------------------------- JSON
def file_sha256(path: PathLike, *, chunk: int = 1 << 20) -> str:
    """Return the hexadecimal SHA-256 of a file's bytes.

    Raises
    ------
    ReadError
        The file does not exist or cannot be read.
    """
    try:
        return sha256_file(path, chunk=chunk)
    except OSError as exc:
        msg = f"{path}: cannot read for hashing: {exc.strerror or exc}"
        raise ReadError(msg) from None


def input_record(path: PathLike) -> dict[str, Any]:
    """Describe an input file for a report: path, name, size in bytes, SHA-256.

    Directories are described by the sorted list of the files inside them
    (name and SHA-256 each) and a combined SHA-256 over those lines.
    """
    p = Path(path)
    if p.is_dir():
        files = sorted(q for q in p.rglob("*") if q.is_file() and not q.name.startswith("."))
        lines = [f"{q.relative_to(p).as_posix()} {file_sha256(q)}" for q in files]
        combined = hashlib.sha256("\n".join(lines).encode()).hexdigest()
        return {
            "path": str(p),
            "name": p.name,
            "kind": "directory",
            "n_files": len(files),
            "sha256": combined,
            "files": [{"name": ln.rsplit(" ", 1)[0], "sha256": ln.rsplit(" ", 1)[1]}
                      for ln in lines],
        }
    if not p.exists():
        msg = f"{p}: no such file"
        raise ReadError(msg)
    return {"path": str(p), "name": p.name, "kind": "file", "bytes": p.stat().st_size,
            "sha256": file_sha256(p)}


def make_document(
    kind: str,
    result: Any,
    *,
    inputs: Iterable[PathLike | dict[str, Any]] = (),
    method: str | None = None,
    params: dict[str, Any] | None = None,
    command: Sequence[str] | None = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Build a reproducible JSON-compatible report document.

    Parameters
    ----------
    kind : str
        What the document holds (``"estimate"``, ``"stack"``, ``"compare"``...).
    result : object
        The result: a camnoise result type (serialized with ``to_dict``), a
        dict, a list of those, or anything :func:`json.dumps` accepts after
        conversion of arrays and non-finite floats (which become ``null``).
    inputs : iterable of path or dict
        Input files (hashed with :func:`input_record`) or ready records.
    method : str, optional
        Method name; defaults to ``result.method`` when it has one.
    params : dict, optional
        The parameters the method was called with.
    command : sequence of str, optional
        The command line that produced the document.
    extra : dict, optional
        Further top-level entries.

    Returns
    -------
    dict
        With keys ``schema``, ``schema_version``, ``camnoise_version``,
        ``created_utc``, ``environment``, ``kind``, ``command``, ``inputs``,
        ``method``, ``params`` and ``result`` (plus ``extra``'s keys).
    """
    if method is None:
        method = getattr(result, "method", None)
    if params is None:
        params = dict(getattr(result, "params", {}) or {})
    doc: dict[str, Any] = {
        "schema": REPORT_SCHEMA,
        "schema_version": REPORT_SCHEMA_VERSION,
        "camnoise_version": __version__,
        "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "environment": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "platform": sys.platform,
        },
        "kind": str(kind),
        "command": list(command) if command is not None else None,
        "inputs": [i if isinstance(i, dict) else input_record(i) for i in inputs],
        "method": method,
        "params": jsonable(params),
        "result": jsonable(result),
    }
    if extra:
        for k, v in extra.items():
            if k in doc:
                msg = f"extra key {k!r} collides with a standard report key"
                raise InvalidInputError(msg)
            doc[k] = jsonable(v)
    return doc


def write_json(path: PathLike, document: dict[str, Any], *,
               protect: Sequence[PathLike] = ()) -> Path:
    """Write a report document as indented JSON, atomically; never onto an input."""
    return atomic_write_json(path, jsonable(document), protect=tuple(protect))


def write_png(path: PathLike, png: bytes, *, protect: Sequence[PathLike] = ()) -> Path:
    """Write PNG bytes atomically; never onto an input."""
    return atomic_write_bytes(path, png, protect=tuple(protect))


def encode_png(image: np.ndarray, *, bits: int = 8) -> bytes:
    """Encode an image in [0, 1] (shape (M, N) or (M, N, 3), RGB) as 8- or 16-bit PNG bytes."""
    import cv2

    if bits not in (8, 16):
        msg = f"bits must be 8 or 16, got {bits}"
        raise InvalidInputError(msg)
    a = np.asarray(image, dtype=np.float64)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim == 3 and a.shape[2] == 3:
        a = a[..., ::-1]  # OpenCV writes BGR
    elif a.ndim != 2:
        msg = f"can encode (M, N) or (M, N, 3) images only, got shape {np.shape(image)}"
        raise InvalidInputError(msg)
    top = 255 if bits == 8 else 65535
    q = np.rint(np.clip(a, 0.0, 1.0) * top).astype(np.uint8 if bits == 8 else np.uint16)
    ok, buf = cv2.imencode(".png", q)  # type: ignore[arg-type]
    if not ok:  # pragma: no cover - OpenCV failure
        msg = "OpenCV could not encode the PNG"
        raise InvalidInputError(msg)
    return bytes(buf)


def load_result(path: PathLike) -> Any:
    """Load a camnoise result from a report, session or bare ``to_dict`` JSON file.

    A session's ``results/nlf.json`` gives its ``stack``.

    Returns
    -------
    NLF, StackNLF, PosteriorNLF or NoiseSamples
        The ``result`` of the document (the first one of a batch).

    Raises
    ------
    ReadError
        The file cannot be read or is not JSON.
    InvalidInputError
        It holds no camnoise result.
    """
    import json

    from camnoise.nlf import RESULT_TYPES

    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        msg = f"cannot read {p}: {exc.strerror or exc}"
        raise ReadError(msg) from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        msg = f"{p} is not a JSON file: {exc}"
        raise ReadError(msg) from None
    if isinstance(data, dict) and "result" not in data and isinstance(data.get("stack"), dict):
        data = {"result": data["stack"]}  # a session's results/nlf.json
    res = data.get("result", data) if isinstance(data, dict) else data
    if isinstance(res, list) and res:
        res = res[0]
    if isinstance(res, dict) and "nlf" in res and "type" not in res:
        res = res["nlf"]
    kind = res.get("type") if isinstance(res, dict) else None
    if kind not in RESULT_TYPES:
        msg = f"{p} holds no camnoise result (NLF, StackNLF, PosteriorNLF); found {kind!r}"
        raise InvalidInputError(msg)
    return RESULT_TYPES[kind].from_dict(res)


# --------------------------------------------------------------------------- text
def valid_ranges(valid: np.ndarray, intensity: np.ndarray) -> list[tuple[float, float]]:
    """Return the runs of True bins as (low, high) intensity intervals.

    Each interval spans from the lower edge of its first bin to the upper
    edge of its last bin (normalized units).
    """
    v = np.asarray(valid, dtype=bool)
    x = np.asarray(intensity, dtype=np.float64)
    if v.size == 0:
        return []
    half = 0.5 * (x[1] - x[0]) if x.size > 1 else 0.5
    edges = np.flatnonzero(np.diff(np.concatenate([[0], v.astype(np.int8), [0]])))
    return [(float(x[a] - half), float(x[b - 1] + half)) for a, b in zip(edges[::2], edges[1::2],
                                                                        strict=True)]


def _ranges_text(valid: np.ndarray, intensity: np.ndarray) -> str:
    r = valid_ranges(valid, intensity)
    if not r:
        return "none (prior only)"
    if len(r) > 6:
        n = int(np.count_nonzero(valid))
        return f"{n} bins in {len(r)} runs spanning [{r[0][0]:.3f}, {r[-1][1]:.3f}]"
    return ", ".join(f"[{a:.3f}, {b:.3f}]" for a, b in r)


def _row_bins(n_bins: int, rows: int) -> np.ndarray:
    rows = max(2, min(int(rows), n_bins))
    step = n_bins // rows
    return np.arange(step // 2, n_bins, step)[:rows]


def format_nlf_table(nlf: NLF | PosteriorNLF, *, rows: int = 16, title: str | None = None,
                     truth: NLF | None = None) -> str:
    """Render an NLF as a text table: intensity, σ per channel, valid range.

    Parameters
    ----------
    nlf : NLF or PosteriorNLF
        The curve; a posterior shows its median and credible band per channel.
    rows : int
        Number of intensity rows (evenly spaced bins).
    title : str, optional
        First line.
    truth : NLF, optional
        A reference curve (same channels) shown next to each channel, with the
        RMS and maximum error over all bins at the end.

    Returns
    -------
    str
        The table; values marked ``*`` are outside the supported (valid)
        range, where the prior extrapolates.  σ in normalized units.
    """
    post = nlf if isinstance(nlf, PosteriorNLF) else None
    base = nlf.map if isinstance(nlf, PosteriorNLF) else nlf
    if not isinstance(base, NLF):
        msg = f"format_nlf_table expects an NLF or PosteriorNLF, got {type(nlf).__name__}"
        raise InvalidInputError(msg)
    centre = post.median if post is not None else base.sigma
    lines: list[str] = []
    if title:
        lines.append(title)
    names = list(base.channels)
    header = f"{'I':>7}"
    for n in names:
        header += f"  {'σ_' + n:>9}"
        if post is not None:
            header += f"  {f'{100 * post.credibility:.0f}% band':>19}"
        if truth is not None:
            header += f"  {'true_' + n:>9}"
    lines.append(header)
    for b in _row_bins(base.intensity.shape[0], rows):
        line = f"{base.intensity[b]:7.4f}"
        for c in range(len(names)):
            mark = " " if base.valid[c, b] else "*"
            line += f"  {centre[c, b]:8.5f}{mark}"
            if post is not None:
                band = f"[{post.lower[c, b]:.5f}, {post.upper[c, b]:.5f}]"
                line += f"  {band:>19}"
            if truth is not None:
                line += f"  {truth.sigma[c, b]:9.5f}"
        lines.append(line)
    lines.append("valid range (data support; * = extrapolated outside it):")
    for c, n in enumerate(names):
        lines.append(f"  {n}: {_ranges_text(base.valid[c], base.intensity)}")
    if truth is not None:
        d = centre - truth.sigma
        lines.append("error against truth over all bins (normalized units):")
        for c, n in enumerate(names):
            lines.append(
                f"  {n}: RMS {np.sqrt(np.mean(d[c] ** 2)):.5f}  max {np.max(np.abs(d[c])):.5f}"
            )
    lines.append("σ and I in normalized units of full scale (×255 for 8-bit codes)")
    return "\n".join(lines)


def format_stack_table(stack: StackNLF, *, rows: int = 16, title: str | None = None) -> str:
    """Render a stack measurement: intensity, σ with its confidence interval, pixel count."""
    lines: list[str] = []
    if title:
        lines.append(title)
    names = list(stack.channels)
    nb = stack.intensity.shape[0]
    header = f"{'I':>7}"
    for n in names:
        header += f"  {'σ_' + n:>9}  {'CI':>19}  {'n':>8}"
    lines.append(header)
    # Rows: evenly spaced among valid bins of any channel, else all bins.
    anyv = np.flatnonzero(stack.valid.any(axis=0))
    pick = anyv if anyv.size else np.arange(nb)
    if pick.size > rows:
        pick = pick[np.linspace(0, pick.size - 1, rows).round().astype(int)]
    for b in pick:
        line = f"{stack.intensity[b]:7.4f}"
        for c in range(len(names)):
            if stack.valid[c, b] and np.isfinite(stack.sigma[c, b]):
                ci = f"[{stack.lower[c, b]:.5f}, {stack.upper[c, b]:.5f}]"
                line += f"  {stack.sigma[c, b]:9.5f}  {ci:>19}  {int(stack.count[c, b]):8d}"
            else:
                line += f"  {'-':>9}  {'':>19}  {int(stack.count[c, b]):8d}"
        lines.append(line)
    lines.append(f"frames: {stack.n_frames}; confidence: {stack.confidence:g}")
    lines.append("valid range:")
    for c, n in enumerate(names):
        lines.append(f"  {n}: {_ranges_text(stack.valid[c], stack.intensity)}")
    lines.append("σ and I in normalized units of full scale")
    return "\n".join(lines)


def format_comparison_table(single: NLF, stack: StackNLF, summary: dict[str, Any], *,
                            rows: int = 16, title: str | None = None) -> str:
    """Render single-image vs stack σ side by side, with a summary dict below.

    ``summary`` holds per-channel figures, e.g. ``{"R": {"rel_error": ...}}``,
    or scalar entries; it is printed as ``key: value`` lines.
    """
    lines: list[str] = []
    if title:
        lines.append(title)
    names = list(single.channels)
    header = f"{'I':>7}"
    for n in names:
        header += f"  {'single_' + n:>10}  {'stack_' + n:>10}"
    lines.append(header)
    both = np.flatnonzero((single.valid & stack.valid[: single.n_channels]).any(axis=0))
    pick = both if both.size else np.flatnonzero(stack.valid.any(axis=0))
    if pick.size > rows:
        pick = pick[np.linspace(0, pick.size - 1, rows).round().astype(int)]
    for b in pick:
        line = f"{single.intensity[b]:7.4f}"
        for c in range(len(names)):
            s = f"{single.sigma[c, b]:9.5f}" + (" " if single.valid[c, b] else "*")
            ok = c < stack.sigma.shape[0] and stack.valid[c, b] and np.isfinite(stack.sigma[c, b])
            t = f"{stack.sigma[c, b]:10.5f}" if ok else f"{'-':>10}"
            line += f"  {s:>10}  {t}"
        lines.append(line)
    lines.append("summary:")
    lines.extend(_summary_lines(summary, indent="  "))
    return "\n".join(lines)


def _summary_lines(summary: dict[str, Any], indent: str) -> list[str]:
    out: list[str] = []
    for k, v in summary.items():
        if isinstance(v, dict):
            inner = ", ".join(f"{a}={_fmt(b)}" for a, b in v.items())
            out.append(f"{indent}{k}: {inner}")
        else:
            out.append(f"{indent}{k}: {_fmt(v)}")
    return out


def _fmt(v: Any) -> str:
    if isinstance(v, float | np.floating):
        return "nan" if not np.isfinite(v) else f"{float(v):.4g}"
    if isinstance(v, list | tuple) and v and isinstance(v[0], float | np.floating):
        return "[" + ", ".join(f"{float(x):.4g}" for x in v) + "]"
    return str(v)


def format_repeatability(rep: Any, *, title: str | None = None) -> str:
    """Render a :class:`camnoise.outputs.repeat.Repeatability` result as text."""
    lines: list[str] = []
    if title:
        lines.append(title)
    labels = list(rep.labels)
    width = max(8, *(len(s) for s in labels))
    lines.append(f"shots: {len(labels)}; distance = relative RMS difference of σ on the bins "
                 "both shots support")
    lines.append(" " * (width + 3) + "".join(f"{i:>9d}" for i in range(len(labels))))
    for i, a in enumerate(labels):
        row = f"{i:>2d} {a:<{width}}"[: width + 3].ljust(width + 3)
        for j in range(len(labels)):
            v = rep.relative[i, j]
            row += f"{'-':>9}" if i == j or not np.isfinite(v) else f"{100 * v:8.2f}%"
        thr_i = rep.thresholds[i] if rep.thresholds is not None else rep.threshold
        row += f"   threshold {100 * thr_i:.2f}%"
        lines.append(row)
    if rep.thresholds is not None and len(rep.thresholds) and np.ptp(rep.thresholds) > 0:
        lo, hi = float(np.min(rep.thresholds)), float(np.max(rep.thresholds))
        lines.append(f"thresholds: {100 * lo:.2f}% to {100 * hi:.2f}% per shot "
                     f"({rep.threshold_source})")
    else:
        lines.append(f"threshold: {100 * rep.threshold:.2f}% ({rep.threshold_source})")
    if rep.disagreeing_pairs:
        lines.append("pairs over the threshold: " + ", ".join(
            f"{labels[i]}~{labels[j]}" for i, j in rep.disagreeing_pairs))
    if rep.outliers:
        lines.append("shots that disagree with the others: " + ", ".join(
            labels[i] for i in rep.outliers))
    lines.append(f"verdict: {rep.verdict}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- plots
def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _style_axis(ax: Any, title: str) -> None:
    """Give one channel's NLF axis its title, the [0, 1] intensity range and a grid."""
    ax.set_title(title)
    ax.set_xlim(0, 1)
    ax.set_xlabel("intensity (normalized)")
    ax.grid(alpha=0.3)


def _fig_bytes(fig: Any, path: PathLike | None, protect: Sequence[PathLike]) -> bytes:
    plt = _pyplot()
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    finally:
        plt.close(fig)
    data = buf.getvalue()
    if path is not None:
        write_png(path, data, protect=protect)
    return data


def _subplots(n: int, *, title: str | None) -> tuple[Any, list[Any]]:
    plt = _pyplot()
    cols = min(n, 4)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.0 * rows), squeeze=False,
                             sharey=True)
    if title:
        fig.suptitle(title, y=1.02)
    flat = list(axes.ravel())
    for ax in flat[n:]:
        ax.set_visible(False)
    return fig, flat[:n]


def _shade_valid(ax: Any, valid: np.ndarray, intensity: np.ndarray, colour: str,
                 label: str | None) -> None:
    for k, (a, b) in enumerate(valid_ranges(valid, intensity)):
        ax.axvspan(a, b, color=colour, alpha=0.08, lw=0, label=label if k == 0 else None)


def _split_plot(ax: Any, x: np.ndarray, y: np.ndarray, valid: np.ndarray, colour: str,
                label: str) -> None:
    """Solid where valid, dashed where extrapolated."""
    yv = np.where(valid, y, np.nan)
    ax.plot(x, y, color=colour, lw=1.0, ls="--", alpha=0.6)
    ax.plot(x, yv, color=colour, lw=1.8, label=label)


def plot_nlf(
    nlf: NLF | PosteriorNLF,
    *,
    path: PathLike | None = None,
    truth: NLF | None = None,
    title: str | None = None,
    protect: Sequence[PathLike] = (),
) -> bytes:
    """Plot σ against intensity, one panel per channel, valid range shaded.

    Parameters
    ----------
    nlf : NLF or PosteriorNLF
        The curve; a posterior adds its credible band around the median.
    path : path, optional
        Where to write the PNG (atomically).
    truth : NLF, optional
        Known curve, drawn dotted (simulations).
    title : str, optional
        Figure title.
    protect : sequence of paths
        Inputs that ``path`` must not overwrite.

    Returns
    -------
    bytes
        The PNG image.
    """
    band: tuple[np.ndarray, np.ndarray] | None
    if isinstance(nlf, PosteriorNLF):
        base, centre, band = nlf.map, nlf.median, (nlf.lower, nlf.upper)
        cred = float(nlf.credibility)
    elif isinstance(nlf, NLF):
        base, centre, band, cred = nlf, nlf.sigma, None, 0.0
    else:
        msg = f"plot_nlf expects an NLF or PosteriorNLF, got {type(nlf).__name__}"
        raise InvalidInputError(msg)
    x = base.intensity
    fig, axes = _subplots(base.n_channels, title=title)
    for c, (ax, name) in enumerate(zip(axes, base.channels, strict=True)):
        col = _colour(name, c)
        _shade_valid(ax, base.valid[c], x, col, "valid range")
        if band is not None:
            ax.fill_between(x, band[0][c], band[1][c], color=col, alpha=0.25, lw=0,
                            label=f"{100 * cred:.0f}% band")
        _split_plot(ax, x, centre[c], base.valid[c], col,
                    "posterior median" if band is not None else f"estimate ({base.method})")
        if truth is not None and c < truth.n_channels:
            ax.plot(truth.intensity, truth.sigma[c], color="k", ls=":", lw=1.4, label="truth")
        _style_axis(ax, name)
    axes[0].set_ylabel("noise σ (normalized)")
    axes[0].set_ylim(bottom=0)
    axes[0].legend(fontsize=7, loc="best")
    return _fig_bytes(fig, path, protect)


def plot_samples(
    nlf: NLF,
    *,
    path: PathLike | None = None,
    title: str | None = None,
    envelope_bins: int = 64,
    min_samples: int = 3,
    protect: Sequence[PathLike] = (),
) -> bytes:
    """Plot the noise samples, their lower envelope and the fitted NLF per channel.

    The lower envelope is the minimum sample σ̂ per intensity bin (of
    ``envelope_bins`` bins, drawn where a bin holds at least ``min_samples``
    samples): texture only adds variance, so it bounds the NLF from above
    where some segment is truly smooth.

    Raises
    ------
    InvalidInputError
        ``nlf.samples`` is None.
    """
    s = nlf.samples
    if s is None:
        msg = "this NLF carries no noise samples to plot (estimate with the samples kept)"
        raise InvalidInputError(msg)
    fig, axes = _subplots(nlf.n_channels, title=title)
    edges = np.linspace(0.0, 1.0, envelope_bins + 1)
    centres = 0.5 * (edges[1:] + edges[:-1])
    ymax = 0.0
    for c, (ax, name) in enumerate(zip(axes, nlf.channels, strict=True)):
        col = _colour(name, c)
        m = s.channel == c
        I, sg = s.intensity[m], s.sigma[m]
        ax.scatter(I, sg, s=4, color=col, alpha=0.25, lw=0, label=f"samples ({m.sum()})")
        if I.size:
            idx = np.clip(np.searchsorted(edges, I, side="right") - 1, 0, envelope_bins - 1)
            env = np.full(envelope_bins, np.nan)
            np.fmin.at(env, idx, sg)
            env[np.bincount(idx, minlength=envelope_bins) < min_samples] = np.nan
            ax.step(centres, env, where="mid", color="k", lw=1.0, label="lower envelope")
            ymax = max(ymax, float(np.nanpercentile(sg, 90)) if sg.size else 0.0)
        _split_plot(ax, nlf.intensity, nlf.sigma[c], nlf.valid[c], col, "NLF")
        ymax = max(ymax, float(nlf.sigma[c].max()) * 1.3)
        _style_axis(ax, name)
    axes[0].set_ylabel("σ̂ (normalized)")
    axes[0].set_ylim(0, ymax if ymax > 0 else None)
    axes[0].legend(fontsize=7, loc="best")
    return _fig_bytes(fig, path, protect)


def plot_stack_vs_single(
    stack: StackNLF,
    single: NLF | PosteriorNLF | None = None,
    *,
    truth: NLF | None = None,
    path: PathLike | None = None,
    title: str | None = None,
    protect: Sequence[PathLike] = (),
) -> bytes:
    """Plot the stack measurement with its confidence interval, and a single-image estimate.

    Parameters
    ----------
    stack : StackNLF
        Ground truth from repeated exposures; drawn on its valid bins with
        the ``lower``/``upper`` interval.
    single : NLF or PosteriorNLF, optional
        The single-image estimate (a posterior adds its band).
    truth : NLF, optional
        A known curve (simulated sessions), drawn dotted.
    """
    names = list(stack.channels)
    fig, axes = _subplots(len(names), title=title)
    x = stack.intensity
    for c, (ax, name) in enumerate(zip(axes, names, strict=True)):
        col = _colour(name, c)
        v = stack.valid[c] & np.isfinite(stack.sigma[c])
        lo = np.where(v, stack.lower[c], np.nan)
        hi = np.where(v, stack.upper[c], np.nan)
        ax.fill_between(x, lo, hi, color="0.5", alpha=0.35, lw=0,
                        label=f"stack {100 * stack.confidence:.0f}% CI")
        ax.plot(x, np.where(v, stack.sigma[c], np.nan), "k.", ms=2.5,
                label=f"stack ({stack.n_frames} frames)")
        if single is not None:
            base = single.map if isinstance(single, PosteriorNLF) else single
            sc = base.channel_index(name) if name in base.channels else (
                c if c < base.n_channels else None)
            if sc is not None:
                if isinstance(single, PosteriorNLF):
                    ax.fill_between(x, single.lower[sc], single.upper[sc], color=col, alpha=0.25,
                                    lw=0, label="single-image band")
                    curve = single.median[sc]
                else:
                    curve = base.sigma[sc]
                _split_plot(ax, base.intensity, curve, base.valid[sc], col, "single image")
        if truth is not None:
            tc = truth.channel_index(name) if name in truth.channels else (
                c if c < truth.n_channels else None)
            if tc is not None:
                ax.plot(truth.intensity, truth.sigma[tc], color="k", ls=":", lw=1.4,
                        label="truth")
        _style_axis(ax, name)
    axes[0].set_ylabel("noise σ (normalized)")
    axes[0].set_ylim(bottom=0)
    axes[0].legend(fontsize=7, loc="best")
    return _fig_bytes(fig, path, protect)


def plot_repeatability(
    nlfs: Sequence[NLF],
    labels: Sequence[str],
    *,
    outliers: Sequence[int] = (),
    path: PathLike | None = None,
    title: str | None = None,
    protect: Sequence[PathLike] = (),
) -> bytes:
    """Overlay the NLFs of several shots per channel; outlying shots drawn dashed in red."""
    if not nlfs:
        msg = "plot_repeatability needs at least one NLF"
        raise InvalidInputError(msg)
    names = list(nlfs[0].channels)
    fig, axes = _subplots(len(names), title=title)
    bad = set(outliers)
    for c, (ax, name) in enumerate(zip(axes, names, strict=True)):
        for i, (n, lab) in enumerate(zip(nlfs, labels, strict=True)):
            y = np.where(n.valid[c], n.sigma[c], np.nan)
            if i in bad:
                ax.plot(n.intensity, y, color="#d62728", ls="--", lw=1.6, label=f"{lab} (outlier)")
            else:
                ax.plot(n.intensity, y, color=f"C{i % 10}", lw=1.0, alpha=0.8, label=lab)
        _style_axis(ax, name)
    axes[0].set_ylabel("noise σ (normalized)")
    axes[0].set_ylim(bottom=0)
    if len(nlfs) <= 12:
        axes[0].legend(fontsize=6, loc="best")
    return _fig_bytes(fig, path, protect)


# --------------------------------------------------------------------------- HTML
@dataclass(frozen=True)
class Figure:
    """A PNG image for an HTML report."""

    png: bytes
    caption: str = ""


@dataclass(frozen=True)
class Section:
    """One section of an HTML report.

    Attributes
    ----------
    heading : str
        Section title.
    text : str
        Paragraph text (plain; escaped, blank lines start paragraphs).
    table : str
        Preformatted text (e.g. from :func:`format_nlf_table`).
    figures : tuple of Figure
        Images, inlined as base64 PNG.
    """

    heading: str
    text: str = ""
    table: str = ""
    figures: tuple[Figure, ...] = field(default_factory=tuple)


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,sans-serif;margin:2em auto;max-width:1100px;
color:#222;padding:0 1em}
h1{font-size:1.6em;border-bottom:2px solid #ccc}h2{font-size:1.25em;margin-top:1.6em}
pre{background:#f5f5f5;padding:.8em;overflow-x:auto;font-size:.85em;border-radius:4px}
figure{margin:1em 0}img{max-width:100%;border:1px solid #ddd}
figcaption{font-size:.85em;color:#555}.meta{font-size:.8em;color:#666}
"""


def render_html(
    title: str,
    sections: Sequence[Section],
    *,
    path: PathLike | None = None,
    meta: dict[str, Any] | None = None,
    protect: Sequence[PathLike] = (),
) -> str:
    """Render a self-contained HTML report (one file, images inline as base64 PNG).

    Parameters
    ----------
    title : str
        Page title and first heading.
    sections : sequence of Section
        The content.
    path : path, optional
        Where to write the file (atomically).
    meta : dict, optional
        Key/value lines shown under the title (version, inputs...).
    protect : sequence of paths
        Inputs that ``path`` must not overwrite.

    Returns
    -------
    str
        The HTML text.
    """
    esc = html.escape
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{esc(title)}</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>{esc(title)}</h1>",
    ]
    info = {"camnoise": __version__,
            "created (UTC)": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M:%S")}
    info.update(meta or {})
    parts.append('<p class="meta">' + "<br>".join(
        f"{esc(str(k))}: {esc(str(v))}" for k, v in info.items()) + "</p>")
    for k, sec in enumerate(sections):
        parts.append(f'<section id="s{k}"><h2>{esc(sec.heading)}</h2>')
        for para in (p.strip() for p in sec.text.split("\n\n")):
            if para:
                parts.append(f"<p>{esc(para)}</p>")
        if sec.table:
            parts.append(f"<pre>{esc(sec.table)}</pre>")
        for fig in sec.figures:
            b64 = base64.b64encode(fig.png).decode("ascii")
            parts.append(f'<figure><img alt="{esc(fig.caption or sec.heading)}" '
                         f'src="data:image/png;base64,{b64}">')
            if fig.caption:
                parts.append(f"<figcaption>{esc(fig.caption)}</figcaption>")
            parts.append("</figure>")
        parts.append("</section>")
    parts.append("</body></html>")
    text = "\n".join(parts) + "\n"
    if path is not None:
        atomic_write_text(path, text, protect=tuple(protect))
    return text
