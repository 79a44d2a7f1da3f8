"""Plugins: estimators, readers and exporters found through entry points.

camnoise looks for three entry-point groups (``importlib.metadata``):

``camnoise.estimators``
    ``NAME = module:object``; the object is an :class:`Estimator`, called as
    ``estimator(image, *, rng, options) -> NLF`` and optionally offering
    ``estimator.posterior(image, *, rng, options, credibility, progress,
    **extra) -> PosteriorNLF`` (the CLI passes ``keep_draws`` in ``extra``).
    ``NAME`` is what ``--method NAME`` selects.
``camnoise.readers``
    A :class:`Reader`: it claims file ``suffixes`` and/or leading ``magic``
    bytes and is called as ``reader(path, **options) -> Frame``.
``camnoise.exporters``
    An :class:`Exporter`: it declares the result ``kinds`` it takes (among
    :data:`RESULT_KINDS`) and is called as ``exporter(result, path, **meta)
    -> Path``.

camnoise's own estimator, readers and exporters are registered the same way,
in its ``pyproject.toml``.  Discovery is lazy: the entry points are read the
first time a plugin is asked for, never at ``import camnoise``, and a plugin's
module is imported only when that plugin is used (or listed by
:func:`list_plugins`).  A plugin that cannot be imported, declares a newer
plugin API, returns the wrong type or raises something other than a
:class:`~camnoise.errors.CamnoiseError` gives a :class:`PluginError` naming
the plugin and its package; the other plugins are unaffected.

Every plugin object may set ``api_version`` (default 1); one above
:data:`PLUGIN_API_VERSION` is refused.  ``summary`` (one line) is shown by
``camnoise plugins``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from camnoise._typing import RNGLike
from camnoise.errors import CamnoiseError
from camnoise.nlf import NLF, PosteriorNLF

__all__ = [
    "GROUPS",
    "PLUGIN_API_VERSION",
    "RESULT_KINDS",
    "Estimator",
    "Exporter",
    "PluginError",
    "PluginInfo",
    "Reader",
    "clear_cache",
    "get_estimator",
    "get_exporter",
    "list_plugins",
    "load_plugin",
    "names",
    "readers",
    "result_kind",
    "run_estimator",
    "run_exporter",
    "run_posterior",
]

#: The plugin API this camnoise provides; plugins declaring a higher one are refused.
PLUGIN_API_VERSION = 1
#: The entry-point groups, by short name.
GROUPS = {
    "estimator": "camnoise.estimators",
    "reader": "camnoise.readers",
    "exporter": "camnoise.exporters",
}
#: Result kinds an exporter may declare: a stack measurement, a single-image
#: NLF, or an already fitted camera profile (e.g. a ``DarktableProfile``).
RESULT_KINDS = ("StackNLF", "NLF", "profile")


class PluginError(CamnoiseError):
    """A plugin is missing, cannot be loaded, or misbehaved (the message names it)."""


# --------------------------------------------------------------------------- protocols
@runtime_checkable
class Estimator(Protocol):
    """An NLF estimator: ``estimator(image, *, rng, options) -> NLF``.

    ``image`` is a float array in normalized units (``(M, N)`` or
    ``(M, N, C)``) or a :class:`camnoise.io.Frame`; ``rng`` an int, Generator
    or None; ``options`` the estimator's own options object or None for its
    defaults.  The NLF is on the shared 256-bin grid
    (:func:`camnoise.nlf.bin_centers`); ``valid`` marks the bins the data
    support.  An estimator may also define ``posterior(image, *, rng,
    options, credibility, progress, **extra) -> PosteriorNLF``.
    """

    def __call__(self, image: Any, /, *, rng: RNGLike, options: Any) -> NLF:
        """Estimate the NLF of ``image``."""
        ...


@runtime_checkable
class Reader(Protocol):
    """An image reader: ``reader(path, **options) -> Frame``.

    ``suffixes`` (lower case, with the dot) and ``magic`` (leading bytes of
    the file) say which files it claims.  ``options`` are those of
    :func:`camnoise.io.read_image` (``bit_depth``, ``raw_mode``,
    ``nonfinite``); a reader ignores the ones that do not apply to it.
    """

    suffixes: tuple[str, ...]
    magic: tuple[bytes, ...]

    def __call__(self, path: Path, /, **options: Any) -> Any:
        """Read ``path`` into a :class:`camnoise.io.Frame`."""
        ...


@runtime_checkable
class Exporter(Protocol):
    """An exporter: ``exporter(result, path, **meta) -> Path`` (the file written).

    ``kinds`` lists the result kinds it takes (:data:`RESULT_KINDS`);
    ``suffix`` is the file suffix it writes by default.  It writes atomically
    and never onto an input (:mod:`camnoise._atomic`).
    """

    kinds: tuple[str, ...]
    suffix: str

    def __call__(self, result: Any, path: Path, /, **meta: Any) -> Path:
        """Write ``result`` to ``path``."""
        ...


_PROTOCOLS: dict[str, Any] = {"estimator": Estimator, "reader": Reader, "exporter": Exporter}


# --------------------------------------------------------------------------- discovery
@dataclass(frozen=True)
class PluginInfo:
    """One registered plugin: where it comes from and whether it loads."""

    name: str
    kind: str
    value: str
    package: str
    version: str
    loaded: bool | None = None
    error: str = ""
    summary: str = ""

    @property
    def group(self) -> str:
        """The entry-point group, e.g. ``camnoise.estimators``."""
        return GROUPS[self.kind]

    def to_dict(self) -> dict[str, Any]:
        """Plain-type dict for JSON."""
        return {"name": self.name, "group": self.group, "value": self.value,
                "package": self.package, "version": self.version, "loaded": self.loaded,
                "error": self.error, "summary": self.summary}

    def label(self) -> str:
        """``'NAME' (package PKG VERSION)`` for messages."""
        return f"{self.kind} plugin {self.name!r} (package {self.package} {self.version})"


def _kind(kind: str) -> str:
    if kind not in GROUPS:
        msg = f"plugin kind must be one of {tuple(GROUPS)}, got {kind!r}"
        raise ValueError(msg)
    return kind


@functools.cache
def _entry_points(kind: str) -> dict[str, tuple[metadata.EntryPoint, PluginInfo]]:
    out: dict[str, tuple[metadata.EntryPoint, PluginInfo]] = {}
    for ep in sorted(metadata.entry_points(group=GROUPS[kind]), key=lambda e: e.name):
        dist = getattr(ep, "dist", None)
        package = dist.metadata["Name"] if dist is not None else "unknown"
        version = dist.version if dist is not None else "unknown"
        if ep.name in out:
            # Two distributions claim one name (e.g. a stale copy): keep the first, sorted.
            continue
        out[ep.name] = (ep, PluginInfo(ep.name, kind, ep.value, str(package), str(version)))
    return out


def clear_cache() -> None:
    """Forget discovered entry points and loaded plugins (after installing one)."""
    _entry_points.cache_clear()
    _load.cache_clear()


def names(kind: str) -> list[str]:
    """Names of the registered plugins of ``kind`` (nothing is imported)."""
    return list(_entry_points(_kind(kind)))


def _info(kind: str, name: str) -> tuple[metadata.EntryPoint, PluginInfo]:
    eps = _entry_points(_kind(kind))
    if name not in eps:
        have = ", ".join(eps) or "none"
        msg = (f"no {kind} plugin named {name!r}; installed: {have} "
               "(list them with 'camnoise plugins')")
        raise PluginError(msg)
    return eps[name]


@functools.cache
def _load(kind: str, name: str) -> Any:
    ep, info = _info(kind, name)
    try:
        obj = ep.load()
    except Exception as exc:
        msg = f"{info.label()} failed to import: {type(exc).__name__}: {exc}"
        raise PluginError(msg) from exc
    api = getattr(obj, "api_version", 1)
    if not isinstance(api, int) or api > PLUGIN_API_VERSION:
        msg = (f"{info.label()} needs plugin API {api!r}; this camnoise provides "
               f"{PLUGIN_API_VERSION} (upgrade camnoise or install an older plugin)")
        raise PluginError(msg)
    if not isinstance(obj, _PROTOCOLS[kind]):
        msg = (f"{info.label()} is a {type(obj).__name__}, not a {kind}: it must match "
               f"camnoise.plugins.{_PROTOCOLS[kind].__name__}")
        raise PluginError(msg)
    return obj


def load_plugin(kind: str, name: str) -> Any:
    """Import and return plugin ``name`` of ``kind``; :class:`PluginError` if it fails."""
    return _load(_kind(kind), name)


def list_plugins(kinds: tuple[str, ...] = tuple(GROUPS)) -> list[PluginInfo]:
    """Every registered plugin, each loaded to say whether it works."""
    out = []
    for kind in kinds:
        for name, (_, info) in _entry_points(_kind(kind)).items():
            try:
                obj = _load(kind, name)
            except PluginError as exc:
                out.append(_replace(info, loaded=False, error=str(exc)))
                continue
            doc = getattr(obj, "summary", None) or (getattr(obj, "__doc__", None) or "")
            line = doc.strip().splitlines()[0] if doc.strip() else ""
            out.append(_replace(info, loaded=True, summary=line))
    return out


def _replace(info: PluginInfo, **kw: Any) -> PluginInfo:
    from dataclasses import replace

    return replace(info, **kw)


# --------------------------------------------------------------------------- use
def _call(kind: str, name: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    try:
        return fn(*args, **kwargs)
    except (CamnoiseError, Warning):
        raise  # bad data and failed estimates keep their own message; so do warnings as errors
    except Exception as exc:
        _, info = _info(kind, name)
        msg = f"{info.label()} raised {type(exc).__name__}: {exc}"
        raise PluginError(msg) from exc


def _check_type(kind: str, name: str, value: Any, expected: Any, what: str) -> Any:
    if not isinstance(value, expected):
        _, info = _info(kind, name)
        msg = f"{info.label()} returned a {type(value).__name__}, expected {what}"
        raise PluginError(msg)
    return value


def get_estimator(name: str) -> Estimator:
    """Return the estimator plugin ``name`` (e.g. ``"liu2006"``)."""
    return _load("estimator", name)  # type: ignore[no-any-return]


def run_estimator(name: str, image: Any, *, rng: RNGLike = None, options: Any = None) -> NLF:
    """Run estimator ``name`` on ``image`` and check that it returns an NLF.

    Raises
    ------
    PluginError
        The plugin is missing, fails to import, raises an exception that is
        not a :class:`~camnoise.errors.CamnoiseError`, or returns anything but
        an :class:`~camnoise.nlf.NLF` with finite σ.
    """
    est = get_estimator(name)
    nlf = _check_type("estimator", name, _call("estimator", name, est, image, rng=rng,
                                               options=options), NLF, "an NLF")
    if not np.all(np.isfinite(nlf.sigma)):
        _, info = _info("estimator", name)
        msg = f"{info.label()} returned an NLF with non-finite σ"
        raise PluginError(msg)
    return nlf


def run_posterior(name: str, image: Any, *, rng: RNGLike = None, options: Any = None,
                  credibility: float = 0.9, progress: bool = False,
                  **extra: Any) -> PosteriorNLF:
    """Run the posterior of estimator ``name``; :class:`PluginError` if it has none.

    ``extra`` keywords (e.g. ``keep_draws=True``) go to the plugin's
    ``posterior`` as they are.
    """
    est = get_estimator(name)
    post = getattr(est, "posterior", None)
    if post is None:
        _, info = _info("estimator", name)
        msg = (f"{info.label()} offers no posterior; use 'estimate' without --uncertainty, "
               "or --method liu2006")
        raise PluginError(msg)
    res = _call("estimator", name, post, image, rng=rng, options=options,
                credibility=credibility, progress=progress, **extra)
    return _check_type("estimator", name, res, PosteriorNLF,  # type: ignore[no-any-return]
                       "a PosteriorNLF")


def get_exporter(name: str) -> Exporter:
    """Return the exporter plugin ``name`` (e.g. ``"darktable"``)."""
    return _load("exporter", name)  # type: ignore[no-any-return]


def result_kind(result: Any) -> str:
    """Return the kind of ``result`` among :data:`RESULT_KINDS`."""
    from camnoise.nlf import StackNLF

    if isinstance(result, StackNLF):
        return "StackNLF"
    if isinstance(result, NLF):
        return "NLF"
    return "profile"


def run_exporter(name: str, result: Any, path: Path, **meta: Any) -> Path:
    """Write ``result`` with exporter ``name``; refuses a kind it does not declare."""
    exp = get_exporter(name)
    kind = result_kind(result)
    if kind not in tuple(exp.kinds):
        _, info = _info("exporter", name)
        msg = (f"{info.label()} takes {', '.join(exp.kinds)}, got a {kind} "
               f"({type(result).__name__})")
        raise PluginError(msg)
    out = _call("exporter", name, exp, result, Path(path), **meta)
    return _check_type("exporter", name, out, Path, "the Path written")  # type: ignore[no-any-return]


def readers() -> list[tuple[PluginInfo, Reader]]:
    """Return the reader plugins that load, with their info; broken ones are skipped.

    A broken reader must not stop camnoise from reading the formats other
    readers handle; :func:`list_plugins` reports it.
    """
    out = []
    for name, (_, info) in _entry_points("reader").items():
        try:
            out.append((info, _load("reader", name)))
        except PluginError:
            continue
    return out
