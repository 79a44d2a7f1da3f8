"""Camera-profile exports: Adobe DNG ``NoiseProfile`` and darktable ``noiseprofiles.json``.

Both model raw noise as a variance linear in the signal: ``N(x)² = S·x + O``
per DNG colour plane (tag 51041), ``σ²(x) = a·x + b`` per darktable channel R,
G, B, with ``x`` the linear raw signal normalized to [0, 1] (black subtracted,
over white − black), the units of a StackNLF from a raw stack.  CFA sites of
one colour are pooled into one plane; a monochrome fit is repeated for R, G, B.

References
----------
Adobe, *Digital Negative (DNG) Specification* 1.4+, tag ``NoiseProfile``.
darktable ``data/noiseprofiles.json`` (file ``version`` 0) and
``src/common/noiseprofiles.c``, which requires ``name``, ``iso``, ``a[3]`` and
``b[3]`` in every profile.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from camnoise._atomic import atomic_write_json
from camnoise._typing import PathLike
from camnoise.errors import EstimationError, InvalidInputError
from camnoise.nlf import StackNLF, jsonable

__all__ = ["DARKTABLE_VERSION", "DNGNoiseProfile", "DarktableProfile", "VarianceFit",
           "darktable_document", "darktable_profile", "dng_noise_profile", "fit_variance_line",
           "write_darktable"]

DARKTABLE_VERSION = 0
"""File version darktable's ``noiseprofiles.c`` accepts (``DT_NOISE_PROFILE_VERSION``)."""


@dataclass(frozen=True)
class VarianceFit:
    """A weighted least-squares fit ``σ² = slope · x + offset`` for one plane.

    Attributes
    ----------
    plane, channels : str, tuple of str
        Plane (colour) name and the stack channels (CFA sites) pooled into it.
    slope, offset, slope_se, offset_se : float
        S (DNG) or a (darktable), O or b, and their standard errors: variance
        per unit signal and at zero signal, normalized units.
    n_bins, rejected_bins : int
        Bins used, and eligible bins removed as outliers (saturation, defects).
    intensity_range : tuple of float
        Lowest and highest bin centre used.
    rel_residual_rms : float
        RMS of (measured − fitted) / fitted variance over the used bins.
    chi2_reduced : float or None
        Reduced χ² with the sampling weights (None without ``n_frames``).
    offset_clamped : bool
        True when a negative offset was replaced by a fit through O = 0.
    """

    plane: str
    channels: tuple[str, ...]
    slope: float
    offset: float
    slope_se: float
    offset_se: float
    n_bins: int
    rejected_bins: int
    intensity_range: tuple[float, float]
    rel_residual_rms: float
    chi2_reduced: float | None
    offset_clamped: bool = False

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-compatible dict."""
        return jsonable(self.__dict__)


@dataclass(frozen=True)
class DNGNoiseProfile:
    """DNG ``NoiseProfile``: one (S, O) fit per colour plane, in ``ColorPlanes`` order."""

    planes: tuple[VarianceFit, ...]

    def tag_values(self) -> tuple[float, ...]:
        """Return the tag's doubles ``S0, O0, S1, O1, ...`` (count 2 × ColorPlanes)."""
        return tuple(float(v) for p in self.planes for v in (p.slope, p.offset))

    def exiftool_argument(self) -> str:
        """Return the value as ``exiftool -NoiseProfile=...`` accepts it (space separated)."""
        return " ".join(f"{v:.9g}" for v in self.tag_values())

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-compatible dict with the tag values and the fits."""
        return {"tag": "NoiseProfile", "tag_id": 51041,
                "model": "N(x)^2 = S*x + O, x linear raw normalized to [0, 1]",
                "planes": [p.plane for p in self.planes], "values": list(self.tag_values()),
                "fits": [p.to_dict() for p in self.planes]}


@dataclass(frozen=True)
class DarktableProfile:
    """One darktable noise profile with the fits it came from.

    ``maker`` and ``model`` as darktable matches them (EXIF maker substring,
    model string), the profile ``name`` (e.g. ``"EOS 5D iso 800"``), the
    ``iso``, the R, G, B ``fits``, a ``comment`` stored next to the model and
    ``notes`` on how the fits were made.
    """

    maker: str
    model: str
    name: str
    iso: float
    fits: tuple[VarianceFit, ...]
    comment: str = ""
    notes: tuple[str, ...] = field(default_factory=tuple)

    def entry(self) -> dict[str, Any]:
        """Return the profile entry: ``{"name", "iso", "a": [3], "b": [3]}``."""
        iso: float | int = int(self.iso) if float(self.iso).is_integer() else float(self.iso)
        return {"name": self.name, "iso": iso, "a": [float(f.slope) for f in self.fits],
                "b": [float(f.offset) for f in self.fits]}

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-compatible dict with the entry and the fits."""
        return {"maker": self.maker, "model": self.model, "comment": self.comment,
                "profile": self.entry(), "fits": [f.to_dict() for f in self.fits],
                "notes": list(self.notes)}


def _wls_line(x: np.ndarray, y: np.ndarray, w: np.ndarray, *, through_zero: bool
              ) -> tuple[float, float, np.ndarray]:
    """Weighted least squares y = s x + o; returns (s, o, covariance)."""
    if through_zero:
        sw = float(np.sum(w * x * x))
        s = float(np.sum(w * x * y) / sw)
        return s, 0.0, np.array([[1.0 / sw, 0.0], [0.0, 0.0]])
    A = np.stack([x, np.ones_like(x)], axis=1)
    AtW = A.T * w
    cov = np.linalg.inv(AtW @ A)
    s, o = cov @ (AtW @ y)
    return float(s), float(o), cov


def _plane_of(name: str) -> str:
    n = name.strip()
    if n[:1].upper() in ("R", "G", "B") and (len(n) == 1 or n[1:].lstrip("_").isalnum()):
        return n[:1].upper()
    return n


def _below_saturation(x: np.ndarray, sigma: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Mask of bins below the variance peak, when the variance collapses towards clipping.

    Unsaturated temporal variance grows with the signal; clipping makes it
    peak and fall.  As in EMVA 1288 (saturation at the variance maximum),
    bins above the peak of a running median of the variance are excluded,
    provided the variance beyond it falls clearly (below 80 % of the peak).
    """
    out = np.ones_like(ok)
    i = np.flatnonzero(ok)
    if i.size < 8:
        return out
    v = sigma[i] ** 2
    k = 7
    pad = np.pad(v, k // 2, mode="edge")
    med = np.median(np.lib.stride_tricks.sliding_window_view(pad, k), axis=1)
    p = int(np.argmax(med))
    if p < i.size - 1 and float(np.min(med[p:])) < 0.8 * float(med[p]):
        out[x > x[i[p]]] = False
    return out


def fit_variance_line(stack: StackNLF, channels: Sequence[int | str] | None = None, *,
                      min_count: int = 1000, min_intensity: float = 0.0,
                      max_intensity: float = 0.9, clip: float = 5.0,
                      nonnegative_offset: bool = False, plane: str | None = None) -> VarianceFit:
    """Fit ``σ² = slope · x + offset`` to a stack measurement's bins by weighted least squares.

    Parameters
    ----------
    stack : StackNLF
        Measurement from a linear raw stack; intensities in normalized units.
    channels : sequence of int or str, optional
        Channels (CFA sites) pooled into this fit; all when omitted.
    min_count : int
        Minimum pixels per bin.
    min_intensity, max_intensity : float
        Bin-centre range admitted (the outlier rejection and the variance
        peak remove any collapse towards saturation below it).
    clip : float
        Bins whose standardized residual exceeds this are rejected, one at a
        time and refitting, down to half of the bins.
    nonnegative_offset : bool
        Refit through the origin when the offset comes out negative.
    plane : str, optional
        Name for the result (default: the pooled channels' colour).

    Returns
    -------
    VarianceFit

    Raises
    ------
    InvalidInputError
        Not a StackNLF, unknown channel, or bad limits.
    EstimationError
        Fewer than 3 usable bins, or a span under 0.05 of the range.

    Notes
    -----
    A bin of ``n`` pixels from ``N`` frames has ``Var(σ̂²) ≈ 2 m² / (n (N − 1))``
    for model value ``m``: the weights, iterated on the model values (IRLS).
    Without ``n_frames`` only relative weights are known (no reduced χ²).
    """
    if not isinstance(stack, StackNLF):
        msg = f"expected a StackNLF (from a raw stack or session), got {type(stack).__name__}"
        raise InvalidInputError(msg)
    if not 0.0 <= min_intensity < max_intensity <= 1.0:
        msg = (f"need 0 <= min_intensity < max_intensity <= 1, got {min_intensity} and "
               f"{max_intensity}")
        raise InvalidInputError(msg)
    names = tuple(stack.channels)
    given = [names.index(c) if c in names else c for c in channels or range(len(names))]
    if not all(isinstance(i, int) and 0 <= i < len(names) for i in given):
        msg = f"unknown channel in {channels!r}; this stack has {names}"
        raise InvalidInputError(msg)
    idx = [int(i) for i in given]
    used_names = tuple(names[i] for i in idx)
    pname = plane or (_plane_of(used_names[0]) if used_names else "?")
    xs, ys, ns = [], [], []
    sat_drop = 0
    for i in idx:
        sig, cnt = stack.sigma[i], stack.count[i].astype(np.float64)
        ok = (stack.valid[i] & np.isfinite(sig) & (sig > 0) & (cnt >= min_count)
              & (stack.intensity >= min_intensity) & (stack.intensity <= max_intensity))
        sat_drop += int(ok.sum())
        ok &= _below_saturation(stack.intensity, sig, ok)
        sat_drop -= int(ok.sum())
        xs.append(stack.intensity[ok])
        ys.append(sig[ok] ** 2)
        ns.append(cnt[ok])
    x, y, n = (np.concatenate(v) if v else np.empty(0) for v in (xs, ys, ns))
    if x.size < 3 or np.ptp(x) < 0.05:
        msg = (f"plane {pname}: only {x.size} usable bins (valid, count >= {min_count}, "
               f"{min_intensity} <= I <= {max_intensity}) spanning "
               f"{np.ptp(x) if x.size else 0:.3f}; need at least 3 bins over 0.05 of the range "
               "-- use more frames, more illumination levels, or lower min_count")
        raise EstimationError(msg)
    dof_frames = max(stack.n_frames - 1, 0)
    nu = n * (dof_frames if dof_frames > 0 else 1.0)
    keep = np.ones(x.size, bool)
    # Start from relative weights on the measured variances, then IRLS with the
    # model values (floored, so a poor first line cannot produce infinite weights).
    floor = 1e-6 * float(np.max(y))
    s, o, cov = _wls_line(x, y, nu / np.maximum(y, floor) ** 2, through_zero=False)
    clamped = False
    for _ in range(x.size):
        for _irls in range(3):
            m = np.maximum(s * x + o, floor)
            w = nu / (2.0 * m * m)
            s, o, cov = _wls_line(x[keep], y[keep], w[keep], through_zero=False)
            clamped = False
            if nonnegative_offset and o < 0:
                s, o, cov = _wls_line(x[keep], y[keep], w[keep], through_zero=True)
                clamped = True
        m = np.maximum(s * x + o, floor)
        sd = np.sqrt(2.0 / nu) * m
        z = (y - m) / sd
        if dof_frames == 0:
            # Without frame counts, standardize by the robust spread of the residuals.
            rel = (y - m) / m
            mad = 1.4826 * np.median(np.abs(rel[keep] - np.median(rel[keep])))
            z = rel / max(mad, 1e-12)
        worst = np.where(keep, np.abs(z), -np.inf)
        k = int(np.argmax(worst))
        if worst[k] <= clip or keep.sum() <= max(3, x.size // 2):
            break
        keep[k] = False
    m = s * x[keep] + o
    rel = (y[keep] - m) / m
    dof = int(keep.sum()) - (1 if clamped else 2)
    chi2 = None
    if dof_frames > 0 and dof > 0:
        chi2 = float(np.sum(((y[keep] - m) / (np.sqrt(2.0 / nu[keep]) * m)) ** 2) / dof)
    # Parameter standard errors: scale the covariance by the reduced χ² when above 1
    # (extra scatter the sampling model does not explain), or by the residual scatter
    # when no frame count gives absolute weights.
    if dof_frames == 0:
        scale = float(np.sum(rel**2) / max(dof, 1)) / float(np.mean(2.0 / nu[keep]))
    else:
        scale = max(chi2 or 1.0, 1.0)
    se = np.sqrt(np.maximum(np.diag(cov) * scale, 0.0))
    return VarianceFit(plane=pname, channels=used_names, slope=s, offset=o,
                       slope_se=float(se[0]), offset_se=float(se[1]), n_bins=int(keep.sum()),
                       rejected_bins=int((~keep).sum()) + sat_drop,
                       intensity_range=(float(x[keep].min()), float(x[keep].max())),
                       rel_residual_rms=float(np.sqrt(np.mean(rel**2))), chi2_reduced=chi2,
                       offset_clamped=clamped)


def _group_planes(stack: StackNLF) -> list[tuple[str, list[int]]]:
    """Group the stack's channels by colour (R, G, B); other names stay alone."""
    groups: dict[str, list[int]] = {}
    for i, name in enumerate(stack.channels):
        groups.setdefault(_plane_of(name), []).append(i)
    order = {"R": 0, "G": 1, "B": 2}
    return sorted(groups.items(), key=lambda kv: (order.get(kv[0], 3), kv[1][0]))


def dng_noise_profile(stack: StackNLF, **fit_options: Any) -> DNGNoiseProfile:
    """Fit a DNG ``NoiseProfile`` (per colour plane ``N(x)² = S·x + O``) from a raw stack.

    CFA sites of one colour are pooled; the planes come in R, G, B order (one
    for monochrome).  ``fit_options`` go to :func:`fit_variance_line`, with
    ``nonnegative_offset`` True by default: a negative O would make N
    imaginary at black.
    """
    fit_options.setdefault("nonnegative_offset", True)
    fits = tuple(fit_variance_line(stack, idx, plane=p, **fit_options)
                 for p, idx in _group_planes(stack))
    return DNGNoiseProfile(fits)


def darktable_profile(stack: StackNLF, *, maker: str, model: str, iso: float,
                      name: str | None = None, comment: str = "", **fit_options: Any
                     ) -> DarktableProfile:
    """Fit a darktable noise profile (``σ² = a·x + b`` for R, G, B) from a raw stack.

    The stack's channels must be R, G, B (or CFA sites of those colours), or
    one monochrome channel (its fit then repeated for R, G and B, with a
    note).  ``maker`` and ``model`` as darktable reads them from EXIF; the
    ``name`` defaults to ``"<model> iso <iso>"``; ``fit_options`` go to
    :func:`fit_variance_line`.  An :class:`InvalidInputError` for an empty
    maker/model, a non-positive ISO or other channels.
    """
    if not str(maker).strip() or not str(model).strip():
        msg = "darktable profiles need a non-empty maker and model (as in the camera's EXIF)"
        raise InvalidInputError(msg)
    iso_v = float(iso) if isinstance(iso, int | float) else float("nan")
    if not np.isfinite(iso_v) or iso_v <= 0:
        msg = f"iso must be a positive number, got {iso!r}"
        raise InvalidInputError(msg)
    groups = dict(_group_planes(stack))
    if len(stack.channels) == 1:
        groups = {stack.channels[0]: [0]}
    elif not {"R", "G", "B"} <= set(groups):
        msg = (f"darktable profiles need R, G and B channels (or one monochrome channel); "
               f"this stack has {tuple(stack.channels)}")
        raise InvalidInputError(msg)
    fits, notes = rgb_fits({p: fit_variance_line(stack, idx, plane=p, **fit_options)
                            for p, idx in groups.items()
                            if len(groups) == 1 or p in ("R", "G", "B")})
    return DarktableProfile(maker=str(maker), model=str(model),
                            name=name or profile_name(model, iso_v), iso=iso_v, fits=fits,
                            comment=comment, notes=notes)


def rgb_fits(fits: dict[str, Any], what: str = "") -> tuple[tuple[Any, ...], tuple[str, ...]]:
    """Return the R, G, B fits of ``fits`` (colour -> fit), or its one mono fit as R, G, B.

    Returns the three fits and a note when one was repeated; raises
    :class:`InvalidInputError` (prefixed with ``what``) for other colours.
    """
    if {"R", "G", "B"} <= set(fits):
        return tuple(fits[c] for c in "RGB"), ()
    if len(fits) == 1:
        ((name, f),) = fits.items()
        return (tuple(dataclasses.replace(f, plane=c) for c in "RGB"),
                (f"monochrome ({name}): one fit repeated for R, G and B",))
    msg = f"{what}fits for {sorted(fits)}; expected R, G, B or one channel"
    raise InvalidInputError(msg)


def profile_name(model: str, iso: float) -> str:
    """Return darktable's profile name, ``"<model> iso <iso>"``."""
    return f"{model} iso {int(iso) if float(iso).is_integer() else f'{iso:g}'}"


def darktable_document(profiles: Sequence[DarktableProfile]) -> dict[str, Any]:
    """Assemble profiles into the structure darktable reads.

    Returns
    -------
    dict
        ``{"version": 0, "noiseprofiles": [{"maker": ..., "models": [{"model": ...,
        "profiles": [{"name", "iso", "a": [3], "b": [3]}, ...]}]}]}``, profiles of
        one model sorted by ISO.
    """
    makers: dict[str, dict[str, dict[str, Any]]] = {}
    for p in profiles:
        if not isinstance(p, DarktableProfile):
            msg = f"expected DarktableProfile entries, got {type(p).__name__}"
            raise InvalidInputError(msg)
        models = makers.setdefault(p.maker, {})
        m = models.setdefault(p.model, {"model": p.model, "profiles": []})
        if p.comment:
            m["comment"] = p.comment
        m["profiles"].append(p.entry())
    out = []
    for maker, models in makers.items():
        ms = []
        for m in models.values():
            m["profiles"].sort(key=lambda e: e["iso"])
            ms.append({k: m[k] for k in ("comment", "model", "profiles") if k in m})
        out.append({"maker": maker, "models": ms})
    return {"version": DARKTABLE_VERSION, "noiseprofiles": out}


def write_darktable(path: PathLike, profiles: Sequence[DarktableProfile], *,
                    protect: Sequence[PathLike] = ()) -> Path:
    """Write a ``noiseprofiles.json`` for darktable (atomically, never onto an input)."""
    return atomic_write_json(path, darktable_document(profiles), protect=tuple(protect))
