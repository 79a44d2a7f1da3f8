"""The band model of :mod:`~camnoise.single.posterior`: what the envelope posterior does not know.

:func:`effective_counts`, :func:`processing_excess`, :func:`distance_to_measured` and
:func:`quantization_floor`.  Units: normalized, [0, 1].  Calibration:
``docs/single-image-estimator.md``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from camnoise.nlf import N_BINS, bin_centers, bin_index
from camnoise.single.envelope import Envelope
from camnoise.single.options import is_white

__all__ = [
    "MIN_MEASURED_SAMPLES", "WHITE_INFLATION", "apply_band_model", "band_model", "bit_depth_of",
    "distance_to_measured",
    "effective_counts",
    "measured_bins", "processing_excess", "quantization_floor",
]

MIN_MEASURED_SAMPLES = 3
"""An envelope point counts as measured when its bin holds at least this many blocks
(a lone block is a bound, not a measurement: the point then follows the prior)."""


def effective_counts(
    env_channel: np.ndarray, env_intensity: np.ndarray, env_k: np.ndarray,
    envelope_closeness: float, correlation: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Return the points' counts ``k'`` with their model error shared over ``correlation``.

    ``1/(2k') + s² = 1/(2k) + n_ℓ s²``, s = ``envelope_closeness``, n_ℓ (also returned)
    the points of the same channel within ``±ℓ/2`` intensity (itself included).
    """
    k = np.asarray(env_k, dtype=np.float64)
    ch = np.asarray(env_channel)
    I = np.asarray(env_intensity, dtype=np.float64)
    if correlation <= 0 or k.size == 0:
        return k.copy(), np.ones_like(k)
    same = ch[:, None] == ch[None, :]
    near = np.abs(I[:, None] - I[None, :]) <= 0.5 * correlation + 1e-12
    n_corr = np.sum(same & near, axis=1).astype(np.float64)
    s = envelope_closeness
    k_new = 1.0 / (1.0 / k + 2.0 * (n_corr - 1.0) * s * s)
    return k_new, n_corr


def measured_bins(envelope: Envelope, n_channels: int, repeat: int = 1) -> np.ndarray:
    """Return the grid bins (C, 256) holding an envelope point of ≥ :data:`MIN_MEASURED_SAMPLES`.

    ``repeat`` > 1 repeats each solved channel (identical RGB channels).
    """
    n_samples = np.asarray(envelope.n_samples)
    keep = n_samples >= MIN_MEASURED_SAMPLES
    grid_bin = bin_index(bin_centers(), envelope.n_bins)
    out = np.zeros((n_channels, N_BINS), dtype=bool)
    for c in range(n_channels):
        occupied = np.zeros(envelope.n_bins, dtype=bool)
        occupied[np.asarray(envelope.bin)[keep & (np.asarray(envelope.channel) == c)]] = True
        out[c] = occupied[grid_bin]
    return np.repeat(out, repeat, axis=0) if repeat > 1 else out


def distance_to_measured(measured: np.ndarray) -> np.ndarray:
    """Return every bin's intensity distance to the nearest measured bin (1 without any)."""
    x = bin_centers()
    out = np.ones(measured.shape, dtype=np.float64)
    for c in range(measured.shape[0]):
        m = np.flatnonzero(measured[c])
        if m.size:
            out[c] = np.min(np.abs(x[:, None] - x[m][None, :]), axis=1)
    return out


WHITE_INFLATION = 2.6
"""The inflation's factor on white noise (phone pipelines the demosaiced calibration does
not see; a discrepancy, off with the discrepancy gain), fitted on the phone pairs."""


def processing_excess(correlation_area: Any, reference: float) -> float:
    """Return ``max(0, ln(A / reference))``, A the mean correlation area (0 when unknown)."""
    a = np.asarray(np.nan if correlation_area is None else correlation_area, dtype=np.float64)
    A = float(np.mean(a)) if a.size else np.nan
    return float(max(0.0, np.log(A / reference))) if A > 0 and reference > 0 else 0.0


def bit_depth_of(image: np.ndarray) -> int | None:
    """Return an image's bit depth: 8/16 by dtype, else the 8..16-bit grid a float lies on."""
    a = np.asarray(image)
    if a.dtype == np.uint8:
        return 8
    if a.dtype == np.uint16:
        return 16
    if not np.issubdtype(a.dtype, np.floating) or a.size == 0:
        return None
    sub = a.reshape(-1)[:: max(1, a.size // 20000)].astype(np.float64)
    for b in (8, 10, 12, 14, 16):
        q = sub * (2.0**b - 1.0)
        if np.all(np.abs(q - np.rint(q)) < 1e-3):
            return b
    return None


def quantization_floor(bits: int | None) -> float:
    """σ of rounding to ``bits`` bits in normalized units, ``1 / ((2^b − 1) √12)`` (0: None)."""
    if bits is None:
        return 0.0
    return 1.0 / ((2.0 ** int(bits) - 1.0) * np.sqrt(12.0))


def apply_band_model(
    curves: np.ndarray,
    median: np.ndarray,
    *,
    inflation: float,
    distance: np.ndarray,
    extrapolation_growth: float,
    discrepancy: float,
    floor: float,
    rng: np.random.Generator,
    discrepancy_skew: float = 1.0,
) -> np.ndarray:
    """Return the band's draws from the envelope posterior's draws (n, C, 256) and median (C, 256).

    Each deviation from the median is scaled by ``inflation · (1 + extrapolation_growth ·
    distance)``; every draw is multiplied by ``exp(η)``, ``η = discrepancy · z`` (times
    ``discrepancy_skew`` for z > 0, one z per draw); no draw goes below ``floor``.
    """
    scale = inflation * (1.0 + extrapolation_growth * distance)
    out = median + scale * (curves - median)
    if discrepancy > 0:
        n = curves.shape[0]
        z = rng.standard_normal((n, 1, 1))
        eta = discrepancy * np.where(z > 0, discrepancy_skew * z, z)
        out = out * np.exp(eta)
    return np.maximum(out, max(floor, 0.0))


def band_model(
    nlf: Any, *, inflation: float, gain: float, reference: float, growth: float,
    bits: int | None, seed: int, skew: float = 1.0,
) -> tuple[Callable[[np.ndarray, np.ndarray], np.ndarray], dict[str, Any]]:
    """Return an estimate's band model ``model(curves, median) -> draws`` and its diagnostics."""
    fit = nlf.fit
    C = int(np.asarray(nlf.sigma).shape[0])
    measured = measured_bins(fit.envelope, C // fit.channel_repeat, fit.channel_repeat)
    measured &= np.asarray(nlf.valid, dtype=bool)
    dist = distance_to_measured(measured)
    area = nlf.diagnostics.get("correlation_area")
    excess = processing_excess(area, reference)
    lam = gain * excess
    floor = quantization_floor(bits)
    white = WHITE_INFLATION if gain > 0 and is_white(area) else 1.0

    def model(curves: np.ndarray, median: np.ndarray) -> np.ndarray:
        return apply_band_model(
            curves, median, inflation=inflation * white, distance=dist,
            extrapolation_growth=growth,
            discrepancy=lam, floor=floor, rng=np.random.default_rng(seed),
            discrepancy_skew=skew)

    info = {"n_measured_bins": int(measured.sum()), "processing_excess": excess,
            "discrepancy_scale": lam, "discrepancy_skew": skew,
            "quantization_floor": float(floor), "bit_depth": bits, "white_inflation": white,
            "extrapolation_growth": growth}
    return model, info
