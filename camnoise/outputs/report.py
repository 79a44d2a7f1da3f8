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
from camnoise.nlf import jsonable
from camnoise.outputs.html import Figure, Section, render_html
from camnoise.outputs.plots import (
    plot_nlf,
    plot_repeatability,
    plot_samples,
    plot_stack_vs_single,
)
from camnoise.outputs.tables import (
    format_comparison_table,
    format_nlf_table,
    format_repeatability,
    format_stack_table,
    valid_ranges,
)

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
