"""Eq. 14 of Liu et al. 2006: per-pixel Wiener-like shrinkage toward the local mean."""

from __future__ import annotations

import concurrent.futures
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from camnoise._typing import FloatArray
from camnoise.apply import common
from camnoise.nlf import NLF

__all__ = ["whitened_gain", "wiener_shrink", "wiener_shrink_planes"]


def _box(a: np.ndarray, size: int) -> np.ndarray:
    """Mean over the ``size``×``size`` square around each pixel (mirrored borders)."""
    import cv2

    return cv2.boxFilter(a, -1, (size, size), normalize=True, borderType=cv2.BORDER_REFLECT)


def wiener_shrink(f: FloatArray, nlf: NLF, window: int) -> np.ndarray:
    """Eq. 14 on an (M, N, C) image, C = 1 or 3; a new float32 (M, N, C) image."""
    planes = np.ascontiguousarray(np.moveaxis(f, -1, 0), dtype=np.float32)
    return np.moveaxis(wiener_shrink_planes(planes, nlf, window), 0, -1)


def wiener_shrink_planes(z: np.ndarray, nlf: NLF, window: int,
                         residual: list[Any] | None = None, *, lazy: bool = False,
                         inplace: bool = False) -> np.ndarray:
    """Eq. 14, s = μ + Σs (Σs + Σn)⁻¹ (z − μ), on planes (C, M, N) float32; new planes.

    μ is the ``window``² mean; the gain is computed on a grid of ``window``-pixel cells
    and interpolated bilinearly.  ``residual`` gets the noise σ left in each output plane
    (float32 (M, N); with ``lazy``, a function per plane); ``inplace`` writes over ``z``.
    """
    import cv2

    C, M, N = z.shape
    stride = window
    mu = [_box(z[c], window) for c in range(C)]
    pairs = [(i, j) for i in range(C) for j in range(i, C)]
    # Grid of cells of exactly stride × stride pixels (the last ones padded by
    # reflection), point k at the centre of cell k; the statistics of the
    # 3·stride window around it are a box of 3 cells over the cell means (one
    # integer-factor area resize per plane, no full-size box filter), and the
    # upsampling maps pixel x to grid (x − (stride − 1)/2)/stride exactly.
    small = (math.ceil(M / stride), math.ceil(N / stride))
    pad = (small[0] * stride - M, small[1] * stride - N)
    up_shape = (small[0] * stride, small[1] * stride)
    cells = np.empty((C + len(pairs), *small), np.float32)
    # In strips of 16 cell rows, so that the padded planes and the products
    # stay in cache; the padding is the same as padding the whole plane
    # (BORDER_REFLECT at the bottom and right edges).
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
            cells[C + n, g0:g1] = cv2.resize(zs[i] * zs[j], size, interpolation=cv2.INTER_AREA)

    def coarse(cell: np.ndarray) -> np.ndarray:
        return _box(cell.astype(np.float64), 3)

    mu_s = np.stack([coarse(cells[c]) for c in range(C)], -1)
    mom_s = np.empty((*small, len(pairs)))
    for n in range(len(pairs)):
        mom_s[:, :, n] = coarse(cells[C + n])
    del cells, zs

    def upsample(g: np.ndarray) -> np.ndarray:
        return cv2.resize(np.ascontiguousarray(g, np.float32), up_shape[::-1],
                          interpolation=cv2.INTER_LINEAR)[:M, :N]

    # Noise σ at the local mean (the pixel's noise-free intensity estimate).
    sn = np.empty_like(mu_s)
    for c in range(C):
        sn[:, :, c] = np.maximum(nlf(mu_s[:, :, c], c), 1e-6)
    out = z if inplace else np.empty_like(z)
    if C == 1:
        var_z = np.maximum(mom_s[:, :, 0] - mu_s[:, :, 0] ** 2, 0.0)
        a = var_z / sn[:, :, 0] ** 2
        g = np.where(a > 1.0, 1.0 - 1.0 / np.maximum(a, 1.0), 0.0)
        gain = upsample(g)
        out[0] = mu[0] + gain * (z[0] - mu[0])
        if residual is not None:
            v = sn[:, :, 0] ** 2 * (g**2 * (1.0 - 1.0 / window**2) + 1.0 / window**2)
            residual.append(_later(upsample, np.sqrt(v)) if lazy else upsample(np.sqrt(v)))
        return out
    cov = np.empty((*small, C, C))
    for n, (i, j) in enumerate(pairs):
        cov[:, :, i, j] = cov[:, :, j, i] = mom_s[:, :, n] - mu_s[:, :, i] * mu_s[:, :, j]
    # Whiten by the noise: A = D⁻¹ Σz D⁻¹ with D = diag σn.
    A = cov / (sn[:, :, :, None] * sn[:, :, None, :])
    G = (whitened_gain(A) * (sn[:, :, :, None] / sn[:, :, None, :])).astype(np.float32)
    if residual is not None:
        w2 = float(window * window)
        var = (np.einsum("...ij,...j->...i", G.astype(np.float64) ** 2, sn**2)
               * (1.0 - 1.0 / w2) + sn**2 / w2)
        residual.extend(_later(upsample, np.sqrt(var[:, :, c])) if lazy else
                        upsample(np.sqrt(var[:, :, c])) for c in range(C))
    _apply_gain_blocked(z, mu, G, stride, out)
    return out


def _later(upsample: Callable[[np.ndarray], np.ndarray], grid: np.ndarray
           ) -> Callable[[], np.ndarray]:
    return lambda: upsample(grid)


def _apply_gain_blocked(z: np.ndarray, mu: list[np.ndarray], G: np.ndarray, stride: int,
                        out: np.ndarray, block: int = 16) -> None:
    """out_i = μ_i + Σ_j up(G_ij)·(z_j − μ_j), G upsampled ×stride, in strips of grid rows.

    Each strip is upsampled from its grid rows plus one on each side (the same
    values as upsampling the whole grid), so that every operand stays in cache.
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
    if M * N >= common.THREAD_MIN_PIXELS:
        # Two strips at a time (they write disjoint rows; same output).
        with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
            list(pool.map(strip, starts))
    else:
        for k0 in starts:
            strip(k0)


def whitened_gain(A: np.ndarray) -> np.ndarray:
    """Gw = V diag(max(1 − 1/λ, 0)) Vᵀ of symmetric (..., 3, 3) A, by cyclic Jacobi rotations.

    One array per matrix entry, not a LAPACK call per matrix; 5 sweeps (4 reach round-off).
    """
    shape = A.shape[:-2]
    a = {(i, j): np.array(A[..., i, j], np.float64).ravel() for i in range(3)
         for j in range(i, 3)}
    K = a[(0, 0)].shape[0]
    v = [[np.full(K, float(i == j)) for j in range(3)] for i in range(3)]  # v[row][col]
    for _ in range(5):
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
