"""``camnoise repeatability``: whether shots of one camera give the same NLF."""

from __future__ import annotations

import argparse
from typing import Any

from camnoise._argtypes import fraction as _fraction
from camnoise.batch import cli as batch_cli
from camnoise.cli._common import PROG, _about, _Ctx, _estimator, _expand_images, _read, add_command
from camnoise.errors import InvalidInputError

__all__ = ['add_parser', 'run_repeatability']


def add_parser(subparsers: Any) -> None:
    """Add ``repeatability`` to the top-level parser's sub-commands."""
    r = add_command(subparsers, "repeatability",
                    "do shots of one camera and setting give the same NLF? "
                    "(exit 0 with a verdict, 1 if they cannot be compared)",
                    run_repeatability, estimator=True, check=_check_sources)
    r.add_argument("images", nargs="*", metavar="IMAGE",
                   help="shots (files or directories) of one camera at one setting")
    r.add_argument("--threshold", type=_fraction, default=None,
                   help="relative distance threshold (default: derived from split halves)")
    r.add_argument("--quantile", type=_fraction, default=0.95,
                   help="level of the split-half prediction bound (default 0.95)")
    batch_cli.add_repeatability_options(r)


def _check_sources(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    usage = batch_cli.repeatability_usage(args)
    if usage:
        parser.error(usage)


# --------------------------------------------------------------------------- repeatability
def run_repeatability(args: argparse.Namespace, ctx: _Ctx) -> int:
    """Run ``camnoise repeatability`` (on images, or on a batch results table)."""
    if args.from_results:
        return batch_cli.cmd_repeatability(args, ctx)
    from camnoise.outputs import repeat, report

    paths = _expand_images(args.images)
    if len(paths) < 2:
        msg = f"repeatability needs at least two images, got {len(paths)}"
        raise InvalidInputError(msg)
    ctx.protect += paths
    out = None if args.no_write else ctx.out_dir()
    if out is not None:
        ctx.plan([out / f"repeatability.{k}" for k in ("json", "png", "html")])
    estimate = _estimator(args)
    images = [_read(p, args) for p in paths]
    labels = [p.name for p in paths]
    split = args.threshold is None and repeat.split_needed(len(paths))
    steps = 5 * len(paths) if split else len(paths)
    bar = iter(ctx.bar(range(steps), total=steps, desc="repeatability"))

    def est(image: Any, **kw: Any) -> Any:
        next(bar, None)
        return estimate(image, **kw)

    with _about(", ".join(labels)):
        if args.threshold is not None:
            nlfs = [est(im, rng=args.seed) for im in images]
            rep = repeat.repeatability(nlfs, labels=labels, threshold=args.threshold)
        else:
            rep = repeat.repeatability_from_images(images, labels=labels, estimate=est,
                                                   rng=args.seed, quantile=args.quantile)
    text = report.format_repeatability(rep, title="repeatability of the NLF across shots")
    if out is not None:
        doc = report.make_document("repeatability", rep, inputs=paths, command=ctx.args.argv,
                                   method="split-half", params={"seed": args.seed,
                                                                "quantile": args.quantile})
        ctx.wrote(report.write_json(out / "repeatability.json", doc, protect=ctx.protect))
        png = report.plot_repeatability(list(rep.nlfs), labels, outliers=rep.outliers,
                                        path=ctx.wrote(out / "repeatability.png"),
                                        protect=ctx.protect)
        report.render_html("camnoise: repeatability", [
            report.Section("Pairwise NLF distances", table=text,
                           figures=(report.Figure(png, "NLF of each shot"),)),
        ], path=ctx.wrote(out / "repeatability.html"), protect=ctx.protect)
    document = report.make_document("repeatability", rep, inputs=paths, command=ctx.args.argv,
                                    method="split-half", params={"seed": args.seed,
                                                                 "quantile": args.quantile})
    ctx.finish(document, text)
    if rep.verdict == "insufficient":
        why = "; ".join(rep.reasons) or "the shots cannot be compared"
        ctx.stderr.write(f"{PROG}: error: no repeatability verdict: {why}\n")
        return 1
    return 0
