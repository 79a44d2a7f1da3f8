"""camnoise's own estimator and exporters as plugin objects.

They are registered in camnoise's ``pyproject.toml`` like any third-party
plugin (``liu2006``; ``darktable``, ``dng``) and only wrap the public
functions of :mod:`camnoise.single` and :mod:`camnoise.outputs.export`.
The built-in readers are in :mod:`camnoise.io.formats`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from camnoise._typing import RNGLike
from camnoise.errors import InvalidInputError
from camnoise.nlf import NLF, PosteriorNLF, StackNLF

__all__ = ["DarktableExporter", "DngExporter", "Liu2006", "darktable", "dng", "liu2006"]


class Liu2006:
    """Liu et al. 2006 single-image MAP under the PCA prior, with emcee posterior."""

    api_version = 1
    summary = "Liu et al. (CVPR 2006) single-image MAP under a PCA prior; posterior by emcee"

    def __call__(self, image: Any, /, *, rng: RNGLike = None, options: Any = None) -> NLF:
        """Run :func:`camnoise.estimate_nlf` (``options``: an ``EstimateOptions``)."""
        from camnoise.single.estimate import estimate_nlf

        return estimate_nlf(image, rng=rng, options=options)

    def posterior(self, image: Any, /, *, rng: RNGLike = None, options: Any = None,
                  credibility: float = 0.9, progress: bool = False,
                  keep_draws: bool | None = None, sampler: Any = None) -> PosteriorNLF:
        """Run :func:`camnoise.sample_posterior` on the image.

        ``keep_draws`` (what the CLI passes) sets ``PosteriorOptions.keep_draws``
        of ``sampler`` (default ``PosteriorOptions()``).
        """
        from dataclasses import replace

        from camnoise.single.posterior import PosteriorOptions, sample_posterior

        if keep_draws is not None:
            sampler = replace(sampler or PosteriorOptions(), keep_draws=bool(keep_draws))
        return sample_posterior(image, credibility=credibility, rng=rng, options=options,
                                sampler=sampler, progress=progress)


def _fit_options(meta: dict[str, Any]) -> dict[str, Any]:
    return {k: meta.pop(k) for k in ("min_count", "max_intensity") if k in meta}


def _no_extra(name: str, meta: dict[str, Any]) -> None:
    if meta:
        msg = (f"the {name} exporter takes no option(s) {', '.join(sorted(meta))}; "
               "it takes maker, model, iso (darktable), min_count, max_intensity, protect")
        raise InvalidInputError(msg)


class _ProfileExporter:
    """What the two exporters share: the plugin attributes and the steps of a call.

    A call copies the options, takes ``protect`` out, turns the result into the
    exporter's profile (:meth:`profile`: a StackNLF is fitted, a profile is
    taken as it is), refuses any option left over and writes the profile.
    """

    api_version = 1
    kinds = ("StackNLF", "profile")
    suffix = ".json"
    label = ""

    def __call__(self, result: Any, path: Path, /, **meta: Any) -> Path:
        """Write ``result`` (a StackNLF, or the exporter's profile) to ``path``."""
        meta = dict(meta)
        protect = tuple(meta.pop("protect", ()))
        prof = self.profile(result, meta)
        _no_extra(self.label, meta)
        return self.write(path, prof, protect)

    def profile(self, result: Any, meta: dict[str, Any]) -> Any:
        """Return the profile of ``result``, taking the options it uses out of ``meta``."""
        raise NotImplementedError

    def write(self, path: Path, prof: Any, protect: tuple[Any, ...]) -> Path:
        """Write ``prof`` to ``path`` (never onto ``protect``); return the path."""
        raise NotImplementedError

    @staticmethod
    def _wrong_type(label: str, profile_type: str, result: Any) -> InvalidInputError:
        msg = f"the {label} exporter takes a StackNLF or {profile_type}, got {result!r}"
        return InvalidInputError(msg)


class DarktableExporter(_ProfileExporter):
    """darktable ``noiseprofiles.json`` (σ² = a·x + b per channel) from a stack."""

    summary = "darktable noiseprofiles.json (sigma^2 = a*x + b per channel)"
    label = "darktable"

    def profile(self, result: Any, meta: dict[str, Any]) -> Any:
        """Fit a StackNLF (with ``maker``, ``model``, ``iso``) or take a DarktableProfile."""
        from camnoise.outputs import export

        if isinstance(result, export.DarktableProfile):
            return result
        if not isinstance(result, StackNLF):
            raise self._wrong_type(self.label, "DarktableProfile", result)
        missing = [k for k in ("maker", "model", "iso") if meta.get(k) in (None, "")]
        if missing:
            msg = (f"the darktable exporter needs {', '.join(missing)} for a stack "
                   "(e.g. --maker Canon --model 'EOS 5D' --iso 800)")
            raise InvalidInputError(msg)
        fit = _fit_options(meta)
        return export.darktable_profile(result, maker=meta.pop("maker"), model=meta.pop("model"),
                                        iso=float(meta.pop("iso")), **fit)

    def write(self, path: Path, prof: Any, protect: tuple[Any, ...]) -> Path:
        """Write the profile as a darktable ``noiseprofiles.json``."""
        from camnoise.outputs import export

        return export.write_darktable(path, [prof], protect=protect)


class DngExporter(_ProfileExporter):
    """DNG ``NoiseProfile`` tag values (N(x)² = S·x + O per plane) as JSON, from a raw stack."""

    summary = "DNG NoiseProfile tag (N(x)^2 = S*x + O per plane) as JSON"
    label = "dng"

    def profile(self, result: Any, meta: dict[str, Any]) -> Any:
        """Fit a StackNLF or take a DNGNoiseProfile (camera identity options are ignored)."""
        from camnoise.outputs import export

        for k in ("maker", "model", "iso"):
            meta.pop(k, None)  # camera identity belongs in the DNG, not in the tag
        if isinstance(result, export.DNGNoiseProfile):
            return result
        if not isinstance(result, StackNLF):
            raise self._wrong_type(self.label, "DNGNoiseProfile", result)
        return export.dng_noise_profile(result, **_fit_options(meta))

    def write(self, path: Path, prof: Any, protect: tuple[Any, ...]) -> Path:
        """Write the profile's ``to_dict`` as JSON."""
        from camnoise._atomic import atomic_write_json

        return atomic_write_json(path, prof.to_dict(), protect=protect)


liu2006 = Liu2006()
darktable = DarktableExporter()
dng = DngExporter()
