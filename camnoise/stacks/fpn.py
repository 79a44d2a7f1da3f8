"""Fixed-pattern noise of a stack's mean image, and EMVA-style spatial statistics.

The mean image's 1/N temporal variance is removed, per bin (residual against the 8
neighbours) and per channel (DSNU/PRNU; meaningful on flat or dark fields).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from camnoise.nlf import N_BINS

__all__ = ["FpnSums", "highpass"]


def highpass(mean: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per channel: pixel minus the mean of its 8 neighbours, and that mean (reflected borders)."""
    import cv2

    resid = np.empty_like(mean)
    local = np.empty_like(mean)
    for c in range(mean.shape[2]):
        box = cv2.blur(mean[:, :, c], (3, 3), borderType=cv2.BORDER_REFLECT_101)
        local[:, :, c] = (9.0 * box - mean[:, :, c]) / 8.0
        resid[:, :, c] = mean[:, :, c] - local[:, :, c]
    return resid, local


@dataclass
class FpnSums:
    """Per-bin sums of the fixed-pattern residuals and per-channel spatial sums.

    Every sum is in stored units until :meth:`scale_to_normalized`.
    """

    n_channels: int
    fpn: np.ndarray = field(init=False)  # Σ residual²  (binned by the neighbours' mean)
    var: np.ndarray = field(init=False)  # Σ temporal variance of the mean (same binning)
    count: np.ndarray = field(init=False)  # pixels per bin (same binning)
    norm: np.ndarray = field(init=False)  # Σ normalized mean  (binned by the pixel's own mean)
    norm2: np.ndarray = field(init=False)  # Σ normalized mean²
    ownvar: np.ndarray = field(init=False)  # Σ temporal variance of the mean

    def __post_init__(self) -> None:
        shape = (self.n_channels, N_BINS)
        for name in ("fpn", "var", "count", "norm", "norm2", "ownvar"):
            setattr(self, name, np.zeros(shape))

    def add_tile(
        self,
        add: Callable[..., None],
        *,
        resid: np.ndarray,
        bins_local: np.ndarray,
        bins_own: np.ndarray,
        v_over_n: np.ndarray,
        norm: np.ndarray,
    ) -> None:
        """Add one tile; ``add(sums, bin_index, weights)`` is the caller's bincount."""
        add(self.fpn, bins_local, resid * resid)
        add(self.var, bins_local, v_over_n)
        add(self.count, bins_local)
        add(self.norm, bins_own, norm)
        add(self.norm2, bins_own, norm * norm)
        add(self.ownvar, bins_own, v_over_n)

    def scale_to_normalized(self, scale: np.ndarray) -> None:
        """Convert the stored-unit variance sums to normalized units (× scale²)."""
        s2 = (scale**2)[:, None]
        self.fpn *= s2
        self.var *= s2
        self.ownvar *= s2

    def fpn_sigma(self, min_count: int) -> np.ndarray:
        """Fixed-pattern σ per bin (NaN where fewer than ``min_count`` pixels)."""
        # residual m - mean of its 8 neighbours: variance gain 9/8 on independent values
        with np.errstate(invalid="ignore", divide="ignore"):
            fvar = (self.fpn / (9.0 / 8.0) - self.var) / np.maximum(self.count, 1)
        ok = self.count >= min_count
        return np.where(ok, np.sqrt(np.maximum(fvar, 0.0)), np.nan)

    def spatial(self, channels: tuple[str, ...]) -> dict[str, dict[str, Any]]:
        """Per channel: mean, spatial σ (temporal part removed) and PRNU in percent."""
        sp = np.zeros((self.n_channels, 4))  # n, Σmean, Σmean², Σvar (normalized units)
        sp[:, 0] = self.count.sum(axis=1)
        sp[:, 1] = self.norm.sum(axis=1)
        sp[:, 2] = self.norm2.sum(axis=1)
        sp[:, 3] = self.ownvar.sum(axis=1)
        out = {}
        for c, name in enumerate(channels):
            n_, s1, s2_, sv = sp[c]
            if n_ > 1:
                mu = s1 / n_
                svar = (s2_ - n_ * mu * mu) / (n_ - 1) - sv / n_
                out[name] = {
                    "mean": mu,
                    "spatial_sigma": math.sqrt(max(svar, 0.0)),
                    "prnu_percent": 100.0 * math.sqrt(max(svar, 0.0)) / mu if mu > 0 else None,
                }
        return out
