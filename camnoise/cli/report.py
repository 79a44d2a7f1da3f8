"""``camnoise report``: one HTML report from saved JSON results."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from camnoise.batch import cli as batch_cli
from camnoise.cli._common import add_command
from camnoise.cli._context import Context, Output, about
from camnoise.outputs import report

__all__ = ["add_parser", "run_report"]


def add_parser(subparsers: Any, name: str, help_: str) -> None:
    """Add ``report`` to the top-level parser's sub-commands."""
    rp = add_command(subparsers, name, help_, run_report)
    rp.add_argument("documents", nargs="+", metavar="JSON")
    rp.add_argument("-o", "--output", metavar="FILE", help="output HTML file")
    rp.add_argument("--title", default="camnoise report", help="report title")
    batch_cli.add_report_options(rp)


def run_report(args: argparse.Namespace, ctx: Context) -> int:
    """Run ``camnoise report`` (on saved JSON results, or a batch results table)."""
    if batch_cli.is_results(args.documents):
        return batch_cli.cmd_report(args, ctx)
    paths = [Path(p) for p in args.documents]
    ctx.protect += paths
    out = Path(args.output) if args.output else ctx.out_dir() / "report.html"
    ctx.plan([out], flag="-o" if args.output else "--out")
    sections = []
    for p in paths:
        with about(p):
            sections += report.document_sections(p)
    if sum(1 for s in sections if s.row) > 1:
        sections = report.overview(sections)
    html = report.render_html(args.title, sections, meta={"documents": len(paths)})
    doc = report.make_document("report", {"output": str(out),
                                          "documents": [str(p) for p in paths]},
                               inputs=paths, command=ctx.argv, method="html")
    return ctx.emit(Output(doc, "\n\n".join(s.table for s in sections if s.table), {out: html}))
