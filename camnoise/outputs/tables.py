"""Tables of results, one builder per kind: what a page shows and what a command prints.

Each builder returns a :class:`~camnoise.outputs.html.Table`; numbers are rounded to
what their band supports (:func:`num`); σ is in DN when ``full_scale`` is given.
"""

from __future__ import annotations

import csv
import html
import io
from collections.abc import Sequence
from typing import Any

import numpy as np

from camnoise.nlf import N_BINS, NLF, PosteriorNLF, StackNLF
from camnoise.outputs.compare import Comparison
from camnoise.outputs.html import Html, Table
from camnoise.outputs.repeat import Repeatability

__all__ = ["comparison_lines", "comparison_table", "nlf_table", "num", "repeat_lines",
           "repeat_table", "stack_table", "summary_csv", "summary_lines", "summary_rows",
           "valid_ranges"]

EXTRAPOLATED = "grey, *: extrapolated (no data support); σ rounded to what its band supports"


def valid_ranges(valid: np.ndarray, intensity: np.ndarray) -> list[tuple[float, float]]:
    """Return the runs of True bins as (low, high) intensity intervals.

    Each interval spans from the lower edge of its first bin to the upper
    edge of its last bin (normalized units).
    """
    v = np.asarray(valid, dtype=bool)
    x = np.asarray(intensity, dtype=np.float64)
    if v.size == 0:
        return []
    half = 0.5 * (x[1] - x[0]) if x.size > 1 else 0.5
    edges = np.flatnonzero(np.diff(np.concatenate([[0], v.astype(np.int8), [0]])))
    return [(float(x[a] - half), float(x[b - 1] + half)) for a, b in zip(edges[::2], edges[1::2],
                                                                        strict=True)]


def _row_bins(n_bins: int, rows: int) -> np.ndarray:
    rows = max(2, min(int(rows), n_bins))
    step = n_bins // rows
    return np.arange(step // 2, n_bins, step)[:rows]


def num(v: float, spread: float | None = None) -> str:
    """Return ``v`` with the decimals its ``spread`` supports (two digits of it), else 3 digits."""
    if not np.isfinite(v):
        return "–"
    ref = spread if spread is not None and spread > 0 else abs(v) / 10 if v else 1.0
    return f"{v:,.{min(6, int(max(0, 1 - np.floor(np.log10(ref)))))}f}"


def _band(v: float, lo: float | None, hi: float | None, k: float, ok: bool = True) -> Any:
    """``v (lo–hi)`` scaled by ``k``, rounded to the band; marked when not ``ok``."""
    if lo is None or hi is None:
        text = num(v * k)
    else:
        sp = (hi - lo) * k
        text = f"{num(v * k, sp)} ({num(lo * k, sp)}–{num(hi * k, sp)})"
    return text if ok else Html(f'<span class="ext">{html.escape(text)}</span>')


def nlf_table(nlf: NLF | PosteriorNLF, *, full_scale: float | None = None, rows: int = 16,
              truth: NLF | None = None) -> Table:
    """σ per channel at ``rows`` intensities (a posterior's median with its band)."""
    post = nlf if isinstance(nlf, PosteriorNLF) else None
    base = nlf.map if isinstance(nlf, PosteriorNLF) else nlf
    centre = post.median if post is not None else base.sigma
    k, unit = (full_scale, " (DN)") if full_scale else (1.0, "")
    band = f" ({100 * post.credibility:.0f} % band)" if post is not None else ""
    head = (f"intensity{unit}", *(("normalized",) if full_scale else ()),
            *(f"σ {c}{unit}{band}" for c in base.channels),
            *(f"true {c}" for c in (truth.channels if truth else ())))
    cells = tuple((num(base.intensity[b] * k, 1.0 if full_scale else 0.01),
                   *((f"{base.intensity[b]:.3f}",) if full_scale else ()),
                   *(_band(centre[c, b], post.lower[c, b] if post else None,
                           post.upper[c, b] if post else None, k, bool(base.valid[c, b]))
                     for c in range(base.n_channels)),
                   *(num(t * k) for t in (truth.sigma[:, b] if truth else ())))
                  for b in _row_bins(N_BINS, rows))
    return Table(head, cells, EXTRAPOLATED)


def stack_table(stack: StackNLF, *, full_scale: float | None = None, rows: int = 16) -> Table:
    """σ with its confidence interval and the pixel count per channel, at measured bins."""
    k, unit = (full_scale, " (DN)") if full_scale else (1.0, "")
    anyv = np.flatnonzero(stack.valid.any(axis=0))
    pick = anyv[np.linspace(0, anyv.size - 1, rows).round().astype(int)] if anyv.size > rows \
        else (anyv if anyv.size else _row_bins(N_BINS, rows))
    ok = stack.valid & np.isfinite(stack.sigma)
    head = (f"intensity{unit}", *(h for c in stack.channels
                                  for h in (f"σ {c}{unit} ({100 * stack.confidence:.0f} % CI)",
                                            f"pixels {c}")))
    cells = tuple((num(stack.intensity[b] * k, 1.0 if full_scale else 0.01), *(
        v for c in range(len(stack.channels)) for v in (
            _band(stack.sigma[c, b], stack.lower[c, b], stack.upper[c, b], k) if ok[c, b]
            else "–", int(stack.count[c, b])))) for b in pick)
    return Table(head, cells, "–: too few unclipped pixels in the bin")


def comparison_table(cmp: Comparison) -> Table:
    """Per channel pair: common bins, relative error, bias, reference bins inside the band."""
    return Table(("channel", "bins", "relative error", "bias", "inside band"), tuple(
        (a if a == b else f"{a} vs {b}", int(cmp.n_bins[p]), f"{100 * cmp.rel_error[p]:.1f} %",
         f"{100 * cmp.rel_bias[p]:+.1f} %",
         "–" if cmp.inside is None else f"{100 * cmp.inside[p]:.0f} %")
        for p, (a, b) in enumerate(cmp.pairs)))


def comparison_lines(cmp: Comparison) -> list[str]:
    """How the channels were paired, the thresholds and the verdict with its reasons."""
    thr = cmp.thresholds
    return ["channels: " + "; ".join(cmp.notes),
            f"thresholds: agree if relative error <= {100 * thr['agree_rel_error']:.0f}%"
            + (f" and at least {100 * thr['min_inside']:.0f}% of bins inside the band"
               if cmp.credibility is not None else "")
            + f"; at least {thr['min_bins']} common bins",
            f"verdict: {cmp.verdict}: " + "; ".join(cmp.reasons)]


def repeat_table(rep: Repeatability) -> Table:
    """Per shot: its median distance to the others, its threshold, whether it is an outlier."""
    n = len(rep.labels)
    thr = rep.thresholds if rep.thresholds is not None else np.full(n, rep.threshold)
    rel = np.asarray(rep.relative, dtype=np.float64)
    others = [np.delete(rel[i], i) for i in range(rel.shape[0])]
    med = [float(np.nanmedian(o)) if np.isfinite(o).any() else np.nan for o in others]
    return Table(("#", "shot", "median distance", "threshold", "flag"), tuple(
        (i + 1, rep.labels[i], f"{100 * med[i]:.1f} %", f"{100 * thr[i]:.1f} %",
         "outlier" if i in rep.outliers else "") for i in range(n)))


def repeat_lines(rep: Repeatability) -> list[str]:
    """Return the thresholds, the pairs and shots over them, the reasons and the verdict."""
    labels = list(rep.labels)
    thr = rep.thresholds
    lines = [f"thresholds: {100 * thr.min():.2f}% to {100 * thr.max():.2f}% per shot "
             f"({rep.threshold_source})" if thr is not None and thr.size and np.ptp(thr) > 0
             else f"threshold: {100 * rep.threshold:.2f}% ({rep.threshold_source})"]
    if rep.disagreeing_pairs:
        lines.append("pairs over the threshold: " + ", ".join(
            f"{labels[i]}~{labels[j]}" for i, j in rep.disagreeing_pairs))
    if rep.outliers:
        lines.append("shots that disagree with the others: " + ", ".join(
            labels[i] for i in rep.outliers))
    return [*lines, *(f"why: {r}" for r in rep.reasons), f"verdict: {rep.verdict}"]


def summary_lines(summary: dict[str, Any], indent: str) -> list[str]:
    """Render a summary dict as ``key: value`` lines (nested dicts as ``a=b, ...``)."""
    return [f"{indent}{k}: " + (", ".join(f"{a}={_fmt(b)}" for a, b in v.items())
                                 if isinstance(v, dict) else _fmt(v)) for k, v in summary.items()]


def _fmt(v: Any) -> str:
    if isinstance(v, float | np.floating):
        return "nan" if not np.isfinite(v) else f"{float(v):.4g}"
    if isinstance(v, list | tuple) and v and isinstance(v[0], float | np.floating):
        return "[" + ", ".join(f"{float(x):.4g}" for x in v) + "]"
    return str(v)


def summary_rows(entries: Sequence[tuple[str, NLF | PosteriorNLF]]) -> list[dict[str, Any]]:
    """One summary row per (image name, result): span of the supported bins, σ median and max.

    σ (a posterior's median) over each channel's supported bins, normalized units.
    """
    rows: list[dict[str, Any]] = []
    for name, res in entries:
        post = res if isinstance(res, PosteriorNLF) else None
        base = res.map if isinstance(res, PosteriorNLF) else res
        centre = post.median if post is not None else base.sigma
        anyv = np.asarray(base.valid.any(axis=0), dtype=bool)
        spans = valid_ranges(anyv, base.intensity)
        row: dict[str, Any] = {
            "image": name, "result": "posterior NLF" if post is not None else "NLF",
            "method": base.method, "valid_bins": int(anyv.sum()),
            "valid_from": spans[0][0] if spans else None,
            "valid_to": spans[-1][1] if spans else None}
        for c, ch in enumerate(base.channels):
            v = base.valid[c]
            row[f"sigma_median_{ch}"] = float(np.median(centre[c, v])) if v.any() else None
            row[f"sigma_max_{ch}"] = float(np.max(centre[c, v])) if v.any() else None
        rows.append(row)
    return rows


def summary_csv(rows: Sequence[dict[str, Any]]) -> str:
    """Render :func:`summary_rows` as CSV text (header line, one row per image)."""
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow(["" if r.get(k) is None else
                    (f"{r[k]:.6g}" if isinstance(r[k], float) else r[k]) for k in cols])
    return buf.getvalue()
