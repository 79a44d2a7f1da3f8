"""Plain-text tables of results for stdout: NLF, stack, comparison, repeatability.

Intensities and σ are in normalized units of the input's full scale ([0, 1]).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from camnoise.errors import InvalidInputError
from camnoise.nlf import NLF, PosteriorNLF, StackNLF

__all__ = [
    "format_comparison_table",
    "format_nlf_table",
    "format_repeatability",
    "format_stack_table",
    "summary_lines",
    "valid_ranges",
]


# --------------------------------------------------------------------------- text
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
    lines: list[str] = []
    if title:
        lines.append(title)
    names = list(base.channels)
    header = f"{'I':>7}"
    for n in names:
        header += f"  {'σ_' + n:>9}"
        if post is not None:
            header += f"  {f'{100 * post.credibility:.0f}% band':>19}"
        if truth is not None:
            header += f"  {'true_' + n:>9}"
    lines.append(header)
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
    lines: list[str] = []
    if title:
        lines.append(title)
    names = list(stack.channels)
    nb = stack.intensity.shape[0]
    header = f"{'I':>7}"
    for n in names:
        header += f"  {'σ_' + n:>9}  {'CI':>19}  {'n':>8}"
    lines.append(header)
    # Rows: evenly spaced among valid bins of any channel, else all bins.
    anyv = np.flatnonzero(stack.valid.any(axis=0))
    pick = anyv if anyv.size else np.arange(nb)
    if pick.size > rows:
        pick = pick[np.linspace(0, pick.size - 1, rows).round().astype(int)]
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
    lines.append("valid range:")
    for c, n in enumerate(names):
        lines.append(f"  {n}: {_ranges_text(stack.valid[c], stack.intensity)}")
    lines.append("σ and I in normalized units of full scale")
    return "\n".join(lines)


def format_comparison_table(single: NLF, stack: StackNLF, summary: dict[str, Any], *,
                            rows: int = 16, title: str | None = None) -> str:
    """Render single-image vs stack σ side by side, with a summary dict below.

    ``summary`` holds per-channel figures, e.g. ``{"R": {"rel_error": ...}}``,
    or scalar entries; it is printed as ``key: value`` lines.
    """
    lines: list[str] = []
    if title:
        lines.append(title)
    names = list(single.channels)
    header = f"{'I':>7}"
    for n in names:
        header += f"  {'single_' + n:>10}  {'stack_' + n:>10}"
    lines.append(header)
    both = np.flatnonzero((single.valid & stack.valid[: single.n_channels]).any(axis=0))
    pick = both if both.size else np.flatnonzero(stack.valid.any(axis=0))
    if pick.size > rows:
        pick = pick[np.linspace(0, pick.size - 1, rows).round().astype(int)]
    for b in pick:
        line = f"{single.intensity[b]:7.4f}"
        for c in range(len(names)):
            s = f"{single.sigma[c, b]:9.5f}" + (" " if single.valid[c, b] else "*")
            ok = c < stack.sigma.shape[0] and stack.valid[c, b] and np.isfinite(stack.sigma[c, b])
            t = f"{stack.sigma[c, b]:10.5f}" if ok else f"{'-':>10}"
            line += f"  {s:>10}  {t}"
        lines.append(line)
    lines.append("summary:")
    lines.extend(summary_lines(summary, indent="  "))
    return "\n".join(lines)


def summary_lines(summary: dict[str, Any], indent: str) -> list[str]:
    """Render a summary dict as ``key: value`` lines (nested dicts as ``a=b, ...``)."""
    out: list[str] = []
    for k, v in summary.items():
        if isinstance(v, dict):
            inner = ", ".join(f"{a}={_fmt(b)}" for a, b in v.items())
            out.append(f"{indent}{k}: {inner}")
        else:
            out.append(f"{indent}{k}: {_fmt(v)}")
    return out


def _fmt(v: Any) -> str:
    if isinstance(v, float | np.floating):
        return "nan" if not np.isfinite(v) else f"{float(v):.4g}"
    if isinstance(v, list | tuple) and v and isinstance(v[0], float | np.floating):
        return "[" + ", ".join(f"{float(x):.4g}" for x in v) + "]"
    return str(v)


def format_repeatability(rep: Any, *, title: str | None = None) -> str:
    """Render a :class:`camnoise.outputs.repeat.Repeatability` result as text."""
    lines: list[str] = []
    if title:
        lines.append(title)
    labels = list(rep.labels)
    width = max(8, *(len(s) for s in labels))
    lines.append(f"shots: {len(labels)}; distance = relative RMS difference of σ on the bins "
                 "both shots support")
    lines.append(" " * (width + 3) + "".join(f"{i:>9d}" for i in range(len(labels))))
    for i, a in enumerate(labels):
        row = f"{i:>2d} {a:<{width}}"[: width + 3].ljust(width + 3)
        for j in range(len(labels)):
            v = rep.relative[i, j]
            row += f"{'-':>9}" if i == j or not np.isfinite(v) else f"{100 * v:8.2f}%"
        thr_i = rep.thresholds[i] if rep.thresholds is not None else rep.threshold
        row += f"   threshold {100 * thr_i:.2f}%"
        lines.append(row)
    if rep.thresholds is not None and len(rep.thresholds) and np.ptp(rep.thresholds) > 0:
        lo, hi = float(np.min(rep.thresholds)), float(np.max(rep.thresholds))
        lines.append(f"thresholds: {100 * lo:.2f}% to {100 * hi:.2f}% per shot "
                     f"({rep.threshold_source})")
    else:
        lines.append(f"threshold: {100 * rep.threshold:.2f}% ({rep.threshold_source})")
    if rep.disagreeing_pairs:
        lines.append("pairs over the threshold: " + ", ".join(
            f"{labels[i]}~{labels[j]}" for i, j in rep.disagreeing_pairs))
    if rep.outliers:
        lines.append("shots that disagree with the others: " + ", ".join(
            labels[i] for i in rep.outliers))
    lines.append(f"verdict: {rep.verdict}")
    return "\n".join(lines)
