"""The frames of a calibration session: its ``frames`` globs and the reading of one frame.

Shared by simple sessions (:mod:`camnoise.stacks.session`) and photon-transfer
series (:mod:`camnoise.stacks.series_session`).
"""

from __future__ import annotations

import glob
from pathlib import Path
from typing import Any

from camnoise.errors import InvalidInputError, ReadError

__all__ = ["glob_frames", "read_frame"]


def glob_frames(folder: Path, pats: Any, where: str, *, hint: str = "") -> list[Path]:
    """Return the files of a session's ``frames`` (a glob or globs relative to ``folder``).

    Every pattern must match; ``where`` (the TOML and table) and ``hint`` go
    into the error messages.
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


def read_frame(path: Path, bit_depth: int | None, kind: str) -> Any:
    """Read one frame of a session: CFA planes of a ``"raw"`` session, else RGB."""
    from camnoise.io.readers import read_image

    return read_image(path, bit_depth=bit_depth, raw_mode="cfa" if kind == "raw" else "rgb")
