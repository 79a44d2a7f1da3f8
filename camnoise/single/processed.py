"""In-camera-processed noise: the ratio of the pixel-average σ to the lower envelope's.

Channel c's curve is multiplied by ``exp(w · ρ_c(I))``, w a ramp in ln A (:data:`AREA_START`,
:data:`AREA_WIDTH`), ρ_c clipped to ``[RHO_MIN, RHO_MAX]``, since processing makes the
envelope fall below the stack's pixel average.  Fit: ``tools/results/processing-simulator.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from camnoise.errors import InvalidInputError
from camnoise.nlf import bin_centers
from camnoise.single.bands import processing_excess

__all__ = [
    "AREA_START", "AREA_WIDTH", "COEFFICIENTS", "RHO_MAX", "RHO_MIN", "ProcessedNoise",
    "processed_noise", "processing_note", "processing_weight", "ratio_of",
]

AREA_START = 1.98
"""ln A below which the noise is taken as unprocessed (A ≈ 7.2 px²; fitted as 2.05 on the
former correlation reading, which the edge-robust pooling lowered by 0.07 in ln A on the
DSLR pairs)."""

AREA_WIDTH = 0.25
"""Width in ln A of the ramp of the processing weight from 0 to 1."""

COEFFICIENTS = (0.229, -1.034, 1.335, 0.670)
"""b₀, b₁, b₂, b₃ of ρ_c(I)."""

RHO_MIN, RHO_MAX = -0.4, 0.7
"""Bounds of ρ_c(I): the correction stays within a factor 0.67–2."""


@dataclass(frozen=True)
class ProcessedNoise:
    """The processed-noise correction of one estimate: w, ln A_c per solved channel, b₀..b₃.

    Examples
    --------
    >>> p = processed_noise([6.0, 6.0, 6.0])
    >>> p.weight, float(p.ratio().max())
    (0.0, 1.0)
    >>> ProcessedNoise.from_dict(p.to_dict()) == p
    True
    """

    weight: float
    log_area: tuple[float, ...]
    coefficients: tuple[float, ...] = COEFFICIENTS

    def log_ratio(self, intensity: np.ndarray | None = None) -> np.ndarray:
        """``w · ρ_c(I)`` of shape (C, n) on ``intensity`` (default the 256 bin centres)."""
        x = bin_centers() if intensity is None else np.asarray(intensity, dtype=np.float64)
        b0, b1, b2, b3 = self.coefficients
        la = np.asarray(self.log_area, dtype=np.float64)
        dev = la - la.mean() if la.size else la
        rho = b0 + b1 * x[None, :] + b2 * x[None, :] ** 2 + b3 * dev[:, None]
        return self.weight * np.clip(rho, RHO_MIN, RHO_MAX)

    def ratio(self, intensity: np.ndarray | None = None) -> np.ndarray:
        """Return the factor ``exp(w ρ_c(I))`` (C, n) that multiplies the envelope curve."""
        return np.exp(self.log_ratio(intensity))

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-compatible dict."""
        return {"weight": float(self.weight), "log_area": [float(v) for v in self.log_area],
                "coefficients": [float(v) for v in self.coefficients]}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ProcessedNoise:
        """Rebuild from :meth:`to_dict` output (InvalidInputError for a missing or bad value)."""
        try:
            return cls(float(data["weight"]), tuple(float(v) for v in data["log_area"]),
                       tuple(float(v) for v in data["coefficients"]))
        except (KeyError, TypeError, ValueError) as exc:
            msg = (f"ProcessedNoise.from_dict expects weight, log_area and coefficients; got "
                   f"{data!r} ({exc})")
            raise InvalidInputError(msg) from exc


def processing_weight(correlation_area: Any) -> float:
    """Return w in [0, 1], the ramp of ln(mean correlation area) (0 if unknown)."""
    return min(1.0, processing_excess(correlation_area, float(np.exp(AREA_START))) / AREA_WIDTH)


def processed_noise(correlation_area: Any) -> ProcessedNoise:
    """Return the correction of an estimate whose residuals measured ``correlation_area``."""
    a = np.atleast_1d(np.asarray(correlation_area, dtype=np.float64))
    if a.size == 0 or not np.all(np.isfinite(a)) or np.any(a <= 0):
        return ProcessedNoise(0.0, tuple(0.0 for _ in range(a.size)))
    return ProcessedNoise(processing_weight(a), tuple(float(v) for v in np.log(a)))


def processing_note(proc: ProcessedNoise | None, correlation_area: Any) -> str | None:
    """Return the plain message of an estimate whose noise looks processed, or None."""
    if proc is None or proc.weight <= 0:
        return None
    a = float(np.mean(np.asarray(correlation_area, dtype=np.float64)))
    r = proc.ratio()
    return (f"the noise is correlated over {a:.0f} px² (processed in camera: JPEG or "
            f"denoising); the curve is raised {float(r.min()):.2f}-{float(r.max()):.2f}x "
            "from the quietest blocks toward the picture's average noise; where the camera "
            "denoised flat regions hardest it may still read the quiet regions' noise, low")


def ratio_of(nlf: Any, n_channels: int) -> np.ndarray:
    """Return the factor (n_channels, 256) an estimate's curve carries (1 if uncorrected)."""
    info = getattr(nlf, "diagnostics", {}).get("processed_noise")
    if not info:
        return np.ones((n_channels, bin_centers().size))
    r = ProcessedNoise.from_dict(info).ratio()
    if r.shape[0] != n_channels:
        return np.ones((n_channels, bin_centers().size))
    return r
