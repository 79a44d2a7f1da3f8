"""Camera-profile exports: Adobe DNG ``NoiseProfile`` and darktable ``noiseprofiles.json``.

Both model raw noise as variance linear in the signal (``N(x)² = S·x + O`` per DNG
plane, ``σ²(x) = a·x + b`` per darktable channel), ``x`` the normalized linear raw
signal; the fits come from :func:`camnoise.stacks.ptc.fit_colours`.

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

from camnoise._atomic import atomic_write_json
from camnoise._typing import PathLike
from camnoise.errors import InvalidInputError
from camnoise.nlf import jsonable

__all__ = ["DARKTABLE_VERSION", "DNG_MODEL", "DNGNoiseProfile", "DarktableProfile",
           "VarianceFit", "darktable_document", "dng_document", "profile_name", "rgb_fits",
           "write_darktable"]

DARKTABLE_VERSION = 0
"""File version darktable's ``noiseprofiles.c`` accepts (``DT_NOISE_PROFILE_VERSION``)."""
DNG_MODEL = "N(x)^2 = S*x + O, x linear raw above black over white - black"


@dataclass(frozen=True)
class VarianceFit:
    """A fit ``σ² = slope · x + offset`` of one plane, as a profile stores it.

    Attributes
    ----------
    plane, channels : str, tuple of str
        Plane (colour) name and the stack channels (CFA sites) pooled into it.
    slope, offset, slope_se, offset_se : float
        S (DNG) or a (darktable), O or b, and their standard errors: variance
        per unit signal and at zero signal, normalized units.
    n_bins, rejected_bins : int
        Photon-transfer points used, and points left out.
    intensity_range : tuple of float
        Lowest and highest level used (above black).
    rel_residual_rms : float
        RMS of (measured − fitted) / fitted variance over the used points.
    chi2_reduced : float or None
        Reduced χ² with the sampling weights.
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

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-compatible dict with the tag values and the fits."""
        return {"tag": "NoiseProfile", "tag_id": 51041, "model": DNG_MODEL,
                "planes": [p.plane for p in self.planes], "values": list(self.tag_values()),
                "fits": [p.to_dict() for p in self.planes]}


@dataclass(frozen=True)
class DarktableProfile:
    """One darktable noise profile with the fits it came from.

    ``maker`` and ``model`` as darktable matches them, the profile ``name``, ``iso``, the
    R, G, B ``fits``, a ``comment`` and ``notes`` on how the fits were made.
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
    """Assemble profiles into the structure darktable reads, one model's sorted by ISO.

    ``{"version": 0, "noiseprofiles": [{"maker": ..., "models": [{"model": ...,
    "profiles": [{"name", "iso", "a": [3], "b": [3]}, ...]}]}]}``.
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


def dng_document(profiles: dict[float | None, DNGNoiseProfile], *,
                 camera: dict[str, str] | None = None) -> dict[str, Any]:
    """Return the ``dng_noiseprofile.json`` document: the tag values per ISO.

    ``{"tag": "NoiseProfile", "tag_id": 51041, "model": ..., "camera": {...},
    "profiles": [{"iso", "planes", "values", "fits"}, ...]}``, ascending ISO
    (``None`` where unknown); what ``camnoise profile`` and ``stack --dng`` write.
    """
    entries = [{"iso": None if iso is None else (int(iso) if float(iso).is_integer() else iso),
                **{k: v for k, v in p.to_dict().items() if k in ("planes", "values", "fits")}}
               for iso, p in sorted(profiles.items(), key=lambda kv: (kv[0] is None, kv[0] or 0))]
    return jsonable({"tag": "NoiseProfile", "tag_id": 51041, "model": DNG_MODEL,
                     "camera": dict(camera or {}), "profiles": entries})


def write_darktable(path: PathLike, profiles: Sequence[DarktableProfile], *,
                    protect: Sequence[PathLike] = ()) -> Path:
    """Write a ``noiseprofiles.json`` for darktable (atomically, never onto an input)."""
    return atomic_write_json(path, darktable_document(profiles), protect=tuple(protect))
