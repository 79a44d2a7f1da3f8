"""Building the NLF prior from the DoRF curves (Liu et al. 2006, §3).

Training curves for every camera of the grid (the exact NLF after bilinear
demosaicing, :mod:`camnoise.model.demosaic_truth`), the PCA with held-out
errors per camera subset, the choice of the dimension m, and the derivative
bounds; ``tools/build_prior.py`` runs it and ships the result as package data.
Loading and using the prior is :mod:`camnoise.model.prior`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from camnoise import InvalidInputError
from camnoise.model.crf import CRFSet
from camnoise.model.demosaic_truth import tau_demosaic
from camnoise.model.prior import (
    SIGMA_C_EXTENDED,
    SIGMA_C_GRID,
    SIGMA_S_EXTENDED,
    SIGMA_S_GRID,
    NLFPrior,
)
from camnoise.model.simulate import DEMOSAIC_FACTORS, QUAD_NODES, tau_white
from camnoise.nlf import N_BINS, bin_centers
from lab.arrays import ArrayLike, FloatArray

__all__ = [
    "RATIO_BINS",
    "build_prior",
    "choose_m",
    "heldout_errors",
    "training_set",
    "training_set_demosaiced",
]

_DEMOSAIC_MODELS = ("exact", "factor")
#: Bins where :func:`training_set_demosaiced` computes the exact curves by default.
RATIO_BINS = np.array([0, 1, 2, 3, 5, 8, 12, 17, 24, 32, 48, 64, 96, 128, 160, 192, 208,
                       224, 232, 240, 245, 249, 252, 254, 255])
RATIO_BINS.flags.writeable = False
_QUIET = 0.01  # sqrt(σs² + σc²) below which every bin is computed exactly


# ---------------------------------------------------------------------------- building
def _grid(
    crfs: CRFSet, rows: ArrayLike | None, sigma_s: ArrayLike, sigma_c: ArrayLike
) -> tuple[np.ndarray, FloatArray, FloatArray, FloatArray]:
    """DoRF rows, the (σs, σc) meshgrid and the (row, σs, σc) parameters of each curve."""
    r = crfs.saturated_rows if rows is None else np.asarray(rows, dtype=np.int64)
    ss = np.asarray(sigma_s, dtype=np.float64)
    sc = np.asarray(sigma_c, dtype=np.float64)
    SS, SC = np.meshgrid(ss, sc, indexing="ij")
    params = np.empty((len(r), len(ss), len(sc), 3))
    params[..., 0] = np.asarray(r)[:, None, None]
    params[..., 1] = SS
    params[..., 2] = SC
    return r, SS, SC, params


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
    r, SS, SC, params = _grid(crfs, rows, sigma_s, sigma_c)
    nodes = QUAD_NODES if n_nodes is None else int(n_nodes)
    tau = np.empty((len(r), *SS.shape, N_BINS))
    for i, row in enumerate(r):
        tau[i] = tau_white(crfs[int(row)], SS, SC, n_nodes=nodes)
    return tau, params


def training_set_demosaiced(
    crfs: CRFSet,
    *,
    rows: ArrayLike | None = None,
    sigma_s: ArrayLike = SIGMA_S_EXTENDED,
    sigma_c: ArrayLike = SIGMA_C_EXTENDED,
    n_cells: int = 9,
    ratio_bins: ArrayLike | None = RATIO_BINS,
) -> tuple[FloatArray, FloatArray]:
    """Exact demosaiced NLFs (R/B and G curves) of every (CRF, σs, σc) combination.

    Parameters
    ----------
    crfs, rows
        As in :func:`training_set`.
    sigma_s, sigma_c : array_like
        Parameter grids (default the extended grid of the shipped prior).
    n_cells : int
        Grid points of the clipped-mean distributions
        (:func:`camnoise.model.demosaic_truth.mean_sample_moments`).
    ratio_bins : array_like of int, optional
        Bins where the exact curves of noisy cameras (``sqrt(σs² + σc²)`` >=
        0.01) are computed; in between, their ratio to the small-noise curves
        (:data:`camnoise.model.simulate.DEMOSAIC_FACTORS` times the white NLF,
        exact at every bin) is interpolated linearly; quieter cameras are
        exact at every bin.  Default :data:`RATIO_BINS` (dense near both
        ends, where the ratio changes fastest); None computes every bin of
        every camera exactly.

    Returns
    -------
    tau : ndarray of shape (n_rows, n_s, n_c, 2, 256)
        σ(I) of the R (= B) and G channels of the bilinear-demosaiced camera
        (:func:`camnoise.model.demosaic_truth.tau_demosaic`), normalized units.
    params : ndarray of shape (n_rows, n_s, n_c, 3)
        (row, σs, σc) of each camera.
    """
    r, SS, SC, params = _grid(crfs, rows, sigma_s, sigma_c)
    tau = np.empty((len(r), *SS.shape, 2, N_BINS))
    x = bin_centers()
    kb = None if ratio_bins is None else np.unique(np.asarray(ratio_bins, dtype=np.int64))
    fac = np.array([DEMOSAIC_FACTORS[0], DEMOSAIC_FACTORS[1]])[:, None, None, None]
    for i, row in enumerate(r):
        f = crfs[int(row)]
        if kb is None:
            t = tau_demosaic(f, SS, SC, channels=("R", "G"), n_cells=n_cells)
        else:
            # Noisy cameras: the exact curve at the ratio bins, its ratio to the
            # small-noise curve interpolated in between (it is smooth there).  Quiet
            # cameras (sqrt(σs² + σc²) < _QUIET): exact at every bin, which is cheap
            # (few bins near a clip point); their ratio is jagged where the noise
            # straddles kinks of the piecewise-linear response.
            t = fac * tau_white(f, SS, SC)[None]  # (2, n_s, n_c, 256)
            noisy = np.hypot(SS, SC) >= _QUIET
            t[:, ~noisy] = tau_demosaic(f, SS[~noisy], SC[~noisy], channels=("R", "G"),
                                        n_cells=n_cells)
            small = t[:, noisy]
            ex = tau_demosaic(f, SS[noisy], SC[noisy], intensity=x[kb],
                              channels=("R", "G"), n_cells=n_cells)
            with np.errstate(invalid="ignore", divide="ignore"):
                ratio = np.where(small[..., kb] > 0, ex / small[..., kb], 1.0)
            t[:, noisy] = small * np.apply_along_axis(
                lambda q: np.interp(np.arange(N_BINS), kb, q), -1, ratio)
        tau[i] = np.moveaxis(t, 0, -2)
    return tau, params


def _channel_rows(tau: FloatArray, factors: ArrayLike) -> FloatArray:
    """Stack each camera's distinct channel curves: shape (n_factors * n, 256)."""
    fac = np.unique(np.round(np.asarray(factors, dtype=np.float64), 12))
    flat = tau.reshape(-1, tau.shape[-1])
    return np.concatenate([f * flat for f in fac], axis=0)


def _pca(
    X: FloatArray, m_max: int, weight_power: float = 0.0
) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    """Mean, components (m_max, 256), eigenvalues and total variance of the rows of X.

    ``weight_power`` p > 0 divides each curve by its mean σ to the power p before
    the SVD (and weights the mean alike), so that quiet cameras, whose curves are
    small in absolute σ, count in the choice of the subspace; the eigenvalues are
    then the unweighted variances of the scores (what the MAP's Gaussian prior on
    the coefficients needs), in the weighted components' order.
    """
    if weight_power == 0:
        mean = X.mean(axis=0)
        _, s, vt = np.linalg.svd(X - mean, full_matrices=False)
        ev = s**2 / max(X.shape[0] - 1, 1)
        total = float(ev.sum())
    else:
        w = np.maximum(X.mean(axis=1), 1e-12) ** weight_power
        mean = (X / w[:, None]).sum(axis=0) / (1.0 / w).sum()
        vt = np.linalg.svd((X - mean) / w[:, None], full_matrices=False)[2]
        scores = (X - mean) @ vt[:m_max].T
        ev = (scores**2).sum(axis=0) / max(X.shape[0] - 1, 1)
        total = float(((X - mean) ** 2).sum() / max(X.shape[0] - 1, 1))
    # Fix the sign of each component (largest |entry| positive) for reproducibility.
    sign = np.sign(vt[np.arange(vt.shape[0]), np.abs(vt).argmax(axis=1)])
    vt = vt * sign[:, None]
    return mean, vt[:m_max], ev[:m_max], total


def _row_mask(mask: ArrayLike | None, tau: FloatArray, n_fac: int) -> np.ndarray:
    """Return a per-curve mask (broadcast to ``tau.shape[1:-1]``) as a mask of the rows."""
    b = np.broadcast_to(np.asarray(mask, dtype=bool), tau.shape[:-1])
    return np.tile(b.reshape(-1), n_fac)


def _append_quiet(
    X: FloatArray, quiet: np.ndarray, mean: FloatArray, comps: FloatArray, p: int
) -> FloatArray:
    """``comps`` plus p orthonormal components of the quiet rows' relative residuals.

    The residual of each quiet curve after the main components, divided by the
    curve's mean σ, so that every quiet camera counts alike; the new directions
    are made orthogonal to the main ones (the first components are unchanged).
    """
    if p <= 0 or not quiet.any():
        return comps
    L = X[quiet]
    R = (L - mean) - ((L - mean) @ comps.T) @ comps
    R = R / np.maximum(L.mean(axis=1), 1e-12)[:, None]
    v = np.linalg.svd(R, full_matrices=False)[2][:p]
    v = v - (v @ comps.T) @ comps
    q = np.linalg.qr(v.T)[0].T
    q = q * np.sign(q[np.arange(q.shape[0]), np.abs(q).argmax(axis=1)])[:, None]
    return np.vstack([comps, q])


def heldout_errors(
    tau: FloatArray,
    groups: ArrayLike,
    *,
    factors: ArrayLike,
    m_max: int = 16,
    n_folds: int = 5,
    subsets: Mapping[str, ArrayLike] | None = None,
    weight_power: float = 0.0,
    quiet: ArrayLike | None = None,
    quiet_components: int = 0,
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
    subsets : dict, optional
        Named boolean masks of shape ``tau.shape[1:-1]`` (one entry per curve
        of a CRF) whose held-out relative errors are also reported.
    weight_power : float
        Curve weighting of the PCA (see :func:`build_prior`); 0 is the plain PCA.
    quiet : array_like of bool, optional
        Mask like a ``subsets`` entry: the curves whose relative residuals give
        the ``quiet_components`` appended after the ``m_max`` main ones (see
        :func:`build_prior`); ``m`` then runs to ``m_max + quiet_components``.
    quiet_components : int
        Number of appended components (0: none).

    Returns
    -------
    dict
        ``m`` (1..m_max), ``rms`` (mean over held-out curves of the per-curve
        RMS error, σ units), ``rms_p95``, ``rel_rms`` (per-curve RMS / mean τ,
        averaged), ``rel_rms_p95``, ``max_abs`` (largest bin error),
        ``train_rms`` (in-sample mean RMS), and ``subsets``: per name,
        ``rel_rms``, ``rel_rms_p95`` and ``n_curves``.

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
    n_quiet = int(quiet_components) if quiet is not None else 0
    ms = np.arange(1, m_max + n_quiet + 1)
    errs: list[FloatArray] = []
    rels: list[FloatArray] = []
    masks: dict[str, list[np.ndarray]] = {name: [] for name in (subsets or {})}
    n_fac = np.unique(np.round(np.asarray(factors, dtype=np.float64), 12)).size
    maxabs = np.zeros(len(ms))
    for k in range(n_folds):
        test = fold == k
        if not test.any() or test.all():
            continue
        for name, msk in (subsets or {}).items():
            b = np.broadcast_to(np.asarray(msk, dtype=bool), tau[test].shape[:-1])
            masks[name].append(np.tile(b.reshape(-1), n_fac))
        Xtr = _channel_rows(tau[~test], factors)
        Xte = _channel_rows(tau[test], factors)
        mean, comps, _, _ = _pca(Xtr, m_max, weight_power)
        if n_quiet:
            comps = _append_quiet(Xtr, _row_mask(quiet, tau[~test], n_fac), mean, comps,
                                  n_quiet)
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
    sub: dict[str, Any] = {}
    for name, parts in masks.items():
        sel = np.concatenate(parts)
        if sel.any():
            sub[name] = {"rel_rms": Rl[:, sel].mean(axis=1).tolist(),
                         "rel_rms_p95": np.percentile(Rl[:, sel], 95, axis=1).tolist(),
                         "n_curves": int(sel.sum())}
    X = _channel_rows(tau, factors)
    mean, comps, _, _ = _pca(X, m_max, weight_power)
    if n_quiet:
        comps = _append_quiet(X, _row_mask(quiet, tau, n_fac), mean, comps, n_quiet)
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
        "subsets": sub,
    }


def choose_m(
    heldout: dict[str, Any], *, rel_tol: float = 0.01, subset: str | None = None
) -> int:
    """Smallest m whose held-out mean relative RMS error is below ``rel_tol``.

    ``subset`` names one of ``heldout["subsets"]`` to judge on (default, or
    when it is absent: all held-out curves).  Falls back to the m with the
    smallest held-out error when none is.

    Parameters
    ----------
    heldout : dict
        :func:`heldout_errors` output (its ``"m"`` and ``"rel_rms"`` lists).
    rel_tol : float
        Largest acceptable mean relative RMS error.
    subset : str, optional
        A key of ``heldout["subsets"]``.

    Returns
    -------
    int

    Examples
    --------
    >>> choose_m({"m": [1, 2, 3], "rel_rms": [0.05, 0.009, 0.004]})
    2
    """
    subs = heldout.get("subsets") or {}
    src = subs[subset] if subset is not None and subset in subs else heldout
    rel = np.asarray(src["rel_rms"])
    ok = np.flatnonzero(rel <= rel_tol)
    idx = int(ok[0]) if ok.size else int(np.argmin(rel))
    return int(heldout["m"][idx])


def build_prior(
    crfs: CRFSet,
    *,
    rows: ArrayLike | None = None,
    sigma_s: ArrayLike = SIGMA_S_EXTENDED,
    sigma_c: ArrayLike = SIGMA_C_EXTENDED,
    demosaic: str = "exact",
    curves: ArrayLike | None = None,
    m_max: int = 16,
    m: int | None = None,
    m_subset: str | None = "paper",
    n_folds: int = 5,
    rel_tol: float = 0.01,
    weight_power: float = 0.0,
    quiet_components: int = 0,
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
        Noise parameter grids, every combination a camera (default: the
        extended grid; :data:`SIGMA_S_GRID` × :data:`SIGMA_C_GRID` is the
        paper's).  A camera with σs = σc = 0 has no noise and is rejected.
    demosaic : {"exact", "factor"}
        Training curves per camera: ``"exact"``, the R/B and G NLFs of the
        bilinear-demosaiced camera (:func:`training_set_demosaiced`);
        ``"factor"``, the white NLF times the two small-noise demosaic
        factors (the paper's construction, faster).
    curves : array_like, optional
        Precomputed training curves for ``rows`` and the grids, as returned
        by :func:`training_set_demosaiced` (``demosaic="exact"``) or
        :func:`training_set` (``"factor"``); computed when omitted.
    m_max : int
        Components stored.
    m : int, optional
        Recommended number of components; default chosen by held-out error
        (:func:`choose_m` with ``rel_tol``).
    m_subset : {"paper", "low_noise", "other"} or None
        Cameras on which the held-out rule for ``m`` is judged: ``"paper"``,
        the paper's grid (what the estimator's defaults were tuned on);
        ``"low_noise"``, σs <= 0.006 and σc <= 0.001; ``"other"``, the rest;
        None, all.  Every subset's errors are stored in ``info["heldout"]``.
    n_folds : int
        Folds of the held-out evaluation (whole CRFs held out); 0 skips it
        (then ``m`` must be given and ``info["heldout"]`` is None).
    rel_tol : float
        Target held-out mean relative RMS reconstruction error.
    weight_power : float
        p >= 0: the PCA weights each training curve by (its mean σ)^-p, so
        the subspace serves quiet cameras too (p = 1: relative error, every
        curve alike; 0: the plain PCA of the paper, dominated by the noisiest
        curves).  Measured: ``tools/results/prior-camera-grid.md``.
    quiet_components : int
        Components appended after the ``m_max`` main ones: the principal
        directions of the low-noise cameras' (σs <= 0.006, σc <= 0.001)
        residuals relative to their mean σ, orthogonal to the main
        components, which they leave unchanged; ``m`` is still chosen among
        the first ``m_max``.  Their eigenvalues are the variances of the
        scores over all training curves.
    info : dict, optional
        Extra information to store.

    Returns
    -------
    NLFPrior

    Raises
    ------
    InvalidInputError
        Unknown ``demosaic``, a noise-free camera in the grid, or neither
        ``n_folds >= 2`` nor ``m``.
    """
    if demosaic not in _DEMOSAIC_MODELS:
        msg = f"demosaic must be one of {_DEMOSAIC_MODELS}, got {demosaic!r}"
        raise InvalidInputError(msg)
    ss = np.asarray(sigma_s, dtype=np.float64)
    sc = np.asarray(sigma_c, dtype=np.float64)
    if np.any(ss == 0) and np.any(sc == 0):
        msg = ("the grid contains the noise-free camera σs = σc = 0; "
               "drop 0 from sigma_s or from sigma_c")
        raise InvalidInputError(msg)
    if not (np.isfinite(weight_power) and weight_power >= 0):
        msg = f"weight_power must be a finite number >= 0, got {weight_power!r}"
        raise InvalidInputError(msg)
    if int(quiet_components) != quiet_components or quiet_components < 0:
        msg = f"quiet_components must be an integer >= 0, got {quiet_components!r}"
        raise InvalidInputError(msg)
    if n_folds < 2 and m is None:
        msg = "build_prior needs n_folds >= 2 to choose m, or an explicit m"
        raise InvalidInputError(msg)
    r = crfs.saturated_rows if rows is None else np.asarray(rows, dtype=np.int64)
    factors = np.asarray(DEMOSAIC_FACTORS)
    shape = (len(r), ss.size, sc.size) + ((2,) if demosaic == "exact" else ()) + (N_BINS,)
    if curves is not None:
        tau = np.asarray(curves, dtype=np.float64)
        if tau.shape != shape:
            msg = f"curves must have shape {shape} for these rows and grids, got {tau.shape}"
            raise InvalidInputError(msg)
    elif demosaic == "exact":
        tau = training_set_demosaiced(crfs, rows=r, sigma_s=ss, sigma_c=sc)[0]
    else:
        tau = training_set(crfs, rows=r, sigma_s=ss, sigma_c=sc)[0]
    row_factors: ArrayLike = (1.0,) if demosaic == "exact" else factors
    SS, SC = np.meshgrid(ss, sc, indexing="ij")
    paper = np.isin(SS, SIGMA_S_GRID) & np.isin(SC, SIGMA_C_GRID)
    low = (SS <= 0.006) & (SC <= 0.001)
    subsets = {"paper": paper, "low_noise": low, "other": ~paper & ~low}
    if demosaic == "exact":
        subsets = {k: v[..., None] for k, v in subsets.items()}  # both channel curves
    X = _channel_rows(tau, row_factors)
    mean, comps, ev, total = _pca(X, m_max, weight_power)
    if quiet_components:
        n_fac = np.unique(np.round(np.asarray(row_factors, dtype=np.float64), 12)).size
        comps = _append_quiet(X, _row_mask(subsets["low_noise"], tau, n_fac), mean, comps,
                              int(quiet_components))
        extra = (X - mean) @ comps[m_max:].T
        ev = np.r_[ev, (extra**2).sum(axis=0) / max(X.shape[0] - 1, 1)]
    # Groups for held-out evaluation: identical curves share a group; neighbours
    # (R/G/B triplets of one film are consecutive rows) fall in the same fold.
    B = np.asarray(crfs.B)[r]
    first: dict[bytes, int] = {}
    groups = np.array([first.setdefault(B[i].tobytes(), i) for i in range(len(r))])
    held: dict[str, Any] | None = None
    if n_folds >= 2:
        held = heldout_errors(tau, groups, factors=row_factors, m_max=m_max,
                              n_folds=n_folds, subsets=subsets, weight_power=weight_power,
                              quiet=subsets["low_noise"], quiet_components=quiet_components)
    if m is None:
        # m is chosen among the main components (the appended ones are for quiet cameras)
        h: dict[str, Any] = held or {}
        m_held = {"m": h["m"][:m_max], "rel_rms": h["rel_rms"][:m_max],
                  "subsets": {k: {"rel_rms": v["rel_rms"][:m_max]}
                              for k, v in h["subsets"].items()}}
        m_use = choose_m(m_held, rel_tol=rel_tol, subset=m_subset)
    else:
        m_use = int(m)
    d1 = np.diff(X, n=1, axis=1)
    d2 = np.diff(X, n=2, axis=1)
    meta = {
        "n_cameras": int(len(r) * ss.size * sc.size),
        "n_rows": int(X.shape[0]),
        "crf_rows": r.tolist(),
        "sigma_s": ss.tolist(),
        "sigma_c": sc.tolist(),
        "demosaic": demosaic,
        "pca_weight_power": float(weight_power),
        "quiet_components": int(quiet_components),
        "channel_factors": np.unique(np.round(factors, 12)).tolist(),
        "quadrature_nodes": QUAD_NODES,
        "total_variance": total,
        "explained_fraction": (np.cumsum(ev) / total).tolist(),
        "heldout": held,
        "m_rule": f"smallest m with held-out mean relative RMS error <= {rel_tol}"
                  + (f" on the {m_subset!r} cameras" if m_subset else ""),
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


