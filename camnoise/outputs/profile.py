"""A camera's noise profile from a photon-transfer series: darktable and DNG.

:func:`camera_profile` turns the per-ISO, per-colour photon-transfer fits of
a :class:`~camnoise.stacks.series.SeriesResult` into one darktable
``noiseprofiles.json`` entry (maker, model, one profile per ISO) and one DNG
``NoiseProfile`` per ISO; :func:`write_camera_profile` writes them (and, given
a DNG, a tagged copy per ISO).

Both formats use σ²(x) = a·x + b with x the linear raw signal above black,
normalized to ``white − black`` — the units of the fits.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from camnoise._atomic import atomic_write_json
from camnoise._typing import PathLike
from camnoise.errors import InvalidInputError
from camnoise.nlf import jsonable
from camnoise.outputs.export import (
    DarktableProfile,
    DNGNoiseProfile,
    VarianceFit,
    darktable_document,
)
from camnoise.stacks.ptc import PhotonTransferFit

__all__ = ["CameraProfile", "camera_profile", "variance_fit", "write_camera_profile"]


def variance_fit(fit: PhotonTransferFit, *, nonnegative: bool = False) -> VarianceFit:
    """Convert a photon-transfer fit for export (``nonnegative``: O clamped at 0, for DNG)."""
    clamped = nonnegative and fit.b < 0
    return VarianceFit(
        plane=fit.plane,
        channels=(fit.plane,),
        slope=fit.a,
        offset=0.0 if clamped else fit.b,
        slope_se=fit.a_se,
        offset_se=fit.b_se,
        n_bins=fit.n_points,
        rejected_bins=0,
        intensity_range=fit.fit_range,
        rel_residual_rms=fit.rel_residual_rms,
        chi2_reduced=fit.chi2_reduced,
        offset_clamped=clamped,
    )


@dataclass(frozen=True, eq=False)
class CameraProfile:
    """Noise profiles of one camera at every ISO of a series.

    Attributes
    ----------
    maker, model : str
        As darktable matches them (EXIF maker and model).
    darktable : tuple of DarktableProfile
        One per ISO, ascending.
    dng : dict
        ISO -> DNGNoiseProfile.
    fits : dict
        ISO -> {colour -> PhotonTransferFit}.
    """

    maker: str
    model: str
    darktable: tuple[DarktableProfile, ...]
    dng: dict[float, DNGNoiseProfile]
    fits: dict[float, dict[str, PhotonTransferFit]]

    def darktable_document(self) -> dict[str, Any]:
        """Return the ``noiseprofiles.json`` document (one maker, one model, every ISO)."""
        return darktable_document(self.darktable)

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible summary."""
        return {
            "maker": self.maker,
            "model": self.model,
            "darktable": self.darktable_document(),
            "dng": {f"{iso:g}": p.to_dict() for iso, p in self.dng.items()},
            "fits": {
                f"{iso:g}": {k: f.to_dict() for k, f in fs.items()}
                for iso, fs in self.fits.items()
            },
        }


def camera_profile(
    colours: dict[float, dict[str, PhotonTransferFit]],
    *,
    maker: str,
    model: str,
    comment: str = "",
) -> CameraProfile:
    """Build darktable and DNG profiles from per-ISO colour fits.

    Parameters
    ----------
    colours : dict
        ISO -> {"R", "G", "B" (or one monochrome channel) -> PhotonTransferFit},
        e.g. :attr:`camnoise.stacks.series.SeriesResult.colours`.
    maker, model : str
        Camera maker and model exactly as in the raw files' EXIF.
    comment : str
        Stored with the darktable model.

    Raises
    ------
    InvalidInputError
        Empty maker/model, no ISO, or fits that are neither R/G/B nor one channel.
    """
    if not str(maker).strip() or not str(model).strip():
        msg = "a camera profile needs the maker and model as the raw files' EXIF has them"
        raise InvalidInputError(msg)
    if not colours:
        msg = "a camera profile needs fits for at least one ISO"
        raise InvalidInputError(msg)
    dt: list[DarktableProfile] = []
    dng: dict[float, DNGNoiseProfile] = {}
    for iso in sorted(colours):
        fits = colours[iso]
        notes: list[str] = []
        if {"R", "G", "B"} <= set(fits):
            rgb = [fits[c] for c in ("R", "G", "B")]
            dng_planes = tuple(variance_fit(f, nonnegative=True) for f in rgb)
        elif len(fits) == 1:
            (f,) = fits.values()
            rgb = [dataclasses.replace(f, plane=c) for c in ("R", "G", "B")]
            dng_planes = (variance_fit(f, nonnegative=True),)
            notes.append(f"monochrome ({f.plane}): one fit repeated for R, G and B")
        else:
            msg = f"ISO {iso:g}: fits for {sorted(fits)}; expected R, G, B or one channel"
            raise InvalidInputError(msg)
        iso_txt = f"{int(iso)}" if float(iso).is_integer() else f"{iso:g}"
        dt.append(
            DarktableProfile(
                maker=str(maker),
                model=str(model),
                name=f"{model} iso {iso_txt}",
                iso=float(iso),
                fits=tuple(variance_fit(f) for f in rgb),
                comment=comment,
                notes=tuple(notes),
            )
        )
        dng[float(iso)] = DNGNoiseProfile(dng_planes)
    return CameraProfile(str(maker), str(model), tuple(dt), dng, dict(colours))


def write_camera_profile(
    profile: CameraProfile,
    out_dir: PathLike,
    *,
    dng_template: PathLike | None = None,
    protect: Sequence[PathLike] = (),
) -> list[Path]:
    """Write ``noiseprofiles.json``, ``dng_noiseprofile.json`` and, given a DNG, tagged copies.

    Parameters
    ----------
    profile : CameraProfile
    out_dir : str or Path
    dng_template : str or Path, optional
        A DNG to copy once per ISO as ``<stem>.iso<ISO>.dng`` with the
        ``NoiseProfile`` tag set (needs exiftool); the template is only read.
    protect : sequence of paths
        Inputs that must never be overwritten.

    Returns
    -------
    list of Path
        The files written.
    """
    out = Path(out_dir)
    guard = tuple(protect) + ((dng_template,) if dng_template is not None else ())
    written = [
        atomic_write_json(out / "noiseprofiles.json", profile.darktable_document(), protect=guard),
        atomic_write_json(
            out / "dng_noiseprofile.json",
            {f"{iso:g}": jsonable(p.to_dict()) for iso, p in profile.dng.items()},
            protect=guard,
        ),
    ]
    if dng_template is not None:
        from camnoise.outputs.consumers import write_dng_noise_profile

        stem = Path(dng_template).stem
        for iso, p in profile.dng.items():
            written.append(
                write_dng_noise_profile(
                    dng_template, out / f"{stem}.iso{iso:g}.dng", p.tag_values(), protect=guard
                )
            )
    return written
