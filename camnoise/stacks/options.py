"""The options of a stack measurement: one frozen object, validated when it is made."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from camnoise._validate import check_choice
from camnoise.errors import InvalidInputError

__all__ = ["DRIFT_MODES", "REGISTRATION_MODES", "StackOptions"]

REGISTRATION_MODES = ("none", "phase")
DRIFT_MODES = ("none", "measure", "correct")

# Settings that change how the work is split, not the result (left out of the checkpoint key).
_WORK_ONLY = ("tile_rows", "checkpoint_every")


@dataclass(frozen=True)
class StackOptions:
    """Settings of :func:`camnoise.measure_stack_nlf` that shape the result.

    Parameters
    ----------
    confidence : float
        Level of the per-bin χ² interval ``lower``/``upper``, in (0, 1).
    min_pixels_per_bin : int
        Bins with fewer unclipped pixels are ``valid=False``.
    registration : {"none", "phase"}
        ``"phase"``: undo each frame's phase-correlation shift by whole pixels
        (interpolating would low-pass the noise), cropping ``max_shift``.
    max_shift : int
        Largest shift in pixels that registration accepts.
    drift : {"correct", "measure", "none"}
        Global brightness drift vs. the first frame; ``"correct"`` divides it
        out when significant (see ``tools/results/stack-drift.md``).
    black_level : float, optional
        Black level for the drift ratio; default the frames' own (0 for arrays).
    outlier_sigma : float, optional
        Reject samples this many σ from the pixel's mean; frames must be a sequence.
    max_clipped_fraction : float
        Bins with more clipped or non-finite pixels are ``valid=False``.
    stop_relative_width : float, optional
        Stop once every valid bin's ``(upper - lower) / sigma`` is below this.
    stop_check_every : int
        Frames between the early-stop checks.
    min_frames : int
        Fewest frames accepted (at least 2).
    tile_rows : int
        Rows per processing tile (bounds memory; no effect on the result).
    checkpoint_every : int
        Frames between checkpoints (no effect on the result).

    Raises
    ------
    InvalidInputError
        Any value out of its range, or an unknown choice.

    Examples
    --------
    >>> StackOptions(drift="none", min_pixels_per_bin=10).drift
    'none'
    """

    confidence: float = 0.95
    min_pixels_per_bin: int = 50
    registration: str = "none"
    max_shift: int = 16
    drift: str = "correct"
    black_level: float | None = None
    outlier_sigma: float | None = None
    max_clipped_fraction: float = 0.001
    stop_relative_width: float | None = None
    stop_check_every: int = 4
    min_frames: int = 2
    tile_rows: int = 128
    checkpoint_every: int = 4

    def __post_init__(self) -> None:
        check_choice("registration", self.registration, REGISTRATION_MODES)
        check_choice("drift", self.drift, DRIFT_MODES)
        conf = _number(self.confidence, "confidence")
        if not 0 < conf < 1:
            msg = f"confidence must be in (0, 1), got {self.confidence!r}"
            raise InvalidInputError(msg)
        object.__setattr__(self, "confidence", conf)
        for name, low in (
            ("min_pixels_per_bin", 1),
            ("max_shift", 0),
            ("stop_check_every", 1),
            ("min_frames", 2),
            ("tile_rows", 1),
            ("checkpoint_every", 1),
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < low:
                why = " (a variance needs two frames)" if name == "min_frames" else ""
                msg = f"{name} must be an integer >= {low}{why}, got {v!r}"
                raise InvalidInputError(msg)
            object.__setattr__(self, name, int(v))
        frac = _number(self.max_clipped_fraction, "max_clipped_fraction")
        if not 0 <= frac <= 1:
            msg = f"max_clipped_fraction must be in [0, 1], got {self.max_clipped_fraction!r}"
            raise InvalidInputError(msg)
        object.__setattr__(self, "max_clipped_fraction", frac)
        for name in ("outlier_sigma", "stop_relative_width"):
            v = getattr(self, name)
            if v is None:
                continue
            f = _number(v, name)
            if not f > 0:
                msg = f"{name} must be a positive number or None, got {v!r}"
                raise InvalidInputError(msg)
            object.__setattr__(self, name, f)
        if self.black_level is not None:
            object.__setattr__(self, "black_level", _number(self.black_level, "black_level"))

    @property
    def passes(self) -> int:
        """Passes over the frames: 2 with outlier rejection, else 1."""
        return 2 if self.outlier_sigma is not None else 1

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible dict of every option."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> StackOptions:
        """Options from a mapping (e.g. a ``[measure]`` TOML table); unknown names raise."""
        known = {f.name for f in fields(cls)}
        for k in d:
            if k not in known:
                msg = f"unknown stack option {k!r}; expected one of {sorted(known)}"
                raise InvalidInputError(msg)
        return cls(**dict(d))

    def checkpoint_key(self) -> str:
        """Hash of the options that shape the result (a checkpoint must match it)."""
        keyed = {k: v for k, v in self.to_dict().items() if k not in _WORK_ONLY}
        return hashlib.sha256(json.dumps(keyed, sort_keys=True).encode()).hexdigest()[:16]


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool):
        value = None  # a bool is not a number here
    try:
        f = float(value)
    except (TypeError, ValueError):
        msg = f"{name} must be a number, got {value!r}"
        raise InvalidInputError(msg) from None
    if not np.isfinite(f):
        msg = f"{name} must be finite, got {value!r}"
        raise InvalidInputError(msg)
    return f
