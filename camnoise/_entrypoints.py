"""Plugins: camnoise's built-ins, and the entry points that add to or override them.

Each kind has a dict of built-ins in the module that uses it; an entry point in
the kind's group (:data:`GROUPS`) adds a plugin or replaces the built-in of its
name.  Entry points are read when a plugin is first asked for, never at import.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from importlib import metadata
from typing import Any

from camnoise._version import __version__
from camnoise.errors import CamnoiseWarning, PluginError

__all__ = ["GROUPS", "PLUGIN_API_VERSION", "Builtin", "PluginInfo", "clear_cache", "find",
           "infos", "names", "usable"]

#: The plugin API this camnoise provides; plugins declaring a higher one are refused.
PLUGIN_API_VERSION = 1
#: The entry-point groups, by kind.
GROUPS = {"estimator": "camnoise.estimators", "reader": "camnoise.readers",
          "exporter": "camnoise.exporters"}
#: What a plugin of each kind has besides being callable.
_ATTRIBUTES = {"estimator": (), "reader": ("suffixes", "magic"), "exporter": ("kinds", "suffix")}


@dataclass(frozen=True)
class PluginInfo:
    """One plugin: its name, where it comes from and whether it loads."""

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
        """``KIND plugin 'NAME' (package PKG VERSION)`` for messages."""
        return f"{self.kind} plugin {self.name!r} (package {self.package} {self.version})"


@dataclass(frozen=True)
class Builtin:
    """A built-in plugin: a function and the attributes its kind declares."""

    function: Callable[..., Any]
    summary: str
    suffixes: tuple[str, ...] = ()
    magic: tuple[bytes, ...] = ()
    kinds: tuple[str, ...] = ()
    suffix: str = ""
    posterior: Callable[..., Any] | None = None
    api_version = 1

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        """Call :attr:`function`."""
        return self.function(*args, **kwargs)


def _kind(kind: str) -> str:
    if kind not in GROUPS:
        msg = f"plugin kind must be one of {tuple(GROUPS)}, got {kind!r}"
        raise ValueError(msg)
    return kind


@functools.cache
def _entry_points(kind: str) -> dict[str, tuple[metadata.EntryPoint, PluginInfo]]:
    out: dict[str, tuple[metadata.EntryPoint, PluginInfo]] = {}
    for ep in sorted(metadata.entry_points(group=GROUPS[kind]), key=lambda e: e.name):
        if ep.name in out:  # two distributions claim one name: keep the first, sorted
            continue
        dist = ep.dist
        package, version = (dist.name, dist.version) if dist is not None else ("unknown",) * 2
        out[ep.name] = (ep, PluginInfo(ep.name, kind, ep.value, package, version))
    return out


@functools.cache
def _load(kind: str, name: str) -> Any:
    ep, info = _entry_points(kind)[name]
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
    needs = _ATTRIBUTES[kind]
    if not callable(obj) or not all(hasattr(obj, a) for a in needs):
        have = f" with {', '.join(needs)}" if needs else ""
        msg = f"{info.label()} is a {type(obj).__name__}, not a {kind}: it must be callable{have}"
        raise PluginError(msg)
    return obj


def clear_cache() -> None:
    """Forget discovered entry points and loaded plugins (after installing one)."""
    _entry_points.cache_clear()
    _load.cache_clear()


def _builtin_info(kind: str, name: str, obj: Any) -> PluginInfo:
    fn = getattr(obj, "function", obj)
    return PluginInfo(name, kind, f"{fn.__module__}:{fn.__qualname__}", "camnoise", __version__)


def names(kind: str, builtins: Mapping[str, Any]) -> list[str]:
    """Names of the plugins of ``kind``, built in or installed (nothing is imported)."""
    return sorted({*builtins, *_entry_points(_kind(kind))})


def find(kind: str, name: str, builtins: Mapping[str, Any]) -> tuple[PluginInfo, Any]:
    """Return the info and object of plugin ``name``: an entry point's, else the built-in.

    A broken entry point with a built-in of its name warns and gives the built-in.
    """
    eps = _entry_points(_kind(kind))
    if name in eps:
        try:
            return eps[name][1], _load(kind, name)
        except PluginError as exc:
            if name not in builtins:
                raise
            warnings.warn(f"{exc}; using camnoise's own {kind} {name!r}", CamnoiseWarning,
                          stacklevel=4)  # the caller of camnoise.plugins.run_estimator etc.
    if name in builtins:
        return _builtin_info(kind, name, builtins[name]), builtins[name]
    msg = (f"no {kind} plugin named {name!r}; installed: {', '.join(names(kind, builtins))} "
           "(list them with 'camnoise plugins')")
    raise PluginError(msg)


def infos(kind: str, builtins: Mapping[str, Any]) -> list[PluginInfo]:
    """Every plugin of ``kind`` by name (an installed one over its built-in), each loaded."""
    out = []
    eps = _entry_points(_kind(kind))
    for name in names(kind, builtins):
        if name not in eps:
            info, obj = _builtin_info(kind, name, builtins[name]), builtins[name]
        else:
            info = eps[name][1]
            try:
                obj = _load(kind, name)
            except PluginError as exc:  # listed as broken even where a built-in stands in
                out.append(replace(info, loaded=False, error=str(exc)))
                continue
        doc = (getattr(obj, "summary", None) or getattr(obj, "__doc__", None) or "").strip()
        out.append(replace(info, loaded=True, summary=doc.splitlines()[0] if doc else ""))
    return out


def usable(kind: str, builtins: Mapping[str, Any]) -> list[tuple[PluginInfo, Any]]:
    """Return the plugins of ``kind`` that load: installed ones first, then the built-ins."""
    out = []
    for name, (_, info) in _entry_points(_kind(kind)).items():
        try:
            out.append((info, _load(kind, name)))
        except PluginError:
            continue
    taken = {info.name for info, _ in out}
    return out + [(_builtin_info(kind, n, obj), obj) for n, obj in builtins.items()
                  if n not in taken]
