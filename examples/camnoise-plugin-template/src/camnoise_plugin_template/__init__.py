"""Template camnoise plugin: a toy estimator, a reader for a made-up format, a CSV exporter.

Entry points (see ``pyproject.toml``): ``camnoise.estimators`` ``template``
-> :data:`estimator`, ``camnoise.readers`` ``toyimg`` -> :data:`reader`,
``camnoise.exporters`` ``csv`` -> :data:`exporter`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["MAGIC", "CsvExporter", "ToyImageReader", "ToyLaplacianEstimator", "estimator",
           "exporter", "reader", "write_toyimg"]

MAGIC = b"TOYIMG1\n"


class ToyLaplacianEstimator:
    """Toy estimator: one σ per channel from a 3×3 Laplacian's MAD (a flat curve)."""

    api_version = 1  # the camnoise plugin API this plugin was written for
    summary = "template: one sigma per channel from the MAD of a 3x3 Laplacian"

    def __call__(self, image: Any, /, *, rng: Any = None, options: Any = None) -> Any:
        """Return a flat :class:`camnoise.NLF` (``rng``, ``options`` unused)."""
        from camnoise.nlf import NLF, bin_centers

        a = np.asarray(getattr(image, "array", image), dtype=np.float64)
        if a.ndim == 2:
            a = a[:, :, None]
        x = bin_centers()
        sig = np.empty((a.shape[2], x.size))
        for c in range(a.shape[2]):
            f = a[:, :, c]
            lap = (4 * f[1:-1, 1:-1] - f[:-2, 1:-1] - f[2:, 1:-1] - f[1:-1, :-2]
                   - f[1:-1, 2:])
            # The Laplacian of white noise of std σ has std σ·sqrt(20); MAD -> σ by 1.4826.
            sig[c] = 1.4826 * np.median(np.abs(lap - np.median(lap))) / np.sqrt(20.0)
        names = ("R", "G", "B") if a.shape[2] == 3 else tuple(f"C{i}" for i in range(a.shape[2]))
        return NLF(x, sig, np.ones(sig.shape, dtype=bool), channels=names,
                   method="template.laplacian-mad", diagnostics={"flat": True})


class ToyImageReader:
    """Reader for ``.toyimg``: magic, ``rows cols channels`` line, uint16 LE samples."""

    api_version = 1
    summary = "template: the made-up .toyimg format (16-bit)"
    suffixes = (".toyimg",)
    magic = (MAGIC,)

    def __call__(self, path: Path, /, **options: Any) -> Any:
        """Read ``path`` into a :class:`camnoise.io.Frame` (options unused)."""
        from camnoise.errors import ReadError
        from camnoise.io import Frame

        raw = Path(path).read_bytes()
        if not raw.startswith(MAGIC):
            msg = f"cannot read {path}: not a .toyimg file (it must start with {MAGIC!r})"
            raise ReadError(msg)
        header, _, body = raw[len(MAGIC):].partition(b"\n")
        try:
            m, n, c = (int(v) for v in header.split())
            data = np.frombuffer(body, dtype="<u2").reshape(m, n, c)
        except ValueError as exc:
            msg = f"cannot read {path}: corrupt .toyimg ({exc})"
            raise ReadError(msg) from None
        data = data[:, :, 0] if c == 1 else data
        meta = {"path": str(path), "format": "toyimg", "bit_depth": 16,
                "clip_low": 0, "clip_high": 65535}
        return Frame(data, 0.0, 1.0 / 65535.0, meta)


def write_toyimg(path: Path, data: np.ndarray) -> Path:
    """Write uint16 ``data`` of shape (M, N) or (M, N, C) as a ``.toyimg`` file."""
    a = np.asarray(data)
    if a.dtype != np.uint16:
        msg = f"write_toyimg takes uint16 data, got {a.dtype}"
        raise TypeError(msg)
    a3 = a[:, :, None] if a.ndim == 2 else a
    head = MAGIC + f"{a3.shape[0]} {a3.shape[1]} {a3.shape[2]}\n".encode()
    Path(path).write_bytes(head + a3.astype("<u2").tobytes())
    return Path(path)


class CsvExporter:
    """Exporter: an NLF or a stack's NLF as CSV, one row per valid bin (intensity, σ...)."""

    api_version = 1
    summary = "template: an NLF as CSV (intensity and sigma per channel, valid bins)"
    kinds = ("NLF", "StackNLF")
    suffix = ".csv"

    def __call__(self, result: Any, path: Path, /, *, protect: Any = (), **meta: Any) -> Path:
        """Write ``result`` to ``path`` atomically, never onto a ``protect`` file."""
        path = Path(path)
        if any(path.resolve() == Path(p).resolve() for p in protect):
            msg = f"refusing to overwrite the input {path}"
            raise ValueError(msg)
        rows = [",".join(["intensity", *result.channels])]
        for k in np.flatnonzero(np.asarray(result.valid).all(axis=0)):
            rows.append(",".join(f"{v:.6g}" for v in (result.intensity[k], *result.sigma[:, k])))
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text("\n".join(rows) + "\n")
        os.replace(tmp, path)
        return path


estimator = ToyLaplacianEstimator()
reader = ToyImageReader()
exporter = CsvExporter()
