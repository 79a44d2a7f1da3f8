"""Expand batch inputs (files, folders, globs, text lists, calibration sessions) to specs.

Only absolute paths and ``stat`` facts travel to the workers; the images are read there.
"""

from __future__ import annotations

import glob
import os
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from camnoise._typing import PathLike
from camnoise.errors import InvalidInputError
from camnoise.io import RAW_SUFFIXES

__all__ = ["IMAGE_SUFFIXES", "LIST_SUFFIXES", "InputSpec", "expand_inputs", "frame_paths"]

IMAGE_SUFFIXES = frozenset(
    {".png", ".tif", ".tiff", ".jpg", ".jpeg", ".exr", ".pgm", ".ppm", ".bmp", *RAW_SUFFIXES}
)
"""Suffixes treated as images when a folder is searched (camera raw included)."""
LIST_SUFFIXES = frozenset({".txt", ".lst", ".list"})
"""A file with one of these suffixes is a list of inputs, one per line."""
_GLOB_CHARS = frozenset("*?[")
SESSION_FILE = "session.toml"


@dataclass(frozen=True)
class InputSpec:
    """One input of a batch, as shipped to a worker.

    ``path`` is absolute; ``kind`` "image", "session" or "frames"; ``size`` (bytes) and
    ``mtime_ns`` (the latest) are None when the path cannot be read.
    """

    path: str
    kind: str
    size: int | None
    mtime_ns: int | None

    def to_dict(self) -> dict[str, object]:
        """Return a JSON-compatible dict."""
        return asdict(self)


def _visible(p: Path, root: Path) -> bool:
    """Return False for hidden files or files inside hidden folders below ``root``."""
    return not any(part.startswith(".") for part in p.relative_to(root).parts)


def _images_in(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*")
                  if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and _visible(p, folder))


def frame_paths(folder: PathLike) -> list[Path]:
    """Return the frame files of a stack folder (images directly inside it, sorted by name)."""
    return sorted(q for q in Path(folder).iterdir()
                  if q.is_file() and q.suffix.lower() in IMAGE_SUFFIXES
                  and not q.name.startswith("."))


def _sessions_in(folder: Path) -> list[Path]:
    if (folder / SESSION_FILE).is_file():
        return [folder]
    return sorted(p.parent for p in folder.rglob(SESSION_FILE)
                  if p.is_file() and _visible(p, folder))


def _read_list(path: Path) -> list[str]:
    """Entries of a list file: one path per line, blank lines and ``#`` comments ignored."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        msg = f"{path}: cannot read the input list ({exc})"
        raise InvalidInputError(msg) from None
    out = []
    for line in text.splitlines():
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        out.append(s if os.path.isabs(s) else str(path.parent / s))
    return out


def _stat(p: Path) -> tuple[int | None, int | None]:
    try:
        st = p.stat()
    except OSError:
        return None, None
    return int(st.st_size), int(st.st_mtime_ns)


def _folder_stat(p: Path) -> tuple[int | None, int | None]:
    size, mtime = 0, 0
    try:
        for q in p.rglob("*"):
            if q.is_file() and _visible(q, p):
                st = q.stat()
                size += st.st_size
                mtime = max(mtime, st.st_mtime_ns)
    except OSError:
        return None, None
    return size, mtime


def _spec(p: Path, kind: str) -> InputSpec:
    size, mtime = _folder_stat(p) if kind != "image" else _stat(p)
    return InputSpec(str(p), kind, size, mtime)


def expand_inputs(inputs: Iterable[PathLike], *, job: str = "estimate") -> list[InputSpec]:
    """Expand files, folders, globs and list files into one spec per input.

    Parameters
    ----------
    inputs : iterable of str or Path
        Image files, folders (searched recursively; sessions or frame folders for
        the ``stack`` job), globs (``**`` recurses) and list files (``@list``,
        ``.txt``/``.lst``/``.list``); a missing named file is kept (its row errs).
    job : str
        The batch job; decides whether folders hold images or sessions.

    Returns
    -------
    list of InputSpec
        In the order given (folders and globs sorted), without repeats.

    Raises
    ------
    InvalidInputError
        No inputs, a folder or glob without any input, an unreadable list.
    """
    sessions = job == "stack"
    out: list[InputSpec] = []
    seen: set[str] = set()

    def add(p: Path, kind: str) -> None:
        key = os.path.abspath(p)
        if key not in seen:
            seen.add(key)
            out.append(_spec(Path(key), kind))

    def visit(item: str, depth: int) -> None:
        p = Path(item)
        is_list = item.startswith("@") or (p.suffix.lower() in LIST_SUFFIXES and p.is_file())
        if is_list:
            if depth > 8:
                msg = f"{item}: input lists nested too deeply"
                raise InvalidInputError(msg)
            lp = Path(item[1:]) if item.startswith("@") else p
            for entry in _read_list(lp):
                visit(entry, depth + 1)
            return
        if p.is_dir():
            if sessions:
                found = _sessions_in(p)
                if found:
                    for s in found:
                        add(s, "session")
                    return
                frames = frame_paths(p)
                if len(frames) < 2:
                    msg = (f"{p}: no {SESSION_FILE} below it and {len(frames)} frame files "
                           "in it; the stack job needs calibration sessions or a folder of "
                           "at least 2 frames")
                    raise InvalidInputError(msg)
                add(p, "frames")
                return
            images = _images_in(p)
            if not images:
                msg = f"{p}: folder holds no image files"
                raise InvalidInputError(msg)
            for q in images:
                add(q, "image")
            return
        if not p.exists() and _GLOB_CHARS & set(item):
            matches = sorted(glob.glob(item, recursive=True))
            if not matches:
                msg = f"{item}: the pattern matches no file"
                raise InvalidInputError(msg)
            for m in matches:
                visit(m, depth + 1)
            return
        add(p, "session" if sessions and p.is_dir() else "image")

    items: Sequence[str] = [os.fspath(i) for i in inputs]
    if not items:
        msg = "no inputs given; pass image files, folders, globs or a list file"
        raise InvalidInputError(msg)
    for item in items:
        visit(item, 0)
    if not out:
        msg = f"the inputs {list(items)} expand to no file"
        raise InvalidInputError(msg)
    return out
