"""Rendering of results: JSON documents, text tables, PNG plots and HTML reports.

Made here or in the re-exported :mod:`~camnoise.outputs.tables`,
:mod:`~camnoise.outputs.plots`, :mod:`~camnoise.outputs.html`; :func:`load_result`
and :func:`load_results` read it back.  Units: normalized, [0, 1].
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
import io
import json
import platform
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from camnoise._atomic import atomic_write_json
from camnoise._registry import sha256_file
from camnoise._typing import PathLike
from camnoise._version import __version__
from camnoise.errors import CamnoiseError, InvalidInputError, ReadError
from camnoise.io.readers import read_image
from camnoise.nlf import NLF, RESULT_TYPES, NoiseSamples, PosteriorNLF, StackNLF, jsonable
from camnoise.outputs.compare import Comparison
from camnoise.outputs.html import Advice, Figure, Html, Section, Table, as_text, render_html
from camnoise.outputs.pages import (
    batch_sections,
    emva_section,
    envelope_blocks,
    figures_of,
    full_scale_of,
    overview,
    profile_section,
    result_section,
)
from camnoise.outputs.plots import (
    plot_comparison,
    plot_distances,
    plot_emva,
    plot_nlf,
    plot_repeatability,
    plot_samples,
    plot_stack_vs_single,
    thumbnail,
)
from camnoise.outputs.repeat import Repeatability
from camnoise.outputs.tables import valid_ranges

__all__ = [
    "REPORT_SCHEMA", "Advice", "Figure", "Html", "Section", "Table", "as_text", "batch_sections",
    "decode_samples", "document_sections", "emva_section", "encode_draws", "encode_image",
    "encode_png", "encode_samples", "envelope_blocks", "figures_of", "file_sha256",
    "full_scale_of", "image_format", "input_record", "load_result", "load_results",
    "make_document", "overview", "plot_comparison", "plot_distances", "plot_emva", "plot_nlf",
    "plot_repeatability", "plot_samples", "plot_stack_vs_single", "profile_section",
    "render_html", "result_section", "thumbnail", "valid_ranges", "write_json",
]

REPORT_SCHEMA = "camnoise.outputs.report"
_SCHEMA_VERSION = 1
#: Top-level entries of a document a page shows besides its result.
_EXTRA = ("full_scale", "warnings", "envelope_blocks", "emva", "dng_noise_profile",
          "darktable", "inputs")
#: Every result type a document can hold, by its ``"type"``.
_TYPES: dict[str, Any] = {**RESULT_TYPES, "Comparison": Comparison,
                          "Repeatability": Repeatability}


def file_sha256(path: PathLike) -> str:
    """Return the hexadecimal SHA-256 of a file's bytes (:class:`ReadError` if unreadable)."""
    try:
        return sha256_file(path)
    except OSError as exc:
        msg = f"{path}: cannot read for hashing: {exc.strerror or exc}"
        raise ReadError(msg) from None


def input_record(path: PathLike, *, data: bytes | None = None) -> dict[str, Any]:
    """Describe an input file for a report: path, name, size in bytes, SHA-256.

    ``data`` gives the file's bytes when still to be written; a directory is described by
    its sorted files (name, SHA-256) and a combined SHA-256.
    """
    p = Path(path)
    if data is None and p.is_dir():
        files = sorted(q for q in p.rglob("*") if q.is_file() and not q.name.startswith("."))
        entries = [{"name": q.relative_to(p).as_posix(), "sha256": file_sha256(q)}
                   for q in files]
        lines = "\n".join(f"{e['name']} {e['sha256']}" for e in entries)
        return {"path": str(p), "name": p.name, "kind": "directory", "n_files": len(files),
                "sha256": hashlib.sha256(lines.encode()).hexdigest(), "files": entries}
    if data is None and not p.exists():
        msg = f"{p}: no such file"
        raise ReadError(msg)
    return {"path": str(p), "name": p.name, "kind": "file",
            "bytes": len(data) if data is not None else p.stat().st_size,
            "sha256": hashlib.sha256(data).hexdigest() if data is not None else file_sha256(p)}


def make_document(kind: str, result: Any, *, inputs: Iterable[PathLike | dict[str, Any]] = (),
                  method: str | None = None, params: dict[str, Any] | None = None,
                  command: Sequence[str] | None = None, extra: dict[str, Any] | None = None
                 ) -> dict[str, Any]:
    """Build a reproducible JSON-compatible report document.

    ``kind`` says what it holds; ``result`` is anything :func:`~camnoise.nlf.jsonable`
    converts; ``inputs`` are files (:func:`input_record`) or records; ``method``/``params``
    default to the result's; ``extra`` adds top-level entries (InvalidInputError on a
    collision with a standard key).
    """
    doc: dict[str, Any] = {
        "schema": REPORT_SCHEMA,
        "schema_version": _SCHEMA_VERSION,
        "camnoise_version": __version__,
        "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "environment": {"python": platform.python_version(), "numpy": np.__version__,
                        "platform": sys.platform},
        "kind": str(kind),
        "command": list(command) if command is not None else None,
        "inputs": [i if isinstance(i, dict) else input_record(i) for i in inputs],
        "method": getattr(result, "method", None) if method is None else method,
        "params": jsonable(dict(getattr(result, "params", {}) or {}) if params is None
                           else params),
        "result": jsonable(result),
    }
    for k, v in (extra or {}).items():
        if k in doc:
            msg = f"extra key {k!r} collides with a standard report key"
            raise InvalidInputError(msg)
        doc[k] = jsonable(v)
    return doc


def write_json(path: PathLike, document: dict[str, Any], *,
               protect: Sequence[PathLike] = ()) -> Path:
    """Write a report document as indented JSON, atomically; never onto an input."""
    return atomic_write_json(path, jsonable(document), protect=tuple(protect))


def encode_draws(draws: np.ndarray) -> bytes:
    """Posterior draws (D, C, 256) as compressed ``.npz`` bytes (float32).

    The sizes and the precision lost are in ``docs/cli-outputs.md``.
    """
    buf = io.BytesIO()
    np.savez_compressed(buf, draws=np.asarray(draws, dtype=np.float32))
    return buf.getvalue()


def encode_samples(samples: NoiseSamples) -> bytes:
    """Noise samples as compressed ``.npz`` bytes (float32 values, int8 channels).

    The JSON of an estimate leaves them out (``docs/cli-outputs.md``);
    :func:`decode_samples` reads them back.
    """
    buf = io.BytesIO()
    f4 = np.float32
    np.savez_compressed(
        buf, intensity=samples.intensity.astype(f4), sigma=samples.sigma.astype(f4),
        count=samples.count.astype(f4), channel=samples.channel.astype(np.int8),
        k_eff=samples.k_eff.astype(f4), channels=np.array(samples.channels),
        image_shape=np.array(samples.image_shape, dtype=np.int64))
    return buf.getvalue()


def decode_samples(path: PathLike) -> NoiseSamples:
    """Read the noise samples :func:`encode_samples` wrote (:class:`ReadError` if unreadable)."""
    try:
        with np.load(path) as z:
            f8 = {k: np.asarray(z[k], np.float64) for k in ("intensity", "sigma", "count",
                                                             "k_eff")}
            return NoiseSamples(
                f8["intensity"], f8["sigma"], f8["count"], np.asarray(z["channel"], np.int64),
                f8["k_eff"], channels=tuple(str(c) for c in z["channels"]),
                image_shape=tuple(int(v) for v in z["image_shape"]))
    except (OSError, ValueError, KeyError) as exc:
        msg = f"cannot read the noise samples of {path}: {exc}"
        raise ReadError(msg) from None


#: Output image formats by file suffix: (format name, OpenCV extension, bit depths).
_IMAGE_FORMATS: dict[str, tuple[str, str, tuple[int, ...]]] = {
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
    name = Path(path).name
    suffix = Path(path).suffix.lower()
    if suffix not in _IMAGE_FORMATS:
        msg = (f"cannot write {name}: expected a suffix in {sorted(_IMAGE_FORMATS)}, got "
               f"{suffix or 'none'}; rename the output")
        raise InvalidInputError(msg)
    fmt, _ext, depths = _IMAGE_FORMATS[suffix]
    if bits not in depths:
        msg = (f"cannot write {bits}-bit data as {fmt.upper()} ({name}); use a .png or .tif "
               "output, or 8 bits (--bits 8)")
        raise InvalidInputError(msg)
    return fmt


def encode_image(image: np.ndarray, fmt: str = "png", *, bits: int = 8) -> bytes:
    """Encode an image in [0, 1] (shape (M, N) or (M, N, 3), RGB) as png, tiff or jpeg bytes.

    JPEG is written at quality 95; ``bits`` is 8 or 16 (not for JPEG).  A uint8 (8 bits)
    or uint16 (16 bits) image is taken as the codes themselves.
    """
    import cv2

    ext = {v[0]: v[1] for v in _IMAGE_FORMATS.values()}.get(fmt)
    if ext is None or bits not in (8, 16):
        msg = f"expected a format png, tiff or jpeg and 8 or 16 bits, got {fmt!r} and {bits}"
        raise InvalidInputError(msg)
    code = np.uint8 if bits == 8 else np.uint16
    a = np.asarray(image)
    if a.dtype != code:
        a = np.asarray(a, dtype=np.float64)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim == 3 and a.shape[2] == 3:
        a = a[..., ::-1]  # OpenCV writes BGR
    elif a.ndim != 2:
        msg = f"can encode (M, N) or (M, N, 3) images only, got shape {np.shape(image)}"
        raise InvalidInputError(msg)
    q = a if a.dtype == code else np.rint(np.clip(a, 0.0, 1.0) * (255 if bits == 8 else 65535)
                                          ).astype(code)
    params = [int(cv2.IMWRITE_JPEG_QUALITY), 95] if ext == ".jpg" else []
    ok, buf = cv2.imencode(ext, q, params)  # type: ignore[arg-type]
    if not ok:  # pragma: no cover - OpenCV failure
        msg = f"OpenCV could not encode the {ext} image"
        raise InvalidInputError(msg)
    return bytes(buf)


def encode_png(image: np.ndarray, *, bits: int = 8) -> bytes:
    """Encode an image in [0, 1] (shape (M, N) or (M, N, 3), RGB) as 8- or 16-bit PNG bytes."""
    return encode_image(image, "png", bits=bits)


def load_results(path: PathLike) -> tuple[str, list[tuple[str, Any]], dict[str, Any]]:
    """Load every result a JSON file camnoise wrote holds, whatever its kind.

    ``path`` is a report document, a session's ``results/nlf.json``, a bare ``to_dict``
    result, or an export.  Returns the document's ``kind``, its (label, result) pairs and
    the other top-level entries a rendering may use; ReadError when unreadable or not
    JSON, InvalidInputError when it is no document camnoise wrote.
    """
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
        if isinstance(obj, dict) and obj.get("type") in _TYPES:
            return _TYPES[obj["type"]].from_dict(obj)
        return obj

    data = data if isinstance(data, dict) else {}
    extra = {k: build(data[k]) for k in ("truth", "stack", "estimate")
             if isinstance(data.get(k), dict) and data[k].get("type") in _TYPES}
    extra.update({k: data[k] for k in _EXTRA if data.get(k) is not None})
    if data.get("schema") == REPORT_SCHEMA:
        res = data.get("result")
        if isinstance(res, list):
            items = [(str(r.get("input", f"#{i}")), build(r.get("result", r)))
                     if isinstance(r, dict) else (f"#{i}", r) for i, r in enumerate(res)]
        else:
            items = [(p.name, _with_side_files(build(res), data, p.parent))]
        return str(data.get("kind")), items, extra
    if "stack" in extra:  # a session's results/nlf.json
        return "session", [(p.name, extra.pop("stack"))], extra
    if data.get("type") in _TYPES:
        return str(data["type"]), [(p.name, build(data))], extra
    if "noiseprofiles" in data or "planes" in data or data.get("tag") == "NoiseProfile":
        return "export", [(p.name, data)], extra
    msg = (f"{p} holds no camnoise result: it is no document camnoise wrote (no 'schema': "
           f"{REPORT_SCHEMA!r}, no result type)")
    raise InvalidInputError(msg)


def _with_side_files(one: Any, data: dict[str, Any], folder: Path) -> Any:
    """Return ``one`` with the draws and noise samples of the document's side files, if any."""
    side = data.get("draws_file")
    if isinstance(one, PosteriorNLF) and isinstance(side, str) and (folder / side).is_file():
        with np.load(folder / side) as z:
            one = dataclasses.replace(one, draws=np.asarray(z["draws"], np.float64))
    side = data.get("samples_file")
    if isinstance(one, NLF | PosteriorNLF) and isinstance(side, str) and (
            folder / side).is_file():
        samples = decode_samples(folder / side)
        if isinstance(one, PosteriorNLF):
            one = dataclasses.replace(one, map=dataclasses.replace(one.map, samples=samples))
        else:
            one = dataclasses.replace(one, samples=samples)
    return one


def load_result(path: PathLike) -> NLF | StackNLF | PosteriorNLF:
    """Load the NLF, StackNLF or PosteriorNLF of a JSON file camnoise wrote.

    A report document gives its result (the first of a batch), a session file its
    stack; side files give back draws and samples.  Errors as :func:`load_results`.
    """
    _kind, items, _extra = load_results(path)
    res = items[0][1] if items else None
    if not isinstance(res, NLF | StackNLF | PosteriorNLF):
        found = res.get("type") if isinstance(res, dict) else type(res).__name__
        msg = f"{path} holds no camnoise result (NLF, StackNLF, PosteriorNLF); found {found!r}"
        raise InvalidInputError(msg)
    return res


def document_sections(path: PathLike, *, thumbnails: bool = True) -> list[Section]:
    """Sections (:func:`result_section`) for every result in a JSON file camnoise wrote.

    Each is named by the file and the kind of result (see :func:`load_results` for the
    files understood).  An estimate whose input image is still where it was (same size)
    gets its thumbnail (``thumbnails``); a stack its EMVA 1288 summary and profiles.
    """
    p = Path(path)
    kind, items, extra = load_results(p)
    truth = extra.get("truth") if isinstance(extra.get("truth"), NLF) else None
    out = []
    for i, (label, res) in enumerate(items):
        name = label if label == p.name else f"{p.name}: {Path(label).name}"
        is_truth = kind == "simulate" and isinstance(res, NLF)
        image = _input_image(extra.get("inputs") or []) if thumbnails and len(items) == 1 and (
            isinstance(res, NLF | PosteriorNLF)) and not is_truth else None
        blocks = np.asarray(extra.get("envelope_blocks") or np.zeros((0, 3)), np.int64)
        out.append(result_section(
            res, f"{name}: {_what(res, kind, is_truth)}",
            is_truth=is_truth, truth=None if is_truth else truth, outlined=len(blocks),
            thumb=None if image is None else thumbnail(image, blocks),
            full_scale=extra.get("full_scale"), warnings=extra.get("warnings") or (),
            anchor=f"{p.stem}-{i}"))
    if isinstance(extra.get("emva"), dict):
        out.append(emva_section(SimpleNamespace(**extra["emva"])))
    profiles = [(what, p.name, extra[k]) for k, what in (("dng_noise_profile", "DNG"),
                                                        ("darktable", "darktable"))
                if isinstance(extra.get(k), dict)]
    if profiles:
        out.append(profile_section(profiles))
    return out


def _input_image(inputs: Sequence[Any]) -> np.ndarray | None:
    """Return the image of an estimate's input record, if still there (the same size)."""
    rec = inputs[0] if len(inputs) == 1 and isinstance(inputs[0], dict) else {}
    p = Path(str(rec.get("path", "")))
    if rec.get("kind") != "file" or not p.is_file() or p.stat().st_size != rec.get("bytes"):
        return None
    try:
        frame = read_image(p, raw_mode="rgb")
    except CamnoiseError:
        return None
    return frame.array if full_scale_of(frame.meta) is not None else None


def _what(res: Any, kind: str, is_truth: bool) -> str:
    """Name what a result of a document of ``kind`` is, for its heading."""
    if is_truth:
        return "true NLF (simulated camera)"
    if isinstance(res, PosteriorNLF):
        return f"posterior NLF, {100 * res.credibility:.0f}% band"
    if isinstance(res, NLF):
        return f"NLF ({res.method})"
    for t, what in ((StackNLF, "stack NLF"), (Comparison, "comparison with a reference"),
                    (Repeatability, "repeatability across shots")):
        if isinstance(res, t):
            return what
    return "camera-profile export" if kind == "export" else f"{kind} summary"
