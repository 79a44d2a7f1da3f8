"""``camnoise report``: one HTML report from saved JSON results."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from camnoise.cli._common import (
    _about,
    _Ctx,
    _finish,
    add_command,
)
from camnoise.errors import InvalidInputError

__all__ = ['add_parser', 'run_report']


def add_parser(subparsers: Any) -> None:
    """Add ``report`` to the top-level parser's sub-commands."""
    rp = add_command(subparsers, "report", "one HTML report from saved JSON results", run_report)
    rp.add_argument("documents", nargs="+", metavar="JSON")
    rp.add_argument("-o", "--output", metavar="FILE", help="output HTML file")
    rp.add_argument("--title", default="camnoise report", help="report title")


# --------------------------------------------------------------------------- report
def run_report(args: argparse.Namespace, ctx: _Ctx) -> int:
    """Run ``camnoise report``."""
    from camnoise.nlf import NLF, PosteriorNLF, StackNLF
    from camnoise.outputs import report

    paths = [Path(p) for p in args.documents]
    ctx.protect += paths
    sections = []
    texts = []
    for p in paths:
        with _about(p):
            res = report.load_result(p)
        figs: tuple[Any, ...]
        if isinstance(res, StackNLF):
            table = report.format_stack_table(res, title=p.name)
            figs = (report.Figure(report.plot_stack_vs_single(res, title=p.name), p.name),)
        elif isinstance(res, NLF | PosteriorNLF):
            table = report.format_nlf_table(res, title=p.name)
            figs = (report.Figure(report.plot_nlf(res, title=p.name), p.name),)
            base = res.map if isinstance(res, PosteriorNLF) else res
            if base.samples is not None:
                figs += (report.Figure(report.plot_samples(base, title=p.name), "samples"),)
        else:
            msg = f"{p}: cannot report a {type(res).__name__}"
            raise InvalidInputError(msg)
        texts.append(table)
        sections.append(report.Section(p.name, table=table, figures=figs))
    out = Path(args.output) if args.output else ctx.out_dir() / "report.html"
    report.render_html(args.title, sections, path=ctx.wrote(out), protect=ctx.protect,
                       meta={"documents": len(paths)})
    summary = {"output": str(out), "documents": [str(p) for p in paths]}
    doc = report.make_document("report", summary, inputs=paths, command=ctx.args.argv,
                               method="html")
    _finish(ctx, doc, "\n\n".join(texts))
    return 0
