"""File hashes and pooch-format registries (``name sha256`` per line).

Shared by the prior's ``registry.txt`` and the calibration sessions' ``MANIFEST``.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from camnoise._typing import PathLike
from camnoise.errors import ReadError

__all__ = ["DATA_DIR", "parse_registry", "sha256_file"]

#: The package's generated data (the prior and the curves the estimator ships with).
DATA_DIR = Path(__file__).resolve().parent / "data"


def sha256_file(path: PathLike, *, chunk: int = 1 << 20) -> str:
    """Return the hex SHA-256 of a file, read in chunks."""
    h = hashlib.sha256()
    with Path(path).open("rb") as fh:
        for block in iter(lambda: fh.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def parse_registry(path: PathLike, *, what: str = "registry") -> dict[str, str]:
    """Entry name -> lower-case sha256 of a registry (``name sha256`` lines, ``#`` comments).

    ReadError, naming the file (``what`` it is) and line, for a bad or repeated line.
    """
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        msg = f"cannot read {what} {p}: {exc.strerror or exc}"
        raise ReadError(msg) from None
    out: dict[str, str] = {}
    for lineno, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) != 2:
            msg = f"{p}, line {lineno}: expected 'name sha256', got {line!r}"
            raise ReadError(msg)
        name, digest = parts
        if len(digest) != 64 or any(c not in "0123456789abcdef" for c in digest.lower()):
            msg = (f"{p}, line {lineno}: entry {name!r} has an invalid sha256 {digest!r} "
                   "(expected 64 hex digits)")
            raise ReadError(msg)
        if name in out:
            msg = f"{p}, line {lineno}: entry {name!r} is listed twice"
            raise ReadError(msg)
        out[name] = digest.lower()
    return out
