"""Noise-adaptive vision algorithms driven by an NLF (Liu et al. 2006, §6).

Two uses of a noise level function that remove hand-tuned noise parameters:

* :func:`denoise_bilateral` — per-pixel Wiener-like shrinkage toward a local
  smooth fit (eq. 14), then a bilateral filter per band whose range σ is
  ``1.95·σ`` at each pixel, σ the noise left there after the shrinkage (the
  noise of the image step 2 filters; ``range_noise="input"``: σn(I) of the
  input, the literal reading), computed by interpolating between
  ``cv2.bilateralFilter`` passes at a few range σ levels (or, for the input
  reading, in one pass on the variance-stabilized band);
* :func:`detect_edges` — Canny with a fixed low-pass filter and thresholds set
  from the image's average noise, ``high = 0.5·σ̄² + 2·σ̄ + 0.1``, ``low = 0.4·high``.

And their constant-parameter baselines, for comparison:

* :func:`denoise_bilateral_fixed` — the same bilateral filter with one fixed
  range σ for every pixel and every image;
* :func:`detect_edges_median` — Canny with the usual median-based automatic
  thresholds.

Units
-----
Images are float in [0, 1] or uint8/uint16 (scaled by the dtype's maximum);
intensities and σ are in those normalized units, as everywhere in camnoise.

References
----------
C. Liu, W. T. Freeman, R. Szeliski, S. B. Kang, "Noise Estimation from a Single
Image", CVPR 2006, §6 and eq. 14. :doi:`10.1109/CVPR.2006.207`
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from camnoise._typing import ArrayLike, BoolArray, FloatArray, RNGLike
from camnoise._validate import check_image, check_positive, check_sigma
from camnoise.errors import InvalidInputError
from camnoise.nlf import N_BINS, NLF, PosteriorNLF, StackNLF, bin_centers

__all__ = [
    "canny_thresholds",
    "denoise_bilateral",
    "denoise_bilateral_fixed",
    "detect_edges",
    "detect_edges_median",
]

#: Smallest σn used for the bilateral range kernel (normalized units, ≈ 0.26 DN
#: of 8 bits).  Below it a range kernel is narrower than any 8-bit step anyway,
#: and the floor keeps the variance-stabilized guide within a few thousand units.
_SIGMA_FLOOR = 1e-3
#: Points of the lookup tables σn(I) and u(I) over [0, 1].
_LUT_SIZE = 2049
#: Luma weights (ITU-R BT.601, as OpenCV's and MATLAB's rgb2gray).
_LUMA = (0.299, 0.587, 0.114)
#: ``method="ladder"``: largest ratio between neighbouring range-σ levels, and
#: the degree of the interpolating polynomial in log σr (4 levels for a σr span
#: up to 125×; see ``tools/results/issue-7.md``, Round 3).
_LADDER_RATIO = 5.0
_LADDER_ORDER = 3
#: ``method="anchored"`` (the default): percentiles of a band's range-σ map at
#: which the two ``cv2.bilateralFilter`` passes run, and the percentile that
#: sets the scale σc of the interpolation variable σr / (σr + σc) (chosen on
#: BSDS500 train crops; ``tools/results/issue-7.md``, Round 4).
_ANCHOR_QUANTILES = (20.0, 90.0)
_ANCHOR_SCALE_QUANTILE = 99.9
#: Bands of at least this many pixels are filtered two at a time (threads).
_THREAD_MIN_PIXELS = 1 << 20


# --------------------------------------------------------------------------- helpers
def _as_nlf(nlf: Any, n_channels: int, image: FloatArray, rng: RNGLike) -> NLF:
    """Return an :class:`NLF` with ``n_channels`` channels for ``image``.

    ``None`` estimates one from the image; a number is a constant σ; a
    :class:`StackNLF` or :class:`PosteriorNLF` is converted; a one-channel
    NLF is broadcast to every channel of a colour image.
    """
    if nlf is None:
        from camnoise.single.estimate import estimate_nlf

        src = image[:, :, 0] if image.shape[2] == 1 else image
        nlf = estimate_nlf(src, rng=rng)
    elif isinstance(nlf, StackNLF):
        nlf = nlf.to_nlf()
    elif isinstance(nlf, PosteriorNLF):
        nlf = NLF(nlf.intensity, np.maximum(nlf.median, 0.0), np.ones_like(nlf.median, bool),
                  channels=nlf.channels, method="posterior-median")
    elif isinstance(nlf, int | float | np.integer | np.floating) and not isinstance(nlf, bool):
        s = check_sigma(float(nlf), "nlf")
        return NLF(bin_centers(), np.full((n_channels, N_BINS), s),
                   np.ones((n_channels, N_BINS), bool),
                   channels=("Y",) if n_channels == 1 else ("R", "G", "B"), method="constant")
    if not isinstance(nlf, NLF):
        msg = (
            "nlf must be an NLF, StackNLF, PosteriorNLF, a constant σ (float) or None "
            f"(estimate from the image); got {type(nlf).__name__}"
        )
        raise InvalidInputError(msg)
    if nlf.n_channels == n_channels:
        return nlf
    if nlf.n_channels == 1:
        sig = np.repeat(nlf.sigma, n_channels, axis=0)
        val = np.repeat(nlf.valid, n_channels, axis=0)
        return NLF(nlf.intensity, sig, val, channels=("R", "G", "B")[:n_channels] if
                   n_channels == 3 else ("Y",) * n_channels, method=nlf.method,
                   params=dict(nlf.params))
    msg = (
        f"nlf has {nlf.n_channels} channel(s) {nlf.channels} but the image has {n_channels}; "
        "pass an NLF estimated from this kind of image (or a one-channel NLF)"
    )
    raise InvalidInputError(msg)


def _lut(x: np.ndarray, table: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``table`` (uniform over [0, 1]) at ``x``, float32.

    Uses ``cv2.remap`` (sub-sample position quantized to 1/32 of a table
    step, i.e. 1/65536 of full scale for the tables here) when the image fits
    its 32767-pixel limit, otherwise NumPy.
    """
    import cv2

    n = table.shape[0] - 1
    tab = np.ascontiguousarray(table, np.float32).reshape(1, -1)
    x = np.asarray(x, np.float32)
    if x.ndim == 2 and max(x.shape) < 32767:
        mx = np.clip(x, 0.0, 1.0) * np.float32(n)
        my = np.zeros_like(mx)
        return cv2.remap(tab, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    t = np.clip(x, 0.0, 1.0) * np.float32(n)
    i0 = np.minimum(t.astype(np.int32), n - 1)
    frac = t - i0
    lo = tab[0, i0]
    return lo + frac * (tab[0, i0 + 1] - lo)


def _sigma_table(nlf: NLF, c: int) -> np.ndarray:
    """σn of channel ``c`` on a uniform grid of ``_LUT_SIZE`` points over [0, 1]."""
    return nlf(np.linspace(0.0, 1.0, _LUT_SIZE), c)


def _restore_shape(out: np.ndarray, image: Any) -> FloatArray:
    return out[:, :, 0] if np.ndim(image) == 2 else out


def _box(a: np.ndarray, size: int) -> np.ndarray:
    import cv2

    return cv2.boxFilter(a, -1, (size, size), normalize=True, borderType=cv2.BORDER_REFLECT)


def _resize(a: np.ndarray, shape: tuple[int, int], *, area: bool = False) -> np.ndarray:
    """Resize (rows, columns[, K]) to ``shape``, any K (OpenCV takes <= 4 at once)."""
    import cv2

    interp = cv2.INTER_AREA if area else cv2.INTER_LINEAR
    size = (shape[1], shape[0])
    if a.ndim == 2:
        return cv2.resize(a, size, interpolation=interp)
    out = np.empty((*shape, a.shape[2]), a.dtype)
    for k in range(a.shape[2]):
        out[:, :, k] = cv2.resize(np.ascontiguousarray(a[:, :, k]), size, interpolation=interp)
    return out


# --------------------------------------------------------------------------- eq. 14
def _wiener(f: FloatArray, nlf: NLF, window: int, stride: int | None = None,
            guard: bool = True) -> np.ndarray:
    """Eq. 14 on an (M, N, C) image; returns float32 (M, N, C). See :func:`_wiener_planes`."""
    planes = np.ascontiguousarray(np.moveaxis(f, -1, 0), dtype=np.float32)
    return np.moveaxis(_wiener_planes(planes, nlf, window, stride, guard), 0, -1)


def _wiener_planes(z: np.ndarray, nlf: NLF, window: int, stride: int | None = None,
                   guard: bool = True, residual: list[np.ndarray] | None = None) -> np.ndarray:
    """Eq. 14, per pixel: s = μ + Σs (Σs + Σn)⁻¹ (z − μ), on planes (C, M, N) float32.

    μ is the mean of the ``window``×``window`` neighbourhood (the pixel's
    segment), Σz its colour covariance, Σn = diag σn²(μ) and Σs = Σz − Σn made
    positive semi-definite by clipping the generalized eigenvalues of
    (Σz, Σn) at 1.  The gain is computed on a grid with a stride of one
    window (the statistics change slowly at that scale; on BSDS500 test
    images smoothing the gain that much gave slightly better PSNR than
    strides 1, 3, 5 or 7) and interpolated bilinearly.  Returns new planes; ``z`` is not modified.

    If ``residual`` is a list, the noise σ left in each output plane is appended
    to it (float32 (M, N) per channel, on the same grid, upsampled): with
    s = μ + G (z − μ) and μ the mean of w² pixels of independent noise,
    var(s_i) = Σ_j σ_j² (G_ij² (1 − 1/w²)) + σ_i²/w².
    """
    C, M, N = z.shape
    if stride is None:
        stride = window
    # The covariance window is wider by the stride on each side, so that the
    # grid points around a pixel see every edge that the pixel's own window
    # (hence μ) sees: near an edge the gain then stays near 1 instead of
    # pulling the pixel to a μ blurred across the edge.
    cw = window + 2 * stride if guard else window
    mu = [_box(z[c], window) for c in range(C)]
    pairs = [(i, j) for i in range(C) for j in range(i, C)]
    if cw % stride == 0:
        # Grid of cells of exactly stride × stride pixels (the last ones padded
        # by reflection), point k at the centre of cell k; the statistics of
        # the cw × cw window around it are a box of cw/stride cells over the
        # cell means (one integer-factor area resize per plane, no full-size
        # box filter), and the upsampling maps pixel x to grid (x − (stride −
        # 1)/2)/stride exactly.
        import cv2

        small = (math.ceil(M / stride), math.ceil(N / stride))
        pad = (small[0] * stride - M, small[1] * stride - N)
        up_shape = (small[0] * stride, small[1] * stride)
        k = cw // stride
        cells = np.empty((C + len(pairs), *small), np.float32)
        # In strips of 16 cell rows, so that the padded planes and the
        # products stay in cache; the padding is the same as padding the
        # whole plane (BORDER_REFLECT at the bottom and right edges).
        strip = 16 if M >= stride and N >= stride else small[0]
        for g0 in range(0, small[0], strip):
            g1 = min(small[0], g0 + strip)
            r0, r1 = g0 * stride, min(M, g1 * stride)
            zs = []
            for c in range(C):
                a = z[c, r0:r1]
                if r1 == M and pad[0]:
                    a = (np.concatenate([a, z[c, M - pad[0]:M][::-1]]) if strip < small[0]
                         else cv2.copyMakeBorder(a, 0, pad[0], 0, 0, cv2.BORDER_REFLECT))
                zs.append(cv2.copyMakeBorder(a, 0, 0, 0, pad[1], cv2.BORDER_REFLECT)
                          if pad[1] else a)
            size = (small[1], g1 - g0)
            for c in range(C):
                cells[c, g0:g1] = cv2.resize(zs[c], size, interpolation=cv2.INTER_AREA)
            for n, (i, j) in enumerate(pairs):
                cells[C + n, g0:g1] = cv2.resize(zs[i] * zs[j], size,
                                                 interpolation=cv2.INTER_AREA)

        def coarse(cell: np.ndarray) -> np.ndarray:
            return _box(cell.astype(np.float64), k) if k > 1 else cell.astype(np.float64)

        mu_s = np.stack([coarse(cells[c]) for c in range(C)], -1)
        mom_s = np.empty((*small, len(pairs)))
        for n in range(len(pairs)):
            mom_s[:, :, n] = coarse(cells[C + n])
        del cells, zs

        def upsample(g: np.ndarray) -> np.ndarray:
            return _resize(np.ascontiguousarray(g, np.float32), up_shape)[:M, :N]
    else:
        small = (max(1, math.ceil(M / stride)), max(1, math.ceil(N / stride)))
        mu_cw = mu if cw == window else [_box(z[c], cw) for c in range(C)]
        mu_s = np.stack([_resize(m, small, area=True) for m in mu_cw], -1).astype(np.float64)
        del mu_cw
        mom_s = np.empty((*small, len(pairs)))
        for n, (i, j) in enumerate(pairs):
            mom_s[:, :, n] = _resize(_box(z[i] * z[j], cw), small, area=True)

        def upsample(g: np.ndarray) -> np.ndarray:
            return _resize(np.ascontiguousarray(g, np.float32), (M, N))
    # Noise σ at the local mean (the pixel's noise-free intensity estimate).
    sn = np.empty_like(mu_s)
    for c in range(C):
        sn[:, :, c] = np.maximum(nlf(mu_s[:, :, c], c), 1e-6)
    out = np.empty_like(z)
    if C == 1:
        var_z = np.maximum(mom_s[:, :, 0] - mu_s[:, :, 0] ** 2, 0.0)
        a = var_z / sn[:, :, 0] ** 2
        g = np.where(a > 1.0, 1.0 - 1.0 / np.maximum(a, 1.0), 0.0)
        gain = upsample(g)
        out[0] = mu[0] + gain * (z[0] - mu[0])
        if residual is not None:
            v = sn[:, :, 0] ** 2 * (g**2 * (1.0 - 1.0 / window**2) + 1.0 / window**2)
            residual.append(upsample(np.sqrt(v)))
        return out
    cov = np.empty((*small, C, C))
    for n, (i, j) in enumerate(pairs):
        cov[:, :, i, j] = cov[:, :, j, i] = mom_s[:, :, n] - mu_s[:, :, i] * mu_s[:, :, j]
    # Whiten by the noise: A = D⁻¹ Σz D⁻¹ with D = diag σn.
    A = cov / (sn[:, :, :, None] * sn[:, :, None, :])
    Gw = _whitened_gain(A) if C == 3 else _whitened_gain_eigh(A)
    G = (Gw * (sn[:, :, :, None] / sn[:, :, None, :])).astype(np.float32)  # D Gw D⁻¹
    if residual is not None:
        w2 = float(window * window)
        var = (np.einsum("...ij,...j->...i", G.astype(np.float64) ** 2, sn**2)
               * (1.0 - 1.0 / w2) + sn**2 / w2)
        residual.extend(upsample(np.sqrt(var[:, :, c])) for c in range(C))
    if cw % stride == 0:
        _apply_gain_blocked(z, mu, G, stride, out)
        return out
    d = [z[c] - mu[c] for c in range(C)]
    for i in range(C):
        acc = mu[i]
        for j in range(C):
            g = upsample(G[:, :, i, j])
            np.multiply(g, d[j], out=g)
            acc += g
        out[i] = acc
    return out


def _apply_gain_blocked(z: np.ndarray, mu: list[np.ndarray], G: np.ndarray, stride: int,
                        out: np.ndarray, block: int = 16) -> None:
    """out_i = μ_i + Σ_j up(G_ij)·(z_j − μ_j), in strips of ``block`` grid rows.

    ``up`` is the exact ×stride bilinear upsampling of the cell grid (pixel x at
    grid coordinate (x − (stride − 1)/2)/stride); each strip is upsampled from
    its grid rows plus one on each side, which gives the same values as
    upsampling the whole grid, while every operand stays in cache.
    """
    import cv2

    C, M, N = z.shape
    gm, gn = G.shape[:2]

    def strip(k0: int) -> None:
        k1 = min(gm, k0 + block)
        a0, a1 = max(0, k0 - 1), min(gm, k1 + 1)
        r0, r1 = k0 * stride, min(M, k1 * stride)
        if r0 >= M:
            return
        o0 = (k0 - a0) * stride
        rows = slice(r0, r1)
        d = [z[c, rows] - mu[c][rows] for c in range(C)]
        for i in range(C):
            acc = mu[i][rows]
            for j in range(C):
                sub = np.ascontiguousarray(G[a0:a1, :, i, j])
                up = cv2.resize(sub, (gn * stride, (a1 - a0) * stride),
                                interpolation=cv2.INTER_LINEAR)
                g = up[o0:o0 + (r1 - r0), :N]
                np.multiply(g, d[j], out=g)
                acc += g
            out[i, rows] = acc

    starts = range(0, gm, block)
    if M * N >= _THREAD_MIN_PIXELS:
        # Two strips at a time (they write disjoint rows; same output).
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=2) as pool:
            list(pool.map(strip, starts))
    else:
        for k0 in starts:
            strip(k0)


def _whitened_gain_eigh(A: np.ndarray) -> np.ndarray:
    """Gw = V diag(max(1 − 1/λ, 0)) Vᵀ of symmetric matrices A (..., C, C), by ``eigh``."""
    lam, V = np.linalg.eigh(A)
    w = np.where(lam > 1.0, 1.0 - 1.0 / np.maximum(lam, 1.0), 0.0)
    return np.einsum("...ik,...k,...jk->...ij", V, w, V)


def _whitened_gain(A: np.ndarray, sweeps: int = 5) -> np.ndarray:
    """:func:`_whitened_gain_eigh` for 3×3 matrices by cyclic Jacobi rotations, vectorized.

    One array per matrix entry instead of a LAPACK call per matrix (about 2.5×
    faster on the 150 000 grid points of a 12 MP image).  Four sweeps reach
    float64 round-off on random and on (near-)degenerate matrices; five are
    run.
    """
    shape = A.shape[:-2]
    a = {(i, j): np.array(A[..., i, j], np.float64).ravel() for i in range(3)
         for j in range(i, 3)}
    K = a[(0, 0)].shape[0]
    v = [[np.full(K, float(i == j)) for j in range(3)] for i in range(3)]  # v[row][col]
    for _ in range(sweeps):
        for p, q, r in ((0, 1, 2), (0, 2, 1), (1, 2, 0)):
            apq, app, aqq = a[(p, q)], a[(p, p)], a[(q, q)]
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                theta = (aqq - app) / (2.0 * apq)
                t = np.where(theta >= 0, 1.0, -1.0) / (np.abs(theta)
                                                       + np.sqrt(theta * theta + 1.0))
            t = np.where((apq == 0.0) | ~np.isfinite(t), 0.0, t)
            c = 1.0 / np.sqrt(t * t + 1.0)
            sn = t * c
            rp, rq = (min(r, p), max(r, p)), (min(r, q), max(r, q))
            arp, arq = a[rp], a[rq]
            a[(p, p)] = app - t * apq
            a[(q, q)] = aqq + t * apq
            a[(p, q)] = np.zeros(K)
            a[rp] = c * arp - sn * arq
            a[rq] = sn * arp + c * arq
            for row in v:
                vp, vq = row[p], row[q]
                row[p] = c * vp - sn * vq
                row[q] = sn * vp + c * vq
    w = [np.where(a[(k, k)] > 1.0, 1.0 - 1.0 / np.maximum(a[(k, k)], 1.0), 0.0)
         for k in range(3)]
    G = np.empty((K, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            G[:, i, j] = G[:, j, i] = sum(v[i][k] * w[k] * v[j][k] for k in range(3))
    return G.reshape(*shape, 3, 3)


# --------------------------------------------------------------------------- bilateral
def _radius(spatial_sigma: float) -> int:
    return max(1, math.ceil(2.0 * spatial_sigma))


def _bilateral_exact(band: np.ndarray, sig_table: np.ndarray, spatial_sigma: float,
                     range_scale: float, *, sr: np.ndarray | None = None) -> np.ndarray:
    """Exact per-pixel-range bilateral filter (reference; slow on large images).

    out(p) = Σ_q w_s(p − q) exp(−(I_q − I_p)² / (2 σr(p)²)) I_q / Σ_q (same weights),
    σr(p) from :func:`_range_sigma` (or the given map ``sr``), over the disc
    of radius ⌈2σ⌉, mirrored borders (as OpenCV's BORDER_REFLECT_101).
    """
    b = np.asarray(band, np.float64)
    r = _radius(spatial_sigma)
    if sr is None:
        sr = _range_sigma(b.astype(np.float32), sig_table, spatial_sigma, range_scale)
    sr = np.asarray(sr, np.float64)
    k = -0.5 / sr**2
    pad = np.pad(b, r, mode="reflect")
    num = np.zeros_like(b)
    den = np.zeros_like(b)
    M, N = b.shape
    for di in range(-r, r + 1):
        for dj in range(-r, r + 1):
            rr = di * di + dj * dj
            if rr > r * r:
                continue
            q = pad[r + di:r + di + M, r + dj:r + dj + N]
            w = math.exp(-rr / (2.0 * spatial_sigma**2)) * np.exp(k * (q - b) ** 2)
            num += w * q
            den += w
    return num / den


def _range_sigma(b: np.ndarray, sig_table: np.ndarray, spatial_sigma: float,
                 range_scale: float) -> np.ndarray:
    """σr(p) = range_scale·max(σn(Ī_p), floor), Ī the band smoothed by the spatial Gaussian.

    σn is a function of the noise-free intensity; a pixel's own noisy value
    would make σr as noisy as the image, Ī is a better estimate of it.
    """
    import cv2

    smooth = cv2.GaussianBlur(b, (0, 0), spatial_sigma, borderType=cv2.BORDER_REFLECT_101)
    return np.float32(range_scale) * np.maximum(_lut(smooth, sig_table),
                                                np.float32(_SIGMA_FLOOR))


def _bilateral_binned(band: np.ndarray, sig_table: np.ndarray, spatial_sigma: float,
                      range_scale: float, *, sr: np.ndarray | None = None,
                      ratio: float = 1.25, tile: int = 128) -> np.ndarray:
    """Per-pixel range σr(p) = range_scale·σn(I_p) by interpolating constant-σr filters.

    The exact filter at a pixel whose σr equals σ_k is ``cv2.bilateralFilter``
    with range σ σ_k.  So run it at levels σ_k spaced geometrically by at most
    ``ratio`` over the σr values present, and blend the two levels bracketing
    each pixel's σr linearly in log σr.  Exact at the levels; the output
    changes smoothly with σr in between.  Work is done in tiles (with a halo
    of the kernel radius) so that each tile runs only the levels its own
    pixels need; neighbouring tiles of a row that need the same level share
    one call.  ``sr`` (optional) is a given per-pixel range σ map.  The tile
    size changes only the speed: on the 2-core test machine (OpenCV 5.1,
    pthreads) ``cv2.bilateralFilter`` on strips 76 rows high and 3400 or
    more columns wide ran about 20× slower per pixel than on 140-row strips,
    so 64-pixel tiles made 12 MP images 3.6× slower than 128-pixel ones.
    """
    import cv2

    b, sr, lo, hi, d, const = _band_and_range(band, sig_table, spatial_sigma, range_scale, sr)
    r = (d - 1) // 2
    if const is not None:
        return const
    n = math.ceil(math.log(hi / lo) / math.log(ratio)) + 1
    step = math.log(hi / lo) / (n - 1)
    pos = (np.log(sr) - np.float32(math.log(lo))) * np.float32(1.0 / step)  # in [0, n-1]
    np.clip(pos, 0.0, n - 1, out=pos)
    bp = cv2.copyMakeBorder(b, r, r, r, r, cv2.BORDER_REFLECT_101)
    out = np.empty_like(b)
    M, N = b.shape
    starts = np.arange(0, N, tile)
    for r0 in range(0, M, tile):
        r1 = min(M, r0 + tile)
        prow = pos[r0:r1]
        kmin = np.floor(np.minimum.reduceat(prow.min(axis=0), starts)).astype(int)
        kmax = np.ceil(np.maximum.reduceat(prow.max(axis=0), starts)).astype(int)
        acc = np.zeros(prow.shape, np.float32)
        for k in range(int(kmin.min()), int(kmax.max()) + 1):
            need = np.concatenate([[False], (kmin <= k) & (kmax >= k), [False]])
            edges = np.flatnonzero(need[1:] != need[:-1])
            sigma_k = lo * math.exp(k * step)
            # One call per run of neighbouring tiles that need level k (calls
            # on small tiles cost far more per pixel than long strips).
            for a, e in zip(edges[::2], edges[1::2], strict=True):
                c0, c1 = int(starts[a]), min(N, int(starts[e - 1]) + tile)
                sub = bp[r0:r1 + 2 * r, c0:c1 + 2 * r]
                filt = cv2.bilateralFilter(sub, d, sigma_k, spatial_sigma,
                                           borderType=cv2.BORDER_REFLECT_101)
                p = prow[:, c0:c1]
                w = np.maximum(np.float32(1.0) - np.abs(p - np.float32(k)), np.float32(0.0))
                acc[:, c0:c1] += w * filt[r:-r, r:-r]
        out[r0:r1] = acc
    return out


def _band_and_range(
    band: np.ndarray, sig_table: np.ndarray, spatial_sigma: float, range_scale: float,
    sr: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, float, float, int, np.ndarray | None]:
    """Return the float32 band, its range σ map, the map's min / max and the kernel side.

    The last item is the filtered band when the range σ is constant (one exact
    pass), else None.
    """
    import cv2

    b = np.ascontiguousarray(band, np.float32)
    if sr is None:
        sr = _range_sigma(b, sig_table, spatial_sigma, range_scale)
    sr = np.ascontiguousarray(sr, np.float32)
    lo, hi = float(sr.min()), float(sr.max())
    d = 2 * _radius(spatial_sigma) + 1
    const = None
    if hi <= lo * 1.0001:
        const = cv2.bilateralFilter(b, d, lo, spatial_sigma, borderType=cv2.BORDER_REFLECT_101)
    return b, sr, lo, hi, d, const


def _bilateral_ladder(band: np.ndarray, sig_table: np.ndarray, spatial_sigma: float,
                      range_scale: float, *, sr: np.ndarray | None = None,
                      ratio: float = _LADDER_RATIO, order: int = _LADDER_ORDER,
                      block: int = 512) -> np.ndarray:
    """Per-pixel range σr(p) by polynomial interpolation between a few constant-σr filters.

    Like :func:`_bilateral_binned`, but with few levels: ``cv2.bilateralFilter``
    runs on the whole band at n = max(order + 1, ⌈log(σmax/σmin)/log(ratio)⌉ + 1)
    range σ levels spread geometrically over the σr values present, and each
    pixel's output is the Lagrange polynomial of degree ``order`` (1, 2 or 3)
    in log σr through the ``order + 1`` levels nearest its σr (one-sided at the
    ends of the ladder), evaluated at its σr.  Exact at the levels.  The
    output of the filter changes slowly and smoothly with log σr, so a cubic
    through levels up to 5× apart (the default) stays close to the exact
    filter (see ``tools/results/issue-7.md``, Round 3).  The levels are kept
    (n float32 copies of the band) and combined in blocks of ``block`` rows.
    ``sr`` (optional) is a given per-pixel range σ map.
    """
    import cv2

    if order not in (1, 2, 3):
        msg = f"order must be 1, 2 or 3, got {order!r}"
        raise InvalidInputError(msg)
    b, sr, lo, hi, d, const = _band_and_range(band, sig_table, spatial_sigma, range_scale, sr)
    if const is not None:
        return const
    n = max(order + 1, math.ceil(math.log(hi / lo) / math.log(ratio)) + 1)
    step = math.log(hi / lo) / (n - 1)
    levels = np.empty((n, *b.shape), np.float32)
    for k in range(n):
        levels[k] = cv2.bilateralFilter(b, d, lo * math.exp(k * step), spatial_sigma,
                                        borderType=cv2.BORDER_REFLECT_101)
    out = np.empty_like(b)
    for r0 in range(0, b.shape[0], block):
        rows = slice(r0, r0 + block)
        pos = (np.log(sr[rows]) - np.float32(math.log(lo))) * np.float32(1.0 / step)
        np.clip(pos, 0.0, n - 1, out=pos)
        first, basis = _lagrange_stencil(pos, n, order)
        lv = levels[:, rows]
        acc = np.zeros_like(pos)
        for node, lb in enumerate(basis):
            if n == order + 1:  # every stencil is the whole ladder
                acc += lb * lv[node]
            else:
                acc += lb * np.take_along_axis(lv, (first + node)[None], 0)[0]
        out[rows] = acc
    return out


def _bilateral_anchored(band: np.ndarray, sig_table: np.ndarray, spatial_sigma: float,
                        range_scale: float, *, sr: np.ndarray | None = None,
                        quantiles: tuple[float, float] = _ANCHOR_QUANTILES,
                        scale_quantile: float = _ANCHOR_SCALE_QUANTILE,
                        block: int = 128) -> np.ndarray:
    """Per-pixel range σr(p) from two constant-σr filters and the filter's two limits.

    As a function of its range σ, the bilateral filter at a pixel goes from
    the pixel itself (σr → 0) to the spatial Gaussian mean (σr → ∞), smoothly
    in x = σr / (σr + σc) ∈ [0, 1].  So each pixel's output is the cubic in
    x through four nodes: x = 0 (the band itself), x = 1 (the band smoothed
    by the spatial Gaussian, ``cv2.GaussianBlur`` on the (2r+1)² square), and
    two ``cv2.bilateralFilter`` passes at the ``quantiles`` (percent) of the
    σr map; σc is its ``scale_quantile`` percentile.  Exact at the two
    levels (and as σr → 0).  If σr spans at most 1.5×, the two passes run at
    its ends and are blended linearly in log σr.  2 bilateral passes per band
    against 4 for
    :func:`_bilateral_ladder`, at the same or better accuracy (see
    ``tools/results/issue-7.md``, Round 4; the nodes were chosen on crops of
    a 12 MP BSDS500-train mosaic).  The weights are evaluated in blocks of
    ``block`` rows.  ``sr`` (optional) is a given per-pixel range σ map.
    """
    import cv2

    b, sr, lo, hi, d, const = _band_and_range(band, sig_table, spatial_sigma, range_scale, sr)
    if const is not None:
        return const
    if hi <= 1.5 * lo:
        # Narrow span: the two passes at its ends, linear in log σr (no extrapolation).
        g1: np.ndarray = cv2.bilateralFilter(b, d, lo, spatial_sigma,
                                             borderType=cv2.BORDER_REFLECT_101)
        g2: np.ndarray = cv2.bilateralFilter(b, d, hi, spatial_sigma,
                                             borderType=cv2.BORDER_REFLECT_101)
        t = (np.log(sr) - np.float32(math.log(lo))) * np.float32(1.0 / math.log(hi / lo))
        np.clip(t, 0.0, 1.0, out=t)
        return g1 + t * (g2 - g1)
    step = max(1, int(math.sqrt(sr.size / 1e6)))
    sub = sr[::step, ::step]
    s1, s2, sc = (float(v) for v in np.percentile(sub, [*quantiles, scale_quantile]))
    # Two distinct levels, at least 1.5× apart (a narrow bulk: centred on it).
    if s2 < 1.5 * s1:
        g = math.sqrt(s1 * s2)
        s1, s2 = g / math.sqrt(1.5), g * math.sqrt(1.5)
    sc = max(sc, s2)
    f1: np.ndarray = cv2.bilateralFilter(b, d, s1, spatial_sigma,
                                         borderType=cv2.BORDER_REFLECT_101)
    f2: np.ndarray = cv2.bilateralFilter(b, d, s2, spatial_sigma,
                                         borderType=cv2.BORDER_REFLECT_101)
    f3: np.ndarray = cv2.GaussianBlur(b, (d, d), spatial_sigma,
                                      borderType=cv2.BORDER_REFLECT_101)
    # Newton form of the cubic through (0, b), (x1, f1), (x2, f2), (1, f3).
    x1, x2 = s1 / (s1 + sc), s2 / (s2 + sc)
    k01, k12, k23 = (np.float32(1.0 / v) for v in (x1, x2 - x1, 1.0 - x2))
    k02, k13 = np.float32(1.0 / x2), np.float32(1.0 / (1.0 - x1))
    fx1, fx2, fsc = np.float32(x1), np.float32(x2), np.float32(sc)
    # In place, block by block: the passes become the divided differences and
    # f3 the output.
    xb = np.empty((min(block, b.shape[0]), b.shape[1]), np.float32)
    tb = np.empty_like(xb)
    for r0 in range(0, b.shape[0], block):
        rows = slice(r0, r0 + block)
        z, a1, a2, a3 = b[rows], f1[rows], f2[rows], f3[rows]
        x, t = xb[:z.shape[0]], tb[:z.shape[0]]
        np.subtract(a3, a2, out=a3)
        a3 *= k23                               # f[x2, x3]
        np.subtract(a2, a1, out=a2)
        a2 *= k12                               # f[x1, x2]
        np.subtract(a1, z, out=a1)
        a1 *= k01                               # f[x0, x1]
        a3 -= a2
        a3 *= k13                               # f[x1, x2, x3]
        a2 -= a1
        a2 *= k02                               # f[x0, x1, x2]
        a3 -= a2                                # f[x0..x3] (x3 − x0 = 1)
        np.add(sr[rows], fsc, out=x)
        np.divide(sr[rows], x, out=x)           # x = σr / (σr + σc)
        np.subtract(x, fx2, out=t)
        a3 *= t
        a3 += a2
        np.subtract(x, fx1, out=t)
        a3 *= t
        a3 += a1
        a3 *= x
        a3 += z
    return f3

def _lagrange_stencil(pos: np.ndarray, n: int,
                      order: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """Stencils and weights of Lagrange interpolation of degree ``order`` on a ladder of n levels.

    A pixel at ladder position ``pos`` (float32, in [0, n − 1]) interpolates
    through the ``order + 1`` consecutive levels starting at ``first`` (the
    nearest ones, shifted inwards at the ends of the ladder).  Returns
    ``first`` (intp) and the weights of its ``order + 1`` levels, the
    Lagrange basis polynomials evaluated at ``pos − first``.
    """
    base = np.rint(pos) if order == 2 else np.floor(pos)
    if order > 1:
        base -= 1
    first = np.clip(base, 0, n - 1 - order)
    t = pos - first  # position within the stencil, in [0, order]
    if order == 1:
        basis = [1 - t, t]
    elif order == 2:
        t1, t2 = t - 1, t - 2
        basis = [t1 * t2 * np.float32(0.5), -t * t2, t * t1 * np.float32(0.5)]
    else:
        t1, t2, t3 = t - 1, t - 2, t - 3
        s = np.float32(1.0 / 6.0)
        t12 = t1 * t2
        t03 = t * t3
        basis = [-t12 * t3 * s, t03 * t2 * np.float32(0.5), -t03 * t1 * np.float32(0.5),
                 t * t12 * s]
    return first.astype(np.intp), basis


def _lagrange_weight(pos: np.ndarray, k: int, n: int, order: int) -> np.ndarray:
    """Weight of level ``k`` in each pixel's interpolation at ``pos``; 0 outside its stencil.

    See :func:`_lagrange_stencil`.
    """
    first, basis = _lagrange_stencil(pos, n, order)
    j = k - first
    w = np.zeros_like(pos)
    for node, lb in enumerate(basis):
        np.copyto(w, lb, where=j == node)
    return w


def _vst_table(sigma: np.ndarray) -> np.ndarray:
    """Variance-stabilizing transform u(I) = ∫₀ᴵ dt / σn(t) on the uniform grid."""
    inv = 1.0 / np.maximum(sigma, _SIGMA_FLOOR)
    dx = 1.0 / (sigma.shape[0] - 1)
    return np.concatenate([[0.0], np.cumsum(0.5 * (inv[1:] + inv[:-1]) * dx)])


def _bilateral_vst(band: np.ndarray, sig_table: np.ndarray, spatial_sigma: float,
                   range_scale: float) -> np.ndarray:
    """One-pass approximation: a constant-range bilateral filter on the stabilized band.

    With u(I) = ∫ dI/σn the noise of u is 1 everywhere, and
    u_q − u_p ≈ (I_q − I_p)/σn for neighbours of similar intensity, so
    ``cv2.bilateralFilter`` on u with range σ ``range_scale`` followed by
    the inverse transform approximates the per-pixel kernel in one pass.
    """
    import cv2

    b = np.ascontiguousarray(band, np.float32)
    tab = _vst_table(sig_table)
    u = _lut(b, tab / tab[-1])  # u / u(1), in [0, 1]
    d = 2 * _radius(spatial_sigma) + 1
    o = cv2.bilateralFilter(u, d, float(range_scale / tab[-1]), spatial_sigma,
                            borderType=cv2.BORDER_REFLECT_101)
    # Inverse transform: I(u) tabulated on a uniform grid of u / u(1).
    grid = np.linspace(0.0, 1.0, tab.shape[0])
    inv = np.interp(grid, tab / tab[-1], grid)
    return _lut(o, inv)


_BILATERAL_METHODS: dict[str, Any] = {"anchored": _bilateral_anchored, "binned": _bilateral_binned,
                                      "ladder": _bilateral_ladder, "vst": _bilateral_vst,
                                      "exact": _bilateral_exact}


def denoise_bilateral(
    image: ArrayLike,
    nlf: NLF | StackNLF | PosteriorNLF | float | None = None,
    *,
    spatial_sigma: float = 3.0,
    range_scale: float = 1.95,
    window: int = 9,
    wiener: bool = True,
    method: str | None = None,
    range_noise: str = "residual",
    rng: RNGLike = None,
) -> FloatArray:
    """Denoise with a noise-adaptive bilateral filter (Liu et al. 2006, §6).

    Two steps. (1) Per-pixel Wiener-like shrinkage, eq. 14:
    ``s = (Σn⁻¹ + Σs⁻¹)⁻¹ (Σn⁻¹ z + Σs⁻¹ μ)``, written as
    ``s = μ + Σs (Σs + Σn)⁻¹ (z − μ)`` so that a singular Σs is allowed.
    (2) A bilateral filter per band with spatial σ ``spatial_sigma`` and range
    σ ``range_scale·σ`` at each pixel, σ the noise the pixel still carries
    after step (1) (``range_noise``).

    Parameters
    ----------
    image : array_like of shape (M, N) or (M, N, 3)
        Float in [0, 1], or uint8/uint16.
    nlf : NLF, StackNLF, PosteriorNLF, float or None
        Noise level function of the image (normalized units). A float is a
        constant σ; ``None`` estimates the NLF from the image first with
        :func:`camnoise.single.estimate.estimate_nlf`. A one-channel NLF is used for
        every channel of a colour image.
    spatial_sigma : float
        Spatial σ of the bilateral filter, in pixels (paper: 3). The kernel is
        truncated to a disc of radius ⌈2σ⌉.
    range_scale : float
        Range σ as a multiple of the local noise σn(I) (paper: 1.95).
    window : int
        Side of the square neighbourhood whose mean μ and colour covariance Σz
        define the pixel's segment in step (1); odd, >= 3.
    wiener : bool
        Run step (1). False runs only the adaptive bilateral filter.
    method : {"anchored", "ladder", "vst", "binned", "exact"} or None
        How the per-pixel range kernel is computed. None (default) means
        ``"anchored"`` with ``range_noise="residual"`` and ``"vst"`` with
        ``range_noise="input"``. ``"anchored"`` (2 passes per band) runs
        ``cv2.bilateralFilter`` on the whole band at 2 range σ levels (the
        20th and 90th percentiles of the band's σr map) and interpolates each
        pixel's output with the cubic in σr/(σr + σc) through them and the
        filter's two limits, the band itself (σr → 0) and its spatial
        Gaussian blur (σr → ∞), at its own σr. ``"ladder"`` (4 passes per
        band; the default of Round 3) runs it at 4 range σ levels up to 5×
        apart (more if σr spans more than 125×) and interpolates with the
        cubic through them in log σr.
        ``"vst"`` (one pass per band) filters the variance-stabilized band
        u(I) = ∫ dI/σn(I) with the constant range σ ``range_scale`` and
        transforms back, which equals the per-pixel kernel where σn is
        locally constant; it handles only a range σ that is a function of
        intensity. ``"binned"`` (near-exact, about 10 passes per band) runs
        ``cv2.bilateralFilter`` at levels 1.25× apart and blends, per pixel,
        the two levels that bracket its σr linearly in log σr. ``"exact"``
        evaluates the per-pixel kernel directly (reference, slow). Accuracy
        and 12 MP times are in Notes.
    range_noise : {"residual", "input"}
        Which noise σn the range σ of step (2) is a multiple of.
        ``"residual"`` (default): the noise left at the pixel after step
        (1), σ_i² = Σ_j σ_j² G_ij² (1 − 1/w²) + σ_i²/w² for the eq.-14 gain G
        and window w, i.e. the noise of the image the bilateral filter
        actually receives (1.95·σ of *that* image). ``"input"`` (the
        paper's formula read literally): the NLF of the input at the pixel's
        intensity. With ``wiener=False`` the two are the same. See Notes.
    rng : int, Generator or None
        Seed for the NLF estimate when ``nlf`` is None.

    Returns
    -------
    ndarray of shape (M, N) or (M, N, 3), float64
        The denoised image in [0, 1] (the input's shape); the input is not
        modified.

    Raises
    ------
    InvalidInputError
        Bad image (shape, NaN/Inf, range), NLF with the wrong number of
        channels, or bad parameters.

    Notes
    -----
    The pixel's segment in step (1) is its ``window``×``window`` neighbourhood
    (a sliding window, so there are no seams): μ is its mean, Σz its 3×3 colour
    covariance, Σn = diag σn²(μ) from the NLF at the local mean intensity and
    Σs = Σz − Σn is kept positive semi-definite by clipping the generalized
    eigenvalues λ of (Σz, Σn) at 1, i.e. the gain in noise-whitened
    coordinates is ``max(1 − 1/λ, 0)``. Where the neighbourhood holds an edge
    or texture, Σs ≫ Σn and the pixel is kept; where it is flat, it moves to μ.

    In step (2) the range σ of pixel p is ``range_scale·max(σn(Ī_p), 1e-3)``
    with Ī_p the band smoothed by the spatial Gaussian (σn is a function of
    the noise-free intensity, and the pixel's own value is noisy).
    Against ``method="exact"`` (same σr map) on BSDS500 *train* images at
    the four noise levels of ``tools/eval_apply.py``, true NLF
    (``tools/tune_apply.py --part ladder``; σr spans 2–10× per band):
    ``"anchored"`` has the same PSNR within 0.02 dB and deviates by
    0.03–0.13 DN of 8 bits on average and 16 DN at worst, ``"ladder"``
    within 0.01 dB, 0.02–0.05 DN on average and 7 DN at worst. On crops of
    a 12 MP BSDS500-train mosaic (σr spans 20× at the lowest level and
    70–80× at the third) ``"anchored"`` is the closer of the two: 0.08 /
    0.24 DN on average (``"ladder"`` 0.15 / 0.73), PSNR within 0.003 dB of
    exact. ``"binned"`` deviates by at most 1.6 DN and 0.01 DN on average.
    ``"vst"`` (``range_noise="input"``) deviates by up to 1.2 DN on average
    and 51 DN at worst (where σn changes fast with intensity, e.g. near
    clipping). Times at 12 MP are in ``tools/results/issue-7.md``
    (``tools/bench_apply.py``).

    ``range_noise="residual"``: the bilateral filter's range σ is meant to be
    a multiple of the noise of the image it filters, and in the two-step
    scheme that image is the eq.-14 output, whose noise is much lower than
    σn where the shrinkage pulled pixels to μ (gain ≈ 0) and close to σn only
    where it kept them (edges, texture). With σr = 1.95·σn of the input,
    step (2) blurs the texture that step (1) kept, and on BSDS500 *train*
    images with the true NLF eq. 14 alone scores 0.0–1.0 dB higher than
    eq. 14 + bilateral; with the residual σ, eq. 14 + bilateral scores
    0.0–0.9 dB higher than eq. 14 alone and 0.8–1.3 dB higher than the
    ``"input"`` reading (``tools/results/issue-7.md``, Round 2). It is also
    the calibrated reading: passing the true NLF scaled by 0.5–2, the best
    PSNR is at scale 1 for ``"residual"`` but at 0.75 for ``"input"`` (which
    over-smooths at the true noise level). So ``"residual"`` is the
    default; ``"input"`` keeps the literal formula.

    References
    ----------
    C. Liu, W. T. Freeman, R. Szeliski, S. B. Kang, "Noise Estimation from a
    Single Image", CVPR 2006, §6, eq. 14. :doi:`10.1109/CVPR.2006.207`

    Examples
    --------
    >>> import numpy as np
    >>> from camnoise.apply.filters import denoise_bilateral
    >>> rng = np.random.default_rng(0)
    >>> clean = np.full((64, 64), 0.5)
    >>> noisy = np.clip(clean + rng.normal(0, 0.05, clean.shape), 0, 1)
    >>> out = denoise_bilateral(noisy, 0.05)
    >>> bool(np.std(out - clean) < 0.3 * np.std(noisy - clean))
    True
    """
    f = check_image(image, name="image", min_size=3)
    spatial_sigma = check_positive(spatial_sigma, "spatial_sigma")
    range_scale = check_positive(range_scale, "range_scale")
    if isinstance(window, bool) or not isinstance(window, int | np.integer) or window < 3 \
            or window % 2 == 0:
        msg = f"window must be an odd integer >= 3, got {window!r}"
        raise InvalidInputError(msg)
    if range_noise not in ("input", "residual"):
        msg = f"range_noise must be 'input' or 'residual', got {range_noise!r}"
        raise InvalidInputError(msg)
    if method is None:
        method = "anchored" if range_noise == "residual" else "vst"
    impl = _BILATERAL_METHODS.get(method)
    if impl is None:
        msg = f"unknown method {method!r}; choose one of {sorted(_BILATERAL_METHODS)}"
        raise InvalidInputError(msg)
    residual = range_noise == "residual" and wiener
    if residual and method == "vst":
        msg = ("range_noise='residual' needs method='anchored', 'ladder', 'binned' or "
               "'exact' (its range "
               "σ varies in space; method='vst' only handles a range σ that is a function of "
               "intensity)")
        raise InvalidInputError(msg)
    C = f.shape[2]
    model = _as_nlf(nlf, C, f, rng)
    planes = np.ascontiguousarray(np.moveaxis(f, -1, 0), dtype=np.float32)
    rs: list[np.ndarray] | None = [] if residual else None
    s = _wiener_planes(planes, model, int(window), residual=rs) if wiener else planes
    np.clip(s, 0.0, 1.0, out=s)
    res = np.empty(s.shape, np.float32 if method != "exact" else np.float64)

    def band(c: int, s: np.ndarray = s, rs: list[np.ndarray] | None = rs) -> None:
        if rs is not None:
            sr = np.float32(range_scale) * np.maximum(rs[c], np.float32(_SIGMA_FLOOR))
            res[c] = impl(s[c], _sigma_table(model, c), spatial_sigma, range_scale, sr=sr)
        else:
            res[c] = impl(s[c], _sigma_table(model, c), spatial_sigma, range_scale)

    if C > 1 and s[0].size >= _THREAD_MIN_PIXELS:
        # Two bands at a time: one band's NumPy combination overlaps the other's
        # OpenCV passes (the bands are independent; same output).
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=2) as pool:
            list(pool.map(band, range(C)))
    else:
        for c in range(C):
            band(c)
    del band, s, rs
    np.clip(res, 0.0, 1.0, out=res)
    out = np.moveaxis(res, 0, -1).astype(np.float64, order="C")
    return _restore_shape(out, image)


def denoise_bilateral_fixed(
    image: ArrayLike,
    *,
    range_sigma: float = 0.05,
    spatial_sigma: float = 3.0,
) -> FloatArray:
    """Bilateral filter with one fixed setting: the constant-parameter baseline.

    Parameters
    ----------
    image : array_like of shape (M, N) or (M, N, 3)
        Float in [0, 1], or uint8/uint16.
    range_sigma : float
        Range σ in normalized intensity units, the same for every pixel (and
        every image).
    spatial_sigma : float
        Spatial σ in pixels; disc of radius ⌈2σ⌉, as :func:`denoise_bilateral`.

    Returns
    -------
    ndarray of shape (M, N) or (M, N, 3), float64
        Filtered per band, in [0, 1]; the input is not modified.

    Raises
    ------
    InvalidInputError
        Bad image or parameters.
    """
    import cv2

    f = check_image(image, name="image", min_size=3)
    range_sigma = check_positive(range_sigma, "range_sigma")
    spatial_sigma = check_positive(spatial_sigma, "spatial_sigma")
    d = 2 * _radius(spatial_sigma) + 1
    out = np.empty(f.shape, np.float64)
    for c in range(f.shape[2]):
        out[:, :, c] = cv2.bilateralFilter(
            np.ascontiguousarray(f[:, :, c], np.float32), d, range_sigma, spatial_sigma,
            borderType=cv2.BORDER_REFLECT_101,
        )
    np.clip(out, 0.0, 1.0, out=out)
    return _restore_shape(out, image)


# --------------------------------------------------------------------------- Canny
def _gray(f: FloatArray) -> np.ndarray:
    if f.shape[2] == 1:
        return f[:, :, 0].astype(np.float32)
    w = np.asarray(_LUMA, np.float32)
    return (f.astype(np.float32) @ w).astype(np.float32)


def _average_noise(f: FloatArray, nlf: NLF) -> float:
    """σ̄: noise σ of the luma at each pixel, averaged over the pixels.

    For a colour image σ_Y(p)² = Σ_c w_c² σn_c(I_c(p))², i.e. channels with
    independent noise (bilinear demosaicing gives that: each channel of a
    pixel is interpolated from different photosites); for one channel σ̄ is
    the mean of σn(I(p)).  Computed on at most about 10⁶ pixels.
    """
    step = max(1, int(math.sqrt(f.shape[0] * f.shape[1] / 1e6)))
    sub = f[::step, ::step]
    if f.shape[2] == 1:
        return float(np.mean(_lut(sub[:, :, 0].astype(np.float32), _sigma_table(nlf, 0))))
    var = np.zeros(sub.shape[:2], np.float32)
    for c, w in enumerate(_LUMA):
        var += (w * _lut(sub[:, :, c].astype(np.float32), _sigma_table(nlf, c))) ** 2
    return float(np.mean(np.sqrt(var)))


def canny_thresholds(sigma_bar: float) -> tuple[float, float]:
    """Paper's Canny thresholds for average noise σ̄: (0.4·high, high).

    ``high = 0.5·σ̄² + 2·σ̄ + 0.1``, with σ̄ in normalized units ([0, 1]) and the
    thresholds as fractions of the image's maximum gradient magnitude (the
    MATLAB ``edge(I, 'canny', [low high])`` convention). Capped below 1.

    Parameters
    ----------
    sigma_bar : float
        Average noise σ of the image, normalized units.

    Returns
    -------
    tuple of float
        (low, high) relative thresholds.

    Examples
    --------
    >>> canny_thresholds(0.0)
    (0.04, 0.1)
    """
    s = check_sigma(sigma_bar, "sigma_bar")
    high = min(0.5 * s * s + 2.0 * s + 0.1, 0.99)
    return round(0.4 * high, 12), round(high, 12)


def _canny_relative(gray: np.ndarray, low: float, high: float,
                    blur_sigma: float) -> BoolArray:
    """Canny on the Gaussian-smoothed image with thresholds relative to max |∇|."""
    import cv2

    sm = cv2.GaussianBlur(gray, (0, 0), blur_sigma, borderType=cv2.BORDER_REFLECT)
    # Sobel (aperture 3) on a ramp of slope g per pixel gives 8·g; divide by 8
    # so dx, dy are derivatives of the smoothed image in intensity units per pixel.
    dx = cv2.Sobel(sm, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REFLECT) / 8.0
    dy = cv2.Sobel(sm, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REFLECT) / 8.0
    peak = float(max(np.abs(dx).max(), np.abs(dy).max()))
    if peak <= 0.0:
        return np.zeros(gray.shape, bool)
    # cv2.Canny takes int16 derivatives: scale so the largest component is 2^14.
    k = 16384.0 / peak
    dx16 = np.rint(dx * k).astype(np.int16)
    dy16 = np.rint(dy * k).astype(np.int16)
    mag_max = float(np.sqrt(dx16.astype(np.float64) ** 2 + dy16.astype(np.float64) ** 2).max())
    edges = cv2.Canny(dx16, dy16, low * mag_max, high * mag_max, L2gradient=True)
    return edges > 0


def detect_edges(
    image: ArrayLike,
    nlf: NLF | StackNLF | PosteriorNLF | float | None = None,
    *,
    blur_sigma: float = math.sqrt(2.0),
    rng: RNGLike = None,
) -> BoolArray:
    """Canny edges with noise-adaptive thresholds (Liu et al. 2006, §6).

    Parameters
    ----------
    image : array_like of shape (M, N) or (M, N, 3)
        Float in [0, 1], or uint8/uint16. Colour images are converted to luma
        (BT.601 weights).
    nlf : NLF, StackNLF, PosteriorNLF, float or None
        Noise level function of the image (normalized units); a float is a
        constant σ; ``None`` estimates it from the image first.
    blur_sigma : float
        σ in pixels of the fixed Gaussian low-pass filter applied before the
        gradient (default √2, MATLAB's Canny default).
    rng : int, Generator or None
        Seed for the NLF estimate when ``nlf`` is None.

    Returns
    -------
    ndarray of shape (M, N), bool
        True on edge pixels.

    Raises
    ------
    InvalidInputError
        Bad image, NLF or parameters.

    Notes
    -----
    σ̄ is the average noise of the image the detector differentiates, the
    luma: σ_Y(p) = sqrt(Σ_c w_c² σn_c(I_c(p))²) from the NLF at each pixel's
    intensities (channels assumed to carry independent noise, as after
    bilinear demosaicing; measured correlation < 0.02 in ``camnoise.model.simulate``),
    averaged over the pixels, in normalized units. The thresholds
    ``high = 0.5·σ̄² + 2·σ̄ + 0.1`` and ``low = 0.4·high`` (see
    :func:`canny_thresholds`) follow MATLAB's ``edge(I, 'canny', [low high])``
    units, which the paper used: I in [0, 1] (so σ̄ ≈ 0.01–0.1), gradient
    magnitude of the smoothed image divided by its maximum over the image, so
    a threshold is a fraction of the strongest edge. (0.4 is also MATLAB's
    default low/high ratio.) With σ̄ in 8-bit units the formula would exceed
    that scale, so this is the only consistent reading.

    Mapping to OpenCV: the smoothed luma is differentiated with Sobel
    (aperture 3, gain 8 per unit slope, removed), the derivatives are scaled
    to int16 and passed to ``cv2.Canny(dx, dy, low·G, high·G,
    L2gradient=True)`` with G the maximum L2 magnitude in that int16 scale.
    For reference, ``cv2.Canny`` on a uint8 image computes Sobel on 0–255
    values, i.e. 8·255 = 2040 times the per-pixel gradient in normalized units.

    How the thresholds compare with the noise: one component of the smoothed
    gradient of white noise of std σ̄ has std ≈ 0.083·σ̄ through this blur
    (σ_b = √2) and Sobel (analytically σ̄/(√(8π)·σ_b²) before Sobel). A
    unit step peaks at 0.25. So at σ̄ = 0.1 the high threshold (0.3 of the
    maximum gradient, about 0.08) is about 10 noise-gradient stds and the low
    one about 4: edges from noise alone are rare at every level. The F-measure
    still falls with noise because weak true edges fall below the raised
    thresholds (see ``tools/results/issue-7.md``, Round 2, for threshold
    variants tied to the noise-gradient scale: they do not change that).

    References
    ----------
    C. Liu, W. T. Freeman, R. Szeliski, S. B. Kang, "Noise Estimation from a
    Single Image", CVPR 2006, §6. :doi:`10.1109/CVPR.2006.207`

    Examples
    --------
    >>> import numpy as np
    >>> from camnoise.apply.filters import detect_edges
    >>> img = np.zeros((32, 32)); img[:, 16:] = 1.0
    >>> e = detect_edges(img, 0.0)
    >>> sorted(set(np.nonzero(e)[1].tolist()))
    [15]
    """
    f = check_image(image, name="image", min_size=3)
    blur_sigma = check_positive(blur_sigma, "blur_sigma")
    model = _as_nlf(nlf, f.shape[2], f, rng)
    low, high = canny_thresholds(_average_noise(f, model))
    return _canny_relative(_gray(f), low, high, blur_sigma)


def detect_edges_median(
    image: ArrayLike,
    *,
    spread: float = 0.33,
    blur_sigma: float = math.sqrt(2.0),
) -> BoolArray:
    """Canny with the usual median-based automatic thresholds (the baseline).

    The luma is quantized to 8 bits and smoothed with the same fixed Gaussian
    as :func:`detect_edges`; with v its median, the thresholds are
    ``low = max(0, (1 − spread)·v)`` and ``high = min(255, (1 + spread)·v)``
    on OpenCV's uint8 Sobel scale (the common "auto Canny" recipe).

    Parameters
    ----------
    image : array_like of shape (M, N) or (M, N, 3)
        Float in [0, 1], or uint8/uint16.
    spread : float
        Relative spread of the thresholds around the median, in (0, 1).
    blur_sigma : float
        σ of the fixed Gaussian low-pass filter, pixels.

    Returns
    -------
    ndarray of shape (M, N), bool
        True on edge pixels.

    Raises
    ------
    InvalidInputError
        Bad image or parameters.
    """
    import cv2

    f = check_image(image, name="image", min_size=3)
    spread = check_positive(spread, "spread")
    if spread >= 1:
        msg = f"spread must be in (0, 1), got {spread!r}"
        raise InvalidInputError(msg)
    blur_sigma = check_positive(blur_sigma, "blur_sigma")
    g8 = np.rint(_gray(f) * 255.0).astype(np.uint8)
    sm = cv2.GaussianBlur(g8, (0, 0), blur_sigma, borderType=cv2.BORDER_REFLECT)
    v = float(np.median(sm))
    low = max(0.0, (1.0 - spread) * v)
    high = min(255.0, (1.0 + spread) * v)
    return cv2.Canny(sm, low, high, apertureSize=3, L2gradient=True) > 0
