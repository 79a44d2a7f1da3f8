"""Candidate signals of spatially adaptive denoising, measured on one image (research).

Adaptive denoisers (phones, compacts) smooth flat regions hardest, so the noise of the
quiet blocks the lower envelope reads is below the picture's average at the same
intensity.  Each function returns a per-image number meant to grow with that contrast;
``tools/results/real-cameras.md`` records what each gave on the real sets, the burst and
the processing simulator.

* :func:`dispersion_excess`: the spread of the envelope's (texture-test-passing) block σ̂
  about the curve, over the spread their sampling alone gives (1 for noise that does not
  vary across the image).
* :func:`texture_noise_ratio`: per intensity bin, the noise left after regressing each
  channel's block residual on the other two channels' (texture is shared by R, G, B),
  in the most textured 30 % of blocks (by the blurred image's gradient) over the flattest
  30 %: 1 for noise that does not depend on the scene, up to the textured/flat noise
  ratio where a denoiser spared the texture.
* :func:`fine_gain_contrast`: per intensity bin, the fine operator's gain (energy of the
  3×3 operator over the block's residual variance) of the median-σ̂ blocks over that of
  the lowest-σ̂ blocks, in log.  Texture in the higher blocks lowers it (texture is
  smooth); a denoiser that low-passed the flat (lowest) blocks raises it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from camnoise.nlf import bin_centers
from camnoise.single.blocks import PAIRS, block_fits, cell_moments
from camnoise.single.segment import clip_levels

__all__ = ["dispersion_excess", "fine_gain_contrast", "texture_noise_ratio"]

_LAPLACE = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32) / 6.0


def _box_sums(a: np.ndarray, origin: np.ndarray, b: int) -> np.ndarray:
    cs = np.pad(np.cumsum(np.cumsum(a.astype(np.float64), 0), 1), ((1, 0), (1, 0)))
    r, c = origin[:, 1], origin[:, 2]
    return cs[r + b, c + b] - cs[r, c + b] - cs[r + b, c] + cs[r, c]


def fine_gain_contrast(image: np.ndarray, *, block: int = 16, min_blocks: int = 30) -> float:
    """Log fine-operator gain of the median-σ̂ blocks over the lowest fifth's, per bin."""
    import cv2

    f = np.asarray(image, dtype=np.float64)
    if f.ndim == 2:
        f = f[..., None]
    if f.max() > 1.0:
        f = f / 255.0
    lo, hi = clip_levels(f)
    fits = block_fits(cell_moments(f[None], lo, hi, 2, cross=False), block)
    vals, wts = [], []
    for c in range(f.shape[2]):
        ok = fits.ok[:, c]
        lap = cv2.filter2D(f[..., c].astype(np.float32), -1, _LAPLACE,
                           borderType=cv2.BORDER_REFLECT)
        e = _box_sums(lap * lap, fits.origin, block)[ok] / block**2
        v = fits.rss[ok, c] / (block**2 - 6)
        gain = e / np.maximum(v, 1e-12)
        bins = np.minimum((fits.mean[ok, c] * 16).astype(int), 15)
        for k in np.unique(bins):
            sel = np.flatnonzero(bins == k)
            if sel.size < min_blocks:
                continue
            o = sel[np.argsort(v[sel])]
            n = o.size
            low = np.median(gain[o[: max(3, n // 5)]])
            mid = np.median(gain[o[int(0.4 * n): int(0.6 * n) + 1]])
            if low > 0 and mid > 0:
                vals.append(np.log(mid / low))
                wts.append(sel.size)
    return float(np.average(vals, weights=wts)) if vals else float("nan")


def dispersion_excess(nlf: Any, *, min_blocks: int = 12) -> float:
    """Robust sd of log(σ̂ / curve) of the envelope's samples over 1/√(2 k_eff), per bin."""
    s = nlf.samples
    vals, wts = [], []
    for c in range(len(s.channels)):
        m = s.channel == c
        tau = np.interp(s.intensity[m], bin_centers(), nlf.sigma[min(c, nlf.sigma.shape[0] - 1)])
        ok = (s.sigma[m] > 0) & (tau > 0)
        ls = np.log(np.where(ok, s.sigma[m], 1.0) / np.where(ok, tau, 1.0))
        b = np.minimum((s.intensity[m] * 32).astype(int), 31)
        ke = s.k_eff[m]
        for k in np.unique(b[ok]):
            sel = ok & (b == k)
            if sel.sum() < min_blocks:
                continue
            q25, q75 = np.percentile(ls[sel], [25, 75])
            vals.append((q75 - q25) / 1.349 * np.sqrt(2.0 * np.median(ke[sel])))
            wts.append(sel.sum())
    return float(np.average(vals, weights=wts)) if vals else float("nan")


def texture_noise_ratio(image: np.ndarray, *, block: int = 16, fraction: float = 0.3,
                        min_blocks: int = 20) -> float:
    """Textured-over-flat ratio of the cross-channel-conditional block noise (RGB only)."""
    import cv2

    f = np.asarray(image, dtype=np.float64)
    if f.dtype != np.float64 or f.max() > 1.0:
        f = f / 255.0
    lo, hi = clip_levels(f)
    fits = block_fits(cell_moments(f[None], lo, hi, 2, cross=True), block)
    ok = fits.ok.all(axis=1)
    lum = f.mean(axis=2).astype(np.float32)
    bl = cv2.GaussianBlur(lum, (0, 0), 2.0)
    g = np.sqrt(cv2.Sobel(bl, cv2.CV_32F, 1, 0) ** 2 + cv2.Sobel(bl, cv2.CV_32F, 0, 1) ** 2)
    cs = np.pad(np.cumsum(np.cumsum(g.astype(np.float64), 0), 1), ((1, 0), (1, 0)))
    r, c0 = fits.origin[:, 1], fits.origin[:, 2]
    tex = (cs[r + block, c0 + block] - cs[r, c0 + block] - cs[r + block, c0] + cs[r, c0])[ok]
    rss, cr, mean = fits.rss[ok], fits.cross[ok], fits.mean[ok]
    n = rss.shape[0]
    S = np.zeros((n, 3, 3))
    for c in range(3):
        S[:, c, c] = rss[:, c]
    for k, (i, j) in enumerate(PAIRS):
        S[:, i, j] = S[:, j, i] = cr[:, k]
    num = den = 0.0
    for c in range(3):
        o = [d for d in range(3) if d != c]
        Soo, Sco = S[:, o][:, :, o], S[:, c, o]
        good = np.linalg.det(Soo) > 1e-30
        cond = np.full(n, np.nan)
        cond[good] = S[good, c, c] - np.einsum("ni,nij,nj->n", Sco[good],
                                               np.linalg.inv(Soo[good]), Sco[good])
        bins = np.minimum((mean[:, c] * 16).astype(int), 15)
        for k in np.unique(bins):
            sel = np.flatnonzero((bins == k) & np.isfinite(cond) & (cond > 0))
            if sel.size < min_blocks:
                continue
            order = sel[np.argsort(tex[sel])]
            m = max(3, int(fraction * order.size))
            num += sel.size * np.sqrt(np.median(cond[order[-m:]]) / np.median(cond[order[:m]]))
            den += sel.size
    return float(num / den) if den else float("nan")
