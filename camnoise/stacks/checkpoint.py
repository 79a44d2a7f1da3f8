"""The state of a stack measurement, and its checkpoint (``.npz`` with a JSON header).

A run resumed from a checkpoint gives a bit-identical result.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from camnoise._atomic import atomic_path
from camnoise._typing import PathLike
from camnoise.errors import InvalidInputError
from camnoise.stacks.accumulate import Accumulator
from camnoise.stacks.frames import ident_of
from camnoise.stacks.options import StackOptions

__all__ = ["CHECKPOINT_VERSION", "CheckpointProgress", "StackState", "read_progress"]

CHECKPOINT_VERSION = 1
# StackState fields saved as they are in the JSON header, and as optional arrays.
_PLAIN = ("margin", "ref_level", "dtype", "pass_no", "n_done", "float_from", "corr_n", "idents",
          "ratios", "ratio_se", "corrected", "shifts", "rejected", "considered", "exposure",
          "fingerprints")
_ARRAYS = ("ref_patch", "pass1_mean", "pass1_sigma", "pmin", "pmax", "ref_sub")


@dataclass
class StackState:
    """Everything a measurement needs to continue; saved whole in a checkpoint."""

    shape: tuple[int, int, int]  # accumulator shape (after registration crop)
    margin: int
    offset: np.ndarray
    scale: np.ndarray
    clip: tuple[float | None, float | None]
    channels: tuple[str, ...]
    acc: Accumulator
    bad: np.ndarray  # bool (H, W, C): clipped / non-finite in some frame
    corr: np.ndarray  # (C, 2, 2, 2L+1, 2L+1) per-frame mean of d(p) d(p+lag) by 2x2 site
    corr_n: int = 0
    ref_level: float | None = None
    ref_patch: np.ndarray | None = None
    dtype: str = ""
    pass_no: int = 1
    n_done: int = 0
    idents: list[str] = field(default_factory=list)
    fingerprints: list[str] = field(default_factory=list)  # of the pixels of each frame
    ratios: list[float] = field(default_factory=list)
    ratio_se: list[float] = field(default_factory=list)
    corrected: list[int] = field(default_factory=list)
    ref_sub: np.ndarray | None = None  # every 8th row of the first frame (drift reference)
    shifts: list[list[float]] = field(default_factory=list)
    rejected: int = 0
    considered: int = 0
    pass1_mean: np.ndarray | None = None  # float32, outlier pass 2
    pass1_sigma: np.ndarray | None = None  # (C, N_BINS) robust σ in stored units
    pmin: np.ndarray | None = None  # float32 per-pixel extremes (outlier pass 1)
    pmax: np.ndarray | None = None
    float_from: int | None = None  # frame at which integer sums became float Welford
    exposure: Any = None
    meta0: dict[str, Any] = field(default_factory=dict)

    def save(self, path: Path, config_key: str) -> None:
        """Write the state to ``path`` (.npz, atomically), tagged with the options' key."""
        acc = self.acc
        arrays: dict[str, Any] = (
            {"s1": acc.s1, "s2": acc.s2} if acc.is_int else {"mean": acc.mean, "m2": acc.m2}
        )
        arrays.update(count=np.asarray(acc.count), bad=self.bad, corr=self.corr,
                      offset=self.offset, scale=self.scale)
        arrays.update({k: getattr(self, k) for k in _ARRAYS if getattr(self, k) is not None})
        info = {
            "version": CHECKPOINT_VERSION, "config": config_key, "shape": list(self.shape),
            "clip": list(self.clip), "channels": list(self.channels),
            **{k: getattr(self, k) for k in _PLAIN},
            "meta0": _plain(self.meta0), "per_pixel": bool(np.ndim(self.acc.count)),
        }
        arrays["info"] = np.frombuffer(json.dumps(info).encode("utf-8"), dtype=np.uint8)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp, tmp.open("wb") as fh:
            np.savez(fh, **arrays)

    @classmethod
    def load(cls, path: Path, config_key: str) -> StackState:
        """Read a checkpoint written with the same options (``config_key``), else raise."""
        info, arr = _read(Path(path))
        if info.get("version") != CHECKPOINT_VERSION or info.get("config") != config_key:
            msg = (
                f"checkpoint {path} was written with different settings or frames; delete it "
                "or pass resume=False to start over"
            )
            raise InvalidInputError(msg)
        count: Any = arr["count"] if info["per_pixel"] else int(arr["count"])
        kw: dict[str, Any] = {k: info.get(k) if k == "float_from" else info[k] for k in _PLAIN
                              if k != "fingerprints"}
        kw["fingerprints"] = list(info.get("fingerprints", []))
        kw.update({k: arr.get(k) for k in _ARRAYS})
        return cls(
            shape=tuple(info["shape"]), offset=arr["offset"], scale=arr["scale"],
            clip=tuple(info["clip"]), channels=tuple(info["channels"]),
            acc=Accumulator(arr.get("mean"), arr.get("m2"), count, arr.get("s1"), arr.get("s2")),
            bad=arr["bad"], corr=arr["corr"], meta0=info["meta0"], **kw,
        )


@dataclass(frozen=True)
class CheckpointProgress:
    """How far the measurement behind a checkpoint got: frames done in pass ``pass_no``.

    ``frames`` are the identities (paths, or ``#k``) of those the first pass consumed.
    """

    n_done: int
    pass_no: int
    frames: tuple[str, ...]
    config: str = field(repr=False)
    version: int = field(repr=False)

    def matches(self, frames: Sequence[Any], options: StackOptions) -> bool:
        """Whether measuring ``frames`` with ``options`` resumes from this checkpoint."""
        idents = [ident_of(f, k) for k, f in enumerate(frames[: len(self.frames)])]
        return (self.version == CHECKPOINT_VERSION and idents == list(self.frames)
                and self.config == options.checkpoint_key())


def read_progress(path: PathLike) -> CheckpointProgress | None:
    """Read the progress recorded in the checkpoint ``path`` (None when there is none)."""
    p = Path(path)
    if not p.is_file():
        return None
    info, _ = _read(p, arrays=False)
    try:
        return CheckpointProgress(int(info["n_done"]), int(info["pass_no"]),
                                  tuple(str(f) for f in info["idents"]), str(info["config"]),
                                  int(info["version"]))
    except (KeyError, TypeError, ValueError) as exc:
        msg = f"checkpoint {p} is unreadable ({exc!r}); delete it to start over"
        raise InvalidInputError(msg) from None


def _read(path: Path, *, arrays: bool = True) -> tuple[dict[str, Any], dict[str, Any]]:
    """Read the JSON header and (with ``arrays``) the arrays of a checkpoint file."""
    try:
        with np.load(path, allow_pickle=False) as z:
            info = json.loads(bytes(z["info"]).decode("utf-8"))
            arr = {k: z[k] for k in z.files if k != "info"} if arrays else {}
    except (OSError, ValueError, KeyError) as exc:
        msg = f"checkpoint {path} is unreadable ({exc}); delete it to start over"
        raise InvalidInputError(msg) from None
    return info, arr


def _plain(d: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        try:
            json.dumps(v)
        except TypeError:
            v = str(v)
        out[str(k)] = v
    return out
