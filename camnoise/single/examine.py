"""The image as the estimator sees it: validated, whole or as tiles, examined in rounds.

:func:`estimate_image` estimates the image whole within ``max_pixels``; above, on
192×192 tiles in a fixed spread order (:func:`spread_order`, no seed), in doubling
rounds from :data:`START_TILES` until the curve moves by at most ``tol``
(:func:`change`).  The result is a property of the pixels, the same for every seed
(``tools/results/envelope-bias.md``).
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from camnoise._validate import check_image, image_to_float
from camnoise.errors import CamnoiseError, EstimationError, InvalidInputError
from camnoise.nlf import NLF
from camnoise.single.options import TILE, EstimateOptions, check_block_sizes

__all__ = [
    "MIN_SIZE", "START_TILES", "SUPPORT_FACTOR", "Plan", "change", "check_tileable",
    "estimate_image", "examine", "plan", "prepare_image", "spread_order", "support_tol",
    "take_tiles", "tile_grid", "tile_origins", "with_examine",
]

MIN_SIZE = 32
"""Smallest image side (rows and columns) the estimator accepts."""

START_TILES = 8
"""Tiles of the first round (≈ 0.3 MP); each later round doubles the count."""

SUPPORT_FACTOR = 5.0
"""The support tolerance is this many times ``examine_tol``."""


def support_tol(tol: float) -> float:
    """Return the support tolerance that goes with the curve tolerance ``tol``."""
    return SUPPORT_FACTOR * tol


@dataclass(frozen=True)
class Plan:
    """Where and in which order a large image is examined.

    ``image`` (M, N, C) is the validated input, not converted (a memory map stays one);
    ``order`` the tile indices (row-major) in examination order; at most ``n_budget``.
    """

    image: np.ndarray
    order: np.ndarray
    n_budget: int
    image_shape: tuple[int, int]

    @property
    def n_channels(self) -> int:
        """Channels C of the image."""
        return int(self.image.shape[2])


def _radical_inverse(i: np.ndarray, base: int) -> np.ndarray:
    """Van der Corput's radical inverse of the integers ``i`` in ``base``, in [0, 1)."""
    out = np.zeros(i.shape)
    f = 1.0 / base
    i = i.copy()
    while np.any(i > 0):
        out += f * (i % base)
        i //= base
        f /= base
    return out


def spread_order(rows: int, cols: int) -> np.ndarray:
    """Return the row-major indices of a ``rows`` × ``cols`` tile grid, every prefix spread out.

    Tiles in the order the Halton sequence (bases 2 and 3) visits their cells, the rest
    row-major.  No seed: the same image is always examined on the same tiles.

    Examples
    --------
    >>> spread_order(2, 3).tolist()
    [4, 2, 3, 1, 5, 0]
    """
    n = rows * cols
    i = np.arange(1, 16 * max(n, 1) + 1, dtype=np.int64)
    r = np.floor(_radical_inverse(i, 2) * rows).astype(np.int64)
    c = np.floor(_radical_inverse(i, 3) * cols).astype(np.int64)
    cells = r * cols + c
    _, first = np.unique(cells, return_index=True)
    seen = cells[np.sort(first)]
    rest = np.setdiff1d(np.arange(n, dtype=np.int64), seen)
    return np.concatenate([seen, rest])


def plan(image: object, max_pixels: int | None, tol: float | None) -> Plan | None:
    """Return the examination plan (validating the image), or None to examine it in one go.

    None when ``tol`` or ``max_pixels`` is None, the image fits ``max_pixels`` or is not
    2-D/3-D, or the budget is one round (≤ :data:`START_TILES`) or every tile.
    """
    if tol is None or max_pixels is None or image is None:
        return None
    a = np.asarray(image)
    if a.ndim not in (2, 3) or a.shape[0] * a.shape[1] <= max_pixels:
        return None
    nr, nc = tile_grid(a.shape[0], a.shape[1])
    n_all = nr * nc
    n_budget = int(max(1, min(n_all, round(max_pixels / TILE**2))))
    if n_budget <= START_TILES or n_budget >= n_all:
        return None
    a = check_tileable(a)
    return Plan(
        image=a, order=spread_order(nr, nc), n_budget=n_budget,
        image_shape=(int(a.shape[0]), int(a.shape[1])),
    )


def change(prev: NLF, cur: NLF) -> tuple[float, float]:
    """Return (curve change, support change) from ``prev`` to ``cur``.

    The mean ``|σ − σ_prev| / σ_prev`` over bins valid in both (inf if none), and the
    bins valid in only one as a fraction of those valid in ``prev``.
    """
    both = prev.valid & cur.valid
    if both.any():
        rel = np.abs(cur.sigma[both] - prev.sigma[both]) / np.maximum(prev.sigma[both], 1e-6)
        curve = float(np.mean(rel))
    else:
        curve = float("inf")
    support = float(np.count_nonzero(prev.valid ^ cur.valid)) / max(
        1, int(np.count_nonzero(prev.valid))
    )
    return curve, support


def examine(p: Plan, estimate: Callable[[np.ndarray, np.ndarray], NLF], *, tol: float) -> NLF:
    """Run the rounds of ``p`` with ``estimate`` (tiles, their origins → NLF); the last estimate.

    It carries ``params["examine_tol"]`` and ``examine_*`` diagnostics (rounds, tiles,
    change, stop, history, time).  A round whose ``estimate`` raises CamnoiseError
    examines more; the last error is raised when no round gave an estimate.
    """
    t0 = time.perf_counter()
    n_all = int(p.order.size)
    parts: list[np.ndarray] = []
    seen = np.zeros(0, np.int64)  # the tiles examined, in the order of the data
    prev: NLF | None = None
    nlf: NLF | None = None
    caught: list[warnings.WarningMessage] = []
    last_err: CamnoiseError | None = None
    history: list[list[Any]] = []
    taken, n_next, rounds = 0, START_TILES, 0
    curve = support = None
    stop = "budget"
    while True:
        idx = np.sort(p.order[taken:n_next])
        seen = np.concatenate([seen, idx])
        parts.append(_float_tiles(p.image, idx))
        taken = n_next
        rounds += 1
        tiles = parts[0] if len(parts) == 1 else np.concatenate(parts, axis=0)
        parts = [tiles]
        t_r = time.perf_counter()
        cur: NLF | None = None
        try:
            with warnings.catch_warnings(record=True) as w:
                warnings.simplefilter("always")
                if float(tiles.max() - tiles.min()) == 0.0:
                    msg = f"the {taken} tiles examined are constant"
                    raise EstimationError(msg)
                cur = estimate(tiles, tile_origins(seen, p.image_shape[1]))
        except CamnoiseError as exc:
            last_err = exc
        if cur is not None:
            curve = support = None
            if prev is not None:
                curve, support = change(prev, cur)
            history.append([taken, curve, support, time.perf_counter() - t_r])
            nlf, caught, prev = cur, list(w), cur
            if curve is not None and support is not None and curve <= tol and (
                support <= support_tol(tol)
            ):
                stop = "converged"
                break
        else:
            history.append([taken, None, None, time.perf_counter() - t_r])
        if taken >= p.n_budget:
            stop = "image" if taken >= n_all else "budget"
            break
        n_next = min(2 * taken, p.n_budget)
    if nlf is None:
        if last_err is None:  # unreachable: a round without an estimate sets it
            last_err = EstimationError("no round of the examination gave an estimate")
        raise last_err
    for m in caught:  # the warnings of the estimate returned, pointing at the caller
        warnings.warn(m.message, m.category, stacklevel=3)
    info = {
        "examine_rounds": rounds, "examine_tiles": taken, "examine_of_tiles": n_all,
        "examine_budget_tiles": p.n_budget, "examine_change": curve,
        "examine_support_change": support, "examine_stop": stop,
        "examine_history": history, "examine_time_s": time.perf_counter() - t0,
    }
    return with_examine(nlf, tol, info)


def _float_tiles(img: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Return the tiles ``index`` of ``img`` in normalized float64 units."""
    raw = take_tiles(img, index)
    return image_to_float(raw)


def with_examine(nlf: NLF, tol: float | None, info: dict[str, Any] | None = None) -> NLF:
    """Return ``nlf`` with ``params["examine_tol"]`` and the ``info`` diagnostics added."""
    return dataclasses.replace(
        nlf, params={**nlf.params, "examine_tol": tol},
        diagnostics={**nlf.diagnostics, **(info or {})},
    )


def prepare_image(
    image: object, max_pixels: int | None
) -> tuple[np.ndarray, tuple[int, int], np.ndarray]:
    """Validate ``image``; return float data, the image's shape and the tiles' origins.

    The data are (M, N, C), or above ``max_pixels`` (n, 192, 192, C) tiles, the first of
    :func:`spread_order` (only those converted; the whole image is still checked); the
    origins (n, 2) are each tile's top-left pixel ((0, 0) for the whole image).
    """
    a = np.asarray(image) if image is not None else None
    if (
        a is None or max_pixels is None or a.ndim not in (2, 3)
        or a.shape[0] * a.shape[1] <= max_pixels
        or a.shape[0] < TILE or a.shape[1] < TILE
    ):
        f = check_image(image, min_size=MIN_SIZE, reject_constant=True)
        return f, (f.shape[0], f.shape[1]), np.zeros((1, 2), np.int64)
    a = check_tileable(a)
    raw, pick = _tiles(a, max_pixels)
    if raw.shape[1:3] == a.shape[:2]:  # the tiles would cover (almost) everything
        f = check_image(a, min_size=MIN_SIZE, reject_constant=True)
        return f, (f.shape[0], f.shape[1]), np.zeros((1, 2), np.int64)
    n, T, _, C = raw.shape
    f = check_image(raw.reshape(n * T, T, C), reject_constant=True).reshape(n, T, T, C)
    return f, (a.shape[0], a.shape[1]), tile_origins(pick, a.shape[1])


def check_tileable(a: np.ndarray) -> np.ndarray:
    """Validate a large image as ``check_image`` does, without converting it; return (M, N, C).

    The constant test is left to the examined tiles.
    """
    if a.ndim == 2:
        a = a[:, :, None]
    check_image(a[:MIN_SIZE, :MIN_SIZE])  # dtype and channel-count messages
    if np.issubdtype(a.dtype, np.floating):
        finite = np.isfinite(a)
        if not finite.all():
            bad = int(a.size - np.count_nonzero(finite))
            msg = f"image contains {bad} NaN or Inf values; replace or mask them first"
            raise InvalidInputError(msg)
        lo, hi = float(a.min()), float(a.max())
        if lo < 0.0 or hi > 1.0:
            msg = (
                f"image has values in [{lo:.4g}, {hi:.4g}], expected [0, 1] "
                "(float images are in normalized units; scale or clip first)"
            )
            raise InvalidInputError(msg)
    return a


def tile_grid(rows: int, cols: int) -> tuple[int, int]:
    """Return the number of whole 192×192 tiles along the rows and the columns."""
    return rows // TILE, cols // TILE


def tile_origins(index: np.ndarray, cols: int) -> np.ndarray:
    """Return the top-left pixels (n, 2) of the tiles ``index`` (row-major) of an image."""
    return TILE * np.stack(np.divmod(np.asarray(index, np.int64), cols // TILE), axis=1)


def take_tiles(img: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Return copies (not converted) of the tiles ``index`` (row-major), (n, 192, 192, C)."""
    H, W, _ = img.shape
    nr, nc = tile_grid(H, W)
    rows, cols = np.divmod(np.asarray(index, dtype=np.int64), nc)
    grid = img[: nr * TILE, : nc * TILE].reshape(nr, TILE, nc, TILE, -1)
    return np.ascontiguousarray(grid[rows, :, cols])


def _tiles(img: np.ndarray, max_pixels: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Return the whole image (1, M, N, C) or the first tiles of :func:`spread_order`; indices."""
    H, W, _ = img.shape
    if max_pixels is None or H * W <= max_pixels:
        return img[None], np.zeros(1, np.int64)
    nr, nc = H // TILE, W // TILE
    n_all = nr * nc
    n_take = int(max(1, min(n_all, round(max_pixels / TILE**2))))
    if n_all == 0 or n_take >= n_all:
        return img[None], np.zeros(1, np.int64)
    pick = np.sort(spread_order(nr, nc)[:n_take])
    return take_tiles(img, pick), pick


def estimate_image(
    image: object, options: EstimateOptions,
    estimate: Callable[[np.ndarray, tuple[int, int], np.ndarray], NLF],
) -> NLF:
    """Validate ``image`` and estimate it whole, on tiles, or in examination rounds.

    ``estimate(data, image_shape, origins)`` takes float data (M, N, C) or tiles
    (n, 192, 192, C), the image's (M, N) and the tiles' top-left pixels (n, 2); the result
    carries the examination's params and diagnostics.
    """
    p = plan(image, options.max_pixels, options.examine_tol)
    f: np.ndarray | None = None
    if p is None:
        f, image_shape, origins = prepare_image(image, options.max_pixels)
        shape: tuple[int, ...] = f.shape[-3:]
    else:
        image_shape, shape = p.image_shape, (TILE, TILE, p.n_channels)
    check_block_sizes(options.block_sizes, shape)
    if f is not None:
        return with_examine(estimate(f, image_shape, origins), options.examine_tol)
    tol = options.examine_tol
    if p is None or tol is None:  # plan() gives no plan without a tolerance
        msg = "examination rounds need a plan and examine_tol"
        raise InvalidInputError(msg)
    return examine(p, lambda tiles, at: estimate(tiles, p.image_shape, at), tol=tol)
