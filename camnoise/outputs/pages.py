"""What a report says first, per kind of result: a sentence, a picture, then the evidence.

The sections of ``docs/cli-outputs.md`` ("The HTML report"); the text a command prints is
the same section as text (:func:`~camnoise.outputs.html.as_text`).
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
from camnoise.outputs import plots, tables
from camnoise.outputs.compare import Comparison
from camnoise.outputs.html import Advice, Figure, Html, Section, Table, as_text
from camnoise.outputs.repeat import Repeatability
from camnoise.outputs.tables import num, valid_ranges
from camnoise.single.confidence import confidence_lines, confidence_warning
from camnoise.single.envelope import ENVELOPE_BIN_WIDTH, FLAT_SIGMA

__all__ = ["advice_for", "batch_sections", "emva_section", "envelope_blocks", "figures_of",
           "full_scale_of", "overview", "profile_section", "result_section"]

#: Warnings by the words they hold: what it is, what it means for the numbers, what to do.
_ADVICE = (
    (("texture rather than", "texture, not noise"), "texture may be read as noise",
     "σ may read high: even the flattest patches hold texture or in-camera processing",
     "photograph a flatter scene (a grey card, a defocused wall, a clear sky), use the raw "
     "file, or measure a stack of frames (camnoise stack)"),
    (("may be off by",), "the image's patches disagree about the noise",
     "σ may be off by 20 % or more (processing, texture or too few flat patches)",
     "read the band, not the curve (camnoise estimate --uncertainty gives one); a flatter "
     "scene, the raw file or a stack of frames (camnoise stack) measures σ more closely"),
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
_VERDICT = {"agree": "agrees with", "disagree": "disagrees with",
            "insufficient": "cannot be judged against"}
_ROW = ("image", "σ at mid-grey (DN)", "band (DN)", "full scale (DN)", "σ normalized",
        "range measured", "patches", "confidence")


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
    """Return advice for warning messages: what each means and what to do (a kind once)."""
    out: dict[str, Advice] = {}
    for m in messages:
        kind, means, action = next(((k, mn, a) for words, k, mn, a in _ADVICE
                                    if any(w in m.lower() for w in words)), (m, "", ""))
        out.setdefault(kind, Advice(m, means, action, where))
    return tuple(out.values())


def _near_mid(valid: np.ndarray) -> int | None:
    """Return the bin of mid-grey, or the supported bin nearest it (None: none is)."""
    ok = np.flatnonzero(valid)
    return None if not ok.size else int(ok[np.argmin(np.abs(ok - N_BINS // 2))])


def _facts(res: NLF | PosteriorNLF) -> dict[str, Any]:
    """σ at mid-grey (or the supported level nearest it), its band, patches, range."""
    post = res if isinstance(res, PosteriorNLF) else None
    base = res.map if isinstance(res, PosteriorNLF) else res
    anyv = np.asarray(base.valid.any(axis=0), dtype=bool)
    b = _near_mid(anyv)
    b = N_BINS // 2 if b is None else b
    spans = valid_ranges(anyv, base.intensity)
    s = base.samples
    patches = (int(base.diagnostics.get("n_samples", 0)) // base.n_channels if s is None else
               len(np.unique(s.block, axis=0)) if s.block is not None else
               int(np.bincount(s.channel).max(initial=0)))
    return {"at": float(base.intensity[b]), "patches": patches,
            "sigma": float((post.median if post else base.sigma)[:, b].mean()),
            "band": (float(post.lower[:, b].mean()), float(post.upper[:, b].mean()))
            if post else None, "span": (spans[0][0], spans[-1][1]) if spans else None,
            "confidence": (base.confidence or {}).get("label", "–")}


def _sentence(f: dict[str, Any], full_scale: float | None, cred: float, truth: bool) -> str:
    k, unit = (full_scale, " DN") if full_scale else (1.0, "")
    sp = (f["band"][1] - f["band"][0]) * k if f["band"] else None
    where = ("mid-grey" if abs(f["at"] - 0.5) < 0.01 else
             f"{100 * f['at']:.0f} % of full scale (the supported level nearest mid-grey)")
    text = f"{'True noise' if truth else 'Noise'} σ ≈ {num(f['sigma'] * k, sp)}{unit} at {where}"
    scale = (f"{num(f['sigma'], sp / k if sp else None)} of full scale {full_scale:g}"
             if full_scale else "normalized units")
    if truth:
        return text + f" ({scale}), the simulated camera's exact curve."
    text += (f" ({100 * cred:.0f} %: {num(f['band'][0] * k, sp)}–{num(f['band'][1] * k, sp)}"
             f"{unit}; {scale})" if f["band"] else f" ({scale}; no band: camnoise posterior "
             "gives one)")
    wide = (f" The band is wide (×{f['band'][1] / f['band'][0]:.1f}): this image alone does "
            "not pin σ down more closely." if f["band"] and f["band"][1] >= 1.5 * f["band"][0] > 0
            else "")
    if f["span"] is None:
        return text + ". No intensity is supported by data: the whole curve is the prior's."
    read = (f"the {f['flat']} flattest of " if f["flat"] else "") + f"{f['patches']:,} patches"
    return (text + (f", read from {read}" if f["patches"] else "") + f", covering "
            f"{100 * f['span'][0]:.0f}–{100 * f['span'][1]:.0f} % of the range." + wide)


def _row(f: dict[str, Any], full_scale: float | None) -> tuple[Any, ...]:
    """Return an image's cells in the summary table (:data:`_ROW`)."""
    k = full_scale or 1.0
    sp = (f["band"][1] - f["band"][0]) * k if f["band"] else None
    return (num(f["sigma"] * k, sp), "–" if f["band"] is None else
            f"{num(f['band'][0] * k, sp)}–{num(f['band'][1] * k, sp)}",
            "–" if full_scale is None else f"{full_scale:g}", num(f["sigma"], sp and sp / k),
            "–" if f["span"] is None else f"{100 * f['span'][0]:.0f}–{100 * f['span'][1]:.0f} %",
            f"{f['patches']:,}", f["confidence"])


def _image_section(res: NLF | PosteriorNLF, name: str, *, truth: NLF | None, rows: int,
                   is_truth: bool, figures: bool, full_scale: float | None,
                   thumb: bytes | None, outlined: int, warnings: Sequence[str]) -> Section:
    base = res.map if isinstance(res, PosteriorNLF) else res
    f = {**_facts(res), "flat": outlined}
    conf = confidence_warning(base.confidence)
    details = [Section("Values per intensity", tables=(
        tables.nlf_table(res, full_scale=full_scale, rows=rows, truth=truth),))]
    figs: list[Figure] = []
    if figures and thumb is not None:
        figs.append(Figure(thumb, f"outlined: the {f['flat']} flattest patches, where the "
                           "noise was read" if f["flat"] else "the image", "thumbnail"))
    if figures:
        figs.append(Figure(plots.plot_nlf(res, truth=truth, is_truth=is_truth,
                                          full_scale=full_scale), "σ per channel; dashed: "
                           "extrapolated (no data); grey: no channel has data", "nlf"))
    if figures and base.samples is not None and len(base.samples):
        details.append(Section("Noise samples and their lower envelope", figures=(Figure(
            plots.plot_samples(base, full_scale=full_scale), "each dot a patch's σ̂ (at most "
            "3,000 per channel); black: the lowest σ̂ per intensity", "samples"),)))
    return Section(name, summary=_sentence(f, full_scale, getattr(res, "credibility", 0.0),
                                           is_truth),
                   advice=advice_for([*([conf] if conf else []), *warnings]),
                   figures=tuple(figs), details=tuple(details),
                   text="\n\n".join(line for line in confidence_lines(base.confidence)
                                     if not line.startswith("warning:")),
                   row=() if is_truth else _row(f, full_scale))


def _stack_section(st: StackNLF, name: str, *, truth: NLF | None, rows: int, figures: bool,
                   full_scale: float | None) -> Section:
    k, unit = (full_scale, " DN") if full_scale else (1.0, "")
    anyv = st.valid.any(axis=0) & np.isfinite(st.sigma).any(axis=0)
    spans, b = valid_ranges(anyv, st.intensity), _near_mid(anyv)
    summary = "No intensity bin holds enough unclipped pixels: nothing was measured."
    if b is not None:
        lo, hi = np.nanmean(st.lower[:, b]) * k, np.nanmean(st.upper[:, b]) * k
        summary = (f"Noise σ ≈ {num(np.nanmean(st.sigma[:, b]) * k, hi - lo)}{unit} at "
                   f"{100 * st.intensity[b]:.0f} % of full scale ({100 * st.confidence:.0f} % "
                   f"interval {num(lo, hi - lo)}–{num(hi, hi - lo)}{unit}), measured over "
                   f"{st.n_frames} frames at {int(anyv.sum())} intensities covering "
                   f"{100 * spans[0][0]:.0f}–{100 * spans[-1][1]:.0f} % of the range.")
    figs = (Figure(plots.plot_stack_vs_single(st, truth, full_scale=full_scale),
                   "σ per channel with its confidence interval; dotted: the true NLF", "stack"),
            ) if figures else ()
    return Section(name, summary=summary, figures=figs, details=(Section(
        "Values per intensity", tables=(tables.stack_table(st, full_scale=full_scale,
                                                           rows=rows),)),))


def _compare_section(cmp: Comparison, name: str, *, truth: NLF | None, figures: bool,
                     full_scale: float | None, **_: Any) -> Section:
    s = cmp.summary
    verb = _VERDICT.get(cmp.verdict) or (
        f"reads {'higher' if s.get('rel_bias', 0) > 0 else 'lower'} than (is biased against)")
    text = f"The single-image estimate {verb} the reference"
    if s.get("n_bins"):
        text += (f": mean relative error {100 * s.get('rel_error', np.nan):.0f} % over "
                 f"{s['n_bins']} common bins (agreement: within "
                 f"{100 * cmp.thresholds.get('agree_rel_error', np.nan):.0f} %)")
        if s.get("inside") is not None:
            text += (f", {100 * s['inside']:.0f} % of the reference's bins inside the "
                     f"{100 * (cmp.credibility or 0):.0f} % band")
    figs = (Figure(plots.plot_comparison(cmp, truth=truth, full_scale=full_scale), "reference σ "
                   "(points, with its interval) and the single-image curve", "compare"),
            ) if figures else ()
    return Section(name, summary=text + ".", figures=figs, tables=(tables.comparison_table(cmp),),
                   text="\n\n".join(tables.comparison_lines(cmp)))


def _repeat_section(rep: Repeatability, name: str, *, figures: bool, **_: Any) -> Section:
    n, bad = len(rep.labels), [rep.labels[i] for i in rep.outliers]
    if rep.verdict == "insufficient":
        text = "No verdict: " + ("; ".join(rep.reasons) or "the shots cannot be compared") + "."
    elif bad:
        text = (f"{len(bad)} of {n} shots disagree with the others: {', '.join(bad)} (each "
                "farther than its threshold from more than half of the others).")
    elif rep.verdict == "inconsistent":
        text = (f"The shots do not all agree ({len(rep.disagreeing_pairs)} pairs over their "
                "threshold), but no single shot stands out.")
    else:
        text = f"All {n} shots give the same NLF: every distance is within its threshold."
    nums = [str(i + 1) for i in range(n)]
    figs: tuple[Figure, ...] = ()
    if figures:
        figs = (Figure(plots.plot_distances(rep.relative, nums, outliers=rep.outliers,
                                      thresholds=rep.thresholds), "relative distance between "
                       "the shots' NLFs (×: over the row's threshold; red: outliers)",
                       "distances"),)
        figs += (Figure(plots.plot_repeatability(list(rep.nlfs), nums, outliers=rep.outliers),
                        "NLF of each shot, by number; outliers dashed red", "curves"),
                 ) if rep.nlfs else ()
    return Section(name, summary=text, figures=figs, tables=(tables.repeat_table(rep),),
                   text="\n\n".join(tables.repeat_lines(rep)))


def result_section(result: Any, title: str, *, name: str | None = None,
                   truth: NLF | None = None, rows: int = 16, is_truth: bool = False,
                   figures: bool = True, full_scale: float | None = None,
                   thumb: bytes | None = None, outlined: int = 0,
                   warnings: Sequence[str] = (), anchor: str = "") -> Section:
    """Build the report section of one result: its sentence, pictures, tables, details.

    ``result`` is an NLF, PosteriorNLF, StackNLF, Comparison or Repeatability (else its
    JSON entries); ``title`` heads its text, ``name`` the section; ``truth`` is a known
    NLF drawn with it (``is_truth``: the NLF is one); ``full_scale`` the code value of
    intensity 1; ``thumb``/``outlined`` the image and its patches; ``warnings`` the
    estimate's; ``figures=False`` draws nothing.
    """
    name = name or title
    kw: dict[str, Any] = {"truth": truth, "rows": rows, "figures": figures,
                          "full_scale": full_scale}
    if isinstance(result, NLF | PosteriorNLF):
        sec = _image_section(result, name, is_truth=is_truth, thumb=thumb, outlined=outlined,
                             warnings=warnings, **kw)
    elif isinstance(result, StackNLF):
        sec = _stack_section(result, name, **kw)
    elif isinstance(result, Comparison):
        sec = _compare_section(result, name, **kw)
    elif isinstance(result, Repeatability):
        sec = _repeat_section(result, name, **kw)
    else:
        data = jsonable(result)
        entries = data.items() if isinstance(data, dict) else enumerate(data or [])
        sec = Section(name, tables=(Table(("entry", "value"), tuple(
            (str(k), json.dumps(v)[:300]) for k, v in entries)),))
    return dataclasses.replace(sec, anchor=anchor, table=as_text(sec, title))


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
    figs = (Figure(plots.plot_emva(emva), "photon transfer (steps in the fit filled) and SNR up "
                   "to saturation", "emva"),) if figures else ()
    return Section("EMVA 1288 summary", summary=(
        f"System gain K = {emva.K:.4g} DN/e⁻, dark noise σ_d = {emva.sigma_d:.3g} e⁻ "
        f"({emva.sigma_y_dark:.3g} DN), saturation at {emva.u_y_sat:,.0f} DN "
        f"({emva.u_e_sat:,.0f} e⁻)."), figures=figs,
        tables=(Table(("quantity", "value", "unit"), tuple(rows), sortable=False),))


def profile_section(profiles: Sequence[tuple[str, str, dict[str, Any]]]) -> Section:
    """Show the camera profiles written: (what, file name, its document) each.

    The documents are ``dng_noiseprofile.json`` (tag values and fits per ISO) and
    darktable's ``noiseprofiles.json``.
    """
    dng = [(what, file, e) for what, file, d in profiles for e in d.get("profiles", ())
           if isinstance(e, dict) and "values" in e]
    rows = tuple((file, what + ("" if e.get("iso") is None else f" ISO {e['iso']}"),
                  f["plane"], f"{f['slope']:.5g} ± {f['slope_se']:.2g}",
                  f"{f['offset']:.5g} ± {f['offset_se']:.2g}", f["n_bins"],
                  f"{100 * f['rel_residual_rms']:.2f} %")
                 for what, file, e in dng for f in e.get("fits", ()))
    files = ", ".join(f"{file} ({what})" for what, file, _ in profiles)
    lines = [f'exiftool -NoiseProfile="{" ".join(f"{v:.9g}" for v in e["values"])}"'
             + ("" if e.get("iso") is None else f"  (ISO {e['iso']})") for _, _, e in dng]
    lines += [f"darktable entry: {json.dumps(entry)}" for _, _, d in profiles
              for maker in d.get("noiseprofiles", ()) for model in maker.get("models", ())
              for entry in model.get("profiles", ())]
    return Section("Camera profile written", summary=(
        f"Wrote {files}: σ² = a·x + b per colour plane, x the linear raw signal in [0, 1]."),
        tables=(Table(("file", "profile", "plane", "a = S (gain)", "b = O (read noise²)",
                       "bins", "residual"), rows),), text="\n\n".join(lines))


def overview(sections: Sequence[Section]) -> list[Section]:
    """Build the page of several images: a sortable summary, the advice all share once.

    Returns the summary section, then ``sections`` (those with a summary ``row``
    without the advice every one of them has).
    """
    img = [s for s in sections if s.row]
    kinds = [{a.means or a.seen: a for a in s.advice} for s in img]
    shared = [k for k in kinds[0] if all(k in d for d in kinds[1:])] if len(img) > 1 else []
    top = tuple(Advice(next((kk for _w, kk, mn, _a in _ADVICE if mn == a.means), a.seen),
                       a.means, a.action, f"All {len(img)} images")
                for a in (kinds[0][k] for k in shared))
    rows = tuple((Html(f'<a href="#{html.escape(s.anchor)}">{html.escape(s.heading)}</a>'),
                  *s.row) for s in img)
    summary = Section("Summary", summary=f"{len(img)} images; click a column to sort, a name "
                      "to see its image.", advice=top, tables=(Table(_ROW, rows),))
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
    secs = [Section("Groups", summary=(
        f"{len(groups)} groups; {sum(int(g['flagged']) for g in groups)} shots flagged as "
        f"outliers; {len(failures)} input{'' if len(failures) == 1 else 's'} failed."),
        tables=(Table(("group", "shots", "verdict", "flagged"), rows),))]
    return secs + ([Section("Failures", tables=(Table(("input", "reason"), tuple(
        (Path(p).name, why) for p, why in failures)),))] if failures else [])


def figures_of(section: Section) -> dict[str, bytes]:
    """Return the named figures of a section and its details: name → PNG (or JPEG) bytes."""
    out = {f.name: f.png for f in section.figures if f.name}
    for d in section.details:
        out.update(figures_of(d))
    return out
