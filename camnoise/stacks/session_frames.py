"""The frames of a calibration session (simple or series): its globs and the reading of one."""

from __future__ import annotations

import glob
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from camnoise.errors import InvalidInputError, ReadError
from camnoise.io.readers import Frame, read_image

__all__ = ["SessionFrames", "glob_frames", "read_frame"]


def glob_frames(folder: Path, pats: Any, where: str, *, hint: str = "") -> list[Path]:
    """Return the files of a session's ``frames`` globs; every one must match.

    ``where`` (the TOML and table) and ``hint`` go into the error messages.
    """
    if isinstance(pats, str):
        pats = [pats]
    if not isinstance(pats, list) or not pats:
        msg = f"{where}: 'frames' must be a glob or a list of globs"
        raise InvalidInputError(msg)
    out: list[Path] = []
    for pat in pats:
        hits = sorted(glob.glob(str(folder / str(pat))))
        if not hits:
            msg = f"{where}: frame pattern {pat!r} matches no file in {folder}{hint}"
            raise ReadError(msg)
        out += [Path(h) for h in hits]
    return out


def read_frame(path: Path, bit_depth: int | None, kind: str) -> Frame:
    """Read one frame of a session: CFA planes of a ``"raw"`` session, else RGB."""
    return read_image(path, bit_depth=bit_depth, raw_mode="cfa" if kind == "raw" else "rgb")


class SessionFrames(Sequence):  # type: ignore[type-arg]
    """A session's frame paths, each read on access with its bit depth and raw mode.

    Items are paths (their checkpoint identity), so skipping frames on resume reads nothing.
    """

    def __init__(self, paths: Sequence[Path], bit_depth: int | None, kind: str) -> None:
        self.paths = tuple(paths)
        self.bit_depth = bit_depth
        self.kind = kind

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, k: Any) -> Any:
        return _SessionPath(self.paths[k], self.bit_depth, self.kind)


class _SessionPath(os.PathLike):  # type: ignore[type-arg]
    """A path that the stack reads with the session's bit depth and raw mode."""

    def __init__(self, path: Path, bit_depth: int | None, kind: str) -> None:
        self.path = path
        self.bit_depth = bit_depth
        self.kind = kind

    def __fspath__(self) -> str:
        return str(self.path)

    def read(self) -> Frame:
        return read_frame(self.path, self.bit_depth, self.kind)
