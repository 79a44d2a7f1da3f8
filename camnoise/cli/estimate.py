"""``camnoise estimate`` and ``camnoise posterior``: the NLF of single images."""

from __future__ import annotations

import argparse
import dataclasses
import traceback
import warnings
from pathlib import Path
from typing import Any

from camnoise._argtypes import fraction as _fraction
from camnoise._atomic import atomic_write_text
from camnoise.cli._common import (
    PROG,
    _about,
    _Ctx,
    _estimator,
    _expand_images,
    _one_line,
    _posterior,
    _read,
    _unique_stems,
    add_command,
)
from camnoise.errors import CamnoiseError, CamnoiseWarning

__all__ = ["add_parser", "run_estimate"]


def add_parser(subparsers: Any) -> None:
    """Add ``estimate`` and ``posterior`` to the top-level parser's sub-commands."""
    e = add_command(subparsers, "estimate",
                    "estimate the NLF of each image; print a table, write JSON + plots",
                    run_estimate, estimator=True)
    e.add_argument("images", nargs="+", metavar="IMAGE", help="image files or directories")
    e.add_argument("--uncertainty", action="store_true",
                   help="also sample the posterior (emcee) for credible bands")
    e.add_argument("--credibility", type=_fraction, default=0.9,
                   help="credible band mass with --uncertainty (default 0.9)")
    _draws_and_csv(e)

    po = add_command(subparsers, "posterior",
                     "estimate with credible bands (same as estimate --uncertainty)",
                     run_estimate, estimator=True)
    po.add_argument("images", nargs="+", metavar="IMAGE")
    po.add_argument("--credibility", type=_fraction, default=0.9,
                    help="credible band mass (default 0.9)")
    _draws_and_csv(po)
    po.set_defaults(uncertainty=True)


def _draws_and_csv(p: argparse.ArgumentParser) -> None:
    p.add_argument("--keep-draws", action="store_true",
                   help="with credible bands: also write the posterior draws to "
                        "<image>.draws.npz (the JSON holds the bands, not the draws)")
    p.add_argument("--csv", action="store_true",
                   help="also write the summary table (one row per image) as CSV")


# --------------------------------------------------------------------------- estimate
def _report_stem(args: argparse.Namespace, stems: list[str]) -> str:
    """Name of a run's report: its one input, or the first input and how many more."""
    if len(args.images) == 1:
        p = Path(args.images[0])
        return (p.name if p.is_dir() else p.stem) or "report"
    return f"{stems[0]}+{len(stems) - 1}"


def _warn_confidence(path: Path, nlf: Any) -> None:
    """One warning line on stderr when a channel's estimate may be texture, not noise."""
    from camnoise.single.confidence import confidence_warning

    line = confidence_warning(getattr(nlf, "confidence", None))
    if line is not None:
        warnings.warn(f"{path.name}: {line}", CamnoiseWarning, stacklevel=2)


def run_estimate(args: argparse.Namespace, ctx: _Ctx) -> int:
    """Run ``camnoise estimate`` (and ``posterior``, with ``args.uncertainty``)."""
    from camnoise.outputs import report, tables

    paths = _expand_images(args.images)
    ctx.protect += paths
    estimate = _estimator(args)
    uncertainty = bool(args.uncertainty)
    if uncertainty:
        from camnoise.single.posterior import PosteriorOptions

        sample_posterior = _posterior(args)
    stems = _unique_stems(paths)
    keep_draws = bool(getattr(args, "keep_draws", False))
    out = None if args.no_write else ctx.out_dir()
    if out is not None:
        run_stem = _report_stem(args, stems)
        planned = [out / f"{stem}.{kind}" for stem in stems
                   for kind in ("nlf.json", "nlf.png", "samples.png")]
        if uncertainty and keep_draws:
            planned += [out / f"{stem}.draws.npz" for stem in stems]
        planned.append(out / f"{run_stem}.report.html")
        if args.csv:
            planned.append(out / f"{run_stem}.summary.csv")
        ctx.plan(planned)
    results: list[dict[str, Any]] = []
    texts: list[str] = []
    sections: list[Any] = []
    methods: list[str] = []
    entries: list[tuple[str, Any]] = []
    failed = 0
    for path, stem in ctx.bar(list(zip(paths, stems, strict=True)), total=len(paths),
                              desc="estimate"):
        try:
            image = _read(path, args)
            with _about(path):
                if uncertainty:
                    res = sample_posterior(image, credibility=args.credibility, rng=args.seed,
                                           progress=ctx.show_progress(),
                                           sampler=PosteriorOptions(keep_draws=keep_draws))
                    nlf = res.map
                else:
                    res = estimate(image, rng=args.seed)
                    nlf = res
        except CamnoiseError as exc:
            if len(paths) == 1:
                raise
            # In a batch, report the image and go on with the others (exit status 1).
            failed += 1
            if args.debug:
                traceback.print_exc(file=ctx.stderr)
            ctx.stderr.write(f"{PROG}: error: {_one_line(exc)}\n")
            continue
        methods.append(nlf.method)
        _warn_confidence(path, nlf)
        kind = (f"posterior NLF, {100 * res.credibility:.0f}% band" if uncertainty
                else "noise level function")
        title = f"{path.name}: {kind} ({nlf.method})"
        table = report.format_nlf_table(res, rows=args.rows, title=title)
        texts.append(table)
        entries.append((path.name, res))
        saved = res
        extra: dict[str, Any] = {}
        if uncertainty and res.draws is not None:
            # The draws go to a compact side file; the JSON keeps the bands.
            saved = dataclasses.replace(res, draws=None)
            if out is not None:
                npz = ctx.wrote(report.write_draws(out / f"{stem}.draws.npz", res.draws,
                                                   protect=ctx.protect))
                extra["draws_file"] = npz.name
        results.append({"input": str(path), "result": saved})
        if out is not None:
            doc = report.make_document("estimate", saved, inputs=[path], command=ctx.args.argv,
                                       method=nlf.method, params=nlf.params, extra=extra)
            ctx.wrote(report.write_json(out / f"{stem}.nlf.json", doc, protect=ctx.protect))
            figs = [report.Figure(report.plot_nlf(res, path=ctx.wrote(out / f"{stem}.nlf.png"),
                                                  title=path.name, protect=ctx.protect),
                                  "σ per channel; shaded: range supported by data")]
            if nlf.samples is not None:
                figs.append(report.Figure(
                    report.plot_samples(nlf, path=ctx.wrote(out / f"{stem}.samples.png"),
                                        title=path.name, protect=ctx.protect),
                    "noise samples, their lower envelope and the NLF"))
            sections.append(report.Section(f"{path.name}: {kind}", table=table,
                                           figures=tuple(figs)))
    if not results:
        msg = f"no image could be estimated ({failed} failed)"
        raise CamnoiseError(msg)
    rows = tables.summary_rows(entries)
    summary = tables.format_summary_table(rows, title=f"summary ({len(rows)} images)")
    if len(rows) > 1:
        texts.insert(0, summary)
    if out is not None:
        if len(rows) > 1:
            sections.insert(0, report.Section("Summary", table=summary))
        report.render_html("camnoise: single-image noise estimates", sections,
                           path=ctx.wrote(out / f"{run_stem}.report.html"),
                           protect=ctx.protect, meta={"images": len(paths)})
        if args.csv:
            ctx.wrote(atomic_write_text(out / f"{run_stem}.summary.csv",
                                        tables.summary_csv(rows), protect=tuple(ctx.protect)))
    document = report.make_document(
        "estimate", results if len(results) > 1 else results[0]["result"], inputs=paths,
        command=ctx.args.argv, method=methods[0],
        params={"seed": args.seed, "uncertainty": uncertainty,
                "components": getattr(args, "components", None)},
        extra={"summary": rows} if len(rows) > 1 else None,
    )
    ctx.finish(document, "\n\n".join(texts))
    return 1 if failed else 0
