"""``camnoise estimate`` and ``camnoise posterior``: the NLF of single images."""

from __future__ import annotations

import argparse
import traceback
from typing import Any

from camnoise.cli._common import (
    PROG,
    _about,
    _Ctx,
    _estimate_kwargs,
    _estimator,
    _expand_images,
    _finish,
    _fraction,
    _one_line,
    _posterior,
    _read,
    _unique_stems,
    add_command,
)
from camnoise.errors import CamnoiseError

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

    po = add_command(subparsers, "posterior",
                     "estimate with credible bands (same as estimate --uncertainty)",
                     run_estimate, estimator=True)
    po.add_argument("images", nargs="+", metavar="IMAGE")
    po.add_argument("--credibility", type=_fraction, default=0.9,
                    help="credible band mass (default 0.9)")
    po.set_defaults(uncertainty=True)


# --------------------------------------------------------------------------- estimate
def run_estimate(args: argparse.Namespace, ctx: _Ctx) -> int:
    """Run ``camnoise estimate`` (and ``posterior``, with ``args.uncertainty``)."""
    from camnoise.outputs import report

    paths = _expand_images(args.images)
    ctx.protect += paths
    estimate = _estimator()
    uncertainty = bool(args.uncertainty)
    if uncertainty:
        sample_posterior = _posterior()
    out = None if args.no_write else ctx.out_dir()
    results: list[dict[str, Any]] = []
    texts: list[str] = []
    sections: list[Any] = []
    methods: list[str] = []
    stems = _unique_stems(paths)
    failed = 0
    for path, stem in ctx.bar(list(zip(paths, stems, strict=True)), total=len(paths),
                              desc="estimate"):
        try:
            image = _read(path, args)
            with _about(path):
                if uncertainty:
                    res = sample_posterior(image, credibility=args.credibility, rng=args.seed,
                                           progress=ctx.show_progress(),
                                           **_estimate_kwargs(args))
                    nlf = res.map
                else:
                    res = estimate(image, rng=args.seed, **_estimate_kwargs(args))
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
        title = f"{path.name}: noise level function ({nlf.method})"
        table = report.format_nlf_table(res, rows=args.rows, title=title)
        texts.append(table)
        entry = {"input": str(path), "result": res}
        results.append(entry)
        if out is not None:
            doc = report.make_document("estimate", res, inputs=[path], command=ctx.args.argv,
                                       method=nlf.method, params=nlf.params)
            ctx.wrote(report.write_json(out / f"{stem}.nlf.json", doc, protect=ctx.protect))
            figs = [report.Figure(report.plot_nlf(res, path=ctx.wrote(out / f"{stem}.nlf.png"),
                                                  title=path.name, protect=ctx.protect),
                                  "σ per channel; shaded: range supported by data")]
            if nlf.samples is not None:
                figs.append(report.Figure(
                    report.plot_samples(nlf, path=ctx.wrote(out / f"{stem}.samples.png"),
                                        title=path.name, protect=ctx.protect),
                    "noise samples, their lower envelope and the NLF"))
            sections.append(report.Section(path.name, table=table, figures=tuple(figs)))
    if not results:
        msg = f"no image could be estimated ({failed} failed)"
        raise CamnoiseError(msg)
    if out is not None:
        report.render_html("camnoise: single-image noise estimates", sections,
                           path=ctx.wrote(out / "report.html"), protect=ctx.protect,
                           meta={"images": len(paths)})
    document = report.make_document(
        "estimate", results if len(results) > 1 else results[0]["result"], inputs=paths,
        command=ctx.args.argv, method=methods[0],
        params={"seed": args.seed, "uncertainty": uncertainty,
                "components": getattr(args, "components", None)},
    )
    _finish(ctx, document, "\n\n".join(texts))
    return 1 if failed else 0
