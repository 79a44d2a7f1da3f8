"""Shared frozen result types: :class:`NLF`, :class:`NoiseSamples`, :class:`StackNLF`, ...

Each type checks its shapes, grid and dtypes on construction (an InvalidInputError
names the field).  Units: normalized, [0, 1]; every NLF lives on one grid of
``N_BINS = 256`` bins with centres ``(k + 0.5) / 256``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from camnoise.errors import InvalidInputError

__all__ = ["NLF", "N_BINS", "RESULT_TYPES", "SCHEMA_VERSION", "FrozenResult", "NoiseSamples",
           "PosteriorNLF", "StackNLF", "bin_centers", "bin_index", "expect_dict", "jsonable"]

N_BINS = 256
SCHEMA_VERSION = 1


def bin_centers(n_bins: int = N_BINS) -> np.ndarray:
    """Return the NLF grid: ``n_bins`` bin centres ``(k + 0.5) / n_bins``, shape (n_bins,).

    Examples
    --------
    >>> bin_centers(4).tolist()
    [0.125, 0.375, 0.625, 0.875]
    """
    return (np.arange(n_bins, dtype=np.float64) + 0.5) / n_bins


def bin_index(intensity: np.ndarray, n_bins: int = N_BINS) -> np.ndarray:
    """Map intensities in [0, 1] to bin indices 0..n_bins-1 (int64; outside values clamped).

    Examples
    --------
    >>> bin_index([0.0, 0.5, 1.0, 1.7], n_bins=4).tolist()
    [0, 2, 3, 3]
    """
    idx = np.floor(np.asarray(intensity, dtype=np.float64) * n_bins).astype(np.int64)
    return np.clip(idx, 0, n_bins - 1)


_GRID = bin_centers()
_GRID.flags.writeable = False


def jsonable(value: Any) -> Any:
    """Convert ``value`` for :func:`json.dumps` with ``allow_nan=False``.

    Arrays become lists, numpy scalars Python numbers, result types their
    ``to_dict()``, dict keys strings, and NaN or ±Inf ``None``; containers are
    converted recursively, anything else is returned as it is.

    Examples
    --------
    >>> import numpy as np
    >>> jsonable({"a": np.array([1.5, np.nan]), 2: np.float32(0.25)})
    {'a': [1.5, None], '2': 0.25}
    """
    if isinstance(value, FrozenResult):
        return value.to_dict()
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist()) if value.dtype.kind == "f" else value.tolist()
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    return value


def _freeze(arr: Any, dtype: Any, name: str, owner: str) -> np.ndarray:
    try:
        a = np.array(arr, dtype=dtype, copy=True)
    except (TypeError, ValueError) as exc:
        msg = f"{owner}.{name} must be array-like of {np.dtype(dtype).name}: {exc}"
        raise InvalidInputError(msg) from None
    a.flags.writeable = False
    return a


def expect_dict(data: Any, reader: str) -> dict[str, Any]:
    """Return ``data`` if it is a dict, else raise InvalidInputError naming ``reader``."""
    if not isinstance(data, dict):
        msg = f"{reader} expects a dict, got {type(data).__name__}"
        raise InvalidInputError(msg)
    return data


class FrozenResult:
    """Mixin of the frozen result dataclasses: frozen arrays, checked shapes, JSON.

    Subclasses list array fields and dtypes in ``_ARRAYS``, their shapes in ``_SHAPES``
    (dimension names: ``"C"`` channels, ``"B"`` the :data:`N_BINS` grid, others must
    agree), nested results in ``_NESTED`` and fields :meth:`to_dict` omits in ``_TRANSIENT``.
    """

    _ARRAYS: ClassVar[dict[str, Any]] = {}
    _SHAPES: ClassVar[dict[str, tuple[str, ...]]] = {}
    _NESTED: ClassVar[dict[str, str]] = {}
    _TRANSIENT: ClassVar[frozenset[str]] = frozenset()

    def __post_init__(self) -> None:
        self._freeze_arrays()
        self._check_shapes()

    def _freeze_arrays(self) -> None:
        owner = type(self).__name__
        for name, dtype in self._ARRAYS.items():
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, _freeze(value, dtype, name, owner))
        channels = getattr(self, "channels", None)
        if channels is not None:
            object.__setattr__(self, "channels", tuple(str(c) for c in channels))

    def _check_shapes(self) -> None:
        owner = type(self).__name__
        sizes: dict[str, int] = {"B": N_BINS}
        channels = getattr(self, "channels", None)
        if channels is not None:
            sizes["C"] = len(channels)
        for name, dims in self._SHAPES.items():
            a = getattr(self, name)
            if a is None:
                continue
            if a.ndim != len(dims) or any(sizes.setdefault(d, n) != n
                                          for d, n in zip(dims, a.shape, strict=True)):
                want = ", ".join(str(sizes.get(d, d)) for d in dims) + "," * (len(dims) == 1)
                msg = (f"{owner}.{name} must have shape ({want}) (C = len(channels) = "
                       f"{sizes.get('C')}, {N_BINS} intensity bins), got {a.shape}")
                raise InvalidInputError(msg)
            if name == "intensity" and dims == ("B",) and not np.allclose(a, _GRID, atol=1e-9):
                msg = (f"{owner}.intensity must be the shared grid of {N_BINS} bin centres "
                       "(k + 0.5) / 256 (camnoise.nlf.bin_centers())")
                raise InvalidInputError(msg)

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-compatible dict (arrays become lists, NaN becomes None)."""
        out: dict[str, Any] = {"type": type(self).__name__}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            if f.name not in self._TRANSIENT:
                out[f.name] = jsonable(getattr(self, f.name))
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Any:
        """Rebuild an instance from :meth:`to_dict` output."""
        expect_dict(data, f"{cls.__name__}.from_dict")
        kind = data.get("type", cls.__name__)
        if kind != cls.__name__:
            msg = f"expected a serialized {cls.__name__}, got type {kind!r}"
            raise InvalidInputError(msg)
        version = data.get("schema_version", SCHEMA_VERSION)
        if version > SCHEMA_VERSION:
            msg = (f"{cls.__name__} has schema_version {version}, newer than this camnoise "
                   f"understands ({SCHEMA_VERSION}); upgrade camnoise")
            raise InvalidInputError(msg)
        kwargs: dict[str, Any] = {}
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            name = f.name
            if name in cls._TRANSIENT or name not in data:
                continue
            value = data[name]
            if name in cls._ARRAYS and value is not None:
                dtype = np.dtype(cls._ARRAYS[name])
                raw = np.array(value, dtype=object)
                if dtype.kind == "f":  # JSON null is NaN
                    raw[np.equal(raw, np.array(None))] = np.nan
                value = raw.astype(dtype)
            elif name in cls._NESTED and value is not None:
                value = RESULT_TYPES[cls._NESTED[name]].from_dict(value)
            kwargs[name] = value
        return cls(**kwargs)

    def to_json(self, **kwargs: Any) -> str:
        """Serialize to a JSON string (``kwargs`` go to :func:`json.dumps`)."""
        return json.dumps(self.to_dict(), allow_nan=False, **kwargs)

    @classmethod
    def from_json(cls, text: str) -> Any:
        """Rebuild an instance from :meth:`to_json` output."""
        return cls.from_dict(json.loads(text))


@dataclass(frozen=True, eq=False)
class NoiseSamples(FrozenResult):
    """Noise samples from piecewise-smooth segments (Liu et al. 2006, §4.1).

    One row per (segment, channel).

    Attributes
    ----------
    intensity, sigma : ndarray of shape (n,)
        Segment mean intensity in [0, 1], and the residual σ̂ >= 0 of its fit.
    count, k_eff : ndarray of shape (n,)
        Unclipped pixels k, and k divided by the noise's correlation area.
    channel : ndarray of shape (n,), int
        Channel index of each sample, in ``range(len(channels))``.
    channels : tuple of str
        Channel names, e.g. ``("R", "G", "B")`` or ``("Y",)``.
    image_shape : tuple of int
        (rows, columns) of the image the samples came from.
    block : ndarray of shape (n, 3), int, or None
        Top-left row, column and side of each sample's block (not serialized).

    Examples
    --------
    >>> import numpy as np
    >>> s = NoiseSamples(np.array([0.2, 0.6]), np.array([0.01, 0.02]), np.array([64, 64]),
    ...                  np.array([0, 0]), np.array([60.0, 58.0]))
    >>> NoiseSamples.from_json(s.to_json()).sigma.tolist()
    [0.01, 0.02]
    """

    intensity: np.ndarray
    sigma: np.ndarray
    count: np.ndarray
    channel: np.ndarray
    k_eff: np.ndarray
    channels: tuple[str, ...] = ("Y",)
    image_shape: tuple[int, ...] = ()
    block: np.ndarray | None = None
    schema_version: int = SCHEMA_VERSION

    _ARRAYS: ClassVar[dict[str, Any]] = {
        "intensity": np.float64, "sigma": np.float64, "count": np.float64,
        "channel": np.int64, "k_eff": np.float64, "block": np.int64,
    }
    _SHAPES: ClassVar[dict[str, tuple[str, ...]]] = {
        **dict.fromkeys(_ARRAYS, ("n",)), "block": ("n", "3")}
    _TRANSIENT: ClassVar[frozenset[str]] = frozenset({"block"})

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "image_shape", tuple(int(v) for v in self.image_shape))
        if self.channel.size and not 0 <= self.channel.min() <= self.channel.max() < len(
                self.channels):
            msg = (f"NoiseSamples.channel must index channels {self.channels}, got values "
                   f"{self.channel.min()}..{self.channel.max()}")
            raise InvalidInputError(msg)

    def __len__(self) -> int:
        return int(self.intensity.shape[0])


@dataclass(frozen=True, eq=False)
class NLF(FrozenResult):
    """A noise level function: σ(I) per channel on the 256-bin grid.

    Attributes
    ----------
    intensity : ndarray of shape (256,)
        Bin centres ``(k + 0.5) / 256``, normalized units.
    sigma : ndarray of shape (C, 256)
        Noise σ per channel and bin, >= 0, finite ((256,) is one channel).
    valid : ndarray of shape (C, 256), bool
        True where the data support the estimate; elsewhere the prior extrapolates.
    channels : tuple of str
        Channel names, length C.
    method, params, diagnostics : str, dict, dict
        How the curve was obtained (``"liu2006"``, ``"true"``, ``"stack"``...),
        its parameters and the solver's diagnostics.
    samples : NoiseSamples or None
        The samples the estimate was fitted to.
    fit : MapFit or None
        The MAP fit :func:`camnoise.sample_posterior` samples (not serialized).
    confidence : dict or None
        Per-channel confidence of a single-image estimate (``score``, ``labels``...).

    Examples
    --------
    >>> import numpy as np
    >>> n = NLF(bin_centers(), np.full((1, N_BINS), 0.01), np.ones((1, N_BINS), bool))
    >>> float(n(0.5, 0)), n.mean_sigma()
    (0.01, 0.01)
    """

    intensity: np.ndarray
    sigma: np.ndarray
    valid: np.ndarray
    channels: tuple[str, ...] = ("Y",)
    method: str = "unknown"
    params: dict[str, Any] = field(default_factory=dict)
    diagnostics: dict[str, Any] = field(default_factory=dict)
    samples: NoiseSamples | None = None
    schema_version: int = SCHEMA_VERSION
    fit: Any = field(default=None, repr=False, compare=False)
    confidence: dict[str, Any] | None = None

    _ARRAYS: ClassVar[dict[str, Any]] = {
        "intensity": np.float64, "sigma": np.float64, "valid": np.bool_,
    }
    _SHAPES: ClassVar[dict[str, tuple[str, ...]]] = {
        "intensity": ("B",), "sigma": ("C", "B"), "valid": ("C", "B"),
    }
    _NESTED: ClassVar[dict[str, str]] = {"samples": "NoiseSamples"}
    _TRANSIENT: ClassVar[frozenset[str]] = frozenset({"fit"})

    def __post_init__(self) -> None:
        self._freeze_arrays()
        for name in ("sigma", "valid"):
            a = getattr(self, name)
            if a.ndim == 1:
                object.__setattr__(self, name, _freeze(a[None], a.dtype, name, "NLF"))
        self._check_shapes()
        if not np.all(np.isfinite(self.sigma)) or np.any(self.sigma < 0):
            msg = "NLF.sigma must be finite and >= 0 everywhere"
            raise InvalidInputError(msg)

    @property
    def n_channels(self) -> int:
        """Number of channels C."""
        return len(self.channels)

    def __call__(self, intensity: Any, channel: int | str = 0) -> np.ndarray:
        """σ of ``channel`` (index or name) at ``intensity``, linearly interpolated.

        Intensities beyond the first/last bin centre take the end values.
        """
        c = self.channel_index(channel)
        return np.interp(np.asarray(intensity, dtype=np.float64), self.intensity,
                         self.sigma[c])

    def channel_index(self, channel: int | str) -> int:
        """Return the index of ``channel`` (an index or a name)."""
        if isinstance(channel, str):
            if channel not in self.channels:
                msg = f"unknown channel {channel!r}; this NLF has {self.channels}"
                raise InvalidInputError(msg)
            return self.channels.index(channel)
        c = int(channel)
        if not -self.n_channels <= c < self.n_channels:
            msg = f"channel index {c} out of range for {self.n_channels} channel(s)"
            raise InvalidInputError(msg)
        return c % self.n_channels

    def mean_sigma(self, *, valid_only: bool = True) -> float:
        """Average σ over channels and bins (over valid bins when any exist)."""
        if valid_only and self.valid.any():
            return float(self.sigma[self.valid].mean())
        return float(self.sigma.mean())


@dataclass(frozen=True, eq=False)
class StackNLF(FrozenResult):
    """NLF measured from repeated exposures (per-pixel mean and variance).

    Attributes
    ----------
    intensity : ndarray of shape (256,)
        Bin centres, normalized units.
    sigma : ndarray of shape (C, 256)
        Temporal noise σ per bin (pooled unbiased variance); NaN in empty bins.
    lower, upper : ndarray of shape (C, 256)
        Confidence interval of ``sigma`` (χ² based) at ``confidence`` in (0, 1].
    count, valid : ndarray of shape (C, 256)
        Pixels per bin, and the bins with enough of them to report.
    channels : tuple of str
        Channel or CFA-site names.
    n_frames : int
        Frames used (0 for a known NLF used as a reference).
    fpn_sigma : ndarray of shape (C, 256) or None
        Spatial (fixed-pattern) σ of the mean image per bin, where measured.
    corrections, meta : dict
        What was detected, corrected or rejected, and the source.

    Examples
    --------
    >>> import numpy as np
    >>> s = np.full((1, N_BINS), 0.02)
    >>> st = StackNLF(bin_centers(), s, 0.9 * s, 1.1 * s, np.full(s.shape, 500), s > 0)
    >>> st.to_nlf().method, float(st.to_nlf().sigma[0, 0])
    ('stack', 0.02)
    """

    intensity: np.ndarray
    sigma: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    count: np.ndarray
    valid: np.ndarray
    channels: tuple[str, ...] = ("Y",)
    n_frames: int = 0
    confidence: float = 0.95
    fpn_sigma: np.ndarray | None = None
    corrections: dict[str, Any] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    schema_version: int = SCHEMA_VERSION

    _ARRAYS: ClassVar[dict[str, Any]] = {
        "intensity": np.float64, "sigma": np.float64, "lower": np.float64,
        "upper": np.float64, "count": np.int64, "valid": np.bool_, "fpn_sigma": np.float64,
    }
    _SHAPES: ClassVar[dict[str, tuple[str, ...]]] = {
        "intensity": ("B",), **dict.fromkeys(list(_ARRAYS)[1:], ("C", "B")),
    }

    def __post_init__(self) -> None:
        super().__post_init__()
        n = self.n_frames
        if not 0 < self.confidence <= 1 or n < 0 or int(n) != n:
            msg = (f"StackNLF needs 0 < confidence <= 1 and n_frames >= 0, got "
                   f"{self.confidence!r} and {self.n_frames!r}")
            raise InvalidInputError(msg)

    def to_nlf(self) -> NLF:
        """Return the measurement as an :class:`NLF` (empty bins interpolated, valid=False)."""
        sig = np.array(self.sigma, dtype=np.float64)
        for c in range(sig.shape[0]):
            ok = self.valid[c] & np.isfinite(sig[c])
            sig[c] = np.interp(self.intensity, self.intensity[ok], sig[c][ok]) if ok.any() else 0
        return NLF(self.intensity, np.maximum(sig, 0.0), self.valid, channels=self.channels,
                   method="stack", params={"n_frames": self.n_frames})


@dataclass(frozen=True, eq=False)
class PosteriorNLF(FrozenResult):
    """Posterior over NLFs sampled by ensemble MCMC: median and credible band per bin.

    Attributes
    ----------
    intensity : ndarray of shape (256,)
        Bin centres, normalized units.
    median, lower, upper : ndarray of shape (C, 256)
        Posterior median and the equal-tailed band holding ``credibility``.
    map : NLF
        The MAP estimate the chain started from (same ``channels``).
    diagnostics : dict
        τ, acceptance, effective sample size, burn-in, steps, stop reason.
    draws : ndarray of shape (D, C, 256) or None
        Thinned posterior draws of the curves, when kept.

    Examples
    --------
    >>> import numpy as np
    >>> s = np.full((1, N_BINS), 0.02)
    >>> fit = NLF(bin_centers(), s, s > 0)
    >>> post = PosteriorNLF(bin_centers(), s, 0.9 * s, 1.1 * s, 0.9, fit)
    >>> post.credibility, round(float(post.upper[0, 0]), 6)
    (0.9, 0.022)
    """

    intensity: np.ndarray
    median: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    credibility: float
    map: NLF
    channels: tuple[str, ...] = ("Y",)
    diagnostics: dict[str, Any] = field(default_factory=dict)
    draws: np.ndarray | None = None
    schema_version: int = SCHEMA_VERSION

    _ARRAYS: ClassVar[dict[str, Any]] = {
        "intensity": np.float64, "median": np.float64, "lower": np.float64,
        "upper": np.float64, "draws": np.float64,
    }
    _SHAPES: ClassVar[dict[str, tuple[str, ...]]] = {
        "intensity": ("B",), "median": ("C", "B"), "lower": ("C", "B"), "upper": ("C", "B"),
        "draws": ("D", "C", "B"),
    }
    _NESTED: ClassVar[dict[str, str]] = {"map": "NLF"}

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.map, NLF) or self.map.channels != self.channels:
            got = self.map.channels if isinstance(self.map, NLF) else type(self.map).__name__
            msg = f"PosteriorNLF.map must be an NLF with channels {self.channels}, got {got}"
            raise InvalidInputError(msg)
        if not 0 < self.credibility < 1:
            msg = f"PosteriorNLF.credibility must be in (0, 1), got {self.credibility!r}"
            raise InvalidInputError(msg)

    def band(self, credibility: float) -> tuple[np.ndarray, np.ndarray]:
        """Equal-tailed band at another ``credibility``, from the kept draws."""
        if self.draws is None:
            msg = "this PosteriorNLF kept no draws; sample again with keep_draws=True"
            raise InvalidInputError(msg)
        if not 0 < credibility < 1:
            msg = f"credibility must be in (0, 1), got {credibility}"
            raise InvalidInputError(msg)
        a = (1 - credibility) / 2
        lo, hi = np.quantile(self.draws, [a, 1 - a], axis=0)
        return lo, hi


#: Result class of each ``"type"`` written by ``to_dict``.
RESULT_TYPES: dict[str, Any] = {
    "NoiseSamples": NoiseSamples,
    "NLF": NLF,
    "StackNLF": StackNLF,
    "PosteriorNLF": PosteriorNLF,
}
