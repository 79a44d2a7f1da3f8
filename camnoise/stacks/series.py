"""A camera's noise model from a series of stacks: σ² = a·x + b per ISO, CFA plane and colour.

Per colour the two greens of a Bayer mosaic are pooled, as DNG and darktable expect.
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
    fit_colours,
    fit_photon_transfer,
    photon_transfer_points,
)

__all__ = ["SeriesResult", "SeriesStack", "measure_series"]


@dataclass(frozen=True)
class SeriesStack:
    """Frames (a sequence of what a stack takes) of one ``exposure`` (s, or None) at one ISO."""

    iso: float
    exposure: float | None
    frames: Sequence[Any]
    label: str = ""


@dataclass(frozen=True, eq=False)
class SeriesResult:
    """Photon transfer of a series: ISO -> {CFA plane or colour -> fit, or plane -> points}.

    ``points`` hold every point, also those above the fit range.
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
        def fits(d: dict[float, dict[str, PhotonTransferFit]]) -> dict[str, Any]:
            return {str(i): {k: f.to_dict() for k, f in d[i].items()} for i in self.isos}

        return {
            "type": "SeriesResult",
            "channels": list(self.channels),
            "isos": list(self.isos),
            "planes": fits(self.planes),
            "colours": fits(self.colours),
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

    ``options`` default to ``StackOptions(min_pixels_per_bin=1)`` (the points pool
    neighbouring bins); ``progress(k, n, stack)`` is called before stack ``k`` of ``n``.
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
            colours[iso] = fit_colours(pts, iso=iso)
        except EstimationError as exc:
            msg = f"ISO {iso:g}: {exc}"
            raise EstimationError(msg) from None
    return SeriesResult(
        isos, planes, colours, points, tuple(measured), channels, notes=tuple(notes)
    )

