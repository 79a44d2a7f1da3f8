"""The learnt prior over noise level functions (Liu et al. 2006, §3, eqs. 4-6).

The NLFs of the 190 saturated DoRF response curves with σs ∈ {0, 0.02, …,
0.16} and σc ∈ {0.01, …, 0.06} (10,260 cameras, :func:`training_set`) span a
low-dimensional space.  An NLF is written as the mean plus a combination of
the first ``m`` principal components (eq. 4)::

    τ = τ̄ + Σ_i β_i w_i,

with eigenvalues ``v_i`` (the variance of β_i over the training set, eq. 5),
and the training set bounds its first and second differences ``Tτ`` and ``Kτ``
(eq. 6): ``b_min <= Tτ <= b_max``, ``h_min <= Kτ <= h_max``.

The curves are on the 256-bin grid (centres ``(k + 0.5) / 256``), in
normalized units of full scale.  The prior is channel-agnostic: with bilinear
RGGB demosaicing a colour camera's channels differ only by a constant factor
(0.75 for R and B, 0.79 for G; :data:`camnoise.model.simulate.DEMOSAIC_FACTORS`), so
every camera contributes both of its distinct channel curves to the training
rows, and the factors are stored with the prior.

``tools/build_prior.py`` builds ``camnoise/data/nlf_prior.npz`` (which also
carries the 201 DoRF curves, so :func:`camnoise.model.crf.get_crf` works without the
original data) and its SHA-256 in ``camnoise/data/registry.txt`` (pooch
registry format, ``name sha256`` per line).  :func:`load_prior` checks the hash.

References
----------
C. Liu, W. T. Freeman, R. Szeliski and S. B. Kang, "Noise Estimation from a
Single Image", CVPR 2006, doi:10.1109/CVPR.2006.207.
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
from camnoise.model.crf import CRFSet
from camnoise.model.datafile import PRIOR_NAME, REGISTRY_NAME, read_registry, verify_file
from camnoise.model.simulate import DEMOSAIC_FACTORS, QUAD_NODES, tau_white
from camnoise.nlf import N_BINS, bin_centers

__all__ = [
    "PRIOR_NAME",
    "SIGMA_C_GRID",
    "SIGMA_S_GRID",
    "NLFPrior",
    "build_prior",
    "difference_matrices",
    "heldout_errors",
    "load_prior",
    "read_registry",
    "training_set",
]

_DATA = DATA_DIR

#: The paper's training grid of camera noise parameters.
SIGMA_S_GRID = np.round(np.arange(0, 9) * 0.02, 10)
SIGMA_C_GRID = np.round(np.arange(1, 7) * 0.01, 10)
SIGMA_S_GRID.flags.writeable = False
SIGMA_C_GRID.flags.writeable = False


# ---------------------------------------------------------------------------- the prior
def difference_matrices(n_bins: int = N_BINS) -> tuple[FloatArray, FloatArray]:
    """Return the first- and second-difference matrices ``T`` and ``K`` (eq. 6).

    Parameters
    ----------
    n_bins : int
        Length of the curves.

    Returns
    -------
    T : ndarray of shape (n_bins - 1, n_bins)
        ``(Tτ)_k = τ_{k+1} - τ_k``.
    K : ndarray of shape (n_bins - 2, n_bins)
        ``(Kτ)_k = τ_{k+2} - 2 τ_{k+1} + τ_k``.

    Examples
    --------
    >>> T, K = difference_matrices(4)
    >>> T.tolist()[0], K.tolist()[0]
    ([-1.0, 1.0, 0.0, 0.0], [1.0, -2.0, 1.0, 0.0])
    """
    eye = np.eye(n_bins)
    return np.diff(eye, n=1, axis=0), np.diff(eye, n=2, axis=0)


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

        Returns, per curve (shape ``tau.shape[:-1]``), the maximum of
        ``-min τ``, ``Tτ - b_max``, ``b_min - Tτ``, ``Kτ - h_max``,
        ``h_min - Kτ`` and 0, in σ units.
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


# ---------------------------------------------------------------------------- building
def training_set(
    crfs: CRFSet,
    *,
    rows: ArrayLike | None = None,
    sigma_s: ArrayLike = SIGMA_S_GRID,
    sigma_c: ArrayLike = SIGMA_C_GRID,
    n_nodes: int | None = None,
) -> tuple[FloatArray, FloatArray]:
    """White-noise NLFs of every (CRF, σs, σc) combination.

    Parameters
    ----------
    crfs : CRFSet
        Response curves (:func:`camnoise.model.crf.load_crfs`).
    rows : array_like of int, optional
        DoRF rows to use; default the saturated ones (190).
    sigma_s, sigma_c : array_like
        Parameter grids (default the paper's 9 × 6).
    n_nodes : int, optional
        Quadrature nodes (default :data:`camnoise.model.simulate.QUAD_NODES`).

    Returns
    -------
    tau : ndarray of shape (n_rows, n_s, n_c, 256)
        τ(I) without the demosaic factor.
    params : ndarray of shape (n_rows, n_s, n_c, 3)
        (row, σs, σc) of each curve.
    """
    r = crfs.saturated_rows if rows is None else np.asarray(rows, dtype=np.int64)
    ss = np.asarray(sigma_s, dtype=np.float64)
    sc = np.asarray(sigma_c, dtype=np.float64)
    SS, SC = np.meshgrid(ss, sc, indexing="ij")
    nodes = QUAD_NODES if n_nodes is None else int(n_nodes)
    tau = np.empty((len(r), len(ss), len(sc), N_BINS))
    params = np.empty((len(r), len(ss), len(sc), 3))
    for i, row in enumerate(r):
        tau[i] = tau_white(crfs[int(row)], SS, SC, n_nodes=nodes)
        params[i, ..., 0] = row
        params[i, ..., 1] = SS
        params[i, ..., 2] = SC
    return tau, params


def _channel_rows(tau: FloatArray, factors: ArrayLike) -> FloatArray:
    """Stack each camera's distinct channel curves: shape (n_factors * n, 256)."""
    fac = np.unique(np.round(np.asarray(factors, dtype=np.float64), 12))
    flat = tau.reshape(-1, tau.shape[-1])
    return np.concatenate([f * flat for f in fac], axis=0)


def _pca(X: FloatArray, m_max: int) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    mean = X.mean(axis=0)
    _, s, vt = np.linalg.svd(X - mean, full_matrices=False)
    ev = s**2 / max(X.shape[0] - 1, 1)
    # Fix the sign of each component (largest |entry| positive) for reproducibility.
    sign = np.sign(vt[np.arange(vt.shape[0]), np.abs(vt).argmax(axis=1)])
    vt = vt * sign[:, None]
    return mean, vt[:m_max], ev[:m_max], float(ev.sum())


def heldout_errors(
    tau: FloatArray,
    groups: ArrayLike,
    *,
    factors: ArrayLike,
    m_max: int = 16,
    n_folds: int = 5,
) -> dict[str, Any]:
    """Held-out reconstruction error of the PCA prior, holding out whole CRFs.

    Parameters
    ----------
    tau : ndarray of shape (n_crf, ..., 256)
        White-noise training NLFs per CRF (first axis).
    groups : array_like of shape (n_crf,)
        Group label per CRF; a group is held out as a whole (duplicate curves
        and neighbouring rows, e.g. a film's R/G/B triplet, share a group).
    factors : array_like
        Demosaic factors, as in the training rows.
    m_max : int
        Largest number of components tried.
    n_folds : int
        Folds; groups are dealt to folds in order (contiguous blocks).

    Returns
    -------
    dict
        ``m`` (1..m_max), ``rms`` (mean over held-out curves of the per-curve
        RMS error, σ units), ``rms_p95``, ``rel_rms`` (per-curve RMS / mean τ,
        averaged), ``rel_rms_p95``, ``max_abs`` (largest bin error), and
        ``train_rms`` (in-sample mean RMS).

    Examples
    --------
    >>> from camnoise.model.crf import load_crfs
    >>> tau, _ = training_set(load_crfs(), rows=range(0, 60, 6), sigma_s=[0.02], sigma_c=[0.01])
    >>> held = heldout_errors(tau, range(10), factors=[1.0], m_max=3, n_folds=2)
    >>> held["m"], len(held["rms"])
    ([1, 2, 3], 3)
    """
    g = np.asarray(groups)
    uniq = list(dict.fromkeys(g.tolist()))
    fold_of_group = {u: (k * n_folds) // len(uniq) for k, u in enumerate(uniq)}
    fold = np.array([fold_of_group[v] for v in g.tolist()])
    ms = np.arange(1, m_max + 1)
    errs: list[FloatArray] = []
    rels: list[FloatArray] = []
    maxabs = np.zeros(len(ms))
    for k in range(n_folds):
        test = fold == k
        if not test.any() or test.all():
            continue
        Xtr = _channel_rows(tau[~test], factors)
        Xte = _channel_rows(tau[test], factors)
        mean, comps, _, _ = _pca(Xtr, m_max)
        C = Xte - mean
        e_fold = np.empty((len(ms), Xte.shape[0]))
        for j, m in enumerate(ms):
            R = C - (C @ comps[:m].T) @ comps[:m]
            e_fold[j] = np.sqrt((R**2).mean(axis=1))
            maxabs[j] = max(maxabs[j], float(np.abs(R).max()))
        errs.append(e_fold)
        rels.append(e_fold / Xte.mean(axis=1))
    E = np.concatenate(errs, axis=1)
    Rl = np.concatenate(rels, axis=1)
    X = _channel_rows(tau, factors)
    mean, comps, _, _ = _pca(X, m_max)
    C = X - mean
    train = [
        float(np.sqrt(((C - (C @ comps[:m].T) @ comps[:m]) ** 2).mean(axis=1)).mean())
        for m in ms
    ]
    return {
        "m": ms.tolist(),
        "rms": E.mean(axis=1).tolist(),
        "rms_p95": np.percentile(E, 95, axis=1).tolist(),
        "rel_rms": Rl.mean(axis=1).tolist(),
        "rel_rms_p95": np.percentile(Rl, 95, axis=1).tolist(),
        "max_abs": maxabs.tolist(),
        "train_rms": train,
        "n_folds": int(n_folds),
        "n_groups": len(uniq),
    }


def choose_m(heldout: dict[str, Any], *, rel_tol: float = 0.01) -> int:
    """Smallest m whose held-out mean relative RMS error is below ``rel_tol``.

    Falls back to the m with the smallest held-out error when none is.

    Parameters
    ----------
    heldout : dict
        :func:`heldout_errors` output (its ``"m"`` and ``"rel_rms"`` lists).
    rel_tol : float
        Largest acceptable mean relative RMS error.

    Returns
    -------
    int

    Examples
    --------
    >>> choose_m({"m": [1, 2, 3], "rel_rms": [0.05, 0.009, 0.004]})
    2
    """
    rel = np.asarray(heldout["rel_rms"])
    ok = np.flatnonzero(rel <= rel_tol)
    idx = int(ok[0]) if ok.size else int(np.argmin(rel))
    return int(heldout["m"][idx])


def build_prior(
    crfs: CRFSet,
    *,
    rows: ArrayLike | None = None,
    sigma_s: ArrayLike = SIGMA_S_GRID,
    sigma_c: ArrayLike = SIGMA_C_GRID,
    m_max: int = 16,
    m: int | None = None,
    n_folds: int = 5,
    rel_tol: float = 0.01,
    info: dict[str, Any] | None = None,
) -> NLFPrior:
    """Build the PCA prior from response curves (what ``tools/build_prior.py`` runs).

    Parameters
    ----------
    crfs : CRFSet
        Response curves.
    rows : array_like of int, optional
        Rows to train on (default: the 190 saturated curves).
    sigma_s, sigma_c : array_like
        Noise parameter grids (default: the paper's).
    m_max : int
        Components stored.
    m : int, optional
        Recommended number of components; default chosen by held-out error
        (:func:`choose_m` with ``rel_tol``).
    n_folds : int
        Folds of the held-out evaluation (whole CRFs held out); 0 skips it
        (then ``m`` must be given and ``info["heldout"]`` is None).
    rel_tol : float
        Target held-out mean relative RMS reconstruction error.
    info : dict, optional
        Extra information to store.

    Returns
    -------
    NLFPrior
    """
    r = crfs.saturated_rows if rows is None else np.asarray(rows, dtype=np.int64)
    tau, _ = training_set(crfs, rows=r, sigma_s=sigma_s, sigma_c=sigma_c)
    factors = np.asarray(DEMOSAIC_FACTORS)
    X = _channel_rows(tau, factors)
    mean, comps, ev, total = _pca(X, m_max)
    # Groups for held-out evaluation: identical curves share a group; neighbours
    # (R/G/B triplets of one film are consecutive rows) fall in the same fold.
    B = np.asarray(crfs.B)[r]
    first: dict[bytes, int] = {}
    groups = np.array([first.setdefault(B[i].tobytes(), i) for i in range(len(r))])
    if n_folds >= 2:
        held: dict[str, Any] | None = heldout_errors(
            tau, groups, factors=factors, m_max=m_max, n_folds=n_folds
        )
    elif m is None:
        msg = "build_prior needs n_folds >= 2 to choose m, or an explicit m"
        raise InvalidInputError(msg)
    else:
        held = None
    m_use = choose_m(held, rel_tol=rel_tol) if m is None else int(m)  # type: ignore[arg-type]
    d1 = np.diff(X, n=1, axis=1)
    d2 = np.diff(X, n=2, axis=1)
    meta = {
        "n_cameras": int(tau.shape[0] * tau.shape[1] * tau.shape[2]),
        "n_rows": int(X.shape[0]),
        "crf_rows": r.tolist(),
        "sigma_s": np.asarray(sigma_s, dtype=float).tolist(),
        "sigma_c": np.asarray(sigma_c, dtype=float).tolist(),
        "channel_factors": np.unique(np.round(factors, 12)).tolist(),
        "quadrature_nodes": QUAD_NODES,
        "total_variance": total,
        "explained_fraction": (np.cumsum(ev) / total).tolist(),
        "heldout": held,
        "m_rule": f"smallest m with held-out mean relative RMS error <= {rel_tol}",
    }
    meta.update(info or {})
    return NLFPrior(
        intensity=bin_centers(),
        mean=mean,
        components=comps,
        eigenvalues=ev,
        m=m_use,
        b_min=d1.min(axis=0),
        b_max=d1.max(axis=0),
        h_min=d2.min(axis=0),
        h_max=d2.max(axis=0),
        tau_min=X.min(axis=0),
        tau_max=X.max(axis=0),
        demosaic_factors=factors,
        info=meta,
    )


# ---------------------------------------------------------------------------- loading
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
    """Load the NLF prior (the shipped one by default).

    Parameters
    ----------
    path : str or Path, optional
        A prior written by ``tools/build_prior.py``.  Default: the shipped
        ``camnoise/data/nlf_prior.npz``, whose SHA-256 is checked against
        ``camnoise/data/registry.txt``.  An explicit file is checked against a
        ``registry.txt`` beside it when that exists.

    Returns
    -------
    NLFPrior
        Cached: repeated calls return the same (read-only) object.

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
