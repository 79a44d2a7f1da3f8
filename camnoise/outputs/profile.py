"""A camera's noise profile from a photon-transfer series: darktable and DNG, per ISO.

σ²(x) = a·x + b, x the linear raw signal above black over ``white − black``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from camnoise._atomic import atomic_write_json
from camnoise._typing import PathLike
from camnoise.errors import InvalidInputError
from camnoise.nlf import jsonable
from camnoise.outputs.consumers import write_dng_noise_profile
from camnoise.outputs.export import (
    DarktableProfile,
    DNGNoiseProfile,
    VarianceFit,
    darktable_document,
    profile_name,
    rgb_fits,
)
from camnoise.stacks.ptc import PhotonTransferFit

__all__ = ["CameraProfile", "camera_profile", "variance_fit", "write_camera_profile"]


def variance_fit(fit: PhotonTransferFit, *, nonnegative: bool = False) -> VarianceFit:
    """Convert a photon-transfer fit for export (``nonnegative``: O clamped at 0, for DNG)."""
    clamped = nonnegative and fit.b < 0
    return VarianceFit(plane=fit.plane, channels=(fit.plane,), slope=fit.a,
                       offset=0.0 if clamped else fit.b, slope_se=fit.a_se, offset_se=fit.b_se,
                       n_bins=fit.n_points, rejected_bins=0, intensity_range=fit.fit_range,
                       rel_residual_rms=fit.rel_residual_rms, chi2_reduced=fit.chi2_reduced,
                       offset_clamped=clamped)


@dataclass(frozen=True, eq=False)
class CameraProfile:
    """Noise profiles of one camera (``maker``, ``model`` as in EXIF) at every ISO.

    ``darktable`` holds one DarktableProfile per ISO, ascending; ``dng`` and
    ``fits`` map each ISO to its DNGNoiseProfile and {colour -> PhotonTransferFit}.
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
        return {"maker": self.maker, "model": self.model,
                "darktable": self.darktable_document(),
                "dng": {f"{iso:g}": p.to_dict() for iso, p in self.dng.items()},
                "fits": {f"{iso:g}": {k: f.to_dict() for k, f in fs.items()}
                         for iso, fs in self.fits.items()}}


def camera_profile(colours: dict[float, dict[str, PhotonTransferFit]], *, maker: str,
                   model: str, comment: str = "") -> CameraProfile:
    """Build darktable and DNG profiles from ISO -> {colour (R, G, B or mono) -> fit}.

    ``maker`` and ``model`` as in the raw files' EXIF.
    """
    if not str(maker).strip() or not str(model).strip() or not colours:
        msg = ("a camera profile needs the maker and model as the raw files' EXIF has them, "
               "and fits for at least one ISO")
        raise InvalidInputError(msg)
    dt, dng = [], {}
    for iso in sorted(colours):
        rgb, notes = rgb_fits(colours[iso], f"ISO {iso:g}: ")
        dt.append(DarktableProfile(maker=str(maker), model=str(model),
                                   name=profile_name(model, iso), iso=float(iso),
                                   fits=tuple(variance_fit(f) for f in rgb), comment=comment,
                                   notes=notes))
        planes = rgb if not notes else list(colours[iso].values())
        dng[float(iso)] = DNGNoiseProfile(tuple(variance_fit(f, nonnegative=True)
                                                for f in planes))
    return CameraProfile(str(maker), str(model), tuple(dt), dng, dict(colours))


def write_camera_profile(profile: CameraProfile, out_dir: PathLike, *,
                         dng_template: PathLike | None = None,
                         protect: Sequence[PathLike] = ()) -> list[Path]:
    """Write ``noiseprofiles.json``, ``dng_noiseprofile.json`` and tagged DNG copies; the paths.

    ``dng_template`` is copied per ISO as ``<stem>.iso<ISO>.dng`` (needs exiftool).
    """
    out = Path(out_dir)
    guard = (*protect, *(() if dng_template is None else (dng_template,)))
    written = [
        atomic_write_json(out / "noiseprofiles.json", profile.darktable_document(),
                          protect=guard),
        atomic_write_json(out / "dng_noiseprofile.json",
                          {f"{iso:g}": jsonable(p.to_dict()) for iso, p in profile.dng.items()},
                          protect=guard),
    ]
    if dng_template is not None:
        stem = Path(dng_template).stem
        written += [write_dng_noise_profile(dng_template, out / f"{stem}.iso{iso:g}.dng",
                                            p.tag_values(), protect=guard)
                    for iso, p in profile.dng.items()]
    return written
