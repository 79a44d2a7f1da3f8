"""Camera response functions (CRFs): the DoRF database and simple parametric curves.

A response ``f`` maps normalized irradiance ``L`` to brightness ``I = f(L)`` (Liu et
al. 2006, eq. 1).  The 201 curves of the Columbia CAVE **DoRF** database (M. D.
Grossberg and S. K. Nayar, CVPR 2003 and IEEE TPAMI 26(10), 2004; academic research
data: cite Grossberg & Nayar), as converted by CBDNet, ship in ``nlf_prior.npz``; named
by **0-based DoRF row** (the paper's 1-based ``crf(i)`` is row ``i - 1``); the paper
keeps the 190 "saturated" (:func:`saturated_mask`).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from camnoise._typing import ArrayLike, FloatArray, PathLike
from camnoise.errors import InvalidInputError, ReadError
from camnoise.model.datafile import load_npz_arrays

__all__ = [
    "CRF",
    "N_DORF",
    "N_SAMPLES",
    "SATURATION_SLOPE",
    "SATURATION_WINDOW",
    "CRFSet",
    "as_crf",
    "get_crf",
    "load_crfs",
    "saturated_mask",
]

N_SAMPLES = 1024
N_DORF = 201
SATURATION_WINDOW = 20
#: A curve is saturated when its top-end mean slope is below this.  Any value in
#: (0.81, 1) gives the same 190 curves; 1 itself is avoided because the exactly
#: linear row 163 (B = I) has a slope of 1 - 6e-8 after float32 rounding.
SATURATION_SLOPE = 0.99
_MAT_NAME = "201_CRF_data.mat"
_INDEX_NAME = "dorf_index_derived.tsv"


_GRID = np.arange(N_SAMPLES, dtype=np.float64) / (N_SAMPLES - 1)
_GRID.flags.writeable = False


def saturated_mask(B: ArrayLike, *, window: int = SATURATION_WINDOW) -> np.ndarray:
    """Return which sampled curves are "saturated" (top-end mean slope < 1).

    ``B`` (K, 1024) on the grid ``k / 1023``; True where
    ``(B[-1] - B[-1 - window]) / (window / 1023) < SATURATION_SLOPE``.

    Examples
    --------
    >>> import numpy as np
    >>> x = np.linspace(0, 1, N_SAMPLES)
    >>> saturated_mask(np.stack([x, np.minimum(1.2 * x, 1.0)])).tolist()
    [False, True]
    """
    b = np.atleast_2d(np.asarray(B, dtype=np.float64))
    slope = (b[:, -1] - b[:, -1 - window]) / (_GRID[-1] - _GRID[-1 - window])
    return slope < SATURATION_SLOPE


@dataclass(frozen=True, eq=False)
class CRF:
    """A monotone camera response function sampled on the grid ``k / 1023``.

    Irradiance and brightness are both normalized to [0, 1].

    Attributes
    ----------
    name : str
        Human-readable name (DoRF name where known, e.g. ``"dorf059"``).
    index : int
        0-based DoRF row, or -1 for a parametric curve.
    samples : ndarray of shape (1024,)
        Brightness ``f(k / 1023)``, non-decreasing, from 0 to 1.

    Examples
    --------
    >>> f = CRF.gamma(2.2)
    >>> round(float(f.forward(0.5)), 4), round(float(f.inverse(f.forward(0.5))), 4)
    (0.7297, 0.5)
    """

    name: str
    index: int
    samples: np.ndarray
    _inv: tuple[np.ndarray, ...] = field(default=(), repr=False, compare=False)

    def __post_init__(self) -> None:
        s = np.array(self.samples, dtype=np.float64, copy=True)
        if s.shape != (N_SAMPLES,):
            msg = f"CRF samples must have shape ({N_SAMPLES},), got {s.shape}"
            raise InvalidInputError(msg)
        if not np.all(np.isfinite(s)):
            msg = "CRF samples must be finite"
            raise InvalidInputError(msg)
        if np.any(np.diff(s) < 0):
            msg = f"CRF {self.name!r} is not non-decreasing; a response curve must be monotone"
            raise InvalidInputError(msg)
        if s[0] < 0 or s[-1] > 1 or s[-1] <= s[0]:
            msg = f"CRF {self.name!r} must rise within [0, 1]; got [{s[0]:.4g}, {s[-1]:.4g}]"
            raise InvalidInputError(msg)
        s.flags.writeable = False
        object.__setattr__(self, "samples", s)
        # Inverse tables: distinct values, the first and last grid index of each run.
        vals, first = np.unique(s, return_index=True)
        last = np.r_[first[1:] - 1, N_SAMPLES - 1]
        lo, hi = _GRID[first], _GRID[last]
        # Slope of the inverse between the end of run j and the start of run j + 1.
        slope = (lo[1:] - hi[:-1]) / np.diff(vals)
        tabs = (vals, lo, hi, slope)
        for t in tabs:
            t.flags.writeable = False
        object.__setattr__(self, "_inv", tabs)

    @classmethod
    def gamma(cls, g: float) -> CRF:
        """Return the power-law curve ``f(L) = L ** (1 / g)`` (a "gamma ``g``" encoding).

        ``CRF.gamma(2.2)`` is a typical concave camera curve.  DoRF's synthetic
        curves ``gamma+p`` (rows 159-171) are ``B = I ** p``, i.e. ``CRF.gamma(1 / p)``.
        """
        gv = float(g)
        if not np.isfinite(gv) or gv <= 0:
            msg = f"gamma g must be finite and > 0, got {g!r}"
            raise InvalidInputError(msg)
        return cls(name=f"gamma{gv:g}", index=-1, samples=_GRID ** (1.0 / gv))

    @classmethod
    def linear(cls) -> CRF:
        """Return the identity response ``f(L) = L`` (a linear sensor)."""
        return cls(name="linear", index=-1, samples=_GRID.copy())

    @property
    def grid(self) -> np.ndarray:
        """The irradiance grid ``k / 1023`` of shape (1024,)."""
        return _GRID

    def forward(self, x: ArrayLike) -> FloatArray:
        """Brightness ``f(x)`` for irradiance ``x`` (clipped to [0, 1]).

        Exact on the grid ``k / 1023``, linear in between.  Returns float64
        with the shape of ``x``.
        """
        xa = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
        return np.interp(xa, _GRID, self.samples)

    def inverse(self, y: ArrayLike) -> FloatArray:
        """Irradiance ``f^-1(y)`` for brightness ``y`` (clipped to [0, 1]).

        The exact inverse of :meth:`forward` (``forward(inverse(y)) == y`` to rounding); a flat
        run maps to its midpoint; below ``f(0)`` maps to 0, above ``f(1)`` to 1.
        """
        vals, lo, hi = self._inv[:3]
        if len(vals) == N_SAMPLES:  # strictly increasing: plain interpolation is exact
            return np.interp(np.asarray(y, dtype=np.float64), vals, lo)
        slope = self._inv[3]
        yin = np.asarray(y, dtype=np.float64)
        ya = np.clip(yin.ravel(), vals[0], vals[-1])
        j = np.searchsorted(vals, ya, side="right") - 1
        np.minimum(j, len(vals) - 2, out=j)
        out = hi[j] + (ya - vals[j]) * slope[j]
        # A flat run's own value maps to the run's midpoint.
        exact = ya == vals[j]
        out[exact] = 0.5 * (lo[j[exact]] + hi[j[exact]])
        top = ya >= vals[-1]
        out[top] = 0.5 * (lo[-1] + hi[-1])
        return out.reshape(yin.shape)[()]

    def derivative(self, x: ArrayLike) -> FloatArray:
        """Slope ``f'(x)`` (brightness per irradiance), >= 0.

        Central differences of the samples on the grid (one-sided at the
        ends), linearly interpolated; ``x`` is clipped to [0, 1].
        """
        d = np.gradient(self.samples, _GRID)
        xa = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
        return np.maximum(np.interp(xa, _GRID, d), 0.0)

    def __call__(self, x: ArrayLike) -> FloatArray:
        """Evaluate :meth:`forward`."""
        return self.forward(x)

    def __repr__(self) -> str:
        return f"CRF(name={self.name!r}, index={self.index})"


@dataclass(frozen=True, eq=False)
class CRFSet:
    """All DoRF curves, with names and the saturated flag.

    Attributes
    ----------
    B : ndarray of shape (201, 1024)
        Brightness samples on the grid ``k / 1023``; row = 0-based DoRF index.
    names : tuple of str
        Name of each row (``"dorfNNN"`` plus the DoRF name where known).
    saturated : ndarray of shape (201,), bool
        The saturation rule's verdict (190 True).
    source : str
        Where the curves were read from.

    Examples
    --------
    >>> crfs = load_crfs()
    >>> len(crfs), crfs.B.shape, len(crfs.saturated_rows)
    (201, (201, 1024), 190)
    """

    B: np.ndarray
    names: tuple[str, ...]
    saturated: np.ndarray
    source: str = ""

    def __post_init__(self) -> None:
        b = np.array(self.B, dtype=np.float64, copy=True)
        s = np.array(self.saturated, dtype=bool, copy=True)
        if b.ndim != 2 or b.shape[1] != N_SAMPLES or s.shape != (b.shape[0],):
            msg = f"CRFSet.B must have shape (K, {N_SAMPLES}) with K flags; got {b.shape}"
            raise InvalidInputError(msg)
        b.flags.writeable = False
        s.flags.writeable = False
        object.__setattr__(self, "B", b)
        object.__setattr__(self, "saturated", s)
        object.__setattr__(self, "names", tuple(str(n) for n in self.names))

    def __len__(self) -> int:
        return int(self.B.shape[0])

    def __getitem__(self, index: int) -> CRF:
        i = int(index)
        if not 0 <= i < len(self):
            msg = f"CRF index {index} out of range: DoRF rows are 0..{len(self) - 1} (0-based)"
            raise InvalidInputError(msg)
        return CRF(name=self.names[i], index=i, samples=self.B[i])

    @property
    def saturated_rows(self) -> np.ndarray:
        """0-based rows of the saturated curves (190 of them)."""
        return np.flatnonzero(self.saturated)


def _read_names(data_dir: Path) -> list[str]:
    names = [f"dorf{i:03d}" for i in range(N_DORF)]
    path = data_dir / _INDEX_NAME
    if not path.is_file():
        return names
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            for row in csv.DictReader(fh, delimiter="\t"):
                i = int(row["idx0"])
                if 0 <= i < N_DORF and row.get("name"):
                    names[i] = f"dorf{i:03d}:{row['name']}"
    except (OSError, KeyError, ValueError):
        return [f"dorf{i:03d}" for i in range(N_DORF)]
    return names


def _read_mat(data_dir: Path) -> CRFSet:
    import scipy.io  # 0.4 s (it loads scipy.sparse); only reading the original DoRF file needs it

    path = data_dir / _MAT_NAME
    if not path.is_file():
        msg = f"{path} not found: expected the DoRF file {_MAT_NAME} in {data_dir}"
        raise ReadError(msg)
    try:
        mat = scipy.io.loadmat(str(path))
        B = np.asarray(mat["B"], dtype=np.float64)
    except (OSError, ValueError, KeyError) as exc:
        msg = f"could not read DoRF curves from {path}: {exc}"
        raise ReadError(msg) from None
    if B.shape != (N_DORF, N_SAMPLES):
        msg = f"{path}: variable B has shape {B.shape}, expected ({N_DORF}, {N_SAMPLES})"
        raise ReadError(msg)
    return CRFSet(
        B=B, names=tuple(_read_names(data_dir)), saturated=saturated_mask(B), source=str(path)
    )


def _shipped() -> CRFSet | None:
    """Return the curves stored in the shipped prior (None if the prior lacks them)."""
    data = load_npz_arrays(("crf_B", "crf_names", "crf_saturated"))
    if data is None or "crf_B" not in data:
        return None
    return CRFSet(
        B=data["crf_B"],
        names=tuple(str(n) for n in data["crf_names"]),
        saturated=data["crf_saturated"],
        source="camnoise/data/nlf_prior.npz",
    )


_CACHE: dict[str, CRFSet] = {}


def load_crfs(data_dir: PathLike | None = None) -> CRFSet:
    """Load the 201 DoRF response curves (rows are 0-based DoRF indices).

    ``data_dir`` holds ``201_CRF_data.mat`` (default: the copy in ``nlf_prior.npz``); a
    :class:`ReadError` when the curves cannot be found or parsed.

    Examples
    --------
    >>> load_crfs()[59].name.startswith("dorf059")
    True
    """
    key = "<shipped>" if data_dir is None else str(Path(data_dir).resolve())
    if key not in _CACHE:
        out = _shipped() if data_dir is None else _read_mat(Path(data_dir))
        if out is None:
            msg = ("no DoRF curves available: the shipped prior has none; pass data_dir= "
                   f"(the folder of {_MAT_NAME})")
            raise ReadError(msg)
        _CACHE[key] = out
    return _CACHE[key]


def get_crf(index: int | str) -> CRF:
    """Return the curve of a 0-based DoRF row (0..200; digits in a string too).

    ``index`` may also be ``"linear"`` or ``"gammaG"`` (e.g. ``"gamma2.2"``, see
    :meth:`CRF.gamma`).

    Examples
    --------
    >>> get_crf("gamma2.2").forward(0.5).round(4)
    np.float64(0.7297)
    """
    if isinstance(index, str):
        s = index.strip().lower()
        if s == "linear":
            return CRF.linear()
        if s.startswith("gamma"):
            try:
                return CRF.gamma(float(s[5:]))
            except ValueError:
                pass
        elif s.isdigit():
            return get_crf(int(s))
        msg = f"unknown CRF {index!r}: give a DoRF row 0..200, 'linear' or 'gamma<g>'"
        raise InvalidInputError(msg)
    if isinstance(index, bool) or not isinstance(index, int | np.integer):
        msg = f"CRF index must be an int (0-based DoRF row), got {type(index).__name__}"
        raise InvalidInputError(msg)
    return load_crfs()[int(index)]


def as_crf(crf: Any) -> CRF:
    """Return ``crf`` as a :class:`CRF`: a CRF itself, or the curve of a DoRF row or name.

    A name is one :func:`get_crf` knows; another type, or an unknown name, raises
    :class:`InvalidInputError`.

    Examples
    --------
    >>> as_crf("linear").name
    'linear'
    """
    if isinstance(crf, CRF):
        return crf
    if isinstance(crf, int | np.integer | str) and not isinstance(crf, bool):
        return get_crf(crf)  # type: ignore[arg-type]
    msg = f"crf must be a CRF, a 0-based DoRF row or a name; got {type(crf).__name__}"
    raise InvalidInputError(msg)
