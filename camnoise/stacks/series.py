"""A camera's noise model from a series of stacks: photon transfer per ISO and plane.

A series is a list of :class:`SeriesStack` (frames of one exposure setting
at one ISO).  :func:`measure_series` measures every stack with
:func:`~camnoise.stacks.measure.measure_stack_nlf`, collects the
photon-transfer points per ISO and fits σ² = a·x + b
(:func:`~camnoise.stacks.ptc.fit_photon_transfer`) per CFA plane and per
colour (the two greens of a Bayer mosaic pooled, as DNG and darktable
expect).  :meth:`SeriesResult.curves` gives a and b against ISO.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from camnoise.errors import CamnoiseWarning, EstimationError, InvalidInputError
from camnoise.nlf import StackNLF
from camnoise.stacks.measure import measure_stack_nlf
from camnoise.stacks.options import StackOptions
from camnoise.stacks.ptc import (
    PhotonTransferFit,
    PTCPoints,
    fit_photon_transfer,
    photon_transfer_points,
)

__all__ = ["SeriesResult", "SeriesStack", "colour_of", "measure_series"]


def colour_of(channel: str) -> str:
    """Colour of a CFA site name (``G1``, ``G2`` -> ``G``); other names unchanged."""
    n = channel.strip()
    if n[:1].upper() in ("R", "G", "B") and (len(n) == 1 or n[1:].lstrip("_").isalnum()):
        return n[:1].upper()
    return n


@dataclass(frozen=True)
class SeriesStack:
    """Frames of one exposure setting (``exposure`` in s, or None) at one ISO.

    ``frames`` is a sequence (read more than once) of anything
    :func:`camnoise.measure_stack_nlf` accepts; ``label`` names it in reports.
    """

    iso: float
    exposure: float | None
    frames: Sequence[Any]
    label: str = ""


@dataclass(frozen=True, eq=False)
class SeriesResult:
    """Photon transfer of a series, per ISO (``isos`` ascending).

    ``planes`` maps ISO -> {CFA plane -> PhotonTransferFit}, ``colours`` ISO ->
    {colour (R, G, B, the greens pooled; other names as they are) -> fit},
    ``points`` ISO -> {CFA plane -> PTCPoints} (every point, also those above
    the fit range); ``stacks`` pairs each stack with its measurement.
    """

    isos: tuple[float, ...]
    planes: dict[float, dict[str, PhotonTransferFit]]
    colours: dict[float, dict[str, PhotonTransferFit]]
    points: dict[float, dict[str, PTCPoints]]
    stacks: tuple[tuple[SeriesStack, StackNLF], ...]
    channels: tuple[str, ...]
    notes: tuple[str, ...] = field(default_factory=tuple)

    def curves(self, *, colours: bool = True) -> dict[str, dict[str, list[float]]]:
        """Return a and b against ISO per plane: ``{plane: {"iso", "a", "a_se", "b", "b_se"}}``."""
        fits = self.colours if colours else self.planes
        out: dict[str, dict[str, list[float]]] = {}
        for iso in self.isos:
            for name, f in fits[iso].items():
                d = out.setdefault(name, {"iso": [], "a": [], "a_se": [], "b": [], "b_se": []})
                d["iso"].append(float(iso))
                d["a"].append(f.a)
                d["a_se"].append(f.a_se)
                d["b"].append(f.b)
                d["b_se"].append(f.b_se)
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible summary: fits per ISO and plane, curves, stacks."""
        return {
            "type": "SeriesResult",
            "channels": list(self.channels),
            "isos": list(self.isos),
            "planes": {
                str(i): {k: f.to_dict() for k, f in self.planes[i].items()} for i in self.isos
            },
            "colours": {
                str(i): {k: f.to_dict() for k, f in self.colours[i].items()} for i in self.isos
            },
            "curves": self.curves(),
            "stacks": [
                {"iso": s.iso, "exposure": s.exposure, "label": s.label, "n_frames": r.n_frames}
                for s, r in self.stacks
            ],
            "notes": list(self.notes),
        }


def measure_series(
    stacks: Sequence[SeriesStack],
    options: StackOptions | None = None,
    *,
    progress: Callable[[int, int, SeriesStack], None] | None = None,
) -> SeriesResult:
    """Measure every stack of a series and fit photon transfer per ISO and plane.

    ``options`` of each stack measurement default to
    ``StackOptions(min_pixels_per_bin=1)`` (every unclipped bin counts: the
    photon-transfer points pool neighbouring bins); ``progress(k, n, stack)``
    is called before stack ``k`` of ``n``.

    Raises
    ------
    InvalidInputError
        An empty series or stacks with different channels.
    EstimationError
        An ISO with too few points below 70 % of saturation.
    """
    if not stacks:
        msg = "the series is empty: no stacks"
        raise InvalidInputError(msg)
    if options is None:
        options = StackOptions(min_pixels_per_bin=1)
    measured: list[tuple[SeriesStack, StackNLF]] = []
    notes: list[str] = []
    for k, s in enumerate(stacks):
        if progress is not None:
            progress(k, len(stacks), s)
        # A saturated step has no valid bin: expected in a series, so noted, not warned.
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", CamnoiseWarning)
            measured.append((s, measure_stack_nlf(s.frames, options)))
        for w in caught:
            if issubclass(w.category, CamnoiseWarning):
                notes.append(f"stack {s.label or k} (ISO {s.iso:g}): {w.message}")
            else:  # pragma: no cover - other warnings pass through
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    isos = tuple(sorted({float(s.iso) for s in stacks}))
    planes: dict[float, dict[str, PhotonTransferFit]] = {}
    colours: dict[float, dict[str, PhotonTransferFit]] = {}
    points: dict[float, dict[str, PTCPoints]] = {}
    channels = tuple(measured[0][1].channels)
    for iso in isos:
        group = [(s, r) for s, r in measured if float(s.iso) == iso]
        pts = photon_transfer_points([r for _s, r in group],
                                     exposures=[s.exposure for s, _r in group])
        points[iso] = pts
        try:
            planes[iso] = {c: fit_photon_transfer(p, plane=c, iso=iso) for c, p in pts.items()}
            by_colour: dict[str, PTCPoints] = {}
            for c, p in pts.items():
                col = colour_of(c)
                by_colour[col] = by_colour[col].concat(p) if col in by_colour else p
            colours[iso] = {
                c: fit_photon_transfer(p, plane=c, iso=iso) for c, p in by_colour.items()
            }
        except EstimationError as exc:
            msg = f"ISO {iso:g}: {exc}"
            raise EstimationError(msg) from None
    return SeriesResult(
        isos, planes, colours, points, tuple(measured), channels, notes=tuple(notes)
    )


def coverage_hits(
    fit: PhotonTransferFit, a: float, b: float, level: float = 0.95
) -> tuple[bool, bool]:
    """Whether the true a and b fall inside the fit's ``level`` intervals."""
    (a0, a1), (b0, b1) = fit.intervals(level)
    return bool(a0 <= a <= a1), bool(b0 <= b <= b1)
