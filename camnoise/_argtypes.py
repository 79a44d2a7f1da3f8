"""Argparse ``type=`` converters shared by the CLI and the batch subcommand.

Each raises :class:`argparse.ArgumentTypeError` saying what was expected and given.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import TypeVar

_T = TypeVar("_T")


def _convert(text: str, conv: Callable[[str], _T], expected: str) -> _T:
    try:
        return conv(text)
    except ValueError:
        msg = f"expected {expected}, got {text!r}"
        raise argparse.ArgumentTypeError(msg) from None


def _require(ok: bool, text: str, expected: str) -> None:
    if not ok:
        msg = f"expected {expected}, got {text!r}"
        raise argparse.ArgumentTypeError(msg)


def positive_int(text: str) -> int:
    """Parse an integer >= 1."""
    v = _convert(text, int, "a positive integer")
    _require(v >= 1, text, "a positive integer")
    return v


def finite_float(text: str) -> float:
    """Parse a finite number (no NaN, no infinity)."""
    v = _convert(text, float, "a number")
    _require(math.isfinite(v), text, "a finite number")
    return v


def nonneg_float(text: str) -> float:
    """Parse a finite number >= 0."""
    v = _convert(text, float, "a number")
    _require(v >= 0 and math.isfinite(v), text, "a finite number >= 0")
    return v


def positive_float(text: str) -> float:
    """Parse a finite number > 0."""
    v = finite_float(text)
    _require(v > 0, text, "a number > 0")
    return v


def fraction(text: str) -> float:
    """Parse a number strictly between 0 and 1."""
    v = nonneg_float(text)
    _require(0 < v < 1, text, "a number in (0, 1)")
    return v
