"""Frames of a stack (paths, Frames or arrays) read into stored samples, one frame ahead."""

from __future__ import annotations

import concurrent.futures
import os
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from camnoise.errors import InvalidInputError
from camnoise.io.readers import Frame, read_image

__all__ = ["StackItem", "ident_of", "prefetch", "to_item"]

_DONE = object()


@dataclass
class StackItem:
    """One frame as the stack sees it: stored samples plus their normalization."""

    ident: str
    data: np.ndarray  # (H, W, C) stored samples
    offset: np.ndarray  # (C,)
    scale: np.ndarray  # (C,)
    clip: tuple[float | None, float | None]
    meta: dict[str, Any]
    channels: tuple[str, ...]


def ident_of(obj: Any, k: int) -> str:
    """Identity of frame ``k`` (its path, or ``#k``): checkpoints compare it on resume."""
    if isinstance(obj, str | os.PathLike):
        return os.fspath(obj)
    meta = getattr(obj, "meta", None)
    if isinstance(meta, dict) and meta.get("path"):
        return str(meta["path"])
    return f"#{k}"


def to_item(obj: Any, k: int) -> StackItem:
    """Read frame ``k`` (path, Frame or array) into a :class:`StackItem`, validated."""
    if isinstance(obj, str | os.PathLike):
        reader = getattr(obj, "read", None)
        obj = reader() if callable(reader) else read_image(obj)
    if isinstance(obj, Frame):
        data = obj.data
        c = obj.n_channels
        offset = np.broadcast_to(obj.offset, (c,)).astype(np.float64)
        scale = np.broadcast_to(obj.scale, (c,)).astype(np.float64)
        clip = (obj.meta.get("clip_low"), obj.meta.get("clip_high"))
        meta = dict(obj.meta)
        channels = obj.channels
    else:
        data = np.asarray(obj)
        if data.dtype == np.bool_ or not (
            np.issubdtype(data.dtype, np.unsignedinteger) or np.issubdtype(data.dtype, np.floating)
        ):
            msg = f"frame {k} has dtype {data.dtype}; expected uint8/uint16 or float in [0, 1]"
            raise InvalidInputError(msg)
        c = 1 if data.ndim == 2 else (data.shape[2] if data.ndim == 3 else 0)
        if np.issubdtype(data.dtype, np.integer):
            full = float(np.iinfo(data.dtype).max)
            scale = np.full(c, 1.0 / full)
            clip = (0.0, full)
        else:
            scale = np.ones(c)
            clip = (0.0, 1.0)
        offset = np.zeros(c)
        meta = {}
        channels = {1: ("Y",), 3: ("R", "G", "B"), 4: ("R", "G1", "G2", "B")}.get(
            c, tuple(f"C{i}" for i in range(c))
        )
    if data.ndim == 2:
        data = data[:, :, None]
    if data.ndim != 3 or data.shape[0] < 2 or data.shape[1] < 2:
        msg = (
            f"frame {k} ({ident_of(obj, k)}) must have shape (M, N), (M, N, C) or CFA planes "
            f"(M/2, N/2, 4) with M, N >= 2; got {np.shape(data)}"
        )
        raise InvalidInputError(msg)
    return StackItem(ident_of(obj, k), data, offset, scale, clip, meta, tuple(channels))


def prefetch(it: Iterator[Any], enabled: bool) -> Iterator[Any]:
    """Run ``it`` one item ahead in a background thread (decoding overlaps the update).

    At most two items are alive: the one the consumer holds and the one being decoded.
    """
    if not enabled:
        yield from it
        return
    with concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="camnoise-stack") as pool:
        ahead = pool.submit(next, it, _DONE)
        while (x := ahead.result()) is not _DONE:
            ahead = pool.submit(next, it, _DONE)
            yield x
