"""``camnoise report``: one HTML report from saved JSON results."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from camnoise.batch import cli as batch_cli
from camnoise.cli._common import _about, _Ctx, add_command

__all__ = ['add_parser', 'run_report']


def add_parser(subparsers: Any) -> None:
    """Add ``report`` to the top-level parser's sub-commands."""
    rp = add_command(subparsers, "report", "one HTML report from saved JSON results", run_report)
    rp.add_argument("documents", nargs="+", metavar="JSON")
    rp.add_argument("-o", "--output", metavar="FILE", help="output HTML file")
    rp.add_argument("--title", default="camnoise report", help="report title")
    batch_cli.add_report_options(rp)


# --------------------------------------------------------------------------- report
def run_report(args: argparse.Namespace, ctx: _Ctx) -> int:
    """Run ``camnoise report`` (on saved JSON results, or a batch results table)."""
    if batch_cli.is_results(args.documents):
        return batch_cli.cmd_report(args, ctx)
    from camnoise.outputs import report

    paths = [Path(p) for p in args.documents]
    ctx.protect += paths
    if args.output:
        out = Path(args.output)
        ctx.plan([out], flag="-o")
    else:
        out = ctx.out_dir() / "report.html"
        ctx.plan([out])
    sections = []
    for p in paths:
        with _about(p):
            sections += report.document_sections(p)
    texts = [sec.table for sec in sections]
    report.render_html(args.title, sections, path=ctx.wrote(out), protect=ctx.protect,
                       meta={"documents": len(paths)})
    summary = {"output": str(out), "documents": [str(p) for p in paths]}
    doc = report.make_document("report", summary, inputs=paths, command=ctx.args.argv,
                               method="html")
    ctx.finish(doc, "\n\n".join(texts))
    return 0
