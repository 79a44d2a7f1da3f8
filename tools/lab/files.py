"""Atomic writes for the tools: a file is either whole or absent, never half-written."""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["atomic_path", "plain", "write_bytes", "write_json", "write_text"]


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it onto ``path``.

    The file gets mode 0o644 (the tools write data others read).
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        tmp_path.chmod(0o644)
        os.replace(tmp_path, dest)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; return the path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically; return the path."""
    return write_bytes(path, text.encode("utf-8"))


def plain(value: Any) -> Any:
    """``value`` with numpy arrays and scalars as lists and numbers, NaN/Inf as None.

    Objects with a ``to_dict`` method (camnoise's results) become that dict; dict
    keys become strings; anything else JSON does not know becomes its ``str``.
    """
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, np.generic):
        return plain(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, bool | int | str):
        return value
    to_dict = getattr(value, "to_dict", None)
    if callable(to_dict):
        return plain(to_dict())
    return str(value)


def write_json(path: str | os.PathLike[str] | None, obj: Any, *,
               compact: bool = False) -> Path | None:
    """Write ``obj`` as JSON (:func:`plain` values) to ``path``; nothing when ``path`` is None.

    Indented by default; ``compact`` for the shipped data files.
    """
    if path is None:
        return None
    if compact:
        text = json.dumps(plain(obj), separators=(",", ":"), allow_nan=False)
    else:
        text = json.dumps(plain(obj), indent=1, allow_nan=False)
    return write_text(path, text + "\n")
