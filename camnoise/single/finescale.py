"""Fine-scale noise samples: a 3×3 high-pass residual per block, and the output rounding.

Immerkær's operator ``M = [1, −2, 1] ⊗ [1, −2, 1] / 6`` annihilates quadratics; a
block's fine sample replaces its polynomial one where lower by more than
:data:`FINE_SWITCH_Z` standard errors.  :func:`quantization_variance` detects the 8-bit grid.

References
----------
J. Immerkær, "Fast noise variance estimation", Computer Vision and Image
Understanding 64(2), 300–302, 1996, doi:10.1006/cviu.1996.0060.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from camnoise.single.blocks import CELL, PAIRS, BlockFits
from camnoise.single.texture import subtract_texture

__all__ = [
    "FINE_KERNEL", "FINE_SCALES", "FINE_SWITCH_Z", "MIN_FINE_GAIN", "FineChannel",
    "convolve_full", "fine_block_sums", "fine_gain", "fine_moments", "fine_replace", "fine_sums",
    "less_rounding", "less_shared", "patch_fine_ratio", "quantization_variance",
]

FINE_KERNEL = np.outer([1.0, -2.0, 1.0], [1.0, -2.0, 1.0]) / 6.0
"""Immerkær's operator normalized to unit noise gain on white noise (Σ M² = 1)."""

FINE_SCALES = (1, 2)
"""Tap spacings of the operator tried per channel, finest first (spacing 1 sees almost
none of a bilinear-demosaiced red or blue channel's noise, spacing 2 about 0.6)."""

MIN_FINE_GAIN = 0.4
"""Fine samples only for channels whose gain G is at least this (``1/G`` amplifies the
texture the operator sees)."""

FINE_SWITCH_Z = 3.0
"""A fine sample replaces its block sample where lower by more than this many joint
standard errors."""

_GRID_8BIT = 255.0


def convolve_full(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return the full 2-D convolution of two small arrays (``scipy.signal.convolve2d``'s).

    The windows of the zero-padded ``a`` times the flipped ``b``, one product: for the
    kernels and lag windows here (≤ 9×9) cheaper than importing scipy.signal (0.5–0.8 s).
    """
    (ha, wa), (hb, wb) = a.shape, b.shape
    p = np.zeros((ha + 2 * hb - 2, wa + 2 * wb - 2))
    p[hb - 1: hb - 1 + ha, wb - 1: wb - 1 + wa] = a
    win = np.lib.stride_tricks.sliding_window_view(p, (hb, wb)).reshape(-1, hb * wb)
    return (win @ b[::-1, ::-1].ravel()).reshape(ha + hb - 1, wa + wb - 1)


@functools.lru_cache(maxsize=4)
def _autocorr(scale: int) -> np.ndarray:
    """Return the autocorrelation of :data:`FINE_KERNEL`, taps ``scale`` pixels apart."""
    k = np.zeros((2 * scale + 1, 2 * scale + 1))
    k[::scale, ::scale] = FINE_KERNEL
    A = convolve_full(k, k[::-1, ::-1])
    A.flags.writeable = False
    return A


def fine_gain(rho: np.ndarray, scale: int = 1) -> tuple[float, float]:
    """Return the noise gain G of :data:`FINE_KERNEL` (taps ``scale`` apart) and its area2.

    ``rho`` (2L+1, 2L+1), L ≥ 2, is the noise correlation by lag (uncorrelated outside);
    ``G = Σ_u A(u) ρ(u)`` and area2 is ``Σ ρ_y(u)²`` of the output's correlation
    ``ρ_y = (A ∗ ρ) / G``.
    """
    A = _autocorr(scale)  # (4s + 1)², centre 1
    h = A.shape[0] // 2
    L = rho.shape[0] // 2
    w = min(h, L)
    a_in = A[h - w: h + w + 1, h - w: h + w + 1]
    G = float(np.sum(a_in * rho[L - w: L + w + 1, L - w: L + w + 1]))
    if G <= 0:
        return 0.0, float("inf")
    ry = convolve_full(A, rho) / G
    return G, float(np.sum(ry**2))


def fine_moments(tiles: np.ndarray, scale: int = 1) -> np.ndarray:
    """Return integral images of ``(M ∗ x)²`` over 4×4 cells, (K, n, rows//4 + 1, cols//4 + 1, C).

    The second image counts the pixels where the operator fits (the outer ``scale``
    pixels of a tile count 0); with three channels a third holds the pair cross
    products (:data:`~camnoise.single.blocks.PAIRS`), K = 3.
    """
    n, H, W, C = tiles.shape
    s = scale
    Hc, Wc = H // CELL, W // CELL
    x = tiles[:, : Hc * CELL, : Wc * CELL].astype(np.float32)  # the cell sums stay float64
    h, w = x.shape[1], x.shape[2]
    y = np.zeros((n, h, w, C), dtype=np.float32)
    # the operator is separable: a second difference along the columns, then the rows
    d = x[:, :, : w - 2 * s] + x[:, :, 2 * s:]
    d -= 2.0 * x[:, :, s: w - s]
    inner = y[:, s: h - s, s: w - s]
    np.add(d[:, : h - 2 * s], d[:, 2 * s:], out=inner)
    inner -= 2.0 * d[:, s: h - s]
    inner /= 6.0
    del d, x

    def cells(v: np.ndarray) -> np.ndarray:
        # sums over 4×4 cells as strided adds (much faster than reductions over a
        # length-4 axis): columns in float32, then rows in float64
        u = v[:, :, 0::CELL] + v[:, :, 1::CELL] + v[:, :, 2::CELL] + v[:, :, 3::CELL]
        u64 = u.astype(np.float64)
        return u64[:, 0::CELL] + u64[:, 1::CELL] + u64[:, 2::CELL] + u64[:, 3::CELL]

    cnt = np.zeros((h, w))
    cnt[s: h - s, s: w - s] = 1.0
    cnt = cnt.reshape(Hc, CELL, Wc, CELL).sum(axis=(1, 3))
    out = np.zeros((3 if C == 3 else 2, n, Hc + 1, Wc + 1, C))
    out[0, :, 1:, 1:] = cells(y * y)
    out[1, :, 1:, 1:] = cnt[None, :, :, None]
    if C == 3:
        out[2, :, 1:, 1:] = cells(np.stack([y[..., a] * y[..., b] for a, b in PAIRS], axis=-1))
    np.cumsum(out, axis=2, out=out)
    np.cumsum(out, axis=3, out=out)
    return out


def fine_sums(J: np.ndarray, b: int, off: int) -> tuple[np.ndarray, ...]:
    """Return Σ (M ∗ x)², the pixel count (and the pair cross sums) per b×b block, each (n, C)."""
    _, _, Hc1, Wc1, C = J.shape
    m, o = b // CELL, off // CELL
    nr, nc = (Hc1 - 1 - o) // m, (Wc1 - 1 - o) // m
    if nr <= 0 or nc <= 0:
        return tuple(np.zeros((0, C)) for _ in range(J.shape[0]))
    ia = slice(o, o + nr * m, m)
    ib = slice(o + m, o + (nr + 1) * m, m)
    ja = slice(o, o + nc * m, m)
    jb = slice(o + m, o + (nc + 1) * m, m)
    box = J[:, :, ib, jb] - J[:, :, ia, jb] - J[:, :, ib, ja] + J[:, :, ia, ja]
    return tuple(v.reshape(-1, C) for v in box)


def quantization_variance(f: np.ndarray) -> float:
    """Return Δ²/12 if the data lie on the 8-bit grid (Δ = 1/255, on a subsample), else 0."""
    flat = f.reshape(-1, f.shape[-1])
    step = max(1, flat.shape[0] // 40_000)
    sub = flat[::step] * _GRID_8BIT
    if np.all(np.abs(sub - np.rint(sub)) < 1e-6):
        return 1.0 / (12.0 * _GRID_8BIT**2)
    return 0.0


def patch_fine_ratio(patches: np.ndarray, rss: np.ndarray) -> np.ndarray:
    """Return spacing-1 fine energy over residual energy ``rss`` (n,) of blocks (n, b, b)."""
    b = patches.shape[-1]
    d = patches[:, :, :-2] - 2.0 * patches[:, :, 1:-1] + patches[:, :, 2:]
    y = (d[:, :-2] - 2.0 * d[:, 1:-1] + d[:, 2:]) / 6.0
    return np.mean(y * y, axis=(1, 2)) / np.maximum(rss / (b * b), 1e-300)


def less_shared(res: np.ndarray, others: np.ndarray) -> np.ndarray:
    """Return residuals ``res`` (n, k) less what the other channels' ``others`` (n, k, 2) explain.

    Texture is shared by the channels, noise nearly independent: a per-block least-squares
    fit on the others' residuals removes texture (at 2 of the noise's k degrees of freedom).
    """
    xt = others.transpose(0, 2, 1)
    xtx = xt @ others
    # a ridge of 1e-9 of the trace keeps flat (noise-free) channels solvable: β = 0 there
    ridge = 1e-9 * np.trace(xtx, axis1=1, axis2=2) + 1e-300
    xtx = xtx + ridge[:, None, None] * np.eye(2)
    beta = np.linalg.solve(xtx, xt @ res[..., None])
    return res - (others @ beta)[..., 0]


def less_rounding(var: np.ndarray, quant_var: float) -> np.ndarray:
    """Return the variance less the rounding's Δ²/12, at least a quarter of it.

    Below σ ≈ Δ/2 the rounding of an undithered signal removes noise rather than adding
    Δ²/12.
    """
    if quant_var <= 0:
        return var
    return np.maximum(var - quant_var, 0.25 * var)


@dataclass(frozen=True)
class FineChannel:
    """One channel's fine samples: spacing, gain, area2, per block size Σ (M ∗ x)² and counts."""

    scale: int
    gain: float
    area2: float
    energy: list[np.ndarray]
    count: list[np.ndarray]


def fine_block_sums(
    tiles: np.ndarray, rho: np.ndarray, per_size: list[BlockFits],
    texture_subtract: float | None, *, fine: bool,
) -> list[FineChannel | None]:
    """Return per channel the fine sums at the finest spacing of gain ≥ :data:`MIN_FINE_GAIN`.

    None for a channel without (``fine`` False, or no spacing passes enough noise); with
    ``texture_subtract`` (z) the energy shared by R, G and B is taken out.
    """
    C = tiles.shape[-1]
    picks: list[tuple[int, float, float] | None] = []
    for c in range(C):
        pick = None
        for sc in FINE_SCALES if fine else ():
            G, a2 = fine_gain(rho[c], sc)
            if G >= MIN_FINE_GAIN:
                pick = (sc, G, a2)
                break
        picks.append(pick)
    sums: dict[int, tuple[list[np.ndarray], list[np.ndarray]]] = {}
    for sc in sorted({p[0] for p in picks if p is not None}):
        J = fine_moments(tiles, sc)
        a2s = [fine_gain(rho[c], sc)[1] for c in range(C)]
        a2_sc = float(np.mean([v for v in a2s if np.isfinite(v)] or [1.0]))
        energy, count = [], []
        for fits in per_size:
            b = fits.size
            parts = [fine_sums(J, b, off) for off in (0, CELL * ((b // 2) // CELL))]
            cat = [np.concatenate([p[i] for p in parts]) for i in range(len(parts[0]))]
            y2 = cat[0]
            if texture_subtract is not None and len(cat) > 2:
                y2 = subtract_texture(y2, cat[2], fits.ok, float(b) ** 2 / a2_sc,
                                      texture_subtract)
            energy.append(y2)
            count.append(cat[1])
        sums[sc] = (energy, count)
        del J
    out: list[FineChannel | None] = []
    for c, p in enumerate(picks):
        if p is None:
            out.append(None)
            continue
        energy, count = sums[p[0]]
        out.append(FineChannel(p[0], p[1], p[2], [e[:, c] for e in energy],
                               [n[:, c] for n in count]))
    return out


def fine_replace(
    var: np.ndarray, k_eff: np.ndarray, count: np.ndarray, fc: FineChannel, i_size: int,
    m: np.ndarray, quant_var: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the blocks ``m``'s samples (variance, k_eff, count), fine ones where lower.

    A fine sample replaces the block sample where lower by more than
    :data:`FINE_SWITCH_Z` joint sampling errors (texture the polynomial missed).
    """
    y2, cnt = fc.energy[i_size][m], fc.count[i_size][m]
    good = (cnt > 0) & np.isfinite(y2)
    y2 = np.maximum(np.where(good, y2, 0.0), 0.0)  # box sums of integral images: ±rounding
    n = np.maximum(cnt, 1.0)
    var_f = np.where(good, less_rounding(y2 / n, quant_var) / fc.gain, np.inf)
    ke_f = n / fc.area2
    sd = np.sqrt(1.0 / (2.0 * ke_f) + 1.0 / (2.0 * k_eff))
    use = good & (np.sqrt(var_f) < np.sqrt(var) * (1.0 - FINE_SWITCH_Z * sd))
    return np.where(use, var_f, var), np.where(use, ke_f, k_eff), np.where(use, cnt, count)
