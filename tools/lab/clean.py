"""Grain-free clean sources: multi-frame means of static scenes, area-downsampled.

The clean photographs of the older protocols (BSDS500/CBSD68, Kodak, McMaster) carry
0.85–10 DN of grain and noise of their own, as much as the lowest simulated levels add.
The sources here are the means of many frames of static scenes in the real-pair data
(``real_pairs/cc60_xu2018/mean``: 54 crops of three DSLRs; ``real_pairs/nam_cbdnet/
Nam_patch_GT``: 25 crops, camera unknown), averaged over ``factor`` × ``factor`` pixel
cells (``factor`` ≥ 2, each pixel the mean of ≥ 4) and kept in float (not rounded back
to 8 bits, which would add 0.29 DN of white pattern).

Each source states its own floor, the noise left in it, in 8-bit DN:

``frames``
    σ of (noisy − mean) of its pair divided by √:data:`N_FRAMES` and by ``factor``
    (the mean of N frames keeps 1/√N of a frame's noise; the cell mean divides a white
    residual by the cell's side; the camera's noise is correlated, so this is a lower
    bound of what the cell mean leaves).
``rounding``
    the mean image's 8-bit rounding, Δ/√12 = 0.29 DN, divided by ``factor``.
``total``
    √(frames² + rounding²).

The measured floors (the estimator's and skimage's reading of the clean source itself)
are printed by ``tools/eval_clean.py --floors``.

Splits (validation by camera, never by image): ``"cc60"`` (the three DSLRs: the fitting
half) and ``"nam"`` (the scoring half; crops 08 and 17 are left out, they are exact crops
of CC60 images).  ``layout`` ``"tile"`` mirror-tiles a source to ``size`` (the users'
768×512: as many blocks per bin as a 3×-downsampled full frame, no grain added);
``"upsample"`` resizes it bicubically (smoother than the scene); ``"mosaic"`` puts
the source and the next five of its set (cyclically) on a 2 × 3 grid, cropped to a
common cell, ≈ 768×512 (a full scene's range of intensities: the crops alone often
hold no bright or no dark content).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lab.protocols import read_rgb

__all__ = ["LAYOUTS", "NAM_OVERLAPS", "N_FRAMES", "SETS", "CleanSource", "area_mean",
           "clean_sources", "layout"]

N_FRAMES = 500
"""Frames averaged in a mean image (Nam et al., CVPR 2016: 500 shots per scene)."""

NAM_OVERLAPS = ("08", "17")
"""Nam crops that are exact crops of CC60 images (normalized cross-correlation 1.0)."""

SETS = ("nam", "cc60", "all")
LAYOUTS = ("native", "tile", "upsample", "mosaic")
_DN = 255.0


@dataclass(frozen=True)
class CleanSource:
    """One clean source: float RGB (M, N, 3) in [0, 1] and its floor (8-bit DN)."""

    name: str
    set: str
    camera: str
    image: np.ndarray = field(repr=False)
    factor: int
    floor: dict[str, float]


def area_mean(img: np.ndarray, f: int) -> np.ndarray:
    """Mean over f×f pixel cells (float64), the image cropped to whole cells."""
    h, w = (img.shape[0] // f) * f, (img.shape[1] // f) * f
    a = np.asarray(img[:h, :w], dtype=np.float64)
    return a.reshape(h // f, f, w // f, f, -1).mean(axis=(1, 3))


def layout(img: np.ndarray, how: str, size: tuple[int, int] = (512, 768)) -> np.ndarray:
    """Return ``img`` as it is, mirror-tiled, or bicubically resized to ``size`` (rows, cols)."""
    if how == "native":
        return img
    rows, cols = size
    if img.shape[0] > img.shape[1]:
        rows, cols = cols, rows
    if how == "tile":
        r = np.concatenate([img, img[::-1]], axis=0)
        full = np.concatenate([r, r[:, ::-1]], axis=1)
        reps = (-(-rows // full.shape[0]), -(-cols // full.shape[1]), 1)
        return np.ascontiguousarray(np.tile(full, reps)[:rows, :cols])
    if how == "upsample":
        import cv2

        out = cv2.resize(img.astype(np.float32), (cols, rows), interpolation=cv2.INTER_CUBIC)
        return np.clip(out.astype(np.float64), 0.0, 1.0)
    msg = f"layout must be one of {LAYOUTS}, got {how!r}"
    raise ValueError(msg)


def _pair_sigma(noisy: np.ndarray, mean: np.ndarray) -> float:
    """σ of (noisy − mean) in DN, over all channels."""
    return float(np.std(noisy.astype(np.float64) - mean.astype(np.float64)))


def clean_sources(
    data: Path, which: str = "nam", *, factor: int = 2, how: str = "native",
    size: tuple[int, int] = (512, 768),
) -> list[CleanSource]:
    """Return the clean sources of ``which`` (:data:`SETS`), sorted by name.

    ``factor`` ≥ 2 is the area-downsampling factor; ``how`` and ``size`` the layout
    (:func:`layout`).
    """
    if which not in SETS:
        msg = f"which must be one of {SETS}, got {which!r}"
        raise ValueError(msg)
    if factor < 2:
        msg = f"factor must be >= 2 (each pixel the mean of >= 4), got {factor}"
        raise ValueError(msg)
    root = data / "real_pairs"
    pairs: list[tuple[str, str, str, Path, Path]] = []
    if which in ("nam", "all"):
        for gt in sorted((root / "nam_cbdnet" / "Nam_patch_GT").glob("*_gt.png")):
            idx = gt.name.split("_")[0]
            if idx in NAM_OVERLAPS:
                continue
            noisy = root / "nam_cbdnet" / "Nam_patches" / f"{idx}_noise.png"
            pairs.append((f"nam{idx}", "nam", "nam (camera unknown)", gt, noisy))
    if which in ("cc60", "all"):
        for m in sorted((root / "cc60_xu2018" / "mean").glob("*.png")):
            parts = m.stem.split("_")
            cam = " ".join(parts[: parts.index("ISO")])
            pairs.append((m.stem, "cc60", cam, m, root / "cc60_xu2018" / "noisy" / m.name))
    if not pairs:
        msg = f"no clean sources for {which!r} under {root}"
        raise FileNotFoundError(msg)
    rounding = 1.0 / np.sqrt(12.0) / factor
    out = []
    for name, s, cam, mean_path, noisy_path in pairs:
        mean = read_rgb(mean_path)
        sig = _pair_sigma(read_rgb(noisy_path), mean) if noisy_path.exists() else float("nan")
        frames = sig / np.sqrt(N_FRAMES) / factor
        img = area_mean(mean, factor) / _DN
        out.append(CleanSource(name, s, cam, img if how == "mosaic" else layout(img, how, size),
                               factor, {"pair_sigma": sig, "frames": float(frames),
                                        "rounding": float(rounding),
                                        "total": float(np.hypot(frames, rounding))}))
    return _mosaics(out) if how == "mosaic" else out


def _mosaics(sources: list[CleanSource]) -> list[CleanSource]:
    """Each source with the next five of the list on a 2 × 3 grid of their common crop."""
    side = min(min(s.image.shape[:2]) for s in sources)
    n = len(sources)
    out = []
    for k, s in enumerate(sources):
        cells = [sources[(k + j) % n].image[:side, :side] for j in range(6)]
        img = np.concatenate([np.concatenate(cells[:3], axis=1),
                              np.concatenate(cells[3:], axis=1)], axis=0)
        # the mosaic's noise pools its cells': the quadratic mean of their floors
        floor = {key: float(np.sqrt(np.mean([sources[(k + j) % n].floor[key] ** 2
                                             for j in range(6)])))
                 for key in s.floor}
        out.append(CleanSource(f"{s.name}+5", s.set, s.camera, img, s.factor, floor))
    return out
