"""Photon transfer from a series of stacks: σ² = a·x + b per CFA plane and ISO.

EMVA 1288 rules (Release 3.0, §6.3, §6.5): saturation where the variance peaks, a
weighted fit below 70 % of it, errors scaled by the reduced χ², linearity 5–95 %.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from camnoise.errors import EstimationError, InvalidInputError
from camnoise.nlf import FrozenResult, StackNLF

__all__ = ["PTCPoints", "PhotonTransferFit", "colour_of", "fit_colours", "fit_photon_transfer",
           "photon_transfer_points", "stack_points"]

SATURATION_FRACTION = 0.7  # EMVA 1288: fit below 70 % of the saturation level
LINEARITY_RANGE = (0.05, 0.95)  # EMVA 1288: linearity from 5 % to 95 % of saturation


@dataclass(frozen=True)
class PTCPoints:
    """Photon-transfer points of one plane, 1-D arrays (levels and σ² in normalized units)."""

    x: np.ndarray  # mean level above black
    var: np.ndarray
    dof: np.ndarray
    exposure: np.ndarray  # of the point's stack, s (NaN where unknown)
    stack: np.ndarray  # index in the series

    def __len__(self) -> int:
        return int(self.x.size)

    def concat(self, other: PTCPoints) -> PTCPoints:
        """Both point sets in one (e.g. the two green sites of a Bayer CFA)."""
        return PTCPoints(
            *(np.concatenate([getattr(self, n), getattr(other, n)]) for n in _POINT_FIELDS)
        )

    def to_dict(self) -> dict[str, list[float | None]]:
        """JSON-compatible lists (NaN as None)."""
        return {n: [None if not np.isfinite(v) else float(v) for v in getattr(self, n)]
                for n in _POINT_FIELDS}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PTCPoints:
        """Rebuild from :meth:`to_dict` output."""
        try:
            cols = [np.array([np.nan if v is None else v for v in data[n]], np.float64)
                    for n in _POINT_FIELDS]
        except (KeyError, TypeError, ValueError):
            msg = f"photon-transfer points need the lists {_POINT_FIELDS}"
            raise InvalidInputError(msg) from None
        if len({c.size for c in cols}) != 1:
            msg = "photon-transfer point lists differ in length"
            raise InvalidInputError(msg)
        return cls(*cols)


_POINT_FIELDS = ("x", "var", "dof", "exposure", "stack")


def photon_transfer_points(
    stacks: Sequence[StackNLF],
    *,
    exposures: Sequence[float | None] | None = None,
    min_pixels: int = 100,
) -> dict[str, PTCPoints]:
    """Collect the photon-transfer points of a series: channel (CFA plane) -> PTCPoints.

    A bin's level is the mean of its pixels (``meta["bin_mean"]``); ``exposures`` (s)
    default to ``meta["exposure"]``.  Neighbouring bins are pooled to ``min_pixels``.
    """
    if not stacks:
        msg = "a photon-transfer series needs at least one stack"
        raise InvalidInputError(msg)
    channels = tuple(stacks[0].channels)
    cols: dict[str, dict[str, list[np.ndarray]]] = {
        c: {n: [] for n in _POINT_FIELDS} for c in channels
    }
    for k, st in enumerate(stacks):
        if tuple(st.channels) != channels:
            msg = f"stack {k} has channels {tuple(st.channels)}, the first has {channels}"
            raise InvalidInputError(msg)
        levels = st.meta.get("bin_mean")
        if levels is None:
            msg = (
                f"stack {k} has no per-bin mean levels (meta['bin_mean']); measure it again "
                "with this version of camnoise"
            )
            raise InvalidInputError(msg)
        exp = exposures[k] if exposures is not None else st.meta.get("exposure")
        F = st.corrections.get("correlation_factor", [1.0] * len(channels))
        for c, name in enumerate(channels):
            lv = np.array([np.nan if v is None else v for v in levels[c]], dtype=np.float64)
            ok = st.valid[c] & np.isfinite(st.sigma[c]) & np.isfinite(lv) & (st.count[c] > 0)
            x, var, cnt = _merge_bins(lv[ok], st.sigma[c][ok] ** 2, st.count[c][ok], min_pixels)
            n = x.size
            cols[name]["x"].append(x)
            cols[name]["var"].append(var)
            cols[name]["dof"].append(cnt * (st.n_frames - 1) / max(float(F[c]), 1.0))
            cols[name]["exposure"].append(np.full(n, np.nan if exp is None else float(exp)))
            cols[name]["stack"].append(np.full(n, k))
    return {
        c: PTCPoints(*(np.concatenate(cols[c][n]).astype(np.float64) for n in _POINT_FIELDS))
        for c in channels
    }


def stack_points(stack: StackNLF, *, min_pixels: int = 100) -> dict[str, PTCPoints]:
    """Photon-transfer points of one stack measurement: channel -> points, levels above black.

    A raw stack's bins (:func:`photon_transfer_points`), or the points an
    EMVA 1288 session's stack carries (``meta["photon_transfer"]``: its pairs,
    levels above the dark offset).  What :func:`fit_colours` fits for a profile.
    """
    stored = stack.meta.get("photon_transfer") if isinstance(stack, StackNLF) else None
    if isinstance(stored, Mapping):
        return {str(c): PTCPoints.from_dict(d) for c, d in stored.items()}
    if not isinstance(stack, StackNLF):
        msg = f"expected a StackNLF (from a raw stack or session), got {type(stack).__name__}"
        raise InvalidInputError(msg)
    return photon_transfer_points([stack], min_pixels=min_pixels)


def colour_of(channel: str) -> str:
    """Colour of a CFA site name (``G1``, ``G2`` -> ``G``); other names unchanged."""
    n = channel.strip()
    if n[:1].upper() in ("R", "G", "B") and (len(n) == 1 or n[1:].lstrip("_").isalnum()):
        return n[:1].upper()
    return n


def fit_colours(points: Mapping[str, PTCPoints], *, iso: float | None = None
                ) -> dict[str, PhotonTransferFit]:
    """Fit σ² = a·x + b per colour: the one fit of every camnoise noise profile.

    The CFA sites of one colour are pooled (``G1`` and ``G2`` -> ``G``), as DNG
    and darktable expect; each colour is fitted by :func:`fit_photon_transfer`.

    Parameters
    ----------
    points : mapping of str to PTCPoints
        Channel (CFA site, colour or ``Y``) -> its points, levels above black in
        units of ``white − black``.
    iso : float, optional
        Recorded in the fits.

    Returns
    -------
    dict of str to PhotonTransferFit
        Colour -> fit, in the order the colours first appear.
    """
    by_colour: dict[str, PTCPoints] = {}
    for c, p in points.items():
        col = colour_of(c)
        by_colour[col] = by_colour[col].concat(p) if col in by_colour else p
    return {c: fit_photon_transfer(p, plane=c, iso=iso) for c, p in by_colour.items()}


def _merge_bins(
    x: np.ndarray, var: np.ndarray, count: np.ndarray, min_pixels: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pool neighbouring bins (count-weighted) until each point holds ``min_pixels`` pixels."""
    xs, vs, ns = [], [], []
    sx = sv = sn = 0.0
    for xi, vi, ni in zip(x, var, count, strict=True):
        sx += xi * ni
        sv += vi * ni
        sn += ni
        if sn >= min_pixels:
            xs.append(sx / sn)
            vs.append(sv / sn)
            ns.append(sn)
            sx = sv = sn = 0.0
    if sn > 0 and ns:  # a remainder joins the last point
        tot = ns[-1] + sn
        xs[-1] = (xs[-1] * ns[-1] + sx) / tot
        vs[-1] = (vs[-1] * ns[-1] + sv) / tot
        ns[-1] = tot
    elif sn > 0 and sn >= 2:
        xs.append(sx / sn)
        vs.append(sv / sn)
        ns.append(sn)
    return np.array(xs), np.array(vs), np.array(ns)


@dataclass(frozen=True)
class PhotonTransferFit(FrozenResult):
    """σ² = a·x + b for one plane (and ISO), in normalized units, with standard errors.

    ``saturation`` is the level at the variance peak (``saturated``: the variance falls beyond it).
    """

    plane: str
    a: float
    b: float
    a_se: float
    b_se: float
    cov_ab: float
    dof: int
    n_points: int
    fit_range: tuple[float, float]
    saturation: float
    saturated: bool
    chi2_reduced: float
    rel_residual_rms: float = 0.0
    linearity_error_percent: float | None = None
    iso: float | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)

    def variance(self, x: Any) -> np.ndarray:
        """Fitted variance at level ``x``."""
        return self.a * np.asarray(x, dtype=np.float64) + self.b

    def intervals(self, level: float = 0.95) -> tuple[tuple[float, float], tuple[float, float]]:
        """Two-sided ``level`` intervals of a and b (Student t with ``dof``)."""
        from scipy.special import stdtrit  # Student t quantile (imported when needed)

        q = float(stdtrit(max(self.dof, 1), 0.5 + level / 2))
        return (
            (self.a - q * self.a_se, self.a + q * self.a_se),
            (self.b - q * self.b_se, self.b + q * self.b_se),
        )


def _wls(x: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    A = np.stack([x, np.ones_like(x)], axis=1)
    AtW = A.T * w
    cov = np.linalg.inv(AtW @ A)
    return cov @ (AtW @ y), cov


def _saturation(x: np.ndarray, var: np.ndarray) -> tuple[float, bool]:
    """Level of the variance peak, and whether the variance falls clearly beyond it."""
    order = np.argsort(x)
    xs, vs = x[order], var[order]
    p = int(np.argmax(vs))  # EMVA 1288: saturation at the maximum of the variance
    falls = p < xs.size - 1 and float(np.min(vs[p:])) < 0.8 * float(vs[p])
    return float(xs[p]), bool(falls)


def linearity_error(
    x: np.ndarray, exposure: np.ndarray, saturation: float
) -> tuple[float | None, np.ndarray | None]:
    """EMVA 1288 linearity error (%) of level against exposure time, and the deviations (%).

    Half the spread of the deviations from a line through the origin; None under 3 exposures.
    """
    ok = np.isfinite(exposure) & (exposure > 0)
    if not ok.any():
        return None, None
    t = np.unique(exposure[ok])
    mu = np.array([float(np.mean(x[ok][exposure[ok] == v])) for v in t])
    lo, hi = LINEARITY_RANGE
    sel = (mu >= lo * saturation) & (mu <= hi * saturation)
    if sel.sum() < 3:
        return None, None
    r = float(np.dot(t[sel], mu[sel]) / np.dot(t[sel], t[sel]))
    dev = 100.0 * (mu[sel] - r * t[sel]) / (r * t[sel])
    return float((dev.max() - dev.min()) / 2.0), dev


def fit_photon_transfer(
    points: PTCPoints, *, plane: str = "", iso: float | None = None
) -> PhotonTransferFit:
    """Fit σ² = a·x + b to one plane's photon-transfer points (EMVA 1288 range), else raise.

    Needs 3 points at different levels below :data:`SATURATION_FRACTION` of saturation.
    """
    if len(points) < 3:
        msg = f"plane {plane}: {len(points)} photon-transfer points; need at least 3"
        raise EstimationError(msg)
    sat, saturated = _saturation(points.x, points.var)
    notes = []
    if not saturated:
        notes.append(
            "the series does not reach saturation: the fit range ends at 70 % of the "
            "highest level measured"
        )
    use = points.x <= SATURATION_FRACTION * sat
    x, y, nu = points.x[use], points.var[use], points.dof[use]
    if x.size < 3 or np.ptp(x) <= 0:
        msg = (
            f"plane {plane}: {x.size} points below {SATURATION_FRACTION:.0%} of saturation "
            f"({sat:.4g}); need at least 3 at different levels"
        )
        raise EstimationError(msg)
    floor = 1e-12 * float(np.max(y))
    coef, cov = _wls(x, y, nu / np.maximum(y, floor) ** 2)
    for _ in range(5):  # IRLS on the model values
        m = np.maximum(coef[0] * x + coef[1], floor)
        coef, cov = _wls(x, y, nu / (2.0 * m * m))
    m = np.maximum(coef[0] * x + coef[1], floor)
    dof = x.size - 2
    chi2 = float(np.sum((y - m) ** 2 * nu / (2.0 * m * m)) / max(dof, 1))
    cov = cov * max(chi2, 1.0)
    le, _dev = linearity_error(points.x, points.exposure, sat)
    return PhotonTransferFit(
        plane=plane, a=float(coef[0]), b=float(coef[1]),
        a_se=math.sqrt(max(float(cov[0, 0]), 0.0)), b_se=math.sqrt(max(float(cov[1, 1]), 0.0)),
        cov_ab=float(cov[0, 1]), dof=int(dof), n_points=int(x.size),
        fit_range=(float(x.min()), float(x.max())), saturation=sat, saturated=saturated,
        chi2_reduced=chi2, rel_residual_rms=float(np.sqrt(np.mean(((y - m) / m) ** 2))),
        linearity_error_percent=le, iso=iso, notes=tuple(notes),
    )
