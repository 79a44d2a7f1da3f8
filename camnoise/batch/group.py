"""Repeatability at scale: groups of a results table (camera, ISO...) and their outliers.

The statistics of :mod:`camnoise.outputs.repeat`; the reference distances are the
group's other shots (five or more) or the ``--split-half`` distances (2–4 shots).
A shot is flagged when it exceeds its threshold against more than half of the others.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from camnoise._typing import PathLike
from camnoise.batch.table import read_results
from camnoise.errors import InvalidInputError
from camnoise.nlf import NLF, bin_centers
from camnoise.outputs import repeat, report

__all__ = ["DEFAULT_GROUP_BY", "GroupRepeatability", "format_groups", "repeatability_by_group",
           "write_group_report"]

DEFAULT_GROUP_BY = ("maker", "model", "iso")
_GROUPABLE = ("maker", "model", "iso", "exposure", "job", "options_hash", "method", "kind",
              "height", "width", "n_channels", "camnoise_version")


@dataclass(frozen=True, eq=False)
class GroupRepeatability:
    """Repeatability verdict of one group of shots.

    ``key`` holds the group's column values, ``paths`` the shots; ``verdict`` as in
    :class:`camnoise.outputs.repeat.Repeatability` (``reason`` when insufficient).  Per
    shot: ``thresholds`` and ``median_distance``; ``threshold`` is their median;
    ``outliers`` the flagged paths, ``repeatability`` the full result.
    """

    key: tuple[tuple[str, Any], ...]
    paths: tuple[str, ...]
    verdict: str
    reason: str = ""
    threshold: float | None = None
    threshold_source: str = ""
    thresholds: np.ndarray = field(default_factory=lambda: np.zeros(0))
    median_distance: np.ndarray = field(default_factory=lambda: np.zeros(0))
    outliers: tuple[str, ...] = ()
    repeatability: Any = None

    def __post_init__(self) -> None:
        for name in ("thresholds", "median_distance"):
            arr = np.array(getattr(self, name), dtype=np.float64)
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)

    @property
    def label(self) -> str:
        """``maker=X, model=Y, iso=Z`` (``unknown`` for missing values)."""
        return ", ".join(f"{k}={_fmt_value(v)}" for k, v in self.key)

    @property
    def n_shots(self) -> int:
        """Shots in the group."""
        return len(self.paths)

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-compatible dict (the curves are not repeated)."""
        return {
            "key": {k: v for k, v in self.key}, "label": self.label, "n_shots": self.n_shots,
            "paths": list(self.paths), "verdict": self.verdict, "reason": self.reason,
            "threshold": self.threshold, "threshold_source": self.threshold_source,
            "thresholds": [_finite(v) for v in self.thresholds],
            "median_distance": [_finite(v) for v in self.median_distance],
            "outliers": list(self.outliers),
        }


def _finite(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


def _fmt_value(v: Any) -> str:
    if v is None:
        return "unknown"
    if isinstance(v, float) and v.is_integer():
        return str(int(v))
    return str(v)


def _parse_group_by(group_by: str | Sequence[str]) -> tuple[str, ...]:
    cols = tuple(c.strip() for c in (group_by.split(",") if isinstance(group_by, str)
                                     else group_by) if c.strip())
    bad = [c for c in cols if c not in _GROUPABLE]
    if bad:
        msg = f"cannot group by {bad}; valid columns: {list(_GROUPABLE)}"
        raise InvalidInputError(msg)
    return cols


def _rows(results: Any, cols: Sequence[str]) -> list[dict[str, Any]]:
    need = ["path", "status", "sigma", "valid", "channels", "split_half", "options_hash",
            "job", *cols]
    table = (read_results(results, columns=list(dict.fromkeys(need)))
             if isinstance(results, str | Path) else results)
    missing = [c for c in need if c not in table.column_names]
    if missing:
        msg = f"the results table lacks the columns {missing}"
        raise InvalidInputError(msg)
    table = table.select(list(dict.fromkeys(need)))
    return [r for r in table.to_pylist() if r["status"] == "ok" and r["sigma"] is not None
            and r["job"] in ("estimate", "posterior")]


def _nlf(row: dict[str, Any]) -> NLF:
    sigma = np.asarray(row["sigma"], dtype=np.float64)
    return NLF(intensity=bin_centers(), sigma=sigma,
               valid=np.asarray(row["valid"], dtype=bool), channels=tuple(row["channels"]),
               method=str(row["job"]))


def repeatability_by_group(
    results: Any,
    *,
    group_by: str | Sequence[str] = DEFAULT_GROUP_BY,
    quantile: float = 0.95,
    min_bins: int = 8,
) -> tuple[GroupRepeatability, ...]:
    """Group the shots of a results table and flag those inconsistent with their group.

    Parameters
    ----------
    results : str, Path or pyarrow.Table
        A results folder (:func:`camnoise.batch.read_results`) or its table.
    group_by : str or sequence of str
        Columns that define a group (``"maker,model,iso"``); groups are also split
        by ``options_hash`` and channels; missing values form ``unknown``.
    quantile : float
        Level of the prediction bound behind each threshold, in (0, 1).
    min_bins : int
        Minimum shared (channel, bin) cells for two shots to be compared.

    Returns
    -------
    tuple of GroupRepeatability
        One per group, sorted by key; only ``ok`` rows of the ``estimate`` and
        ``posterior`` jobs are used.

    Raises
    ------
    InvalidInputError
        Unknown columns or a bad quantile.
    """
    if not 0 < quantile < 1:
        msg = f"quantile must be in (0, 1), got {quantile!r}"
        raise InvalidInputError(msg)
    cols = _parse_group_by(group_by)
    rows = _rows(results, cols)
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        k = (*(r[c] for c in cols), r["options_hash"], tuple(r["channels"]))
        groups.setdefault(k, []).append(r)
    out = []
    for k in sorted(groups, key=lambda t: tuple(_fmt_value(v) for v in t)):
        members = groups[k]
        key = tuple(zip(cols, k[: len(cols)], strict=True))
        if len({m["options_hash"] for m in rows}) > 1:
            key += (("options_hash", k[len(cols)]),)
        paths = tuple(str(m["path"]) for m in members)
        if len(members) < 2:
            out.append(GroupRepeatability(key, paths, "insufficient",
                                          reason="one shot: nothing to compare with"))
            continue
        reference = [float(v) for m in members for v in (m["split_half"] or ())]
        nlfs = [_nlf(m) for m in members]
        try:
            rep = repeat.repeatability(nlfs, labels=paths, reference=reference or None,
                                       quantile=quantile, min_bins=min_bins)
        except InvalidInputError as exc:
            reason = (f"{len(members)} shots and {len(reference)} split-half distances: "
                      "too few for a threshold (5 shots, or run the batch with --split-half)")
            out.append(GroupRepeatability(key, paths, "insufficient",
                                          reason=f"{reason} [{exc}]"))
            continue
        rel = np.array(rep.relative, dtype=np.float64)
        n = rel.shape[0]
        med = np.array([np.nanmedian(np.delete(rel[i], i)) if np.isfinite(
            np.delete(rel[i], i)).any() else np.nan for i in range(n)])
        reason = "" if rep.verdict != "insufficient" else "; ".join(rep.reasons[1:])
        out.append(GroupRepeatability(
            key, paths, rep.verdict, reason=reason, threshold=rep.threshold,
            threshold_source=rep.threshold_source,
            thresholds=rep.thresholds if rep.thresholds is not None else np.zeros(0),
            median_distance=med, outliers=tuple(paths[i] for i in rep.outliers),
            repeatability=rep))
    return tuple(out)


def format_groups(groups: Sequence[GroupRepeatability], *, max_shots: int = 20) -> str:
    """Text summary: one block per group with its thresholds and flagged shots."""
    lines = [f"{len(groups)} groups; a shot is flagged when its relative NLF distance exceeds "
             "its threshold against more than half of its group"]
    for g in groups:
        lines.append("")
        head = f"[{g.label}] {g.n_shots} shots: {g.verdict}"
        if g.threshold is not None:
            head += f", threshold (median) {100 * g.threshold:.2f} %"
        lines.append(head)
        if g.reason:
            lines.append(f"  {g.reason}")
        if g.threshold_source:
            lines.append(f"  thresholds: {g.threshold_source}")
        if g.thresholds.size:
            shown = [i for i, p in enumerate(g.paths) if p in g.outliers] or list(
                range(min(g.n_shots, max_shots)))
            lines.append(f"  {'shot':<40} {'median dist %':>13} {'threshold %':>12}  flag")
            for i in shown[:max_shots]:
                flag = "OUTLIER" if g.paths[i] in g.outliers else ""
                lines.append(f"  {Path(g.paths[i]).name[-40:]:<40} "
                             f"{100 * g.median_distance[i]:>13.2f} "
                             f"{100 * g.thresholds[i]:>12.2f}  {flag}")
            if len(shown) > max_shots:
                lines.append(f"  ... {len(shown) - max_shots} more")
    return "\n".join(lines)


def write_group_report(
    results: Any,
    out: PathLike,
    *,
    group_by: str | Sequence[str] = DEFAULT_GROUP_BY,
    quantile: float = 0.95,
    title: str = "camnoise batch report",
    protect: Sequence[PathLike] = (),
) -> tuple[Path, ...]:
    """Write one HTML page per group (curves, thresholds, flagged shots) and an index.

    ``out`` is the index file, group pages ``group-NNN.html`` beside it (never over
    ``protect``); other arguments as :func:`repeatability_by_group`.  Returns the paths.
    """
    groups = repeatability_by_group(results, group_by=group_by, quantile=quantile)
    index = Path(out)
    pages: list[Path] = []
    listing: list[dict[str, Any]] = []
    for k, g in enumerate(groups):
        page = index.parent / f"group-{k:03d}.html"
        rep = g.repeatability
        sec = (report.result_section(rep, g.label, name=f"Repeatability: {g.label}")
               if rep is not None else report.Section(g.label, summary=f"No verdict: {g.reason}"))
        report.render_html(f"{title}: {g.label}", [sec], path=page, protect=protect,
                           meta={"shots": g.n_shots, "verdict": g.verdict})
        pages.append(page)
        listing.append({"label": g.label, "page": page.name, "shots": g.n_shots,
                        "verdict": g.verdict, "flagged": len(g.outliers)})
    cols = ["path", "status", "error"]
    table = (read_results(results, columns=cols) if isinstance(results, str | Path) else
             results.select([c for c in cols if c in results.column_names]))
    failed = [(str(r["path"]), str(r.get("error") or r["status"])) for r in table.to_pylist()
              if r["status"] != "ok"]
    report.render_html(title, report.batch_sections(listing, failed), path=index,
                       protect=protect, meta={"grouped by": ", ".join(_parse_group_by(group_by))})
    return (index, *pages)
