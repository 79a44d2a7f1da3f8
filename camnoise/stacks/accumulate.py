"""Per-pixel accumulators of a stack: exact integer sums, or Welford updates (1962)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["INT_MAX_FRAMES", "M2_DTYPE", "Accumulator", "TileBuffers", "accumulate_frame"]

M2_DTYPE = np.float32  # storage of the per-pixel sum of squared deviations (see Accumulator)
INT_MAX_FRAMES = 60000  # integer sums stay exact (uint32 Σx, uint64 n·Σx² − (Σx)²) up to here
_INT_CHUNK = 16  # rows per integer-sum step (keeps the squares buffer in cache)


@dataclass
class Accumulator:
    """Per-pixel Welford accumulator in stored units: float64 mean, float32 ``m2``.

    ``m2`` is stored as :data:`M2_DTYPE`, increments in float64; ``count`` is a scalar,
    or int32 under outlier rejection.  Integer frames start exact (``s1``, ``s2``) until
    drift correction, :data:`INT_MAX_FRAMES` or rejection converts them (:meth:`to_float`).
    """

    mean: np.ndarray | None
    m2: np.ndarray | None
    count: Any  # int or ndarray of int32
    s1: np.ndarray | None = None
    s2: np.ndarray | None = None

    @property
    def is_int(self) -> bool:
        """True in the exact integer-sum mode."""
        return self.s1 is not None

    @property
    def shape(self) -> tuple[int, int, int]:
        """(rows, columns, channels) of the accumulated frames."""
        plane = self.s1 if self.s1 is not None else self.mean
        if plane is None:  # pragma: no cover - construction always sets one pair
            msg = "accumulator without planes"
            raise RuntimeError(msg)
        return plane.shape  # type: ignore[return-value]

    def float_planes(self) -> tuple[np.ndarray, np.ndarray]:
        """(mean, m2) of the float mode (call :meth:`to_float` first for integer sums)."""
        if self.mean is None or self.m2 is None:
            msg = "the accumulator is in integer mode; call to_float() first"
            raise RuntimeError(msg)
        return self.mean, self.m2

    @classmethod
    def empty_int(cls, shape: tuple[int, ...]) -> Accumulator:
        """Integer-sum accumulator for uint8/uint16 frames."""
        return cls(None, None, 0, np.zeros(shape, np.uint32), np.zeros(shape, np.uint64))

    def mean_rows(self, rows: Any = slice(None), cols: Any = slice(None)) -> np.ndarray:
        """Per-pixel mean (float64) of a row (and column) range."""
        if self.s1 is not None:
            n = max(int(self.count), 1)
            return self.s1[rows, cols].astype(np.float64) / n
        return self.float_planes()[0][rows, cols]

    def m2_rows(self, rows: Any = slice(None)) -> np.ndarray:
        """Per-pixel sum of squared deviations (float64) of a row range."""
        if self.s1 is not None and self.s2 is not None:
            n = int(self.count)
            if n == 0:
                return np.zeros(self.s1[rows].shape)
            a = self.s1[rows].astype(np.uint64)
            num = self.s2[rows] * np.uint64(n) - a * a  # exact: n Σx² − (Σx)² >= 0
            return num.astype(np.float64) / n
        return self.float_planes()[1][rows].astype(np.float64)

    def to_float(self, tile_rows: int = 128) -> None:
        """Convert integer sums to (mean, m2) in place, reusing their memory."""
        if self.s1 is None or self.s2 is None:
            return
        s1, s2 = self.s1, self.s2
        mean = s2.view(np.float64)
        m2 = s1.view(np.float32)
        for r0 in range(0, s1.shape[0], tile_rows):
            sl = slice(r0, min(r0 + tile_rows, s1.shape[0]))
            mt = self.mean_rows(sl).copy()
            qt = self.m2_rows(sl)
            mean[sl] = mt
            m2[sl] = qt
        self.mean, self.m2, self.s1, self.s2 = mean, m2, None, None

    @classmethod
    def empty(cls, shape: tuple[int, ...], *, per_pixel: bool = False) -> Accumulator:
        """Float accumulator; ``per_pixel`` keeps an int32 count per sample (outlier pass)."""
        n: Any = np.zeros(shape, dtype=np.int32) if per_pixel else 0
        return cls(np.zeros(shape), np.zeros(shape, dtype=M2_DTYPE), n)

    def variance(self) -> np.ndarray:
        """Unbiased per-pixel variance (N − 1); NaN where fewer than 2 samples."""
        n = np.asarray(self.count, dtype=np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n >= 2, self.m2_rows() / np.maximum(n - 1, 1), np.nan)


class TileBuffers:
    """Work buffers of one tile (float value, float scratch, uint32 squares), reused per frame."""

    def __init__(self) -> None:
        self._bufs: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def get(self, shape: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return the buffers of ``shape`` (rows of a tile, columns, channels)."""
        if self._bufs is None or self._bufs[0].shape != shape:
            self._bufs = (np.empty(shape), np.empty(shape), np.empty(shape, np.uint32))
        return self._bufs


def accumulate_frame(
    acc: Accumulator,
    data: np.ndarray,
    *,
    bad: np.ndarray,
    clip: tuple[float | None, float | None],
    offset: np.ndarray,
    pivot: np.ndarray,
    gain: float,
    tile_rows: int,
    buffers: TileBuffers,
    extremes: tuple[np.ndarray, np.ndarray] | None = None,
    inliers: Callable[[np.ndarray, slice], np.ndarray] | None = None,
) -> tuple[int, int]:
    """Add one registered frame (stored units) to ``acc`` in row tiles, drift-corrected.

    Updates ``bad`` and ``extremes`` in place; the correction is ``pivot + (x − pivot)·gain``;
    ``inliers(x, rows)`` masks samples to keep.  Returns the samples tested and rejected.
    """
    H, W, C = acc.shape
    lo, hi = clip
    is_float = np.issubdtype(data.dtype, np.floating)
    per_pixel = np.ndim(acc.count) > 0
    n_new = 0 if per_pixel else int(acc.count) + 1
    xbuf, tbuf, ibuf = buffers.get((min(tile_rows, H), W, C))
    has_pivot = bool(np.any(pivot != 0))
    considered = rejected = 0
    # clip levels in the data's own type (a float scalar would promote the comparisons)
    lo_t = data.dtype.type(lo) if lo is not None else None
    hi_t = data.dtype.type(hi) if hi is not None else None
    for r0 in range(0, H, tile_rows):
        sl = slice(r0, min(r0 + tile_rows, H))
        xt = data[sl]
        bad_t = bad[sl]
        # clipped samples: test the tile's extremes first (most tiles have none)
        if lo is not None and xt.min() <= lo_t:
            bad_t |= xt <= lo_t
        if hi is not None and xt.max() >= hi_t:
            bad_t |= xt >= hi_t
        if acc.s1 is not None and acc.s2 is not None:  # exact integer sums: Σx, Σx²
            for c0 in range(0, xt.shape[0], _INT_CHUNK):
                cs = slice(c0, min(c0 + _INT_CHUNK, xt.shape[0]))
                xc = xt[cs]
                s1t, s2t = acc.s1[sl][cs], acc.s2[sl][cs]
                np.add(s1t, xc, out=s1t, casting="unsafe")
                sq = ibuf[: xc.shape[0]]
                np.copyto(sq, xc, casting="unsafe")
                np.multiply(sq, sq, out=sq)
                np.add(s2t, sq, out=s2t, casting="unsafe")
            if extremes is not None:
                np.minimum(extremes[0][sl], xt, out=extremes[0][sl], casting="unsafe")
                np.maximum(extremes[1][sl], xt, out=extremes[1][sl], casting="unsafe")
            continue
        x = xbuf[: xt.shape[0]]
        tmp = tbuf[: xt.shape[0]]
        np.copyto(x, xt, casting="unsafe")
        if is_float:
            fin = np.isfinite(x)
            if not fin.all():
                bad_t |= ~fin
                x[~fin] = offset[np.nonzero(~fin)[2]]
        if gain != 1.0:  # pivot + (x - pivot) * gain
            x *= gain
            if has_pivot:
                x += pivot * (1.0 - gain)
        mean, m2 = acc.float_planes()
        mean = mean[sl]
        if extremes is not None:
            np.minimum(extremes[0][sl], x, out=extremes[0][sl], casting="unsafe")
            np.maximum(extremes[1][sl], x, out=extremes[1][sl], casting="unsafe")
        if not per_pixel:
            x -= mean  # delta
            np.multiply(x, 1.0 / n_new, out=tmp)
            mean += tmp
            x *= x
            x *= (n_new - 1) / n_new
            m2[sl] += x
        else:
            if inliers is None:  # pragma: no cover - per-pixel counts come with outlier pass 2
                msg = "per-pixel accumulation needs an inlier test"
                raise RuntimeError(msg)
            ok = inliers(x, sl)
            considered += int(ok.size)
            rejected += int(ok.size - np.count_nonzero(ok))
            cnt = acc.count[sl]
            cnt += ok
            x -= mean
            x[~ok] = 0.0
            nf = np.maximum(cnt, 1).astype(np.float64)
            mean += x / nf
            x *= x
            x *= (nf - 1) / nf
            m2[sl] += x
    if not per_pixel:
        acc.count = n_new
    return considered, rejected
