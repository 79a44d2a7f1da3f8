"""What the readers share: bit depth from ``sBIT``, codec messages, NaN checks, CFA names."""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from camnoise.errors import CamnoiseWarning, ReadError

__all__ = ["check_nonfinite", "number_repeated", "occupied_depth", "quiet_stderr"]


@contextlib.contextmanager
def quiet_stderr() -> Iterator[list[str]]:
    """Capture what C libraries (libpng, libtiff) print on descriptor 2, into the list yielded.

    The caller's one-line error says it better; the list is filled on exit.
    """
    captured: list[str] = []
    fd = 2  # C libraries write to descriptor 2 whatever sys.stderr is
    try:
        saved = os.dup(fd)
    except OSError:  # pragma: no cover - no stderr descriptor at all
        yield captured
        return
    with tempfile.TemporaryFile() as tmp:
        try:
            sys.stderr.flush()
        except (AttributeError, OSError, ValueError):  # pragma: no cover
            pass
        os.dup2(tmp.fileno(), fd)
        try:
            yield captured
        finally:
            os.dup2(saved, fd)
            os.close(saved)
            tmp.seek(0)
            captured.append(tmp.read(4096).decode("utf-8", "replace"))


def _png_sbit(p: Path) -> int | None:
    """Significant bits from a PNG's ``sBIT`` chunk (the largest over channels), if any."""
    try:
        with p.open("rb") as fh:
            if fh.read(8) != b"\x89PNG\r\n\x1a\n":
                return None
            while True:
                head = fh.read(8)
                if len(head) < 8:
                    return None
                n = int.from_bytes(head[:4], "big")
                kind = head[4:]
                if kind == b"sBIT":
                    data = fh.read(min(n, 4))
                    return max(data) if data else None
                if kind in (b"IDAT", b"IEND"):
                    return None
                fh.seek(n + 4, 1)
    except OSError:
        return None


def occupied_depth(p: Path, vmax: int, meta: dict[str, Any]) -> int:
    """Bit depth of 16-bit data read without a declared ``bit_depth`` (docs/cli-outputs.md).

    A PNG ``sBIT`` that all codes fit gives that depth (with a warning); else 16, with
    ``meta["occupied_bits"]`` the bits the largest code needs.
    """
    sbit = _png_sbit(p) if p.suffix.lower() == ".png" else None
    if sbit is not None and 1 <= sbit < 16 and vmax <= 2**sbit - 1:
        meta["bit_depth_source"] = "sBIT"
        warnings.warn(
            f"{p.name}: read as {sbit}-bit data (the PNG's sBIT chunk declares {sbit} "
            f"significant bits and the largest code is {vmax}); pass bit_depth=16 "
            "(--bit-depth 16 on the command line) if the data are full-range 16-bit",
            CamnoiseWarning, stacklevel=2,  # read_image warns it again at its caller
        )
        return sbit
    # Without sBIT only record what is occupied: a dark 16-bit image looks the same, and
    # callers that know the depth (stacks, EMVA sets) read such files on purpose.
    meta["occupied_bits"] = max(1, int(vmax).bit_length())
    return 16


def check_nonfinite(img: np.ndarray, p: Path, policy: str, meta: dict[str, Any]) -> None:
    """Count NaN/Inf samples into ``meta["n_nonfinite"]``; raise with ``policy="raise"``."""
    bad = int(np.count_nonzero(~np.isfinite(img)))
    meta["n_nonfinite"] = bad
    if bad and policy == "raise":
        msg = (f"{p} contains {bad} NaN or Inf samples; pass nonfinite='keep' to read them and "
               "mask them yourself")
        raise ReadError(msg)


def number_repeated(letters: list[str]) -> tuple[str, ...]:
    """Return CFA letters with the repeated ones numbered: ``RGGB`` -> R, G1, G2, B."""
    out, seen = [], dict.fromkeys(letters, 0)
    for n in letters:
        seen[n] += 1
        out.append(f"{n}{seen[n]}" if letters.count(n) > 1 else n)
    return tuple(out)
