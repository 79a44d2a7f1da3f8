"""Plain-text tables of results for stdout: NLF, stack, comparison, repeatability.

Intensities and σ are in normalized units of the input's full scale ([0, 1]).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from typing import Any

import numpy as np

from camnoise.errors import InvalidInputError
from camnoise.nlf import NLF, PosteriorNLF, StackNLF
from camnoise.outputs.compare import Comparison
from camnoise.outputs.repeat import Repeatability
from camnoise.single.confidence import confidence_lines

__all__ = ["format_comparison", "format_nlf_table", "format_repeatability", "format_stack_table",
           "format_summary_table", "summary_csv", "summary_lines", "summary_rows", "valid_ranges"]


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


def _ranges_text(valid: np.ndarray, intensity: np.ndarray) -> str:
    r = valid_ranges(valid, intensity)
    if not r:
        return "none (prior only)"
    if len(r) > 6:
        n = int(np.count_nonzero(valid))
        return f"{n} bins in {len(r)} runs spanning [{r[0][0]:.3f}, {r[-1][1]:.3f}]"
    return ", ".join(f"[{a:.3f}, {b:.3f}]" for a, b in r)


def _row_bins(n_bins: int, rows: int) -> np.ndarray:
    rows = max(2, min(int(rows), n_bins))
    step = n_bins // rows
    return np.arange(step // 2, n_bins, step)[:rows]


def _spread(bins: np.ndarray, rows: int) -> np.ndarray:
    """At most ``rows`` of ``bins``, evenly spaced, first and last included."""
    if bins.size > rows:
        return bins[np.linspace(0, bins.size - 1, rows).round().astype(int)]
    return bins


def format_nlf_table(nlf: NLF | PosteriorNLF, *, rows: int = 16, title: str | None = None,
                     truth: NLF | None = None) -> str:
    """Render an NLF as a text table: intensity, σ per channel, valid range.

    Parameters
    ----------
    nlf : NLF or PosteriorNLF
        The curve; a posterior shows its median and credible band per channel.
    rows : int
        Number of intensity rows (evenly spaced bins).
    title : str, optional
        First line.
    truth : NLF, optional
        A reference curve (same channels) shown next to each channel, with the
        RMS and maximum error over all bins at the end.

    Returns
    -------
    str
        The table; values marked ``*`` are outside the supported (valid)
        range, where the prior extrapolates.  σ in normalized units.
    """
    post = nlf if isinstance(nlf, PosteriorNLF) else None
    base = nlf.map if isinstance(nlf, PosteriorNLF) else nlf
    if not isinstance(base, NLF):
        msg = f"format_nlf_table expects an NLF or PosteriorNLF, got {type(nlf).__name__}"
        raise InvalidInputError(msg)
    centre = post.median if post is not None else base.sigma
    lines = [title] if title else []
    names = list(base.channels)
    header = f"{'I':>7}"
    for n in names:
        header += f"  {'σ_' + n:>9}"
        if post is not None:
            header += f"  {f'{100 * post.credibility:.0f}% band':>19}"
        if truth is not None:
            header += f"  {'true_' + n:>9}"
    lines.append(header)
    if post is not None:
        lines.append(f"  (σ: posterior median; band: equal-tailed {100 * post.credibility:.0f}% "
                     "credible band)")
    for b in _row_bins(base.intensity.shape[0], rows):
        line = f"{base.intensity[b]:7.4f}"
        for c in range(len(names)):
            mark = " " if base.valid[c, b] else "*"
            line += f"  {centre[c, b]:8.5f}{mark}"
            if post is not None:
                band = f"[{post.lower[c, b]:.5f}, {post.upper[c, b]:.5f}]"
                line += f"  {band:>19}"
            if truth is not None:
                line += f"  {truth.sigma[c, b]:9.5f}"
        lines.append(line)
    lines.append("valid range (data support; * = extrapolated outside it):")
    for c, n in enumerate(names):
        lines.append(f"  {n}: {_ranges_text(base.valid[c], base.intensity)}")
    lines.extend(confidence_lines(base.confidence))
    if truth is not None:
        d = centre - truth.sigma
        lines.append("error against truth over all bins (normalized units):")
        for c, n in enumerate(names):
            lines.append(
                f"  {n}: RMS {np.sqrt(np.mean(d[c] ** 2)):.5f}  max {np.max(np.abs(d[c])):.5f}"
            )
    lines.append("σ and I in normalized units of full scale (×255 for 8-bit codes)")
    return "\n".join(lines)


def format_stack_table(stack: StackNLF, *, rows: int = 16, title: str | None = None) -> str:
    """Render a stack measurement: intensity, σ with its confidence interval, pixel count."""
    lines = [title] if title else []
    names = list(stack.channels)
    nb = stack.intensity.shape[0]
    header = f"{'I':>7}"
    for n in names:
        header += f"  {'σ_' + n:>9}  {'CI':>19}  {'n':>8}"
    lines.append(header)
    # Rows: evenly spaced among valid bins of any channel, else all bins.
    anyv = np.flatnonzero(stack.valid.any(axis=0))
    pick = _spread(anyv if anyv.size else np.arange(nb), rows)
    for b in pick:
        line = f"{stack.intensity[b]:7.4f}"
        for c in range(len(names)):
            if stack.valid[c, b] and np.isfinite(stack.sigma[c, b]):
                ci = f"[{stack.lower[c, b]:.5f}, {stack.upper[c, b]:.5f}]"
                line += f"  {stack.sigma[c, b]:9.5f}  {ci:>19}  {int(stack.count[c, b]):8d}"
            else:
                line += f"  {'-':>9}  {'':>19}  {int(stack.count[c, b]):8d}"
        lines.append(line)
    lines.append(f"frames: {stack.n_frames}; confidence: {stack.confidence:g}")
    if any(not stack.valid[c, b] or not np.isfinite(stack.sigma[c, b])
           for b in pick for c in range(len(names))):
        lines.append("-: not valid (fewer pixels than min_pixels_per_bin, or more of them clipped "
                     "or non-finite in some frame than max_clipped_fraction)")
    lines.append("valid range:")
    for c, n in enumerate(names):
        lines.append(f"  {n}: {_ranges_text(stack.valid[c], stack.intensity)}")
    lines.append("σ and I in normalized units of full scale")
    return "\n".join(lines)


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


def format_repeatability(rep: Repeatability, *, title: str | None = None) -> str:
    """Render a :class:`~camnoise.outputs.repeat.Repeatability` result as text."""
    lines = [title] if title else []
    labels = list(rep.labels)
    thr = rep.thresholds if rep.thresholds is not None else np.full(len(labels), rep.threshold)
    width = max(8, *(len(s) for s in labels))
    lines.append(f"shots: {len(labels)}; distance = relative RMS difference of σ on the bins "
                 "both shots support")
    lines.append(" " * (width + 3) + "".join(f"{i:>9d}" for i in range(len(labels))))
    for i, a in enumerate(labels):
        row = f"{i:>2d} {a:<{width}}"[: width + 3].ljust(width + 3)
        for j in range(len(labels)):
            v = rep.relative[i, j]
            row += f"{'-':>9}" if i == j or not np.isfinite(v) else f"{100 * v:8.2f}%"
        lines.append(row + f"   threshold {100 * thr[i]:.2f}%")
    if thr.size and np.ptp(thr) > 0:
        lines.append(f"thresholds: {100 * thr.min():.2f}% to {100 * thr.max():.2f}% per shot "
                     f"({rep.threshold_source})")
    else:
        lines.append(f"threshold: {100 * rep.threshold:.2f}% ({rep.threshold_source})")
    if rep.disagreeing_pairs:
        lines.append("pairs over the threshold: " + ", ".join(
            f"{labels[i]}~{labels[j]}" for i, j in rep.disagreeing_pairs))
    if rep.outliers:
        lines.append("shots that disagree with the others: " + ", ".join(
            labels[i] for i in rep.outliers))
    lines += [f"why: {r}" for r in rep.reasons]
    lines.append(f"verdict: {rep.verdict}")
    return "\n".join(lines)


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


def _summary_columns(rows: Sequence[dict[str, Any]]) -> list[str]:
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    return cols


def format_summary_table(rows: Sequence[dict[str, Any]], *, title: str | None = None) -> str:
    """Render :func:`summary_rows` as a text table, one line per image."""
    cols = _summary_columns(rows)
    cells = [["-" if r.get(k) is None else f"{r[k]:.5f}" if isinstance(r[k], float) else
              str(r[k]) for k in cols] for r in rows]
    widths = [max(len(k), *(len(c[i]) for c in cells)) for i, k in enumerate(cols)]
    lines = [title] if title else []
    lines.append("  ".join(k.ljust(w) for k, w in zip(cols, widths, strict=True)))
    for c in cells:
        lines.append("  ".join(v.ljust(w) for v, w in zip(c, widths, strict=True)))
    lines.append("σ over each channel's supported bins (posterior: the posterior median), "
                 "normalized units")
    return "\n".join(lines)


def summary_csv(rows: Sequence[dict[str, Any]]) -> str:
    """Render :func:`summary_rows` as CSV text (header line, one row per image)."""
    cols = _summary_columns(rows)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow(["" if r.get(k) is None else
                    (f"{r[k]:.6g}" if isinstance(r[k], float) else r[k]) for k in cols])
    return buf.getvalue()


def format_comparison(cmp: Comparison, *, rows: int = 16, title: str | None = None) -> str:
    """Render a :class:`~camnoise.outputs.compare.Comparison`: σ side by side per pair.

    Each column pair is one (estimate channel, reference channel) pair as the
    comparison matched them; the lines below say how they were matched, the
    figures per pair, the verdict, the thresholds it used and why.
    """
    lines: list[str] = [title] if title else []
    pairs = list(cmp.pairs)
    header = f"{'I':>7}"
    for a, b in pairs:
        header += f"  {'single_' + a:>10}  {'ref_' + b:>10}"
    lines.append(header)
    both = np.flatnonzero(cmp.mask.any(axis=0))
    pick = _spread(both if both.size else np.flatnonzero(cmp.stack_valid.any(axis=0)), rows)
    for b in pick:
        line = f"{cmp.intensity[b]:7.4f}"
        for p in range(len(pairs)):
            e = f"{cmp.estimate[p, b]:9.5f}" + (" " if cmp.estimate_valid[p, b] else "*")
            ok = cmp.stack_valid[p, b] and np.isfinite(cmp.stack_sigma[p, b])
            t = f"{cmp.stack_sigma[p, b]:10.5f}" if ok else f"{'-':>10}"
            line += f"  {e:>10}  {t}"
        lines.append(line)
    if cmp.point == "median":
        lines.append("single: posterior median (* = extrapolated); ref: reference σ "
                     "(- = not measured)")
    else:
        lines.append("single: estimate (* = extrapolated); ref: reference σ (- = not measured)")
    lines.append("channels: " + "; ".join(cmp.notes))
    lines.append("summary:")
    lines.extend(summary_lines(cmp.per_channel(), indent="  "))
    thr = cmp.thresholds
    lines.append(f"thresholds: agree if relative error <= {100 * thr['agree_rel_error']:.0f}%"
                 + (f" and at least {100 * thr['min_inside']:.0f}% of bins inside the band"
                    if cmp.credibility is not None else "")
                 + f"; at least {thr['min_bins']} common bins")
    lines.append(f"verdict: {cmp.verdict}: " + "; ".join(cmp.reasons))
    return "\n".join(lines)
