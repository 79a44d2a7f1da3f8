"""Estimator and exporter plugins: camnoise's own, and those installed by entry point.

Built-ins: :data:`ESTIMATORS` (``liu2006``), :data:`EXPORTERS` (``darktable``, ``dng``);
an entry point ``NAME = module:object`` in ``camnoise.estimators``, ``camnoise.readers``
or ``camnoise.exporters`` adds or replaces one (``docs/plugins.md``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from camnoise import _entrypoints
from camnoise._atomic import atomic_write_json
from camnoise._entrypoints import GROUPS, PLUGIN_API_VERSION, Builtin, PluginInfo, clear_cache
from camnoise._typing import RNGLike
from camnoise.errors import CamnoiseError, InvalidInputError, PluginError
from camnoise.io.readers import READERS
from camnoise.nlf import NLF, PosteriorNLF, StackNLF
from camnoise.outputs import profile
from camnoise.single import estimate, posterior

__all__ = ["ESTIMATORS", "EXPORTERS", "GROUPS", "PLUGIN_API_VERSION", "RESULT_KINDS",
           "PluginError", "PluginInfo", "clear_cache", "get_estimator", "get_exporter",
           "list_plugins", "names", "result_kind", "run_estimator", "run_exporter",
           "run_posterior"]

#: Result kinds an exporter may declare: a stack measurement, a single-image
#: NLF, or an already fitted camera profile (a ``CameraProfile``).
RESULT_KINDS = ("StackNLF", "NLF", "profile")


def _liu2006(image: Any, /, *, rng: RNGLike = None, options: Any = None) -> NLF:
    return estimate.estimate_nlf(image, rng=rng, options=options)


def _liu2006_posterior(image: Any, /, *, rng: RNGLike = None, options: Any = None,
                       credibility: float = 0.9, progress: bool = False,
                       keep_draws: bool | None = None, sampler: Any = None) -> PosteriorNLF:
    if keep_draws is not None:  # what the CLI passes: PosteriorOptions.keep_draws
        sampler = replace(sampler or posterior.PosteriorOptions(), keep_draws=bool(keep_draws))
    return posterior.sample_posterior(image, credibility=credibility, rng=rng, options=options,
                            sampler=sampler, progress=progress)


def _profile_of(name: str, result: Any, maker: Any = None, model: Any = None, iso: Any = None,
                **unknown: Any) -> profile.CameraProfile:
    """Return the camera profile a built-in exporter writes: given, or fitted from a stack."""
    if unknown:
        msg = f"the {name} exporter takes maker, model and iso; got {', '.join(sorted(unknown))}"
        raise InvalidInputError(msg)
    if isinstance(result, profile.CameraProfile):
        return result
    if isinstance(result, StackNLF):
        return profile.stack_profile(result, iso=None if iso is None else float(iso),
                                     maker=str(maker or ""), model=str(model or ""))
    msg = (f"the {name} exporter takes a StackNLF or a CameraProfile, got a "
           f"{type(result).__name__}")
    raise InvalidInputError(msg)


def _darktable(result: Any, path: Path, /, *, protect: Any = (), **camera: Any) -> Path:
    prof = _profile_of("darktable", result, **camera)
    if not prof.darktable:
        missing = [k for k in ("maker", "model", "iso") if camera.get(k) in (None, "")]
        msg = (f"the darktable exporter needs {', '.join(missing) or 'maker, model and iso'} "
               "for a stack (e.g. --maker Canon --model 'EOS 5D' --iso 800)")
        raise InvalidInputError(msg)
    return atomic_write_json(path, prof.darktable_document(), protect=tuple(protect))


def _dng(result: Any, path: Path, /, *, protect: Any = (), **camera: Any) -> Path:
    prof = _profile_of("dng", result, **camera)
    return atomic_write_json(path, prof.dng_document(), protect=tuple(protect))


#: The built-in estimators by name; estimator plugins add to them or replace one.
ESTIMATORS: dict[str, Builtin] = {
    "liu2006": Builtin(
        _liu2006,
        "Liu et al. (CVPR 2006) single-image MAP under a PCA prior; posterior by ensemble MCMC",
        posterior=_liu2006_posterior),
}
#: The built-in exporters by name; exporter plugins add to them or replace one.
EXPORTERS: dict[str, Builtin] = {
    "darktable": Builtin(_darktable, "darktable noiseprofiles.json (sigma^2 = a*x + b per "
                         "channel)", kinds=("StackNLF", "profile"), suffix=".json"),
    "dng": Builtin(_dng, "DNG NoiseProfile tag (N(x)^2 = S*x + O per plane) as JSON",
                   kinds=("StackNLF", "profile"), suffix=".json"),
}
_BUILTINS = {"estimator": ESTIMATORS, "reader": READERS, "exporter": EXPORTERS}


def names(kind: str) -> list[str]:
    """Names of the plugins of ``kind`` (``"estimator"``, ``"reader"``, ``"exporter"``)."""
    return _entrypoints.names(kind, _BUILTINS.get(kind, {}))


def list_plugins(kinds: tuple[str, ...] = tuple(GROUPS)) -> list[PluginInfo]:
    """Every plugin of ``kinds``, built in or installed, each loaded to say whether it works."""
    return [info for kind in kinds for info in _entrypoints.infos(kind, _BUILTINS.get(kind, {}))]


def _find(kind: str, name: str) -> tuple[PluginInfo, Any]:
    return _entrypoints.find(kind, name, _BUILTINS[kind])


def _call(info: PluginInfo, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    try:
        return fn(*args, **kwargs)
    except (CamnoiseError, Warning):
        raise  # bad data and failed estimates keep their own message; so do warnings as errors
    except Exception as exc:
        msg = f"{info.label()} raised {type(exc).__name__}: {exc}"
        raise PluginError(msg) from exc


def _returned(info: PluginInfo, value: Any, expected: type, what: str) -> Any:
    if not isinstance(value, expected):
        msg = f"{info.label()} returned a {type(value).__name__}, expected {what}"
        raise PluginError(msg)
    return value


def get_estimator(name: str) -> Any:
    """Return the estimator ``name`` (e.g. ``"liu2006"``); :class:`PluginError` if none loads."""
    return _find("estimator", name)[1]


def run_estimator(name: str, image: Any, *, rng: RNGLike = None, options: Any = None) -> NLF:
    """Run estimator ``name`` on ``image`` and check that it returns an NLF with finite σ.

    A :class:`PluginError` when the plugin is missing, fails to import, raises an exception
    that is not a :class:`~camnoise.errors.CamnoiseError`, or returns anything else.
    """
    info, est = _find("estimator", name)
    nlf = _returned(info, _call(info, est, image, rng=rng, options=options), NLF, "an NLF")
    if not np.all(np.isfinite(nlf.sigma)):
        msg = f"{info.label()} returned an NLF with non-finite σ"
        raise PluginError(msg)
    return nlf  # type: ignore[no-any-return]


def run_posterior(name: str, image: Any, *, rng: RNGLike = None, options: Any = None,
                  credibility: float = 0.9, progress: bool = False,
                  **extra: Any) -> PosteriorNLF:
    """Run the posterior of estimator ``name``; :class:`PluginError` if it has none.

    ``extra`` keywords (e.g. ``keep_draws=True``) go to the plugin's
    ``posterior`` as they are.
    """
    info, est = _find("estimator", name)
    sample = getattr(est, "posterior", None)
    if sample is None:
        msg = (f"{info.label()} offers no posterior; use 'estimate' without --uncertainty, "
               "or --method liu2006")
        raise PluginError(msg)
    res = _call(info, sample, image, rng=rng, options=options, credibility=credibility,
                progress=progress, **extra)
    return _returned(info, res, PosteriorNLF, "a PosteriorNLF")  # type: ignore[no-any-return]


def get_exporter(name: str) -> Any:
    """Return the exporter ``name`` (e.g. ``"darktable"``); :class:`PluginError` if none loads."""
    return _find("exporter", name)[1]


def result_kind(result: Any) -> str:
    """Return the kind of ``result`` among :data:`RESULT_KINDS`."""
    if isinstance(result, StackNLF):
        return "StackNLF"
    return "NLF" if isinstance(result, NLF | PosteriorNLF) else "profile"


def run_exporter(name: str, result: Any, path: Path, **meta: Any) -> Path:
    """Write ``result`` with exporter ``name``; refuses a kind it does not declare."""
    info, exp = _find("exporter", name)
    kind = result_kind(result)
    if kind not in tuple(exp.kinds):
        msg = (f"{info.label()} takes {', '.join(exp.kinds)}, got a {kind} "
               f"({type(result).__name__})")
        if kind == "NLF" and "StackNLF" in tuple(exp.kinds):
            msg += ("; a single-image NLF describes a developed image (demosaiced, "
                    "tone-mapped), not σ² = a·x + b of the linear raw signal that a camera "
                    "profile holds: fit one from raw frames ('camnoise stack RAW... --dng', "
                    "'camnoise profile SESSION') and export that")
        raise PluginError(msg)
    out = _call(info, exp, result, Path(path), **meta)
    return _returned(info, out, Path, "the Path written")  # type: ignore[no-any-return]
