"""Atomic file writes: a temporary file in the destination directory, then ``os.replace``.

A reader never sees a half-written output; an interrupted write leaves the old
file intact.  Outputs are checked against the inputs they must not replace
before anything is created.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import stat
import tempfile
import threading
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from camnoise._typing import PathLike
from camnoise.errors import InvalidInputError

__all__ = ["atomic_path", "atomic_write_all", "atomic_write_bytes", "atomic_write_json",
           "atomic_write_text", "check_output_path", "same_file"]


def same_file(a: PathLike, b: PathLike) -> bool:
    """Whether ``a`` and ``b`` name one file: resolved paths equal, or (both existing) one inode.

    ``nosuch/../in.png`` is ``in.png``; a hard link counts as the same file.
    """
    ra, rb = os.path.realpath(os.fspath(a)), os.path.realpath(os.fspath(b))
    if os.path.normcase(ra) == os.path.normcase(rb):
        return True
    try:
        sa, sb = os.stat(ra), os.stat(rb)
    except OSError:
        return False
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def check_output_path(path: PathLike, protect: Iterable[PathLike] = ()) -> Path:
    """Return ``path`` as a Path; InvalidInputError if it is one of ``protect`` or a directory."""
    dest = Path(path)
    for p in protect:
        if same_file(p, dest):
            msg = (f"refusing to overwrite the input file {p} (output {dest} is the same file); "
                   "choose another output path")
            raise InvalidInputError(msg)
    if dest.is_dir():
        msg = f"output {dest} is a directory; give a file name"
        raise InvalidInputError(msg)
    return dest


def _new_file_mode(dest: Path) -> int:
    """Mode for the output: that of the file it replaces, else 0o666 less the umask."""
    try:
        return stat.S_IMODE(os.stat(dest).st_mode)
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_path(path: PathLike, *, protect: Iterable[PathLike] = ()) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it onto ``path``.

    Onto one of ``protect`` raises InvalidInputError before anything is created.
    """
    dest = check_output_path(path, tuple(protect))
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, _new_file_mode(dest))
        os.replace(tmp_path, dest)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def atomic_write_bytes(path: PathLike, data: bytes, **kwargs: Any) -> Path:
    """Write ``data`` to ``path`` atomically and return the path."""
    with atomic_path(path, **kwargs) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: PathLike, text: str, **kwargs: Any) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically and return the path."""
    return atomic_write_bytes(path, text.encode("utf-8"), **kwargs)


def atomic_write_json(path: PathLike, obj: Any, **kwargs: Any) -> Path:
    """Write ``obj`` as indented JSON (no NaN allowed) atomically."""
    text = json.dumps(obj, indent=2, allow_nan=False, sort_keys=False) + "\n"
    return atomic_write_text(path, text, **kwargs)


def atomic_write_all(files: Mapping[Path, bytes], *, protect: Iterable[PathLike] = ()
                     ) -> list[Path]:
    """Write several files so that they appear together or not at all; their paths.

    Every file is written to its temporary first; the renames follow with Ctrl-C
    held back (in the main thread), so an interrupted run leaves none of them.
    """
    guard = tuple(protect)
    with contextlib.ExitStack() as stack:
        for path, data in files.items():
            stack.enter_context(atomic_path(path, protect=guard)).write_bytes(data)
        with _sigint_held():
            stack.close()  # the renames
    return [Path(p) for p in files]


@contextlib.contextmanager
def _sigint_held() -> Iterator[None]:
    """Within the block, a SIGINT is remembered and raised as KeyboardInterrupt after it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt
