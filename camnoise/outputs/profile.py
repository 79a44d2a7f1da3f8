"""A camera's noise profile: darktable and DNG, per ISO, from photon-transfer fits.

σ²(x) = a·x + b, fitted by :func:`camnoise.stacks.ptc.fit_colours` for every source
(series, raw stack, EMVA session: :func:`stack_profile`), so the numbers agree.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from camnoise._atomic import atomic_write_json
from camnoise._typing import PathLike
from camnoise.errors import InvalidInputError
from camnoise.nlf import StackNLF
from camnoise.outputs.consumers import dng_camera, write_dng_noise_profile
from camnoise.outputs.export import (
    DarktableProfile,
    DNGNoiseProfile,
    VarianceFit,
    darktable_document,
    dng_document,
    profile_name,
    rgb_fits,
)
from camnoise.stacks.ptc import PhotonTransferFit, fit_colours, stack_points

__all__ = ["CameraProfile", "camera_profile", "check_dng_camera", "stack_profile",
           "variance_fit", "write_camera_profile"]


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

    ``darktable`` holds one DarktableProfile per ISO, ascending (none without a
    maker and model); ``dng`` and ``fits`` map each ISO (None if unknown) to its
    DNGNoiseProfile and {colour -> PhotonTransferFit}.
    """

    maker: str
    model: str
    darktable: tuple[DarktableProfile, ...]
    dng: dict[float | None, DNGNoiseProfile]
    fits: dict[float | None, dict[str, PhotonTransferFit]]

    def darktable_document(self) -> dict[str, Any]:
        """Return the ``noiseprofiles.json`` document (one maker, one model, every ISO)."""
        if not self.darktable:
            msg = ("a darktable profile needs the camera maker and model (as in its EXIF) and "
                   "the ISO")
            raise InvalidInputError(msg)
        return darktable_document(self.darktable)

    def dng_document(self) -> dict[str, Any]:
        """Return the ``dng_noiseprofile.json`` document (the tag values per ISO)."""
        camera = {k: v for k, v in (("maker", self.maker), ("model", self.model)) if v}
        return dng_document(self.dng, camera=camera)

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible summary."""
        return {"maker": self.maker, "model": self.model,
                "darktable": self.darktable_document() if self.darktable else None,
                "dng": self.dng_document(),
                "fits": {_iso_key(iso): {k: f.to_dict() for k, f in fs.items()}
                         for iso, fs in self.fits.items()}}


def _iso_key(iso: float | None) -> str:
    return "unknown" if iso is None else f"{iso:g}"


def camera_profile(colours: Mapping[Any, Mapping[str, PhotonTransferFit]], *,
                   maker: str = "", model: str = "", comment: str = "") -> CameraProfile:
    """Build darktable and DNG profiles from ISO -> {colour (R, G, B or mono) -> fit}.

    ``maker`` and ``model`` as in the raw files' EXIF; without them (or without
    an ISO) only the DNG profiles are made, which do not name the camera.
    """
    if not colours:
        msg = "a camera profile needs fits for at least one ISO"
        raise InvalidInputError(msg)
    named = bool(str(maker).strip() and str(model).strip())
    dt, dng = [], {}
    for iso in sorted(colours, key=lambda v: (v is None, v or 0.0)):
        fits = dict(colours[iso])
        where = f"ISO {iso:g}: " if iso is not None else ""
        rgb, notes = rgb_fits(fits, where)
        if named and iso is not None:
            dt.append(DarktableProfile(maker=str(maker), model=str(model),
                                       name=profile_name(model, iso), iso=float(iso),
                                       fits=tuple(variance_fit(f) for f in rgb),
                                       comment=comment, notes=notes))
        planes = rgb if not notes else list(fits.values())
        dng[None if iso is None else float(iso)] = DNGNoiseProfile(
            tuple(variance_fit(f, nonnegative=True) for f in planes))
    return CameraProfile(str(maker), str(model), tuple(dt), dng,
                         {k: dict(v) for k, v in colours.items()})


def stack_profile(stack: StackNLF, *, iso: float | None = None, maker: str = "",
                  model: str = "", comment: str = "") -> CameraProfile:
    """Fit the noise profile of one stack measurement as ``camnoise profile`` fits a series.

    ``stack`` is a linear raw stack or an EMVA 1288 session, fitted by
    :func:`~camnoise.stacks.ptc.fit_colours`; ``iso`` defaults to ``meta["iso"]``.
    """
    if iso is None and stack.meta.get("iso") is not None:
        iso = float(stack.meta["iso"])
    fits = fit_colours(stack_points(stack), iso=iso)
    return camera_profile({iso: fits}, maker=maker, model=model, comment=comment)


def check_dng_camera(template: PathLike, maker: str, model: str) -> None:
    """Refuse a DNG whose EXIF make or model is not the profile's camera.

    Case and surrounding spaces are ignored; a maker matches when one contains the
    other (EXIF makers carry suffixes such as "Corporation").
    """
    make_, model_ = (s.strip().lower() for s in dng_camera(template))
    want_make, want_model = maker.strip().lower(), model.strip().lower()
    make_ok = not make_ or (want_make in make_ or make_ in want_make)
    model_ok = not model_ or want_model in model_ or model_ in want_model
    if not (make_ok and model_ok):
        got = " ".join(s for s in dng_camera(template) if s) or "no camera"
        msg = (f"{template} is a DNG of {got!r}, not of the profiled camera "
               f"{maker} {model!r}: a profile in it would be used for the wrong sensor; "
               "pass a DNG of this camera, or --force")
        raise InvalidInputError(msg)


def write_camera_profile(profile: CameraProfile, out_dir: PathLike, *,
                         dng_template: PathLike | None = None,
                         protect: Sequence[PathLike] = ()) -> list[Path]:
    """Write ``noiseprofiles.json``, ``dng_noiseprofile.json`` and tagged DNG copies; the paths.

    ``dng_template`` is copied per ISO as ``<stem>.iso<ISO>.dng`` (needs exiftool).
    """
    out = Path(out_dir)
    guard = (*protect, *(() if dng_template is None else (dng_template,)))
    written = []
    if profile.darktable:
        written.append(atomic_write_json(out / "noiseprofiles.json",
                                         profile.darktable_document(), protect=guard))
    written.append(atomic_write_json(out / "dng_noiseprofile.json", profile.dng_document(),
                                     protect=guard))
    if dng_template is not None:
        stem = Path(dng_template).stem
        written += [write_dng_noise_profile(dng_template,
                                            out / f"{stem}.iso{_iso_key(iso)}.dng",
                                            p.tag_values(), protect=guard)
                    for iso, p in profile.dng.items()]
    return written
