"""Synthetic raw photos of ordinary scenes with a known Poisson–Gaussian noise profile.

The clean scenes are the multi-frame means of the real pairs (``real_pairs/cc60_xu2018/mean``,
``real_pairs/nam_cbdnet/Nam_patch_GT``): 8-bit sRGB, linearized with the inverse sRGB curve.
Their own grain and the 8-bit staircase would be texture comparable to low-ISO noise, so a
scene is first smoothed edge-preservingly (and area-downsampled by ``downsample``), then
mosaiced RGGB (each CFA plane a quarter of the scene's pixels), exposed so that its
``exposure_percentile`` sits at ``exposure`` of full scale, and given Poisson–Gaussian
noise σ² = a·x + b (optionally a fixed pattern of relative σ ``prnu``), rounded to
``bits`` with a black offset and clipped at 0 and the white level.
The truth's b includes the rounding (Δ²/12), which the data carry.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from camnoise.io import Frame

__all__ = ["CELLS_SQRT_A", "CELLS_SQRT_B", "RawScene", "clean_scene", "make_raw", "scene_paths"]

#: darktable's range of √a and √b in normalized units (ISO 100 ... ISO ≥ 6400).
CELLS_SQRT_A = (0.0026, 0.0052, 0.010, 0.020)
CELLS_SQRT_B = (0.00008, 0.0003, 0.0012)
_BLACK = {10: 64, 12: 256, 14: 1024, 16: 4096}


def scene_paths(data: Path) -> list[Path]:
    """The clean scenes: CC60 means and Nam ground truths, sorted."""
    rp = Path(data) / "real_pairs"
    return sorted((rp / "cc60_xu2018" / "mean").glob("*.png")) + sorted(
        (rp / "nam_cbdnet" / "Nam_patch_GT").glob("*.png"))


def scene_group(path: Path) -> str:
    """Camera of a scene (for splits by camera): Canon, D600, D800 or Nam."""
    n = path.name
    return next((g for g in ("Canon", "D600", "D800") if g in n), "Nam")


def clean_scene(path: Path, downsample: int = 1, smooth: bool = True, upsample: int = 1
                ) -> np.ndarray:
    """Return the linear scene (M, N, 3) in [0, 1], smoothed and area-down- or upsampled.

    ``upsample``: bicubic, as a sensor of more pixels sees the scene (the 500×500 crops
    alone make raws of 250×250 per plane, whose pixel-scale content is the means' grain).

    ``smooth``: two edge-preserving (bilateral) passes over √ of the linear values (range
    σ 0.02, space σ 3 px), which take out the 8-bit staircase and the mean's own grain.
    """
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)[:, :, ::-1].astype(np.float64) / 255.0
    lin = np.where(img <= 0.04045, img / 12.92, ((img + 0.055) / 1.055) ** 2.4)
    if smooth:
        s = np.sqrt(lin).astype(np.float32)
        for _ in range(2):
            s = cv2.bilateralFilter(s, 9, 0.02, 3)
        lin = s.astype(np.float64) ** 2
    if downsample > 1:
        h, w = (lin.shape[0] // downsample) * downsample, (lin.shape[1] // downsample) * downsample
        lin = lin[:h, :w].reshape(h // downsample, downsample, w // downsample, downsample, 3)
        lin = lin.mean(axis=(1, 3))
    if upsample > 1:
        lin = np.clip(cv2.resize(lin.astype(np.float32), None, fx=upsample, fy=upsample,
                                 interpolation=cv2.INTER_CUBIC), 0, 1).astype(np.float64)
    return lin


@dataclass(frozen=True)
class RawScene:
    """A synthetic raw frame and its truth (a, b in normalized units; b with rounding)."""

    frame: Frame
    a: float
    b: float
    bits: int
    prnu: float


def make_raw(scene: np.ndarray, *, sqrt_a: float, sqrt_b: float, bits: int = 12,
             exposure: float = 0.8, exposure_percentile: float = 99.0, prnu: float = 0.0,
             black: int | None = None, rng: np.random.Generator | int | None = None) -> RawScene:
    """Return a noisy raw Frame (planes R, G1, G2, B) of ``scene`` with the given noise.

    ``black``: the black offset in DN (default 64, 256, 1024 at 10, 12, 14 bits; 0 clips
    the noise at black, as some cameras do).
    """
    g = np.random.default_rng(rng)
    h, w = (scene.shape[0] // 2) * 2, (scene.shape[1] // 2) * 2
    planes = np.stack([scene[0:h:2, 0:w:2, 0], scene[0:h:2, 1:w:2, 1], scene[1:h:2, 0:w:2, 1],
                       scene[1:h:2, 1:w:2, 2]], axis=-1)
    planes = planes * (exposure / max(np.percentile(planes, exposure_percentile), 1e-6))
    a, b = sqrt_a**2, sqrt_b**2
    if prnu > 0:
        planes = planes * (1.0 + prnu * g.standard_normal(planes.shape))
    x = g.poisson(np.maximum(planes, 0.0) / a) * a + sqrt_b * g.standard_normal(planes.shape)
    black = _BLACK[bits] if black is None else int(black)
    white = 2**bits - 1
    fs = float(white - black)
    dn = np.clip(np.round(black + x * fs), 0, white).astype(np.uint16)
    meta = {"channels": ("R", "G1", "G2", "B"), "cfa_pattern": "RGGB", "bit_depth": bits,
            "black_level": [float(black)] * 4, "white_level": float(white), "clip_low": 0.0,
            "clip_high": float(white), "format": "synthetic"}
    frame = Frame(dn, np.full(4, float(black)), np.full(4, 1.0 / fs), meta)
    return RawScene(frame, a, b + 1.0 / (12.0 * fs * fs), bits, prnu)
