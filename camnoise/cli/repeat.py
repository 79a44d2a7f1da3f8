"""``camnoise repeatability``: whether shots of one camera give the same NLF."""

from __future__ import annotations

import argparse
import functools
from typing import Any

from camnoise._argtypes import fraction
from camnoise.batch import cli as batch_cli
from camnoise.cli._common import add_command, expand_images, read
from camnoise.cli._context import Context, Output, about
from camnoise.cli.estimate import method_of
from camnoise.errors import InvalidInputError
from camnoise.outputs import repeat, report
from camnoise.plugins import run_estimator

__all__ = ["add_parser", "run_repeatability"]


def add_parser(subparsers: Any, name: str, help_: str) -> None:
    """Add ``repeatability`` to the top-level parser's sub-commands."""
    r = add_command(subparsers, name, help_, run_repeatability, estimator=True,
                    check=_check_sources)
    r.add_argument("images", nargs="*", metavar="IMAGE",
                   help="shots (files or directories) of one camera at one setting")
    r.add_argument("--threshold", type=fraction, default=None,
                   help="relative distance threshold (default: a prediction bound from the "
                        "distances among the other shots that agree, with 5 or more shots; "
                        "from split halves of each image with 2 to 4)")
    r.add_argument("--quantile", type=fraction, default=0.95,
                   help="level of that prediction bound (default 0.95)")
    batch_cli.add_repeatability_options(r)


def _check_sources(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    usage = batch_cli.repeatability_usage(args)
    if usage:
        parser.error(usage)


def run_repeatability(args: argparse.Namespace, ctx: Context) -> int:
    """Run ``camnoise repeatability`` (on images, or on a batch results table)."""
    if args.from_results:
        return batch_cli.cmd_repeatability(args, ctx)
    method = method_of(args)
    paths = expand_images(args.images)
    if len(paths) < 2:
        msg = f"repeatability needs at least two images, got {len(paths)}"
        raise InvalidInputError(msg)
    ctx.protect += paths
    out = None if args.no_write else ctx.out_dir()
    if out is not None:
        ctx.plan([out / f"repeatability.{k}" for k in ("json", "png", "html")])
    images = [read(ctx, p) for p in paths]
    labels = [p.name for p in paths]
    estimate = functools.partial(run_estimator, method.name, options=method.options)
    split = args.threshold is None and repeat.split_needed(len(paths))
    with ctx.steps(len(paths) * (2 if split else 1), "repeatability") as step, \
            about(", ".join(labels)):
        if args.threshold is not None:
            nlfs = []
            for im in images:
                nlfs.append(estimate(im, rng=args.seed))
                step()
            rep = repeat.repeatability(nlfs, labels=labels, threshold=args.threshold)
        else:
            rep = repeat.repeatability_from_images(images, labels=labels, estimate=estimate,
                                                   rng=args.seed, quantile=args.quantile,
                                                   progress=step)
    sec = report.result_section(rep, "repeatability of the NLF across shots",
                                figures=out is not None)
    document = report.make_document("repeatability", rep, inputs=paths, command=ctx.argv,
                                    method="given" if args.threshold is not None else
                                    "split-half" if split else "consensus",
                                    params={"seed": args.seed, "quantile": args.quantile})
    files: dict[Any, Any] = {}
    if out is not None:
        files = {out / "repeatability.json": document,
                 out / "repeatability.png": report.figures_of(sec)["distances"],
                 out / "repeatability.html": report.render_html("camnoise: repeatability",
                                                                [sec])}
    why = "; ".join(rep.reasons) or "the shots cannot be compared"
    insufficient = rep.verdict == "insufficient"
    return ctx.emit(Output(document, sec.table, files, status=int(insufficient),
                           error=f"no repeatability verdict: {why}" if insufficient else None))
