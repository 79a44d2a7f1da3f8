"""Which reader plugin reads a file: by suffix, then by leading magic bytes.

Order: a reader claiming the file's suffix (a reader from another package
before camnoise's own, so a plugin can replace a built-in; then by name);
else a reader whose ``magic`` starts the file; else camnoise's ``raster``
reader, which lets OpenCV decode by content (as before readers were plugins).
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

from camnoise.plugins import PluginError, PluginInfo, Reader, readers

__all__ = ["choose_reader", "read_with_plugin"]

#: The reader for files no plugin claims (OpenCV sniffs the content).
FALLBACK = "raster"
_MAGIC_BYTES = 32


def _head(path: Path) -> bytes:
    try:
        with path.open("rb") as f:
            return f.read(_MAGIC_BYTES)
    except OSError:
        return b""


def choose_reader(path: Path) -> tuple[PluginInfo, Reader]:
    """Return the reader plugin for ``path``; :class:`PluginError` if there is none."""
    found = sorted(readers(), key=lambda r: (r[0].package == "camnoise", r[0].name))
    suffix = path.suffix.lower()
    for info, reader in found:
        if suffix and suffix in tuple(reader.suffixes):
            return info, reader
    head = _head(path)
    for info, reader in found:
        if any(m and head.startswith(m) for m in tuple(reader.magic)):
            return info, reader
    for info, reader in found:
        if info.name == FALLBACK and info.package == "camnoise":
            return info, reader
    msg = f"cannot read {path}: no reader plugin claims it (list them with 'camnoise plugins')"
    raise PluginError(msg)


def read_with_plugin(path: Path, frame_type: type, **options: Any) -> Any:
    """Read ``path`` with its reader and check that the result is a ``frame_type``.

    ``frame_type`` is :class:`camnoise.io.Frame`, passed in by the caller so
    that this module does not import the readers it dispatches to.
    """
    from camnoise.errors import CamnoiseError

    info, reader = choose_reader(path)
    try:
        # The readers' warnings are re-issued here so that they point at the caller of
        # read_image, as they did before a plugin call sat between the two.
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            frame = reader(path, **options)
    except (CamnoiseError, Warning):
        raise  # bad files keep their own message
    except Exception as exc:
        msg = f"{info.label()} raised {type(exc).__name__} on {path}: {exc}"
        raise PluginError(msg) from exc
    for w in caught:
        warnings.warn(w.message, w.category, stacklevel=3)
    if not isinstance(frame, frame_type):
        msg = f"{info.label()} returned a {type(frame).__name__} for {path}, expected a Frame"
        raise PluginError(msg)
    return frame
