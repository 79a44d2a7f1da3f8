"""Noise samples of linear sensor planes and their lower envelope, per colour.

A plane fitted to each 4×4 cell of the :mod:`~camnoise.single.blocks` grid keeps all of
the noise; clipped, constant or textured blocks (:data:`SCALE_Z`, :data:`TEXTURE_Z`)
are left out; the envelope is the maximum-likelihood level of a noise/texture mixture.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import gammaln, log_ndtr

from camnoise.errors import EstimationError, InvalidInputError
from camnoise.io import Frame
from camnoise.single.blocks import CELL, block_fits, cell_moments
from camnoise.single.examine import take_tiles, tile_grid
from camnoise.single.options import TILE

__all__ = ["RAW_BINS", "RAW_BLOCK_SIZES", "SCALE_Z", "TEXTURE_RANGE", "TEXTURE_Z", "RawBlocks",
           "envelope_points", "raw_blocks"]

RAW_BLOCK_SIZES = (8, 16, 32)
"""Block sides in plane pixels."""
RAW_BINS = 40
"""Envelope bins per block size, log-spaced over the colour's intensities (and split where
wider than 1/20 of the range)."""
TEXTURE_Z = 2.0
"""z of the green-twin texture test (the residual correlation's noise sd is 1/√ν)."""
SCALE_Z = 2.0
"""z of the scale test (a block-wide plane's extra residual against the cells')."""
TEXTURE_RANGE = (0.03, 0.1, 0.3, 1.0, 3.0)
"""A textured block's σ̂ excess is exponential with scale R · its bin's median σ̂, each R
of these equally likely (texture from far below the noise's spread to far above)."""
_FRACTIONS = (0.03, 0.06, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.999)
_N_TAU = 24
_MAX_PER_BIN = 200
_CHUNK = 16  # tiles per pass (bounds the memory)


@dataclass(frozen=True)
class RawBlocks:
    """Block samples per colour: ``smp[c]`` (4, n) intensity, σ̂, ν, block size.

    ``site_colour`` maps the channels to ``colours``; ``lo``, ``hi`` the clip levels that
    truncate the noise (-inf where none shows at black); ``masked[c]`` the (x, σ, k) point
    of the masked pixels, or None.
    """

    colours: tuple[str, ...]
    channels: tuple[str, ...]
    site_colour: tuple[int, ...]
    smp: tuple[np.ndarray, ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    masked: tuple[tuple[float, float, float] | None, ...]


def _planes(image: Frame, budget: int | None, rng: np.random.Generator) -> tuple[
        np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return float tiles (n, T, T, P), normalized; per plane the blocks' clip levels lo, hi.

    Also the low clip the data show (else -inf), which truncates the noise model.
    """
    data, meta = image.data if image.data.ndim == 3 else image.data[:, :, None], image.meta
    P = data.shape[2]
    if (data.dtype.kind not in "ui" and not np.all(np.isfinite(data))) or min(data.shape[:2]) < 32:
        msg = f"linear sensor data must be finite planes of at least 32x32, got {data.shape}"
        raise InvalidInputError(msg)
    nr, nc = tile_grid(data.shape[0], data.shape[1])
    n_take = nr * nc if budget is None else max(1, round(budget / TILE**2))
    raw = data[None] if n_take >= nr * nc else take_tiles(
        data, np.sort(rng.choice(nr * nc, size=n_take, replace=False)))
    off, sc = np.broadcast_to(image.offset, (P,)), np.broadcast_to(image.scale, (P,))
    tiles = (raw.astype(np.float64) - off) * sc
    lo, hi = ((np.full(P, -d if meta.get(k) is None else meta[k]) - off) * sc
              for k, d in (("clip_low", np.inf), ("clip_high", -np.inf)))
    seen = np.full(P, -np.inf)
    for c in range(P):  # a level shared by >= 0.1 % of the pixels is a clip: saturation,
        t = tiles[..., c]  # or black when it is at or below black
        mn, mx = float(t.min()), float(t.max())
        if mn <= 0 and np.count_nonzero(t == mn) >= 1e-3 * t.size:
            lo[c] = seen[c] = max(lo[c], mn)
        hi[c] = min(hi[c], mx) if np.count_nonzero(t == mx) >= 1e-3 * t.size else hi[c]
    return tiles, lo, hi, seen


def _block_samples(tiles: np.ndarray, lo: np.ndarray, hi: np.ndarray, greens: list[int]
                   ) -> list[np.ndarray]:
    """Per plane the block samples (4, n): intensity, σ̂, ν, size (see the module notes)."""
    P = tiles.shape[-1]
    out: list[list[np.ndarray]] = [[] for _ in range(P)]
    w = np.arange(CELL) - (CELL - 1) / 2
    for i in range(0, tiles.shape[0], _CHUNK):
        t = tiles[i : i + _CHUNK]
        n, H, W, _ = t.shape
        c = t[:, : H // CELL * CELL, : W // CELL * CELL].reshape(
            n, H // CELL, CELL, W // CELL, CELL, P)
        mn, mx = c.min(axis=(2, 4)), c.max(axis=(2, 4))
        bad = (mn <= lo) | (mx >= hi) | (mn == mx)
        twin = len(greens) == 2
        if twin:
            g1, g2 = c[..., greens[0]], c[..., greens[1]]
            c = np.concatenate([c, (g1 + g2)[..., None], (g1 - g2)[..., None]], axis=-1)
        S = c.sum(axis=(2, 4))
        rss = ((c * c).sum(axis=(2, 4)) - S * S / CELL**2
               - (np.einsum("nhiwjc,i->nhwc", c, w) ** 2
                  + np.einsum("nhiwjc,j->nhwc", c, w) ** 2) / (CELL * float(w @ w)))
        del c
        Q = rss.shape[3]
        J = np.zeros((n, rss.shape[1] + 1, rss.shape[2] + 1, 2 * Q + P))
        J[:, 1:, 1:] = np.concatenate([S, rss, bad], axis=-1).cumsum(1).cumsum(2)
        coarse = cell_moments(t, lo, hi, 1)
        for b in RAW_BLOCK_SIZES:
            m = b // CELL
            if m > min(rss.shape[1:3]):
                continue
            box = np.concatenate([_box(J, m, o) for o in (0, m // 2)])
            dof = (CELL * CELL - 3.0) * m * m
            mean, r, nbad = box[:, :P] / (b * b), np.maximum(box[:, Q : 2 * Q], 0), box[:, -P:]
            ok = (nbad < 0.5) & (r[:, :P] > 0)
            # block_fits uses the same grid and offsets
            extra = np.maximum(block_fits(coarse, b).rss - r[:, :P], 0) / (b * b - 3 - dof)
            ok &= extra < (1 + SCALE_Z * np.sqrt(2 / (b * b - 3 - dof) + 2 / dof)) * (
                r[:, :P] / dof)
            if twin:
                rs, rd = r[:, P], r[:, P + 1]
                ok &= ((rs - rd) < TEXTURE_Z / np.sqrt(dof) * (rs + rd))[:, None]
            for p_, acc in enumerate(out):
                k = ok[:, p_]
                acc.append(np.stack([mean[k, p_], np.sqrt(r[k, p_] / dof),
                                     np.full(int(k.sum()), dof), np.full(int(k.sum()), b)]))
    return [np.concatenate(acc, axis=1) if acc else np.zeros((4, 0)) for acc in out]


def _box(J: np.ndarray, m: int, o: int) -> np.ndarray:
    """Return the sums over m×m cells of the integral image J (n, R+1, C+1, K) at offset o."""
    nr, nc = (J.shape[1] - 1 - o) // m, (J.shape[2] - 1 - o) // m
    a, e = slice(o, o + nr * m, m), slice(o + m, o + (nr + 1) * m, m)
    f, g = slice(o, o + nc * m, m), slice(o + m, o + (nc + 1) * m, m)
    return (J[:, e, g] - J[:, a, g] - J[:, e, f] + J[:, a, f]).reshape(-1, J.shape[3])


def raw_blocks(image: Any, budget: int | None, rng: np.random.Generator) -> RawBlocks:
    """Return the block samples of linear sensor data per colour (its CFA sites pooled).

    ``image`` a Frame or an (M, N[, P]) array in normalized units (integers over their
    dtype's maximum); at most ``budget`` plane positions (random 192×192 tiles from ``rng``).
    """
    if not isinstance(image, Frame):
        a = np.asarray(image)
        image = Frame(a, 0.0, 1.0 / np.iinfo(a.dtype).max if a.dtype.kind in "ui" else 1.0)
    tiles, lo, hi, seen = _planes(image, budget, rng)
    names = image.channels
    col = [n[:1].upper() if len(names) > 1 and n[:1].upper() in "RGB" else n for n in names]
    colours = tuple(dict.fromkeys(col))
    sites = [[i for i, c in enumerate(col) if c == name] for name in colours]
    greens = sites[colours.index("G")] if len(names) == 4 and "G" in colours else []
    per = _block_samples(tiles, lo, hi, greens)
    return RawBlocks(colours, names, tuple(colours.index(c) for c in col),
                     tuple(np.concatenate([per[i] for i in s], axis=1) for s in sites),
                     tuple(float(min(seen[i] for i in s)) for s in sites),
                     tuple(float(max(hi[i] for i in s)) for s in sites),
                     tuple(_masked(image.meta, s) for s in sites))


def _masked(meta: dict[str, Any], sites: list[int]) -> tuple[float, float, float] | None:
    """Return the masked pixels of ``sites`` as one point at black (if the reader found them)."""
    m = meta.get("masked")
    if not m or sum(m["n"][i] for i in sites) < 1000:
        return None
    black = np.asarray(meta["black_level"], dtype=np.float64)
    sc = 1.0 / (float(meta["white_level"]) - black)
    x = float(np.mean([(m["mean"][i] - black[i]) * sc[i] for i in sites]))
    v = float(np.mean([m["var"][i] * sc[i] ** 2 for i in sites]))
    return (x, float(np.sqrt(v)), float(sum(m["n"][i] for i in sites))) if v > 0 else None


def envelope_points(blocks: RawBlocks, shape: tuple[np.ndarray, ...] | None = None
                    ) -> tuple[tuple[np.ndarray, ...], ...]:
    """Return (x, σ, k) per colour: the envelope points, the masked pixels' among them.

    ``k`` gives σ's standard error ``σ / sqrt(2 k)``; with ``shape`` (a, b, p) the edge is
    taken of σ̂ / σ(x).  EstimationError when a colour has fewer than 2 points.
    """
    out = []
    for c, smp in enumerate(blocks.smp):
        a, b, p = (0.0, 1.0, 0.0) if shape is None else (float(v[c]) for v in shape)

        def model(x: np.ndarray, a: float = a, b: float = b, p: float = p) -> np.ndarray:
            return np.sqrt(np.maximum(a * np.maximum(x, 0) + b + (p * x) ** 2, 1e-300))

        pt = _colour_envelope(smp, model) if smp.shape[1] else (np.zeros(0),) * 3
        mk = blocks.masked[c]
        if mk is not None:
            pt = tuple(np.r_[v, w] for v, w in zip(mk, pt, strict=True))
        if pt[0].size < 2:
            msg = (f"colour {blocks.colours[c]}: {pt[0].size} intensity level(s) with noise "
                   f"samples ({smp.shape[1]} blocks); the image covers too little of the range "
                   "or has no block that is only noise")
            raise EstimationError(msg)
        out.append(pt)
    return tuple(tuple(q[i] for q in out) for i in range(3))


def _colour_envelope(smp: np.ndarray, model: Any) -> tuple[np.ndarray, ...]:
    """Envelope points (x, σ, k) of one colour's samples per block size and intensity bin."""
    x, s, nu, size = smp
    r = s / model(x)
    pos = x[x > 0]
    lo_x = max(float(np.percentile(pos, 0.5)), 1e-6) if pos.size else 1e-6
    top = max(float(x.max()), 2 * lo_x)  # log-spaced, and no wider than top / 20
    edges = np.union1d(np.geomspace(lo_x, top, RAW_BINS), np.linspace(0, top, 21)[1:])
    g = np.searchsorted(edges, x) + (RAW_BINS + 1) * size.astype(np.int64)
    order = np.lexsort((r, g))
    g, r, nu, x = g[order], r[order], nu[order], x[order]
    starts = np.flatnonzero(np.r_[True, g[1:] != g[:-1]])
    n = np.diff(np.r_[starts, g.size])
    # large groups thinned to evenly spaced ranks
    idx = np.concatenate([a + np.unique(np.linspace(0, m - 1, min(m, _MAX_PER_BIN)).round()
                                        .astype(np.int64))
                          for a, m in zip(starts, n, strict=True)])
    st = np.searchsorted(idx, starts)
    tau, var_log = _edges(r[idx], nu[idx], st, np.r_[st[1:], idx.size])
    var_log = var_log * 2.0 * np.maximum(n / _MAX_PER_BIN, 1.0) ** -1  # 2: offsets share pixels
    xi = np.add.reduceat(x, starts) / n
    tau = tau * model(xi)
    ok = (n >= 2) & (tau > 0) & np.isfinite(var_log)
    return xi[ok], tau[ok], 1.0 / (2.0 * var_log[ok])


def _edges(r: np.ndarray, nu: np.ndarray, starts: np.ndarray, ends: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray]:
    """Per group of sorted σ̂ (a block size and bin): ML noise level τ and var(ln τ).

    A fraction f of the samples is noise only, the others carry texture (an excess of
    :data:`TEXTURE_RANGE`, blurred by the noise); τ and f are maximised on grids, τ refined
    by a parabola in ln τ, whose curvature gives the variance.
    """
    n_per = ends - starts
    grp = np.repeat(np.arange(starts.size), n_per)
    r_min, med = r[starts], r[starts + (n_per - 1) // 2]
    step = np.log(np.maximum(1.05 * med, 1.02 * r_min) / (0.8 * r_min)) / (_N_TAU - 1)
    T = (0.8 * r_min)[:, None] * np.exp(step[:, None] * np.arange(_N_TAU))
    Ts, v = T[grp], nu[:, None]
    q = v * (r[:, None] / Ts) ** 2
    smooth = (np.log(2.0 * q / r[:, None]) + (v / 2 - 1) * np.log(q) - q / 2
              - (v / 2) * np.log(2.0) - gammaln(v / 2))
    e = Ts / np.sqrt(2.0 * v)
    u = (r[:, None] - Ts) / e
    tex = np.full(u.shape, -np.inf)
    for R in TEXTURE_RANGE:  # exponential excess (scale L), blurred by the noise
        L = (R * med)[grp][:, None]
        tex = np.logaddexp(tex, 0.5 * (e / L) ** 2 - (r[:, None] - Ts) / L - np.log(L)
                           + log_ndtr(u - e / L))
    tex -= np.log(len(TEXTURE_RANGE))
    best = np.full(T.shape, -np.inf)
    for f in _FRACTIONS:
        best = np.maximum(best, np.add.reduceat(
            np.logaddexp(np.log(f) + smooth, np.log1p(-f) + tex), starts))
    i = np.clip(np.argmax(best, axis=1), 1, _N_TAU - 2)
    g = np.arange(starts.size)
    y0, y1, y2 = best[g, i - 1], best[g, i], best[g, i + 1]
    den = np.where(y0 - 2 * y1 + y2 < 0, y0 - 2 * y1 + y2, np.nan)
    off = np.nan_to_num(np.clip(0.5 * (y0 - y2) / den, -1, 1))
    return T[g, i] * np.exp(off * step), -(step * step) / den
