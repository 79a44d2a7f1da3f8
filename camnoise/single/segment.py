"""Piecewise-smooth segmentation and noise samples (Liu et al. 2006, §4.1).

The image is cut into square blocks at several sizes and offsets; every block
and channel gets a closed-form affine (plane) least-squares fit, and the
residual standard deviation σ̂ of that fit, the block's mean intensity I and its
pixel count k form one noise sample.  Texture and edges only add variance, so
the smoothest blocks at each intensity bound the noise level from above (the
lower envelope used by :mod:`camnoise.single.estimate`).

Why regular blocks and not superpixels: the fit over a regular grid is a
handful of vectorised reductions (milliseconds at 481×321, well under a second
at 12 MP), while SLIC/SLICO from ``cv2.ximgproc`` costs about 20× more for
samples whose lower envelope is the same within noise (see
``tools/results/single-image-map.md``).  Overlapping grids at several block sizes give
enough candidates that some blocks avoid the edges.

Why large blocks: real and demosaiced noise is spatially correlated; a residual
of a fit over a region much larger than the correlation length sees the whole
variance (high-pass estimators see a fraction of it).  The default sizes
(16, 24, 32 px) are ≥ 5× the correlation length of demosaiced noise.

Units: intensities and σ̂ are in normalized units of the input's full scale,
[0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from camnoise._typing import RNGLike
from camnoise._validate import as_rng, check_image
from camnoise.errors import InvalidInputError
from camnoise.nlf import NoiseSamples

__all__ = [
    "DEFAULT_BLOCK_SIZES",
    "MIN_SIZE",
    "Correlation",
    "check_fit_order",
    "clip_levels",
    "extract_samples",
    "prepare_image",
]

DEFAULT_BLOCK_SIZES: tuple[int, ...] = (16, 24, 32)
"""Block sides in pixels.  Chosen on BSDS500 *train* images (tools/results/single-image-map.md):
smaller blocks (8, 12) underestimate demosaiced noise and give noisier σ̂; adding 48
changed nothing but cost time."""

MIN_SIZE = 32
"""Smallest image side (rows and columns) the estimator accepts."""

_TILE = 192  # tile side for sub-sampling large images (multiple of 16, 24, 32, 48)
_CORR_LAG = 3  # autocorrelation window half-width in pixels
_CORR_BLOCKS = 32  # smooth blocks pooled per channel for the correlation


@dataclass(frozen=True)
class Correlation:
    """Spatial correlation of the noise, measured on the smoothest blocks' residuals.

    Attributes
    ----------
    area : ndarray of shape (C,)
        ``Σ ρ(lag)`` over the (2L−1)² inner lag window (L = 3): the correlation
        area.  A constant offset measured on the outer ring (residual texture)
        is removed first.  A
        residual of an affine fit loses ``3·area`` degrees of freedom.
    area2 : ndarray of shape (C,)
        ``Σ ρ(lag)²``: the factor by which correlation inflates the variance of
        a sample variance; ``k_eff = k / area2``.
    rho : ndarray of shape (C, 2L+1, 2L+1)
        The correlation coefficients per lag (rows, columns).
    n_blocks : int
        Blocks the estimate pooled.
    """

    area: np.ndarray
    area2: np.ndarray
    rho: np.ndarray
    n_blocks: int


def extract_samples(
    image: np.ndarray,
    *,
    block_sizes: tuple[int, ...] = DEFAULT_BLOCK_SIZES,
    max_pixels: int | None = None,
    correct_correlation: bool = True,
    fit_order: int = 2,
    rng: RNGLike = None,
) -> NoiseSamples:
    """Noise samples from affine fits over blocks (Liu et al. 2006, §4.1).

    Parameters
    ----------
    image : ndarray of shape (M, N), (M, N, 1) or (M, N, 3)
        Float in [0, 1], or uint8/uint16 scaled by the dtype's maximum.
    block_sizes : tuple of int
        Block sides in pixels (multiples of 4, each ≥ 8); every size is used at offsets 0 and
        half a block.
    max_pixels : int or None
        Examine at most about this many pixels: larger images are covered by a
        random (``rng``) subset of 192×192 tiles.  None examines everything.
    correct_correlation : bool
        Measure the noise's spatial correlation and use it for the degrees of
        freedom of σ̂ and for ``k_eff``; when False, ``dof = k − p`` and
        ``k_eff = k``.
    fit_order : {1, 2}
        Polynomial fitted per block: 1 is the paper's affine fit (p = 3
        parameters), 2 adds r², c², r·c (p = 6) and removes more smooth
        shading; with correlated noise the residual loses ``p · area``
        degrees of freedom.  2 lowered the texture bias on BSDS500 train
        images (Table-1 protocol RMS 0.0056 → 0.0052).
    rng : int, Generator or None
        Seeds the tile choice when ``max_pixels`` applies.

    Returns
    -------
    NoiseSamples
        One sample per (block, channel) without clipped pixels: mean
        intensity, residual σ̂, pixel count k and effective count ``k_eff``.

    Raises
    ------
    InvalidInputError
        Bad shape, dtype, NaN/Inf, out of range, constant, or smaller than
        32×32 pixels.

    Notes
    -----
    Intensity and σ̂ are in normalized units of full scale, [0, 1].  Pixels at
    the ends of the range (0, 1, or a saturation level shared by ≥ 0.1 % of the
    pixels) carry no noise; blocks containing one are dropped for that channel.

    Examples
    --------
    >>> import numpy as np
    >>> img = 0.5 + 0.01 * np.random.default_rng(0).standard_normal((64, 64))
    >>> s = extract_samples(img)
    >>> bool(abs(np.median(s.sigma) - 0.01) < 0.001)
    True
    """
    g = as_rng(rng)
    f, _ = prepare_image(image, max_pixels, g)
    _check_block_sizes(block_sizes, f.shape[-3:])
    check_fit_order(fit_order)
    samples, _ = _extract(
        f, block_sizes=block_sizes, max_pixels=max_pixels,
        correct_correlation=correct_correlation, rng=g, fit_order=int(fit_order),
    )
    return samples


# --------------------------------------------------------------------------- internals
def prepare_image(
    image: object, max_pixels: int | None, rng: np.random.Generator
) -> tuple[np.ndarray, tuple[int, int]]:
    """Validate ``image`` and return float data: the whole image or a tile subset.

    Returns an array of shape (M, N, C), or (n, 192, 192, C) when the image has
    more than ``max_pixels`` pixels (random tiles from ``rng``), and the image's
    (rows, columns).  Only the examined tiles are converted to float64; the
    whole image is still checked for shape, dtype, NaN/Inf and range.

    Raises
    ------
    InvalidInputError
        As :func:`camnoise._validate.check_image` (shape, dtype, NaN/Inf, out of
        range, constant, smaller than 32×32).
    """
    a = np.asarray(image) if image is not None else None
    if (
        a is None or max_pixels is None or a.ndim not in (2, 3)
        or a.shape[0] * a.shape[1] <= max_pixels
        or a.shape[0] < _TILE or a.shape[1] < _TILE
    ):
        f = check_image(image, min_size=MIN_SIZE, reject_constant=True)
        return f, (f.shape[0], f.shape[1])
    a = check_tileable(a)
    raw = _tiles(a, max_pixels, rng)
    if raw.shape[1:3] == a.shape[:2]:  # the tiles would cover (almost) everything
        f = check_image(a, min_size=MIN_SIZE, reject_constant=True)
        return f, (f.shape[0], f.shape[1])
    n, T, _, C = raw.shape
    f = check_image(raw.reshape(n * T, T, C), reject_constant=True).reshape(n, T, T, C)
    return f, (a.shape[0], a.shape[1])


def check_tileable(a: np.ndarray) -> np.ndarray:
    """Validate a large image without converting all of it; return it as (M, N, C).

    Checks what :func:`camnoise._validate.check_image` checks except the
    constant test (done on the examined tiles): shape and dtype (on a corner),
    and for float images NaN/Inf and the [0, 1] range (one pass, no copy).

    Raises
    ------
    InvalidInputError
        Wrong shape or dtype, NaN/Inf, or float values outside [0, 1].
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
    return rows // _TILE, cols // _TILE


def take_tiles(img: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Return the tiles ``index`` (row-major in :func:`tile_grid`), shape (n, 192, 192, C).

    ``img`` has shape (M, N, C) and any dtype (a memory map is read only where
    the tiles are); the tiles are copied, not converted.
    """
    H, W, _ = img.shape
    nr, nc = tile_grid(H, W)
    rows, cols = np.divmod(np.asarray(index, dtype=np.int64), nc)
    grid = img[: nr * _TILE, : nc * _TILE].reshape(nr, _TILE, nc, _TILE, -1)
    return np.ascontiguousarray(grid[rows, :, cols])


def check_fit_order(fit_order: object) -> None:
    """Raise unless ``fit_order`` is 1 or 2."""
    if fit_order not in (1, 2) or isinstance(fit_order, bool):
        msg = f"fit_order must be 1 (affine) or 2 (quadratic), got {fit_order!r}"
        raise InvalidInputError(msg)


def _check_block_sizes(block_sizes: tuple[int, ...], shape: tuple[int, ...]) -> None:
    try:
        sizes = [int(b) for b in block_sizes]
    except (TypeError, ValueError):
        msg = f"block_sizes must be a tuple of ints, got {block_sizes!r}"
        raise InvalidInputError(msg) from None
    if not sizes or any(b < 8 or b % 4 for b in sizes):
        msg = (
            f"block_sizes must be non-empty, every size a multiple of 4 and >= 8 px; "
            f"got {block_sizes!r}"
        )
        raise InvalidInputError(msg)
    if min(sizes) > min(shape[0], shape[1]):
        msg = (
            f"image is {shape[0]}x{shape[1]} pixels, smaller than the smallest block "
            f"({min(sizes)} px); use smaller block_sizes"
        )
        raise InvalidInputError(msg)


def clip_levels(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel clip levels: values ≤ lo or ≥ hi count as clipped.

    The ends of the range always count; a channel whose minimum (maximum) is
    shared by ≥ 0.1 % of its pixels is taken to saturate there.
    """
    C = img.shape[-1]
    lo = np.zeros(C)
    hi = np.ones(C)
    step = max(1, int(np.sqrt(img.shape[0] * img.shape[1] / 250_000)))
    sub = img[::step, ::step]
    n = sub.shape[0] * sub.shape[1]
    for c in range(C):
        ch = sub[..., c]
        mn, mx = float(ch.min()), float(ch.max())
        if np.count_nonzero(ch == mx) >= 0.001 * n and mx > 0.5:
            hi[c] = min(hi[c], mx)
        if np.count_nonzero(ch == mn) >= 0.001 * n and mn < 0.5:
            lo[c] = max(lo[c], mn)
    return lo, hi


def _tiles(img: np.ndarray, max_pixels: int | None, rng: np.random.Generator) -> np.ndarray:
    """Return an array of shape (n, rows, cols, C): the whole image or a tile subset."""
    H, W, _ = img.shape
    if max_pixels is None or H * W <= max_pixels:
        return img[None]
    nr, nc = H // _TILE, W // _TILE
    n_all = nr * nc
    n_take = int(max(1, min(n_all, round(max_pixels / _TILE**2))))
    if n_all == 0 or n_take >= n_all:
        return img[None]
    pick = np.sort(rng.choice(n_all, size=n_take, replace=False))
    return take_tiles(img, pick)


_CELL = 4  # moments are accumulated over 4x4 cells, then summed into blocks
_PART_FLAT = 0.125
"""A block with at least this fraction (but not all) of its 4×4 cells constant is
left out: a noise-free region covers part of it."""


_PAIRS = ((0, 1), (0, 2), (1, 2))  # channel pairs of the cross moments (RG, RB, GB)


def _cell_moments(
    tiles: np.ndarray, lo: np.ndarray, hi: np.ndarray, order: int = 1, *, cross: bool = False
) -> dict[str, np.ndarray]:
    """Moments over 4×4 cells in one pass, as zero-padded integral images.

    ``tiles`` has shape (n, rows, cols, C).  Returns integral images (shape
    (n, rows // 4 + 1, cols // 4 + 1, C)) of the cell sums S, Σ t_r x, Σ t_c x
    (coordinates centred on the cell), Σ x², i·S and j·S (cell row/column
    index times S) and the clipped-cell indicator; with ``order=2`` also of
    Σ t_r² x, Σ t_c² x, Σ t_r t_c x and the index-weighted sums needed to move
    them to block coordinates.  With ``cross`` (three channels) also of the
    cross products Σ x_c x_c' of the channel pairs :data:`_PAIRS` ("X2", last
    axis the pair).  All are views of one stacked array (key ``"_stack"``; key
    ``"_names"`` maps each name to its index there), so that :func:`_block_stats`
    takes every box sum in one operation.

    The 16 pixels of each cell are first laid out as 16 planes (one copy of
    the image); the position-weighted sums are then one matrix product of a
    (6, 16) weight table with the planes, and min / max / Σ x² reductions over
    the plane axis.
    """
    n, H, W, C = tiles.shape
    Hc, Wc = H // _CELL, W // _CELL
    x = tiles[:, : Hc * _CELL, : Wc * _CELL].reshape(n, Hc, _CELL, Wc, _CELL, C)
    P = np.ascontiguousarray(x.transpose(2, 4, 0, 1, 3, 5), dtype=np.float64)
    P = P.reshape(_CELL * _CELL, -1)  # (16, n·Hc·Wc·C)
    w = np.arange(_CELL, dtype=np.float64) - (_CELL - 1) / 2.0
    wr = np.repeat(w, _CELL)  # row offset of plane 4 i + j
    wc = np.tile(w, _CELL)
    rows = [np.ones(_CELL * _CELL), wr, wc]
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
        P3 = P.reshape(_CELL * _CELL, -1, 3)
        maps["X2"] = np.stack(
            [np.einsum("km,km->m", P3[:, :, a], P3[:, :, b]) for a, b in _PAIRS], axis=-1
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


def _block_stats(
    moments: dict[str, np.ndarray], b: int, off: int, *, with_cross: bool = False
) -> tuple[Any, ...]:  # the cross term is None without "X2" moments
    """Affine fits over b×b blocks at offset ``off`` (both multiples of 4 px).

    Returns mean (n, C), RSS (n, C), ok (n, C) (no clipped pixel) and the block
    origins (n, 3) = (tile, row, col) in pixels; with ``with_cross`` also the
    residual cross products (n, 3) of the channel pairs :data:`_PAIRS` (None
    without the "X2" moments).
    """
    J = moments["S"]
    n, Hc1, Wc1, C = J.shape
    m, o = b // _CELL, off // _CELL
    nr, nc = (Hc1 - 1 - o) // m, (Wc1 - 1 - o) // m
    if nr <= 0 or nc <= 0:
        e = np.zeros((0, C))
        empty = (e, e, e.astype(bool), np.zeros((0, 3), dtype=np.int64))
        return (*empty, np.zeros((0, 3)) if "X2" in moments else None) if with_cross else empty
    ia = slice(o, o + nr * m, m)
    ib = slice(o + m, o + (nr + 1) * m, m)
    ja = slice(o, o + nc * m, m)
    jb = slice(o + m, o + (nc + 1) * m, m)

    st = moments["_stack"]  # every box sum at once (see _cell_moments)
    boxes = st[:, :, ib, jb] - st[:, :, ia, jb] - st[:, :, ib, ja] + st[:, :, ia, ja]
    index = moments["_names"]

    def box(name: str) -> np.ndarray:
        return boxes[index[name]]

    S = box("S")
    i0 = (o + m * np.arange(nr, dtype=np.float64))[None, :, None, None]
    j0 = (o + m * np.arange(nc, dtype=np.float64))[None, None, :, None]
    # pixel coordinate relative to the block centre = t_cell + 4 (i - i0) + 1.5 - (b - 1) / 2
    shift = (_CELL - 1) / 2.0 - (b - 1) / 2.0
    Sr = box("Sr") + _CELL * (box("iS") - i0 * S) + shift * S
    Sc = box("Sc") + _CELL * (box("jS") - j0 * S) + shift * S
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
        a_r = shift - _CELL * i0
        a_c = shift - _CELL * j0
        iS, jS = box("iS"), box("jS")
        bSr, bSc = box("Sr"), box("Sc")
        DrS = _CELL * iS + a_r * S
        DcS = _CELL * jS + a_c * S
        RR = (box("Srr") + 2 * (_CELL * box("iSr") + a_r * bSr)
              + _CELL**2 * box("iiS") + 2 * _CELL * a_r * iS + a_r**2 * S)
        CC = (box("Scc") + 2 * (_CELL * box("jSc") + a_c * bSc)
              + _CELL**2 * box("jjS") + 2 * _CELL * a_c * jS + a_c**2 * S)
        RC = (box("Src") + (_CELL * box("jSr") + a_c * bSr) + (_CELL * box("iSc") + a_r * bSc)
              + _CELL**2 * box("ijS") + _CELL * a_c * iS + _CELL * a_r * jS + a_r * a_c * S)
        del DrS, DcS
        t = np.arange(b, dtype=np.float64) - (b - 1) / 2.0
        mu = float(np.mean(t * t))
        q = t * t - mu
        qq = b * float(q @ q)
        pp = float(t @ t) ** 2
        Sq_r = RR - mu * S
        Sq_c = CC - mu * S
        rss = rss - (Sq_r * Sq_r + Sq_c * Sq_c) / qq - RC * RC / pp
    xrss = None
    if "X2" in moments and C == 3:
        # Residual cross products: Σ x_c x_c' minus the fitted (orthogonal) parts.
        X2 = box("X2")
        xrss = np.empty_like(X2)
        for p_i, (a, b_) in enumerate(_PAIRS):
            v = X2[..., p_i] - S[..., a] * S[..., b_] / k
            v = v - (Sr[..., a] * Sr[..., b_] + Sc[..., a] * Sc[..., b_]) / stt
            if "Srr" in moments:
                v = v - (Sq_r[..., a] * Sq_r[..., b_] + Sq_c[..., a] * Sq_c[..., b_]) / qq
                v = v - RC[..., a] * RC[..., b_] / pp
            xrss[..., p_i] = v
        xrss = xrss.reshape(-1, 3)
    ti, ri, ci = np.meshgrid(np.arange(n), np.arange(nr), np.arange(nc), indexing="ij")
    origin = np.stack(
        [ti.ravel(), _CELL * (o + m * ri.ravel()), _CELL * (o + m * ci.ravel())], axis=1
    )
    out = (
        (S / k).reshape(-1, C), np.maximum(rss, 0.0).reshape(-1, C), ok.reshape(-1, C), origin
    )
    return (*out, xrss) if with_cross else out


def _correlation(
    tiles: np.ndarray, origins: np.ndarray, b: int, mean: np.ndarray, rss: np.ndarray,
    ok: np.ndarray,
) -> Correlation:
    """Residual autocorrelation pooled over the smoothest blocks of side ``b``.

    Per channel and intensity bin (32 bins) the block with the lowest σ̂ is
    taken; residuals of its affine fit, normalized to unit variance, are
    correlated over a (2L+1)² lag window.
    """
    from scipy.fft import irfft2, next_fast_len, rfft2

    C = tiles.shape[-1]
    L = _CORR_LAG
    t = np.arange(b, dtype=np.float64) - (b - 1) / 2.0
    rr, cc = np.meshgrid(t, t, indexing="ij")
    design = np.stack([np.ones_like(rr).ravel(), rr.ravel(), cc.ravel()], axis=1)
    pinv = np.linalg.pinv(design)
    rho = np.zeros((C, 2 * L + 1, 2 * L + 1))
    area = np.ones(C)
    area2 = np.ones(C)
    n_used = 0
    sig = np.sqrt(rss / (b * b - 3))
    for c in range(C):
        good = ok[:, c] & (sig[:, c] > 0)
        if not good.any():
            continue
        idx = np.flatnonzero(good)
        bins = np.minimum((mean[idx, c] * 32).astype(int), 31)
        order = np.lexsort((sig[idx, c], bins))
        sb = bins[order]
        start = np.r_[0, np.flatnonzero(sb[1:] != sb[:-1]) + 1]
        rank = np.arange(sb.size) - np.repeat(start, np.diff(np.r_[start, sb.size]))
        per_bin = max(1, -(-_CORR_BLOCKS // start.size))
        chosen = idx[order[rank < per_bin]]
        o = origins[chosen]
        rr_i = o[:, 1, None] + np.arange(b)[None, :]
        cc_i = o[:, 2, None] + np.arange(b)[None, :]
        patches = tiles[o[:, 0, None, None], rr_i[:, :, None], cc_i[:, None, :], c]
        flat = patches.reshape(len(chosen), -1)
        res = flat - (flat @ pinv.T) @ design.T
        v = res.var(axis=1)
        keep = v > 0
        if not keep.any():
            continue
        res = (res[keep] / np.sqrt(v[keep])[:, None]).reshape(-1, b, b)
        den = float(res.shape[0])
        # Σ over blocks and positions of res(p) res(p + lag), all lags at once: the
        # power spectrum of the zero-padded residuals (padding ≥ L: no wrap-around),
        # then divided by the positions each lag has, (b − |dr|)(b − |dc|).
        n_fft = next_fast_len(b + L, real=True)
        spec = rfft2(res, s=(n_fft, n_fft))
        acf = irfft2(np.sum(spec.real**2 + spec.imag**2, axis=0), s=(n_fft, n_fft))
        lags = np.arange(-L, L + 1)
        win = acf[np.ix_(lags % n_fft, lags % n_fft)]
        count = (b - np.abs(lags))[:, None] * (b - np.abs(lags))[None, :]
        num = win / count
        n_used += int(den)
        r_res = num / den
        # An affine fit's residuals are correlated less than the noise: each lag
        # loses about 3·A/k (A the correlation area, k = b²).  Undo that bias.
        k = float(b * b)
        n_lag = r_res.size
        a_res = float(r_res.sum())
        a_true = a_res / max(1.0 - (3.0 * n_lag - 3.0 * a_res) / k, 0.5)
        beta = 3.0 * a_true / k
        r = r_res * (1.0 - beta) + beta
        # Residual texture in the "smooth" blocks adds a roughly constant
        # correlation at every lag; measure it on the outer ring (lag L, where
        # demosaicing leaves none) and remove it from the inner window.
        ring = np.ones_like(r, dtype=bool)
        ring[1:-1, 1:-1] = False
        base = max(0.0, float(r[ring].mean()))
        r = (r - base) / (1.0 - base)
        r[L, L] = 1.0
        rho[c] = r
        inner = r[1:-1, 1:-1]
        area[c] = max(1.0, float(inner.sum()))
        area2[c] = max(1.0, float((inner**2).sum()))
    return Correlation(area=area, area2=area2, rho=rho, n_blocks=n_used)



TEXTURE_CAP = 0.65
"""At most this fraction of a block's RSS is taken out as texture."""
TEXTURE_BASE_PCT = 10.0
"""Percentile of the blocks' pair correlations that estimates the noise's own
cross-channel correlation (with :data:`TEXTURE_BASE_Z`)."""
TEXTURE_BASE_Z = 0.64
"""The noise baseline is the percentile above plus this many 1/√k_eff."""


def _pair_scale(rss: np.ndarray) -> np.ndarray:
    """``√(R_a R_b)`` per block for the channel pairs :data:`_PAIRS`, shape (n, 3)."""
    a, b = [p for p, _ in _PAIRS], [q for _, q in _PAIRS]
    return np.sqrt(np.maximum(rss[:, a] * rss[:, b], 1e-300))


def _subtract_texture(
    rss: np.ndarray, xr: np.ndarray, ok: np.ndarray, k_eff: float, z: float
) -> np.ndarray:
    """Remove the texture shared by R, G and B from each block's RSS.

    One-factor model per block: residual cross products
    ``X_ij = ρ0_ij √(R_i R_j) + a_i a_j T`` (noise with the camera's own
    cross-channel correlation ρ0, plus texture ``a_c t`` common to the
    channels up to a gain), so the texture part of channel R is
    ``X'_RG X'_RB / X'_GB`` with ``X' = X − ρ0 √(R_i R_j)`` (likewise G, B):
    three equations, three unknowns, the classic identified one-factor case.
    ρ0 per pair is the :data:`TEXTURE_BASE_PCT` percentile of the blocks'
    correlations plus :data:`TEXTURE_BASE_Z`/√k_eff, floored at 0 (0 for
    independent channel noise, the colour matrix's correlation on a real
    camera).  Only blocks whose three pair correlations all exceed
    ``ρ0 + z/√k_eff`` are corrected (a pure-noise block's correlation is
    within ~1/√k_eff of ρ0), and at most :data:`TEXTURE_CAP` of the RSS is
    removed.  Chosen on BSDS500 train (tools/results/single-image-map.md, round 3).

    Parameters
    ----------
    rss : ndarray (n, 3)
        Residual sums of squares per block and channel.
    xr : ndarray (n, 3)
        Residual cross products of the channel pairs :data:`_PAIRS`.
    ok : ndarray (n, 3) of bool
        Blocks usable per channel (the baseline uses blocks usable in all).
    k_eff : float
        Effective independent pixels per block.
    z : float
        Significance threshold in units of 1/√k_eff.

    Returns
    -------
    ndarray (n, 3)
        RSS with the texture part removed (≥ (1 − TEXTURE_CAP) · rss).
    """
    scale = _pair_scale(rss)
    pr = xr / scale
    usable = ok.all(axis=1)
    base = np.zeros(len(_PAIRS))
    if int(usable.sum()) >= 20:
        base = np.percentile(pr[usable], TEXTURE_BASE_PCT, axis=0)
        base = np.maximum(base + TEXTURE_BASE_Z / np.sqrt(k_eff), 0.0)
    significant = np.all(pr > base + z / np.sqrt(k_eff), axis=1)
    x = xr - base * scale
    tex = np.zeros_like(rss)
    sel = significant & np.all(x > 0, axis=1)  # then every ratio below is finite and > 0
    xs = x[sel]
    tex[sel, 0] = xs[:, 0] * xs[:, 1] / xs[:, 2]
    tex[sel, 1] = xs[:, 0] * xs[:, 2] / xs[:, 1]
    tex[sel, 2] = xs[:, 1] * xs[:, 2] / xs[:, 0]
    return rss - np.minimum(tex, TEXTURE_CAP * rss)


def _extract(
    f: np.ndarray,
    *,
    block_sizes: tuple[int, ...],
    max_pixels: int | None,
    correct_correlation: bool,
    rng: np.random.Generator,
    fit_order: int = 2,
    image_shape: tuple[int, int] | None = None,
    cross: bool = False,
    cross_moments: bool = True,
    texture_subtract: float | None = None,
) -> tuple[Any, ...]:
    """Return samples and correlation for a validated float image (M, N, C).

    ``f`` may also be tiles of shape (n, rows, cols, C) from :func:`prepare_image`.
    With ``cross`` a third item: per sample, the mean residual correlation of
    its block's channel with the two other channels (None unless C = 3) — a
    texture score where the channels' noise is independent; also None when
    ``cross_moments`` is False (the third item is then a placeholder).
    With ``texture_subtract`` (z, RGB with cross moments only) the shared
    texture is taken out of each block's RSS (:func:`_subtract_texture`).
    """
    C = f.shape[-1]
    if f.ndim == 4:
        tiles = f
        lo, hi = clip_levels(f.reshape(-1, f.shape[2], C))
    else:
        lo, hi = clip_levels(f)
        tiles = _tiles(f, max_pixels, rng)
    use_cross = bool(cross) and bool(cross_moments) and C == 3
    moments = _cell_moments(tiles, lo, hi, fit_order, cross=use_cross)
    per_size = []
    rho_l: list[np.ndarray] = []
    xr_l: list[np.ndarray] = []
    for b in sorted({int(v) for v in block_sizes}):
        parts = [_block_stats(moments, b, off, with_cross=use_cross)
                 for off in (0, _CELL * ((b // 2) // _CELL))]
        mean = np.concatenate([p[0] for p in parts])
        rss = np.concatenate([p[1] for p in parts])
        ok = np.concatenate([p[2] for p in parts])
        if use_cross:
            xr = np.concatenate([p[4] for p in parts])
            pr = np.clip(xr / _pair_scale(rss), -1.0, 1.0)
            per_c = np.stack([(pr[:, 0] + pr[:, 1]) / 2, (pr[:, 0] + pr[:, 2]) / 2,
                              (pr[:, 1] + pr[:, 2]) / 2], axis=1)
            rho_l.extend(per_c[ok[:, c], c] for c in range(C))
            xr_l.append(xr)
        origin = np.concatenate([p[3] for p in parts])
        per_size.append((b, mean, rss, ok, origin))
    if correct_correlation:
        b, mean, rss, ok, origin = per_size[-1]
        corr = _correlation(tiles, origin, b, mean, rss, ok)
    else:
        corr = Correlation(area=np.ones(C), area2=np.ones(C), rho=np.zeros((C, 1, 1)), n_blocks=0)
    I_l, s_l, k_l, ch_l, ke_l = [], [], [], [], []
    n_par = 3.0 if fit_order == 1 else 6.0
    for i_s, (b, mean, rss, ok, _) in enumerate(per_size):
        k = float(b * b)
        if texture_subtract is not None and use_cross:
            rss = _subtract_texture(
                rss, xr_l[i_s], ok, k / float(np.mean(corr.area2)), texture_subtract
            )
        for c in range(C):
            m = ok[:, c]
            dof = max(k - n_par * corr.area[c], float(n_par))
            I_l.append(mean[m, c])
            s_l.append(np.sqrt(rss[m, c] / dof))
            k_l.append(np.full(int(m.sum()), k))
            ch_l.append(np.full(int(m.sum()), c, dtype=np.int64))
            ke_l.append(np.full(int(m.sum()), k / corr.area2[c]))
    names = ("R", "G", "B") if C == 3 else ("Y",)
    samples = NoiseSamples(
        np.concatenate(I_l), np.concatenate(s_l), np.concatenate(k_l),
        np.concatenate(ch_l), np.concatenate(ke_l), channels=names,
        image_shape=image_shape if image_shape is not None else f.shape[:2],
    )
    if cross:
        return samples, corr, (np.concatenate(rho_l) if use_cross else None)
    return samples, corr
