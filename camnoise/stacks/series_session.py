"""Photon-transfer series described in a session folder's ``session.toml``.

``[series]`` groups ``frames`` by EXIF ISO and exposure or lists ``[[series.stack]]``
tables (EMVA 1288: a one-ISO series of pairs); format: ``calib_sessions/README.md``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from camnoise._typing import PathLike
from camnoise.errors import InvalidInputError
from camnoise.stacks.emva import measure_emva
from camnoise.stacks.options import StackOptions
from camnoise.stacks.ptc import fit_colours
from camnoise.stacks.series import SeriesResult, SeriesStack, measure_series
from camnoise.stacks.session import load_session, measure_options, read_session_toml
from camnoise.stacks.session_frames import SessionFrames, glob_frames, read_frame

__all__ = ["SeriesSession", "load_series_session", "measure_series_session"]

_GROUP_BY = ("stack", "exif")


@dataclass(frozen=True)
class SeriesSession:
    """A parsed series ``session.toml``: its stacks (frames as paths), or an EMVA descriptor."""

    path: Path
    name: str
    camera: str = ""
    maker: str = ""
    model: str = ""
    kind: str = "raw"
    bit_depth: int | None = None
    stacks: tuple[SeriesStack, ...] = ()
    options: StackOptions = field(default_factory=StackOptions)
    emva: Path | None = None
    iso: float | None = None


def _exif_of(read: Callable[[Path], Any], p: Path) -> tuple[float | None, float | None]:
    meta = read(p).meta
    iso = meta.get("iso")
    exp = meta.get("exposure")
    return (None if iso is None else float(iso)), (None if exp is None else float(exp))


def load_series_session(path: PathLike) -> SeriesSession:
    """Read a series session (``[series]`` or ``emva``) from its folder."""
    folder, toml, doc = read_session_toml(path)
    s = doc.get("session", {})
    options = measure_options(toml, doc.get("measure", {}))
    common: dict[str, Any] = {
        "path": folder, "name": str(s.get("name", folder.name)),
        **{k: str(s.get(k, "")) for k in ("camera", "maker", "model")},
        "kind": str(s.get("kind", "raw")),
        "bit_depth": None if s.get("bit_depth") is None else int(s["bit_depth"]),
        "options": options, "iso": None if s.get("iso") is None else float(s["iso"]),
    }
    series = doc.get("series")
    if series is None:
        if s.get("emva") is not None:
            return SeriesSession(**common, emva=load_session(folder).emva)
        msg = (
            f"{toml}: no [series] table; a photon-transfer series lists its stacks in "
            '[series] (group_by = "exif" with frames = [...], or [[series.stack]] tables)'
        )
        raise InvalidInputError(msg)
    group_by = series.get("group_by", "stack")
    if group_by not in _GROUP_BY:
        msg = f"{toml}: [series] group_by must be one of {_GROUP_BY}, got {group_by!r}"
        raise InvalidInputError(msg)
    def read(p: Path) -> Any:
        return read_frame(p, common["bit_depth"], common["kind"])

    stacks: list[SeriesStack] = []
    if group_by == "exif":
        groups: dict[tuple[float, float | None], list[Path]] = {}
        for f in glob_frames(folder, series.get("frames"), f"{toml} [series]"):
            iso, exp = _exif_of(read, f)
            if iso is None:
                msg = f"{f}: no ISO in the file's EXIF; list this stack in [[series.stack]]"
                raise InvalidInputError(msg)
            groups.setdefault((iso, exp), []).append(f)
        for (iso, exp), files in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1] or 0)):
            label = f"ISO {iso:g}, {exp:g} s" if exp is not None else f"ISO {iso:g}"
            stacks.append(SeriesStack(iso, exp, tuple(files), label=label))
    else:
        tables = series.get("stack", [])
        if not isinstance(tables, list) or not tables:
            msg = f"{toml}: [series] lists no [[series.stack]] tables"
            raise InvalidInputError(msg)
        for k, t in enumerate(tables):
            where = f"{toml} [[series.stack]] #{k + 1}"
            files = glob_frames(folder, t.get("frames"), where)
            iso, exp = t.get("iso"), t.get("exposure")
            if iso is None or exp is None:
                iso0, exp0 = _exif_of(read, files[0])
                iso = iso if iso is not None else iso0
                exp = exp if exp is not None else exp0
            if iso is None:
                msg = f"{where}: no 'iso' and none in the EXIF of {files[0].name}"
                raise InvalidInputError(msg)
            label = str(t.get("label", t.get("frames")))
            stacks.append(SeriesStack(float(iso), None if exp is None else float(exp),
                                      tuple(files), label))
    return SeriesSession(**common, stacks=tuple(stacks))


def measure_series_session(
    session: SeriesSession | PathLike, *, progress: bool = False
) -> SeriesResult:
    """Measure a series session (or an EMVA pair set as a one-ISO series)."""
    ss = session if isinstance(session, SeriesSession) else load_series_session(session)
    if ss.emva is not None:
        return _emva_series(ss, ss.emva)
    stacks = tuple(
        SeriesStack(s.iso, s.exposure, SessionFrames(s.frames, ss.bit_depth, ss.kind), s.label)
        for s in ss.stacks
    )
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(stacks), unit="stack", desc="series")

    def tick(k: int, n: int, s: SeriesStack) -> None:
        if bar is not None and k:
            bar.update(1)

    try:
        return measure_series(stacks, ss.options, progress=tick)
    finally:
        if bar is not None:
            bar.close()


def _emva_series(ss: SeriesSession, emva: Path) -> SeriesResult:
    """Measure an EMVA 1288 pair set as a one-ISO, one-plane photon-transfer series."""
    res = measure_emva(emva, spatial=False)
    iso = ss.iso if ss.iso is not None else 100.0
    pts = res.photon_transfer_points()
    fit = fit_colours({"Y": pts}, iso=iso)["Y"]
    note = (
        f"EMVA 1288 pairs: levels above the dark offset {res.dark_offset:.2f} DN, normalized "
        f"to {res.full_scale - res.dark_offset:.2f} DN; sigma_y.dark {res.sigma_y_dark:.4g} DN"
    )
    return SeriesResult((iso,), {iso: {"Y": fit}}, {iso: {"Y": fit}}, {iso: {"Y": pts}}, (),
                        ("Y",), notes=(note,))
