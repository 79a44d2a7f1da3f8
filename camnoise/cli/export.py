"""``camnoise export``: write a saved result with an exporter plugin (``--format NAME``)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from camnoise import plugins
from camnoise._argtypes import nonneg_float
from camnoise.cli._common import add_command
from camnoise.cli._context import Context, Output, about
from camnoise.outputs import report

__all__ = ["add_parser", "run_export"]


def add_parser(subparsers: Any, name: str, help_: str) -> None:
    """Add ``export`` to the top-level parser's sub-commands."""
    e = add_command(subparsers, name, help_, run_export, out=False)
    e.add_argument("result", metavar="RESULT_JSON",
                   help="a stack JSON camnoise wrote (a raw stack or an EMVA session: the "
                        "profile is fitted as 'camnoise profile' fits it)")
    e.add_argument("--format", required=True, metavar="NAME",
                   help="exporter plugin (built in: darktable, dng; list with "
                        "'camnoise plugins --kind exporter')")
    e.add_argument("-o", "--output", metavar="FILE",
                   help="output file (default: RESULT stem + the exporter's suffix)")
    e.add_argument("--maker", help="camera maker (darktable)")
    e.add_argument("--model", help="camera model (darktable)")
    e.add_argument("--iso", type=nonneg_float, help="ISO (darktable)")


def run_export(args: argparse.Namespace, ctx: Context) -> int:
    """Run ``camnoise export``."""
    src = Path(args.result)
    exporter = plugins.get_exporter(args.format)  # a broken plugin fails before any work
    with about(src):
        result = report.load_result(src)
    default = src.with_name(f"{src.name.removesuffix('.json')}.{args.format}{exporter.suffix}")
    dest = Path(args.output) if args.output else default
    meta = {k: v for k, v in (("maker", args.maker), ("model", args.model), ("iso", args.iso))
            if v is not None}
    ctx.protect.append(src)
    ctx.plan([dest], flag="-o" if args.output else "RESULT_JSON")

    def write(path: Path, protect: tuple[Path, ...]) -> Path:
        with about(src):
            return plugins.run_exporter(args.format, result, path, protect=list(protect),
                                        **meta)

    doc = {"command": "export", "format": args.format, "input": str(src), "output": str(dest),
           "kind": plugins.result_kind(result)}
    text = f"{args.format} export of the {doc['kind']} in {src.name}"
    return ctx.emit(Output(doc, text, {dest: write}))
