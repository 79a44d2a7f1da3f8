"""The learnt prior over noise level functions (Liu et al. 2006, §3, eqs. 4-6).

NLFs of the 190 saturated DoRF curves over a grid of noise parameters span a
low-dimensional space: ``τ = τ̄ + Σ_i β_i w_i`` (eq. 4), eigenvalues ``v_i`` (eq. 5),
bounded differences (eq. 6); demosaiced exactly (:mod:`camnoise.model.demosaic_truth`).
``tools/build_prior.py`` builds ``camnoise/data/nlf_prior.npz``; :func:`load_prior`
checks its SHA-256 in ``camnoise/data/registry.txt``.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from camnoise._registry import DATA_DIR
from camnoise._typing import ArrayLike, FloatArray, PathLike
from camnoise.errors import InvalidInputError, ReadError
from camnoise.model.datafile import PRIOR_NAME, REGISTRY_NAME, read_registry, verify_file

__all__ = [
    "SIGMA_C_EXTENDED",
    "SIGMA_C_GRID",
    "SIGMA_S_EXTENDED",
    "SIGMA_S_GRID",
    "NLFPrior",
    "load_prior",
]

_DATA = DATA_DIR

#: The paper's training grid of camera noise parameters.
SIGMA_S_GRID = np.round(np.arange(0, 9) * 0.02, 10)
SIGMA_C_GRID = np.round(np.arange(1, 7) * 0.01, 10)
SIGMA_S_GRID.flags.writeable = False
SIGMA_C_GRID.flags.writeable = False
#: The shipped prior's grid: the paper's, plus log-spaced low-noise cameras
#: (σs down to 0.001, σc down to 0.0001 of full scale); every combination.
SIGMA_S_EXTENDED = np.union1d(SIGMA_S_GRID, [0.001, 0.0015, 0.0025, 0.004, 0.006, 0.01,
                                             0.015, 0.03])
SIGMA_C_EXTENDED = np.union1d(SIGMA_C_GRID, [0.0001, 0.0002, 0.0005, 0.001, 0.002, 0.005])
SIGMA_S_EXTENDED.flags.writeable = False
SIGMA_C_EXTENDED.flags.writeable = False


@dataclass(frozen=True, eq=False)
class NLFPrior:
    """PCA prior over NLFs with derivative bounds (Liu et al. 2006, eqs. 4-6).

    Attributes
    ----------
    intensity : ndarray of shape (256,)
        Bin centres, normalized units.
    mean : ndarray of shape (256,)
        Mean training NLF τ̄ (σ units).
    components : ndarray of shape (m_max, 256)
        Orthonormal principal directions w_i, by decreasing eigenvalue.
    eigenvalues : ndarray of shape (m_max,)
        Variance v_i of the training coefficients along each w_i.
    m : int
        Recommended number of components (chosen by held-out reconstruction
        error, see ``info["heldout"]``).
    b_min, b_max : ndarray of shape (255,)
        Bounds of the first differences ``Tτ`` over the training set.
    h_min, h_max : ndarray of shape (254,)
        Bounds of the second differences ``Kτ``.
    tau_min, tau_max : ndarray of shape (256,)
        Range of τ per bin over the training set.
    demosaic_factors : ndarray of shape (3,)
        Std factors of bilinear RGGB demosaicing for R, G, B.
    info : dict
        Training set description, held-out table, build time, versions.

    Examples
    --------
    >>> prior = load_prior()
    >>> tau = prior.curve([0.0] * prior.m)
    >>> bool(abs(tau - prior.mean).max() == 0.0), float(prior.bound_violation(tau))
    (True, 0.0)
    """

    intensity: np.ndarray
    mean: np.ndarray
    components: np.ndarray
    eigenvalues: np.ndarray
    m: int
    b_min: np.ndarray
    b_max: np.ndarray
    h_min: np.ndarray
    h_max: np.ndarray
    tau_min: np.ndarray
    tau_max: np.ndarray
    demosaic_factors: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)

    _ARRAYS = (
        "intensity", "mean", "components", "eigenvalues", "b_min", "b_max", "h_min",
        "h_max", "tau_min", "tau_max", "demosaic_factors",
    )

    def __post_init__(self) -> None:
        for name in self._ARRAYS:
            a = np.array(getattr(self, name), dtype=np.float64, copy=True)
            if not np.all(np.isfinite(a)):
                msg = f"NLFPrior.{name} must be finite"
                raise InvalidInputError(msg)
            a.flags.writeable = False
            object.__setattr__(self, name, a)
        nb = self.mean.shape[0]
        m_max = self.components.shape[0]
        if self.components.shape != (m_max, nb) or self.eigenvalues.shape != (m_max,):
            msg = f"NLFPrior: components {self.components.shape} / eigenvalues mismatch"
            raise InvalidInputError(msg)
        if not 1 <= int(self.m) <= m_max:
            msg = f"NLFPrior.m must be in 1..{m_max}, got {self.m}"
            raise InvalidInputError(msg)
        object.__setattr__(self, "m", int(self.m))

    @property
    def m_max(self) -> int:
        """Number of stored components."""
        return int(self.components.shape[0])

    def _m(self, m: int | None) -> int:
        mm = self.m if m is None else int(m)
        if not 0 <= mm <= self.m_max:
            msg = f"m must be in 0..{self.m_max} (stored components), got {m}"
            raise InvalidInputError(msg)
        return mm

    def basis(self, m: int | None = None) -> FloatArray:
        """First ``m`` (default :attr:`m`) components, shape (m, 256)."""
        return self.components[: self._m(m)]

    def curve(self, beta: ArrayLike) -> FloatArray:
        """NLF ``τ̄ + Σ β_i w_i`` for coefficients of shape (..., m)."""
        b = np.asarray(beta, dtype=np.float64)
        return self.mean + b @ self.components[: b.shape[-1]]

    def project(self, tau: ArrayLike, m: int | None = None) -> FloatArray:
        """Coefficients β (shape (..., m)) of the orthogonal projection of τ."""
        t = np.asarray(tau, dtype=np.float64)
        return (t - self.mean) @ self.basis(m).T

    def reconstruct(self, tau: ArrayLike, m: int | None = None) -> FloatArray:
        """Projection of τ (shape (..., 256)) onto the first ``m`` components."""
        return self.curve(self.project(tau, m))

    def bound_violation(self, tau: ArrayLike) -> FloatArray:
        """Largest violation of the positivity and derivative bounds (0 if none).

        Per curve (shape ``tau.shape[:-1]``), the maximum of ``-min τ``, ``Tτ - b_max``,
        ``b_min - Tτ``, ``Kτ - h_max``, ``h_min - Kτ`` and 0, in σ units.
        """
        t = np.asarray(tau, dtype=np.float64)
        d1 = np.diff(t, n=1, axis=-1)
        d2 = np.diff(t, n=2, axis=-1)
        parts = [
            -t.min(axis=-1),
            (d1 - self.b_max).max(axis=-1),
            (self.b_min - d1).max(axis=-1),
            (d2 - self.h_max).max(axis=-1),
            (self.h_min - d2).max(axis=-1),
        ]
        return np.maximum(np.max(parts, axis=0), 0.0)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Arrays for ``np.savez`` (the inverse of :func:`load_prior`)."""
        out = {name: np.asarray(getattr(self, name)) for name in self._ARRAYS}
        out["m"] = np.array(self.m)
        out["info_json"] = np.array(json.dumps(self.info))
        return out


def _from_npz(path: Path) -> NLFPrior:
    try:
        with np.load(path, allow_pickle=False) as z:
            kw = {name: z[name] for name in NLFPrior._ARRAYS}
            kw["m"] = int(z["m"])
            info = json.loads(str(z["info_json"]))
    except KeyError as exc:
        msg = f"{path} is not a camnoise prior: missing array {exc}"
        raise ReadError(msg) from None
    except (OSError, ValueError) as exc:
        msg = f"cannot read prior {path}: {exc}"
        raise ReadError(msg) from None
    return NLFPrior(**kw, info=info)


@functools.lru_cache(maxsize=8)
def _load_cached(path: str, verify: str | None) -> NLFPrior:
    p = Path(path)
    if verify is not None:
        verify_file(p, Path(verify))
    return _from_npz(p)


def load_prior(path: PathLike | None = None) -> NLFPrior:
    """Load the NLF prior (the shipped one by default); cached, read-only.

    Parameters
    ----------
    path : str or Path, optional
        A prior written by ``tools/build_prior.py``, checked against a ``registry.txt``
        beside it when that exists.  Default: the shipped ``camnoise/data/nlf_prior.npz``,
        checked against ``camnoise/data/registry.txt``.

    Raises
    ------
    ReadError
        The file is missing, unreadable, or fails its hash check.

    Examples
    --------
    >>> prior = load_prior()
    >>> prior.mean.shape, prior.components.shape[1]
    ((256,), 256)
    """
    p = _DATA / PRIOR_NAME if path is None else Path(path)
    if not p.is_file():
        hint = " (run tools/build_prior.py)" if path is None else ""
        msg = f"prior file {p} not found{hint}"
        raise ReadError(msg)
    reg = p.parent / REGISTRY_NAME
    if path is None:
        verify: str | None = str(reg)
    else:
        verify = str(reg) if reg.is_file() and p.name in read_registry(reg) else None
    return _load_cached(str(p.resolve()), verify)
