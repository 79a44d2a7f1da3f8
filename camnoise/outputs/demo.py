"""The ``camnoise demo`` example: a generated scene through a simulated camera of known NLF.

Needs no data outside the package: the scene is procedural (seeded) and the
response a DoRF curve shipped with the prior.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from camnoise._typing import RNGLike
from camnoise._validate import as_rng
from camnoise.errors import InvalidInputError
from camnoise.model.crf import get_crf
from camnoise.model.simulate import simulate_noise, true_nlf
from camnoise.nlf import NLF

__all__ = ["DEMO_CAMERA", "DemoResult", "make_scene", "nlf_errors", "run_demo"]

DEMO_CAMERA: dict[str, Any] = {"crf": 50, "sigma_s": 0.03, "sigma_c": 0.006, "demosaic": True,
                               "quantize": 8}
"""The simulated camera: 0-based DoRF row 50 (a saturated film/camera curve shipped in the
prior), shot-noise scale σs and independent noise σc in irradiance units, RGGB demosaic."""


def make_scene(shape: tuple[int, int] = (384, 512), *, rng: RNGLike = 0) -> np.ndarray:
    """Piecewise-smooth colour scene (rows, columns, 3) in [0.02, 0.98], shape >= 64 x 64.

    Shaded Voronoi regions and discs whose levels span the range, so the NLF is
    supported almost everywhere.
    """
    rows, cols = (int(v) for v in shape)
    if rows < 64 or cols < 64:
        msg = f"scene shape must be at least 64x64, got {rows}x{cols}"
        raise InvalidInputError(msg)
    gen = as_rng(rng)
    n_regions = max(12, rows * cols // 9000)
    r = np.arange(rows)[:, None, None]
    c = np.arange(cols)[None, :, None]
    seeds = gen.uniform([0, 0], [rows, cols], (n_regions, 2))
    d2 = (r - seeds[None, None, :, 0]) ** 2 + (c - seeds[None, None, :, 1]) ** 2
    label = np.argmin(d2, axis=2)
    # Region base levels stratified over [0.05, 0.95] so every part of the range appears.
    levels = (gen.permutation(n_regions) + gen.uniform(0.2, 0.8, n_regions)) / n_regions
    levels = 0.05 + 0.9 * levels
    tint = gen.uniform(0.75, 1.25, (n_regions, 3))
    grad = gen.normal(0.0, 0.12, (n_regions, 2)) / max(rows, cols)
    rr, cc = np.mgrid[0:rows, 0:cols].astype(np.float64)
    base = levels[label][..., None] * tint[label]
    shade = (grad[label, 0] * (rr - rows / 2) + grad[label, 1] * (cc - cols / 2))[..., None]
    img = base + shade
    for _ in range(6):
        cr, cc0 = gen.uniform(0, rows), gen.uniform(0, cols)
        rad = gen.uniform(0.04, 0.12) * min(rows, cols)
        disc = (rr - cr) ** 2 + (cc - cc0) ** 2 < rad**2
        img[disc] = gen.uniform(0.05, 0.95) * gen.uniform(0.8, 1.2, 3)
    return np.clip(img, 0.02, 0.98)


def nlf_errors(estimate: NLF, truth: NLF) -> dict[str, Any]:
    """Error against the true NLF per channel: over all bins, and over the supported ones."""
    if estimate.channels != truth.channels:
        msg = f"channels differ: estimate {estimate.channels}, truth {truth.channels}"
        raise InvalidInputError(msg)
    out: dict[str, Any] = {}
    for c, name in enumerate(estimate.channels):
        d = estimate.sigma[c] - truth.sigma[c]
        v = estimate.valid[c]
        rel = (np.abs(d[v]) / np.maximum(truth.sigma[c][v], 1e-12)) if v.any() else np.array([])
        out[name] = {
            "rms": float(np.sqrt(np.mean(d**2))),
            "max": float(np.max(np.abs(d))),
            "rms_valid": float(np.sqrt(np.mean(d[v] ** 2))) if v.any() else None,
            "rel_valid": float(np.mean(rel)) if rel.size else None,
            "valid_bins": int(v.sum()),
        }
    return out


@dataclass(frozen=True)
class DemoResult:
    """What :func:`run_demo` produced (images (M, N, 3) in [0, 1]; timings in seconds)."""

    clean: np.ndarray
    noisy: np.ndarray
    truth: NLF
    estimate: NLF
    errors: dict[str, Any]
    camera: dict[str, Any]
    timings: dict[str, float] = field(default_factory=dict)


def run_demo(estimate: Callable[..., NLF], *, rng: RNGLike = 0,
             shape: tuple[int, int] = (384, 512), camera: dict[str, Any] | None = None,
             progress: Callable[[str], Any] | None = None) -> DemoResult:
    """Generate the scene, simulate the camera, ``estimate(image, rng=...)`` and compare.

    ``camera`` overrides :data:`DEMO_CAMERA`; ``progress`` gets a message per step.
    """
    cam = {**DEMO_CAMERA, **(camera or {})}
    gen = as_rng(rng)
    t0 = time.perf_counter()
    curve = get_crf(cam["crf"])
    clean = make_scene(shape, rng=gen)
    if progress:
        progress("scene generated")
    noisy = simulate_noise(clean, crf=curve, sigma_s=cam["sigma_s"], sigma_c=cam["sigma_c"],
                           demosaic=cam["demosaic"], quantize=cam["quantize"], rng=gen)
    truth = true_nlf(curve, cam["sigma_s"], cam["sigma_c"], demosaic=cam["demosaic"])
    t = {"simulate": time.perf_counter() - t0}
    if progress:
        progress("camera simulated")
    t0 = time.perf_counter()
    est = estimate(noisy, rng=gen)
    t["estimate"] = time.perf_counter() - t0
    if progress:
        progress("NLF estimated")
    return DemoResult(clean=clean, noisy=noisy, truth=truth, estimate=est,
                      errors=nlf_errors(est, truth),
                      camera={**cam, "crf_name": curve.name, "crf_index": curve.index,
                              "scene_shape": list(shape)},
                      timings=t)
