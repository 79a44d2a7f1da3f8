"""Rendering of results: JSON documents, text tables, PNG plots and HTML reports.

Everything the command line shows or writes is produced here or in the
modules this one re-exports (:mod:`~camnoise.outputs.tables`,
:mod:`~camnoise.outputs.plots`, :mod:`~camnoise.outputs.html`), so that the
CLI only parses arguments, calls the library and hands the results on.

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

import datetime as _dt
import hashlib
import io
import platform
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from camnoise._atomic import atomic_write_bytes, atomic_write_json
from camnoise._registry import sha256_file
from camnoise._typing import PathLike
from camnoise._version import __version__
from camnoise.errors import InvalidInputError, ReadError
from camnoise.nlf import NLF, PosteriorNLF, StackNLF, jsonable
from camnoise.outputs.html import Figure, Section, render_html
from camnoise.outputs.plots import (
    plot_comparison,
    plot_emva,
    plot_nlf,
    plot_repeatability,
    plot_samples,
    plot_stack_vs_single,
)
from camnoise.outputs.tables import (
    format_comparison,
    format_comparison_table,
    format_nlf_table,
    format_repeatability,
    format_stack_table,
    valid_ranges,
)

__all__ = [
    "IMAGE_FORMATS",
    "REPORT_SCHEMA",
    "REPORT_SCHEMA_VERSION",
    "Figure",
    "Section",
    "document_sections",
    "encode_image",
    "encode_png",
    "file_sha256",
    "format_comparison",
    "format_comparison_table",
    "format_nlf_table",
    "format_repeatability",
    "format_stack_table",
    "image_format",
    "input_record",
    "load_result",
    "load_results",
    "make_document",
    "plot_comparison",
    "plot_emva",
    "plot_nlf",
    "plot_repeatability",
    "plot_samples",
    "plot_stack_vs_single",
    "render_html",
    "valid_ranges",
    "write_draws",
    "write_json",
    "write_png",
]

REPORT_SCHEMA = "camnoise.outputs.report"
REPORT_SCHEMA_VERSION = 1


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


def write_draws(path: PathLike, draws: np.ndarray, *,
                protect: Sequence[PathLike] = ()) -> Path:
    """Write posterior draws (D, C, 256) as a compressed ``.npz`` (float32), atomically.

    The sizes and the precision lost are in ``docs/cli-outputs.md``.
    """
    buf = io.BytesIO()
    np.savez_compressed(buf, draws=np.asarray(draws, dtype=np.float32))
    return atomic_write_bytes(path, buf.getvalue(), protect=tuple(protect))


#: Output image formats by file suffix: (format name, OpenCV extension, bit depths).
IMAGE_FORMATS: dict[str, tuple[str, str, tuple[int, ...]]] = {
    ".png": ("png", ".png", (8, 16)),
    ".tif": ("tiff", ".tiff", (8, 16)),
    ".tiff": ("tiff", ".tiff", (8, 16)),
    ".jpg": ("jpeg", ".jpg", (8,)),
    ".jpeg": ("jpeg", ".jpg", (8,)),
}


def image_format(path: PathLike, *, bits: int = 8) -> str:
    """Return the image format that ``path``'s suffix names ("png", "tiff" or "jpeg").

    Raises
    ------
    InvalidInputError
        The suffix names no format camnoise writes, or one that cannot hold
        ``bits`` bits (JPEG is 8-bit only).
    """
    suffix = Path(path).suffix.lower()
    if suffix not in IMAGE_FORMATS:
        msg = (f"cannot write {Path(path).name}: expected a suffix in "
               f"{sorted(IMAGE_FORMATS)}, got {suffix or 'none'}; rename the output")
        raise InvalidInputError(msg)
    name, _ext, depths = IMAGE_FORMATS[suffix]
    if bits not in depths:
        msg = (f"cannot write {bits}-bit data as {name.upper()} ({Path(path).name}); "
               "use a .png or .tif output, or 8 bits (--bits 8)")
        raise InvalidInputError(msg)
    return name


def encode_image(image: np.ndarray, fmt: str, *, bits: int = 8) -> bytes:
    """Encode an image in [0, 1] as ``fmt`` ("png", "tiff" or "jpeg", quality 95) bytes."""
    if fmt == "png":
        return encode_png(image, bits=bits)
    ext = {v[0]: v[1] for v in IMAGE_FORMATS.values()}.get(fmt)
    if ext is None:
        msg = f"unknown image format {fmt!r}; expected png, tiff or jpeg"
        raise InvalidInputError(msg)
    return _encode(image, ext, bits=bits)


def encode_png(image: np.ndarray, *, bits: int = 8) -> bytes:
    """Encode an image in [0, 1] (shape (M, N) or (M, N, 3), RGB) as 8- or 16-bit PNG bytes."""
    return _encode(image, ".png", bits=bits)


def _encode(image: np.ndarray, ext: str, *, bits: int) -> bytes:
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
    params = [int(cv2.IMWRITE_JPEG_QUALITY), 95] if ext == ".jpg" else []
    ok, buf = cv2.imencode(ext, q, params)  # type: ignore[arg-type]
    if not ok:  # pragma: no cover - OpenCV failure
        msg = f"OpenCV could not encode the {ext} image"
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
    out = RESULT_TYPES[kind].from_dict(res)
    side = data.get("draws_file") if isinstance(data, dict) else None
    if kind == "PosteriorNLF" and isinstance(side, str) and (p.parent / side).is_file():
        import dataclasses

        with np.load(p.parent / side) as z:
            out = dataclasses.replace(out, draws=np.asarray(z["draws"], dtype=np.float64))
    return out


# --------------------------------------------------------------------------- any document
def _other_types() -> dict[str, Any]:
    from camnoise.outputs.compare import Comparison
    from camnoise.outputs.repeat import Repeatability

    return {"Comparison": Comparison, "Repeatability": Repeatability}


def load_results(path: PathLike) -> tuple[str, list[tuple[str, Any]], dict[str, Any]]:
    """Load every result a JSON file camnoise wrote holds, whatever its kind.

    Parameters
    ----------
    path : str or Path
        A report document (``estimate``, ``posterior``, ``stack``,
        ``compare``, ``repeatability``, ``simulate``, ``demo``, ``denoise``,
        ``edges``, ``report``), a session's ``results/nlf.json``, a bare
        ``to_dict`` result, or an export (DNG NoiseProfile, darktable
        ``noiseprofiles.json``).

    Returns
    -------
    kind : str
        The document's ``kind`` (``"session"``, ``"export"`` or the result
        type for files without one).
    results : list of (str, object)
        (label, result) pairs: NLF, PosteriorNLF, StackNLF, Comparison or
        Repeatability objects, or plain dicts (summaries, exports).
    extra : dict
        Other top-level entries that a rendering may use (``truth``...).

    Raises
    ------
    ReadError
        The file cannot be read or is not JSON.
    InvalidInputError
        It is JSON but not one camnoise wrote.
    """
    import json

    from camnoise.nlf import RESULT_TYPES

    types = {**RESULT_TYPES, **_other_types()}
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        msg = f"cannot read {p}: {exc.strerror or exc}"
        raise ReadError(msg) from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        msg = f"{p} is not a JSON file: {exc}"
        raise ReadError(msg) from None

    def build(obj: Any) -> Any:
        if isinstance(obj, dict) and obj.get("type") in types:
            return types[obj["type"]].from_dict(obj)
        return obj

    if not isinstance(data, dict):
        msg = f"{p} holds no camnoise document (a JSON object); found a {type(data).__name__}"
        raise InvalidInputError(msg)
    extra: dict[str, Any] = {}
    if data.get("schema") == REPORT_SCHEMA:
        kind = str(data.get("kind"))
        res = data.get("result")
        for k in ("truth", "stack", "estimate"):
            if isinstance(data.get(k), dict) and data[k].get("type") in types:
                extra[k] = build(data[k])
        if isinstance(res, list):
            items = [(str(r.get("input", f"#{i}")), build(r.get("result", r)))
                     if isinstance(r, dict) else (f"#{i}", r) for i, r in enumerate(res)]
        else:
            one = build(res)
            if kind == "estimate" and isinstance(one, RESULT_TYPES["PosteriorNLF"]):
                one = load_result(p)  # with its draws side file, if any
            items = [(p.name, one)]
        return kind, items, extra
    if "stack" in data and isinstance(data.get("stack"), dict) and "session" in data:
        if isinstance(data.get("truth"), dict):
            extra["truth"] = build(data["truth"])
        return "session", [(p.name, build(data["stack"]))], extra
    if data.get("type") in types:
        return str(data["type"]), [(p.name, build(data))], extra
    if "noiseprofiles" in data or "planes" in data:
        return "export", [(p.name, data)], extra
    msg = (f"{p} is JSON but no document camnoise wrote (no 'schema': {REPORT_SCHEMA!r}, "
           "no result type)")
    raise InvalidInputError(msg)


def document_sections(path: PathLike) -> list[Section]:
    """Sections (table and figures) for every result in a JSON file camnoise wrote.

    Each section is named by the file and the kind of result; see
    :func:`load_results` for the files understood.
    """
    import json

    from camnoise.outputs.compare import Comparison
    from camnoise.outputs.repeat import Repeatability

    p = Path(path)
    kind, items, extra = load_results(p)
    truth = extra.get("truth")
    truth = truth if isinstance(truth, NLF) else None
    out: list[Section] = []
    for label, res in items:
        name = label if label == p.name else f"{p.name}: {Path(label).name}"
        figs: tuple[Figure, ...] = ()
        if isinstance(res, StackNLF):
            what = "stack NLF"
            table = format_stack_table(res, title=f"{name}: {what}")
            figs = (Figure(plot_stack_vs_single(res, truth=truth, title=name), what),)
        elif isinstance(res, PosteriorNLF):
            what = f"posterior NLF, {100 * res.credibility:.0f}% band"
            table = format_nlf_table(res, title=f"{name}: {what}", truth=truth)
            figs = (Figure(plot_nlf(res, truth=truth, title=name), what),)
            if res.map.samples is not None:
                figs += (Figure(plot_samples(res.map, title=name), "noise samples"),)
        elif isinstance(res, NLF):
            is_truth = kind == "simulate"
            what = "true NLF (simulated camera)" if is_truth else f"NLF ({res.method})"
            table = format_nlf_table(res, title=f"{name}: {what}",
                                     truth=None if is_truth else truth)
            figs = (Figure(plot_nlf(res, truth=None if is_truth else truth, title=name,
                                    is_truth=is_truth), what),)
            if res.samples is not None:
                figs += (Figure(plot_samples(res, title=name), "noise samples"),)
        elif isinstance(res, Comparison):
            what = "comparison with a reference"
            table = format_comparison(res, title=f"{name}: {what}")
            figs = (Figure(plot_comparison(res, title=name), what),)
        elif isinstance(res, Repeatability):
            what = "repeatability across shots"
            table = format_repeatability(res, title=f"{name}: {what}")
            if res.nlfs:
                figs = (Figure(plot_repeatability(list(res.nlfs), list(res.labels),
                                                  outliers=res.outliers, title=name), what),)
        else:
            what = {"export": "camera-profile export"}.get(kind, f"{kind} summary")
            table = f"{name}: {what}\n" + json.dumps(jsonable(res), indent=2)
        out.append(Section(f"{name}: {what}", table=table, figures=figs))
    return out
