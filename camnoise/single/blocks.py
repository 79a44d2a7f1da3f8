"""Closed-form polynomial fits over square blocks, from integral images of 4×4-cell moments.

:func:`cell_moments` builds the integral images once (Liu et al. 2006, §4.1),
:func:`block_stats` reads one block size and offset from them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["CELL", "MAX_FIT_SPREAD", "PAIRS", "BlockFits", "block_fits", "block_stats",
           "cell_moments"]

CELL = 4  # moments are accumulated over 4x4 cells, then summed into blocks
MAX_FIT_SPREAD = 0.15
"""A block whose fitted polynomial spans intensities with a std above this (normalized
units) is left out: its pixels' noise is the mean of σ² over that span, not σ² at the
block's mean (an edge from 0.1 to 0.9 read 0.58–0.72 of σ at its mean on clean scenes)."""
_PART_FLAT = 0.125
"""A block with at least this fraction (but not all) of its 4×4 cells constant is
left out: a noise-free region covers part of it."""


PAIRS = ((0, 1), (0, 2), (1, 2))  # channel pairs of the cross moments (RG, RB, GB)


def cell_moments(
    tiles: np.ndarray, lo: np.ndarray, hi: np.ndarray, order: int = 1, *, cross: bool = False
) -> dict[str, np.ndarray]:
    """Return the 4×4-cell moments of tiles (n, rows, cols, C) as zero-padded integral images.

    Each (n, rows // 4 + 1, cols // 4 + 1, C): cell sums S, Σ t_r x, Σ t_c x, Σ x², i·S,
    j·S, clipped and constant indicators; second-order sums with ``order=2``, "X2" pair
    products with ``cross``.  All are views of one stack (``"_stack"``, ``"_names"``) so
    that :func:`block_stats` takes every box sum at once.
    """
    n, H, W, C = tiles.shape
    Hc, Wc = H // CELL, W // CELL
    x = tiles[:, : Hc * CELL, : Wc * CELL].reshape(n, Hc, CELL, Wc, CELL, C)
    P = np.ascontiguousarray(x.transpose(2, 4, 0, 1, 3, 5), dtype=np.float64)
    P = P.reshape(CELL * CELL, -1)  # (16, n·Hc·Wc·C)
    w = np.arange(CELL, dtype=np.float64) - (CELL - 1) / 2.0
    wr = np.repeat(w, CELL)  # row offset of plane 4 i + j
    wc = np.tile(w, CELL)
    rows = [np.ones(CELL * CELL), wr, wc]
    if order == 2:
        rows += [wr * wr, wc * wc, wr * wc]
    lin = np.asarray(rows) @ P
    shape = (n, Hc, Wc, C)
    S, Sr, Sc = (v.reshape(shape) for v in lin[:3])
    S2 = np.einsum("km,km->m", P, P).reshape(shape)
    mn = P.min(axis=0).reshape(shape)
    mx = P.max(axis=0).reshape(shape)
    clip = ((mn <= lo) | (mx >= hi)).astype(np.float64)
    flat = (mx <= mn).astype(np.float64)  # a constant cell: no noise there
    ii = np.arange(Hc, dtype=np.float64)[None, :, None, None]
    jj = np.arange(Wc, dtype=np.float64)[None, None, :, None]
    maps = {"S": S, "Sr": Sr, "Sc": Sc, "S2": S2, "iS": ii * S, "jS": jj * S, "clip": clip,
            "flat": flat}
    if order == 2:
        Srr, Scc, Src = (v.reshape(shape) for v in lin[3:6])
        maps.update({
            "Srr": Srr, "Scc": Scc, "Src": Src, "iSr": ii * Sr, "jSc": jj * Sc,
            "jSr": jj * Sr, "iSc": ii * Sc, "iiS": ii * ii * S, "jjS": jj * jj * S,
            "ijS": ii * jj * S,
        })
    if cross and C == 3:
        P3 = P.reshape(CELL * CELL, -1, 3)
        maps["X2"] = np.stack(
            [np.einsum("km,km->m", P3[:, :, a], P3[:, :, b]) for a, b in PAIRS], axis=-1
        ).reshape(shape)
    del P, lin
    names = list(maps)
    stack = np.zeros((len(names), n, Hc + 1, Wc + 1, C))
    inner = stack[:, :, 1:, 1:]
    for i, name in enumerate(names):
        inner[i] = maps[name]
    np.cumsum(inner, axis=2, out=inner)
    np.cumsum(inner, axis=3, out=inner)
    out: dict[str, Any] = {name: stack[i] for i, name in enumerate(names)}
    out["_stack"] = stack
    out["_names"] = {name: i for i, name in enumerate(names)}
    return out


@dataclass(frozen=True)
class BlockFits:
    """Polynomial fits over the b×b blocks of a grid, per block (n) and channel (C).

    ``ok``: no clipped pixel, and not partly made of constant cells; ``origin`` (n, 3)
    (tile, row, col) in pixels; ``cross`` (n, 3) the residual cross products of
    :data:`PAIRS` (None without the cross moments).
    """

    size: int
    mean: np.ndarray
    rss: np.ndarray
    ok: np.ndarray
    origin: np.ndarray
    cross: np.ndarray | None


def block_fits(moments: dict[str, np.ndarray], b: int) -> BlockFits:
    """Fits over b×b blocks at the two grid offsets 0 and b/2 (rounded to whole cells)."""
    parts = [block_stats(moments, b, off) for off in (0, CELL * ((b // 2) // CELL))]

    def cat(name: str) -> Any:
        got = [getattr(p, name) for p in parts]
        return None if got[0] is None else np.concatenate(got)

    return BlockFits(b, cat("mean"), cat("rss"), cat("ok"), cat("origin"), cat("cross"))


def block_stats(moments: dict[str, np.ndarray], b: int, off: int) -> BlockFits:
    """Polynomial fits over b×b blocks at offset ``off`` (both multiples of 4 px)."""
    J = moments["S"]
    n, Hc1, Wc1, C = J.shape
    m, o = b // CELL, off // CELL
    nr, nc = (Hc1 - 1 - o) // m, (Wc1 - 1 - o) // m
    if nr <= 0 or nc <= 0:
        e = np.zeros((0, C))
        return BlockFits(b, e, e, e.astype(bool), np.zeros((0, 3), dtype=np.int64),
                         np.zeros((0, 3)) if "X2" in moments and C == 3 else None)
    ia = slice(o, o + nr * m, m)
    ib = slice(o + m, o + (nr + 1) * m, m)
    ja = slice(o, o + nc * m, m)
    jb = slice(o + m, o + (nc + 1) * m, m)

    st = moments["_stack"]  # every box sum at once (see cell_moments)
    boxes = st[:, :, ib, jb] - st[:, :, ia, jb] - st[:, :, ib, ja] + st[:, :, ia, ja]
    index = moments["_names"]

    def box(name: str) -> np.ndarray:
        return boxes[index[name]]

    S = box("S")
    i0 = (o + m * np.arange(nr, dtype=np.float64))[None, :, None, None]
    j0 = (o + m * np.arange(nc, dtype=np.float64))[None, None, :, None]
    # pixel coordinate relative to the block centre = t_cell + 4 (i - i0) + 1.5 - (b - 1) / 2
    shift = (CELL - 1) / 2.0 - (b - 1) / 2.0
    Sr = box("Sr") + CELL * (box("iS") - i0 * S) + shift * S
    Sc = box("Sc") + CELL * (box("jS") - j0 * S) + shift * S
    S2 = box("S2")
    ok = box("clip") < 0.5
    # Blocks partly made of constant cells (a noise-free border, padding or
    # overlay next to noisy pixels) have σ̂ below the noise: leave them out.
    # Wholly constant blocks stay (σ̂ = 0; the noise-free test counts them).
    n_flat = box("flat")
    ok &= ~((n_flat >= _PART_FLAT * m * m) & (n_flat < m * m - 0.5))
    k = float(b * b)
    stt = k * (b * b - 1) / 12.0
    rss = S2 - S * S / k - (Sr * Sr + Sc * Sc) / stt
    if "Srr" in moments:
        # Quadratic terms: with R = t_r + D_r, D_r = 4 i + a_r (a_r per block),
        # Σ R² x = Σ Srr + 2 Σ D_r Sr + Σ D_r² S, and likewise for C² and R·C.
        a_r = shift - CELL * i0
        a_c = shift - CELL * j0
        iS, jS = box("iS"), box("jS")
        bSr, bSc = box("Sr"), box("Sc")
        RR = (box("Srr") + 2 * (CELL * box("iSr") + a_r * bSr)
              + CELL**2 * box("iiS") + 2 * CELL * a_r * iS + a_r**2 * S)
        CC = (box("Scc") + 2 * (CELL * box("jSc") + a_c * bSc)
              + CELL**2 * box("jjS") + 2 * CELL * a_c * jS + a_c**2 * S)
        RC = (box("Src") + (CELL * box("jSr") + a_c * bSr) + (CELL * box("iSc") + a_r * bSc)
              + CELL**2 * box("ijS") + CELL * a_c * iS + CELL * a_r * jS + a_r * a_c * S)
        t = np.arange(b, dtype=np.float64) - (b - 1) / 2.0
        mu = float(np.mean(t * t))
        q = t * t - mu
        qq = b * float(q @ q)
        pp = float(t @ t) ** 2
        Sq_r = RR - mu * S
        Sq_c = CC - mu * S
        rss = rss - (Sq_r * Sq_r + Sq_c * Sq_c) / qq - RC * RC / pp
    xrss = None
    # the fitted part's variance over the block (total less residual): a wide span of
    # intensities leaves the samples (MAX_FIT_SPREAD)
    ok &= S2 - S * S / k - rss <= MAX_FIT_SPREAD**2 * k
    if "X2" in moments and C == 3:
        # Residual cross products: Σ x_c x_c' minus the fitted (orthogonal) parts.
        X2 = box("X2")
        xrss = np.empty_like(X2)
        for p_i, (a, b_) in enumerate(PAIRS):
            v = X2[..., p_i] - S[..., a] * S[..., b_] / k
            v = v - (Sr[..., a] * Sr[..., b_] + Sc[..., a] * Sc[..., b_]) / stt
            if "Srr" in moments:
                v = v - (Sq_r[..., a] * Sq_r[..., b_] + Sq_c[..., a] * Sq_c[..., b_]) / qq
                v = v - RC[..., a] * RC[..., b_] / pp
            xrss[..., p_i] = v
        xrss = xrss.reshape(-1, 3)
    ti, ri, ci = np.meshgrid(np.arange(n), np.arange(nr), np.arange(nc), indexing="ij")
    origin = np.stack(
        [ti.ravel(), CELL * (o + m * ri.ravel()), CELL * (o + m * ci.ravel())], axis=1
    )
    return BlockFits(b, (S / k).reshape(-1, C), np.maximum(rss, 0.0).reshape(-1, C),
                     ok.reshape(-1, C), origin, xrss)

