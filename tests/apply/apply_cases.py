"""Images of known truth and NLFs for the tests of camnoise.apply, and the tools' baselines."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import numpy as np

from camnoise.nlf import N_BINS, NLF, bin_centers

REPO = Path(__file__).resolve().parents[2]


def baselines() -> ModuleType:
    """``tools/lab/baselines.py`` (the constant-parameter filters the benchmarks compare with)."""
    path = REPO / "tools" / "lab" / "baselines.py"
    spec = importlib.util.spec_from_file_location("_baselines", path)
    assert spec is not None
    assert spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def pieces(M: int = 96, N: int = 96) -> np.ndarray:
    """Piecewise-constant colour image with a ramp: known clean truth."""
    yy, xx = np.mgrid[:M, :N]
    r = 0.2 + 0.5 * (xx > N // 2)
    g = 0.3 + 0.4 * ((yy > M // 3) & (xx < 3 * N // 4))
    b = 0.15 + 0.6 * xx / N
    return np.stack([r, g, b], -1)


def nlf_sqrt(a: float = 0.002, c: float = 0.0001, n_channels: int = 3) -> NLF:
    """Signal-dependent NLF σ(I) = sqrt(a·I + c) (shot + read noise, linear camera)."""
    I = bin_centers()
    s = np.sqrt(a * I + c)
    return NLF(I, np.tile(s, (n_channels, 1)), np.ones((n_channels, N_BINS), bool),
               channels=("R", "G", "B")[:n_channels] if n_channels == 3 else ("Y",),
               method="true")


def add_noise(clean: np.ndarray, nlf: NLF, rng: np.random.Generator) -> np.ndarray:
    out = np.empty_like(clean)
    for c in range(clean.shape[2]):
        s = nlf(clean[:, :, c], c)
        out[:, :, c] = clean[:, :, c] + s * rng.standard_normal(clean.shape[:2])
    return np.clip(out, 0, 1)


def rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)))
