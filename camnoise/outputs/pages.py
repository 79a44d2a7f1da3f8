"""What a report says first, per kind of result: a sentence, a picture, then the evidence.

Per image: σ at mid-grey in the file's code values (DN) and normalized units, the band,
the patches it was read from and the range they cover; the photo with the patches
that set the lower envelope outlined, and the NLF.  Warnings become
:class:`~camnoise.outputs.html.Advice` (what was seen, what it means for the numbers,
what to do); one every image of a page shares is said once, at the top.  Numbers are
rounded to what their band supports.
"""

from __future__ import annotations

import dataclasses
import html
import json
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from camnoise.nlf import N_BINS, NLF, NoiseSamples, PosteriorNLF, StackNLF, bin_index, jsonable
from camnoise.outputs.compare import Comparison
from camnoise.outputs.html import Advice, Figure, Html, Section, Table
from camnoise.outputs.plots import (
    plot_comparison,
    plot_distances,
    plot_emva,
    plot_nlf,
    plot_repeatability,
    plot_samples,
    plot_stack_vs_single,
)
from camnoise.outputs.repeat import Repeatability
from camnoise.outputs.tables import (
    _row_bins,
    format_comparison,
    format_nlf_table,
    format_repeatability,
    format_stack_table,
    valid_ranges,
)
from camnoise.single.confidence import confidence_warning
from camnoise.single.envelope import ENVELOPE_BIN_WIDTH, FLAT_SIGMA

__all__ = ["advice_for", "batch_sections", "emva_section", "envelope_blocks", "figures_of",
           "full_scale_of", "overview", "profile_section", "result_section"]

#: Warnings by the words they contain: what it is, what it means for the numbers, what to do.
_ADVICE = (
    (("texture",), "texture may be read as noise",
     "σ may read high: even the flattest patches hold texture or in-camera processing",
     "photograph a flatter scene (a grey card, a defocused wall, a clear sky), use the raw "
     "file, or measure a stack of frames (camnoise stack)"),
    (("few intensities", "of bins"), "few intensities measured",
     "outside the measured range the curve is the prior's guess (dashed in the plot)",
     "include more tones, from shadows to highlights (a grey ramp, a step chart)"),
    (("converge",), "the fit did not converge",
     "the curve is the best point found, not a solution", "rerun; if it persists, report it"),
    (("--bit-depth", "bits used"), "the bit depth may be wrong",
     "σ in DN assumes the wrong full scale", "pass --bit-depth as the message says"),
    (("clip", "saturat"), "clipped pixels", "clipped pixels carry no noise: the range's ends "
     "are not measured", "expose so that fewer pixels clip"),
)


def full_scale_of(meta: dict[str, Any]) -> float | None:
    """Return the code value (DN) of intensity 1 of a frame's metadata (None: float data)."""
    white, black = meta.get("white_level"), meta.get("black_level")
    if white is not None:
        return float(np.mean(white) - np.mean(black if black is not None else 0))
    bits = meta.get("bit_depth", meta.get("bits"))
    return float(2**bits - 1) if isinstance(bits, int) and 1 < bits <= 16 else None


def envelope_blocks(samples: NoiseSamples) -> np.ndarray:
    """Return the blocks (k, 3) that set the lower envelope (where the noise was read).

    Per channel and envelope bin, the block of least σ̂; none without the samples' blocks.
    """
    if samples.block is None or not len(samples):
        return np.zeros((0, 3), np.int64)
    keep = np.flatnonzero(samples.sigma >= FLAT_SIGMA)
    key = samples.channel[keep] * 1000 + bin_index(samples.intensity[keep],
                                                   round(1 / ENVELOPE_BIN_WIDTH))
    idx = np.lexsort((samples.sigma[keep], key))
    first = np.unique(key[idx], return_index=True)[1]
    return np.unique(samples.block[keep[idx[first]]], axis=0)


def advice_for(messages: Iterable[str], where: str = "") -> tuple[Advice, ...]:
    """Advice for warning messages: what each means and what to do (same kind once)."""
    out: dict[str, Advice] = {}
    for m in messages:
        low = m.lower()
        kind, means, action = next(((k, mn, a) for words, k, mn, a in _ADVICE
                                    if any(w in low for w in words)), (m, "", ""))
        out.setdefault(kind, Advice(m, means, action, where))
    return tuple(out.values())


def _num(v: float, spread: float | None = None) -> str:
    """``v`` to the decimals its ``spread`` supports (2 digits of it), else 3 digits."""
    if not np.isfinite(v):
        return "–"
    ref = spread if spread is not None and spread > 0 else abs(v) / 10 if v else 1.0
    d = int(max(0, 1 - np.floor(np.log10(ref))))
    return f"{v:,.{min(d, 6)}f}"


def _facts(res: NLF | PosteriorNLF) -> dict[str, Any]:
    """σ at mid-grey (or the supported intensity nearest it), its band, patches, range."""
    post = res if isinstance(res, PosteriorNLF) else None
    base = res.map if isinstance(res, PosteriorNLF) else res
    centre = post.median if post is not None else base.sigma
    anyv = np.asarray(base.valid.any(axis=0), dtype=bool)
    b0 = N_BINS // 2
    if anyv.any() and not anyv[b0]:
        ok = np.flatnonzero(anyv)
        b0 = int(ok[np.argmin(np.abs(ok - b0))])
    spans = valid_ranges(anyv, base.intensity)
    s, diag = base.samples, base.diagnostics
    if s is not None and len(s):
        patches = (len(np.unique(s.block, axis=0)) if s.block is not None
                   else int(np.bincount(s.channel).max()))
    else:
        patches = int(diag.get("n_samples", 0)) // base.n_channels
    blocks = envelope_blocks(s) if s is not None else None
    return {"at": float(base.intensity[b0]), "sigma": float(centre[:, b0].mean()),
            "band": None if post is None else (float(post.lower[:, b0].mean()),
                                               float(post.upper[:, b0].mean())),
            "span": (spans[0][0], spans[-1][1]) if spans else None, "patches": patches,
            "flat": len(blocks) if blocks is not None and len(blocks) else diag.get(
                "n_envelope"), "blocks": blocks,
            "confidence": (base.confidence or {}).get("label", "–")}


def _sentence(f: dict[str, Any], full_scale: float | None, cred: float, truth: bool) -> str:
    k = full_scale or 1.0
    unit = " DN" if full_scale else ""
    spread = (f["band"][1] - f["band"][0]) * k if f["band"] else None
    where = ("mid-grey" if abs(f["at"] - 0.5) < 0.01 else
             f"{100 * f['at']:.0f} % of full scale (the supported level nearest mid-grey)")
    text = (f"{'True noise' if truth else 'Noise'} σ ≈ {_num(f['sigma'] * k, spread)}{unit} "
            f"at {where}")
    norm = _num(f["sigma"], spread / k if spread else None)
    scale = f"{norm} of full scale {full_scale:g}" if full_scale else "normalized units"
    if truth:
        return text + f" ({scale}), the simulated camera's exact curve."
    if f["band"]:
        lo, hi = f["band"]
        text += (f" ({100 * cred:.0f} %: {_num(lo * k, spread)}–{_num(hi * k, spread)}{unit}; "
                 f"{scale})")
    else:
        text += f" ({scale}; no band: camnoise posterior gives one)"
    if f["span"] is None:
        return text + ". No intensity is supported by data: the whole curve is the prior's."
    a, b = f["span"]
    read = f"the {f['flat']} flattest of {f['patches']:,} patches" if f["flat"] else (
        f"{f['patches']:,} patches")
    return text + f", read from {read}, covering {100 * a:.0f}–{100 * b:.0f} % of the range."


def _cell(v: float, spread: float | None, ok: bool) -> Any:
    s = _num(v, spread)
    return s if ok else Html(f'<span class="ext">{html.escape(s)}</span>')


def _bins_table(res: NLF | PosteriorNLF, full_scale: float | None, rows: int,
                truth: NLF | None) -> Table:
    post = res if isinstance(res, PosteriorNLF) else None
    base = res.map if isinstance(res, PosteriorNLF) else res
    k, unit = (full_scale, " (DN)") if full_scale else (1.0, "")
    centre = post.median if post is not None else base.sigma
    head = ["intensity" + unit, *(["normalized"] if full_scale else [])]
    head += [f"σ {c}{unit}" + (f" ({100 * post.credibility:.0f} % band)" if post else "")
             for c in base.channels] + [f"true {c}" for c in (truth.channels if truth else ())]
    out = []
    for b in _row_bins(N_BINS, rows):
        row: list[Any] = [_num(base.intensity[b] * k, 1.0 if full_scale else 1e-3)]
        row += [f"{base.intensity[b]:.3f}"] if full_scale else []
        for c in range(base.n_channels):
            sp = (post.upper[c, b] - post.lower[c, b]) * k if post is not None else None
            cell = _num(centre[c, b] * k, sp) + (
                f" ({_num(post.lower[c, b] * k, sp)}–{_num(post.upper[c, b] * k, sp)})"
                if post is not None else "")
            row.append(cell if base.valid[c, b] else Html(
                f'<span class="ext">{html.escape(cell)}</span>'))
        row += [_num(t * k) for t in (truth.sigma[:, b] if truth else ())]
        out.append(tuple(row))
    return Table(tuple(head), tuple(out), "grey italic: extrapolated (no data support); "
                 "σ rounded to what its band supports")


def _image_section(res: NLF | PosteriorNLF, title: str, name: str, *, truth: NLF | None,
                   rows: int, is_truth: bool, figures: bool, full_scale: float | None,
                   thumb: bytes | None, warnings: Sequence[str], anchor: str) -> Section:
    base = res.map if isinstance(res, PosteriorNLF) else res
    f = _facts(res)
    cred = res.credibility if isinstance(res, PosteriorNLF) else 0.0
    conf = confidence_warning(base.confidence)
    advice = advice_for([*([conf] if conf else []), *warnings])
    figs: list[Figure] = []
    details = [Section("Values per intensity",
                       tables=(_bins_table(res, full_scale, rows, truth),))]
    if figures:
        if thumb is not None:
            n = 0 if f["blocks"] is None else len(f["blocks"])
            figs.append(Figure(thumb, (
                f"outlined: the {n} flattest patches, where the noise was read" if n else
                "the image"), "thumbnail"))
        figs.append(Figure(plot_nlf(res, truth=truth, is_truth=is_truth, full_scale=full_scale),
                           "σ per channel; dashed: extrapolated (no data); grey: no channel "
                           "has data", "nlf"))
        if base.samples is not None and len(base.samples):
            details.append(Section("Noise samples and their lower envelope", figures=(
                Figure(plot_samples(base, full_scale=full_scale), "each dot a patch's σ̂ (a "
                       "subsample); the curve follows the lower edge", "samples"),)))
    return Section(name, summary=_sentence(f, full_scale, cred, is_truth), advice=advice,
                   figures=tuple(figs), details=tuple(details), anchor=anchor,
                   row=() if is_truth else _row(f, full_scale),
                   table=format_nlf_table(res, rows=rows, title=title, truth=truth))


def _stack_section(st: StackNLF, title: str, name: str, *, truth: NLF | None, rows: int,
                   figures: bool, full_scale: float | None, anchor: str) -> Section:
    k, unit = (full_scale, " DN") if full_scale else (1.0, "")
    anyv = st.valid.any(axis=0) & np.isfinite(st.sigma).any(axis=0)
    spans = valid_ranges(anyv, st.intensity)
    if spans:
        ok = np.flatnonzero(anyv)
        b0 = int(ok[np.argmin(np.abs(ok - N_BINS // 2))])
        lo, hi = np.nanmean(st.lower[:, b0]) * k, np.nanmean(st.upper[:, b0]) * k
        sp = float(hi - lo)
        summary = (f"Noise σ ≈ {_num(np.nanmean(st.sigma[:, b0]) * k, sp)}{unit} at "
                   f"{100 * st.intensity[b0]:.0f} % of full scale ({100 * st.confidence:.0f} % "
                   f"interval {_num(lo, sp)}–{_num(hi, sp)}{unit}), measured over "
                   f"{st.n_frames} frames at {int(anyv.sum())} intensities covering "
                   f"{100 * spans[0][0]:.0f}–{100 * spans[-1][1]:.0f} % of the range.")
    else:
        summary = "No intensity bin holds enough unclipped pixels: nothing was measured."
    rows_ = []
    for b in _row_bins(N_BINS, rows):
        row: list[Any] = [_num(st.intensity[b] * k, 1.0 if full_scale else 1e-3)]
        for c in range(len(st.channels)):
            good = bool(st.valid[c, b] and np.isfinite(st.sigma[c, b]))
            sp = float(st.upper[c, b] - st.lower[c, b]) * k
            row += [f"{_num(st.sigma[c, b] * k, sp)} ({_num(st.lower[c, b] * k, sp)}–"
                    f"{_num(st.upper[c, b] * k, sp)})" if good else "–", int(st.count[c, b])]
        rows_.append(tuple(row))
    head = (f"intensity{' (DN)' if full_scale else ''}",
            *(h for c in st.channels for h in (f"σ {c}{unit.rstrip()} (CI)", f"pixels {c}")))
    figs = (Figure(plot_stack_vs_single(st, truth, full_scale=full_scale),
                   "σ per channel with its confidence interval; dotted: the true NLF", "stack"),
            ) if figures else ()
    return Section(name, summary=summary, figures=figs, anchor=anchor, details=(
        Section("Values per intensity", tables=(Table(head, tuple(rows_)),)),),
        table=format_stack_table(st, rows=rows, title=title))


_VERDICT = {"agree": "agrees with", "disagree": "disagrees with",
            "insufficient": "cannot be judged against"}


def _compare_section(cmp: Comparison, title: str, name: str, *, truth: NLF | None, rows: int,
                     figures: bool, full_scale: float | None, anchor: str) -> Section:
    s, thr = cmp.summary, cmp.thresholds
    verb = _VERDICT.get(cmp.verdict) or (
        f"reads {'higher' if s.get('rel_bias', 0) > 0 else 'lower'} than (is biased against)")
    text = f"The single-image estimate {verb} the reference"
    if s.get("n_bins"):
        text += (f": mean relative error {100 * s.get('rel_error', np.nan):.0f} % over "
                 f"{s['n_bins']} common bins (agreement: within "
                 f"{100 * thr.get('agree_rel_error', np.nan):.0f} %)")
        if s.get("inside") is not None:
            text += (f", {100 * s['inside']:.0f} % of the reference's bins inside the "
                     f"{100 * (cmp.credibility or 0):.0f} % band")
    rows_ = tuple((a if a == b else f"{a} vs {b}", int(cmp.n_bins[p]),
                   f"{100 * cmp.rel_error[p]:.1f} %", f"{100 * cmp.rel_bias[p]:+.1f} %",
                   "–" if cmp.inside is None else f"{100 * cmp.inside[p]:.0f} %")
                  for p, (a, b) in enumerate(cmp.pairs))
    figs = (Figure(plot_comparison(cmp, truth=truth, full_scale=full_scale),
                   "reference σ (points, with its interval) and the single-image curve",
                   "compare"),) if figures else ()
    return Section(name, summary=text + ".", figures=figs, anchor=anchor,
                   tables=(Table(("channel", "bins", "relative error", "bias", "inside band"),
                                 rows_),),
                   text="Why: " + "; ".join(cmp.reasons) + "\n\n" + "; ".join(cmp.notes),
                   table=format_comparison(cmp, rows=rows, title=title))


def _repeat_section(rep: Repeatability, title: str, name: str, *, figures: bool,
                    anchor: str) -> Section:
    labels, n = list(rep.labels), len(rep.labels)
    thr = rep.thresholds if rep.thresholds is not None else np.full(n, rep.threshold)
    rel = np.asarray(rep.relative, dtype=np.float64)
    med = [np.nanmedian(np.delete(rel[i], i)) if n > 1 and np.isfinite(np.delete(rel[i], i)).any()
           else np.nan for i in range(n)]
    bad = [labels[i] for i in rep.outliers]
    if rep.verdict == "insufficient":
        text = "No verdict: " + ("; ".join(rep.reasons) or "the shots cannot be compared") + "."
    elif bad:
        text = (f"{len(bad)} of {n} shots disagree with the others: {', '.join(bad)} (each "
                "farther than its threshold from more than half of the others).")
    elif rep.verdict == "inconsistent":
        text = (f"The shots do not all agree ({len(rep.disagreeing_pairs)} pairs over their "
                "threshold), but no single shot stands out.")
    else:
        text = (f"All {n} shots give the same NLF: every distance is within its threshold "
                f"(median distance {100 * np.nanmedian(med):.1f} %, threshold "
                f"{100 * np.nanmedian(thr):.1f} %).")
    nums = [str(i + 1) for i in range(n)]
    figs: tuple[Figure, ...] = ()
    if figures:
        figs = (Figure(plot_distances(rel, nums, outliers=rep.outliers, thresholds=thr),
                       "relative distance between the shots' NLFs (×: over the row's threshold;"
                       " red: outliers)", "distances"),)
        if rep.nlfs:
            figs += (Figure(plot_repeatability(list(rep.nlfs), nums, outliers=rep.outliers),
                            "NLF of each shot, by number; outliers dashed red", "curves"),)
    table = Table(("#", "shot", "median distance", "threshold", "flag"), tuple(
        (i + 1, labels[i], f"{100 * med[i]:.1f} %", f"{100 * thr[i]:.1f} %",
         "outlier" if i in rep.outliers else "") for i in range(n)))
    return Section(name, summary=text, figures=figs, tables=(table,), anchor=anchor,
                   text=f"Thresholds: {rep.threshold_source}.",
                   table=format_repeatability(rep, title=title))


def result_section(result: Any, title: str, *, name: str | None = None,
                   truth: NLF | None = None, rows: int = 16, is_truth: bool = False,
                   figures: bool = True, full_scale: float | None = None,
                   thumb: bytes | None = None, warnings: Sequence[str] = (),
                   anchor: str = "") -> Section:
    """Build the report section of one result: its sentence, pictures, tables, details.

    ``result`` is an NLF, PosteriorNLF, StackNLF, Comparison or Repeatability (anything
    else is shown as its JSON entries); ``title`` heads its plain-text ``table`` (what
    the command prints), ``name`` the section (default ``title``); ``truth`` is a known
    NLF drawn with it, ``is_truth`` says the NLF is itself one (a simulated camera's).
    ``full_scale`` is the input's code value (DN) of intensity 1, ``thumb`` the image's
    :func:`~camnoise.outputs.plots.thumbnail` (with :func:`envelope_blocks` outlined),
    ``warnings`` the messages the estimate raised.  ``figures=False`` draws nothing.
    """
    name = name or title
    if isinstance(result, NLF | PosteriorNLF):
        return _image_section(result, title, name, truth=truth, rows=rows, is_truth=is_truth,
                              figures=figures, full_scale=full_scale, thumb=thumb,
                              warnings=warnings, anchor=anchor)
    kw: dict[str, Any] = {"figures": figures, "anchor": anchor}
    if isinstance(result, Repeatability):
        return _repeat_section(result, title, name, **kw)
    kw.update(truth=truth, rows=rows, full_scale=full_scale)
    if isinstance(result, StackNLF):
        return _stack_section(result, title, name, **kw)
    if isinstance(result, Comparison):
        return _compare_section(result, title, name, **kw)
    data = jsonable(result)
    entries = data.items() if isinstance(data, dict) else enumerate(data or [])
    return Section(name, anchor=anchor, tables=(Table(("entry", "value"), tuple(
        (str(k), json.dumps(v)[:300]) for k, v in entries)),),
        table=f"{title}\n" + json.dumps(data, indent=2))


def emva_section(emva: Any, *, figures: bool = True) -> Section:
    """Summarize a session's EMVA 1288 result (:class:`~camnoise.stacks.emva.EMVAResult`)."""
    rows = [("system gain K", f"{emva.K:.4g} ± {emva.K_stderr:.2g}", "DN/e⁻"),
            ("temporal dark noise σ_d", f"{emva.sigma_d:.4g}", "e⁻"),
            ("temporal dark noise σ_y.dark", f"{emva.sigma_y_dark:.4g}", "DN"),
            ("quantum efficiency η", f"{100 * emva.quantum_efficiency:.1f}", "%"),
            ("saturation μ_y.sat", f"{emva.u_y_sat:.5g}", "DN"),
            ("saturation capacity μ_e.sat", f"{emva.u_e_sat:.5g}", "e⁻"),
            ("dynamic range μ_e.sat / σ_d", f"{20 * np.log10(emva.u_e_sat / emva.sigma_d):.1f}",
             "dB"), ("bit depth", str(emva.bits), "bits")]
    rows += [(what, f"{v:.4g}", unit) for what, v, unit in (
        ("DSNU", emva.dsnu_dn, "DN"), ("PRNU", emva.prnu_percent, "%")) if v is not None]
    figs = (Figure(plot_emva(emva), "photon transfer (steps in the fit filled) and SNR up "
                   "to saturation", "emva"),) if figures else ()
    return Section("EMVA 1288 summary", summary=(
        f"System gain K = {emva.K:.4g} DN/e⁻, dark noise σ_d = {emva.sigma_d:.3g} e⁻ "
        f"({emva.sigma_y_dark:.3g} DN), saturation at {emva.u_y_sat:,.0f} DN "
        f"({emva.u_e_sat:,.0f} e⁻)."), figures=figs,
        tables=(Table(("quantity", "value", "unit"), tuple(rows), sortable=False),))


def profile_section(profiles: Sequence[tuple[str, str, dict[str, Any]]]) -> Section:
    """Show the camera profiles written: (what, file name, the profile's ``to_dict``) each."""
    rows = tuple((file, what, f["plane"], f"{f['slope']:.5g} ± {f['slope_se']:.2g}",
                  f"{f['offset']:.5g} ± {f['offset_se']:.2g}", f["n_bins"],
                  f"{100 * f['rel_residual_rms']:.2f} %")
                 for what, file, d in profiles for f in d.get("fits", ()))
    files = ", ".join(f"{file} ({what})" for what, file, _ in profiles)
    return Section("Camera profile written", summary=(
        f"Wrote {files}: σ² = a·x + b per colour plane, x the linear raw signal in [0, 1]."),
        tables=(Table(("file", "profile", "plane", "a = S (gain)", "b = O (read noise²)",
                       "bins", "residual"), rows),))


def _row(f: dict[str, Any], full_scale: float | None) -> tuple[Any, ...]:
    """Return an image's cells in the summary table (:data:`_ROW`)."""
    k = full_scale or 1.0
    sp = (f["band"][1] - f["band"][0]) * k if f["band"] else None
    return (_num(f["sigma"] * k, sp), "–" if sp is None else
            f"{_num(f['band'][0] * k, sp)}–{_num(f['band'][1] * k, sp)}",
            "–" if full_scale is None else f"{full_scale:g}", _num(f["sigma"], sp and sp / k),
            "–" if f["span"] is None else f"{100 * f['span'][0]:.0f}–{100 * f['span'][1]:.0f} %",
            f"{f['patches']:,}", f["confidence"])


_ROW = ("image", "σ at mid-grey (DN)", "band (DN)", "full scale (DN)", "σ normalized",
        "range measured", "patches", "confidence")


def overview(sections: Sequence[Section]) -> list[Section]:
    """Build the page of several images: a sortable summary, the advice all share once.

    Returns the summary section, then ``sections`` (those with a summary ``row``
    without the advice every one of them has).
    """
    img = [s for s in sections if s.row]
    n = len(img)
    kinds = [{a.means or a.seen: a for a in s.advice} for s in img]
    shared = [k for k in kinds[0] if all(k in d for d in kinds[1:])] if n > 1 else []
    top = tuple(Advice(next((kk for _w, kk, mn, _a in _ADVICE if mn == a.means), a.seen),
                       a.means, a.action, f"All {n} images")
                for a in (kinds[0][k] for k in shared))
    rows = tuple((Html(f'<a href="#{html.escape(s.anchor)}">{html.escape(s.heading)}</a>'),
                  *s.row) for s in img)
    summary = Section("Summary", summary=f"{n} images; click a column to sort, a name to see "
                      "its image.", advice=top, tables=(Table(_ROW, rows),))
    return [summary, *(dataclasses.replace(s, advice=tuple(
        a for a in s.advice if (a.means or a.seen) not in shared)) if s.row else s
        for s in sections)]


def batch_sections(groups: Sequence[dict[str, Any]], failures: Sequence[tuple[str, str]]
                   ) -> list[Section]:
    """Build the batch index: the groups linked to their pages, the failed inputs and why.

    Each group is a dict of ``label``, ``page``, ``shots``, ``verdict``, ``flagged``.
    """
    rows = tuple((Html(f'<a href="{html.escape(g["page"])}">{html.escape(g["label"])}</a>'),
                  g["shots"], g["verdict"], g["flagged"]) for g in groups)
    flagged = sum(int(g["flagged"]) for g in groups)
    secs = [Section("Groups", summary=(
        f"{len(groups)} groups; {flagged} shots flagged as outliers; "
        f"{len(failures)} inputs failed."),
        tables=(Table(("group", "shots", "verdict", "flagged"), rows),))]
    if failures:
        secs.append(Section("Failures", tables=(Table(("input", "reason"), tuple(
            (Path(p).name, why) for p, why in failures)),)))
    return secs


def figures_of(section: Section) -> dict[str, bytes]:
    """Return the named figures of a section and its details: name → PNG (or JPEG) bytes."""
    out = {f.name: f.png for f in section.figures if f.name}
    for d in section.details:
        out.update(figures_of(d))
    return out
