"""``camnoise export``: write a saved result with an exporter plugin (``--format NAME``)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from camnoise import plugins
from camnoise._argtypes import fraction, nonneg_float, positive_int
from camnoise.cli._common import add_command
from camnoise.cli._context import Context, Output, about
from camnoise.outputs import report

__all__ = ["add_parser", "run_export"]


def add_parser(subparsers: Any, name: str, help_: str) -> None:
    """Add ``export`` to the top-level parser's sub-commands."""
    e = add_command(subparsers, name, help_, run_export, out=False)
    e.add_argument("result", metavar="RESULT_JSON", help="a JSON written by camnoise")
    e.add_argument("--format", required=True, metavar="NAME",
                   help="exporter plugin (built in: darktable, dng; list with "
                        "'camnoise plugins --kind exporter')")
    e.add_argument("-o", "--output", metavar="FILE",
                   help="output file (default: RESULT stem + the exporter's suffix)")
    e.add_argument("--maker", help="camera maker (darktable)")
    e.add_argument("--model", help="camera model (darktable)")
    e.add_argument("--iso", type=nonneg_float, help="ISO (darktable)")
    e.add_argument("--min-count", type=positive_int, default=None,
                   help="profile fits use bins with at least this many pixels")
    e.add_argument("--max-intensity", type=fraction, default=None,
                   help="profile fits use bins below this intensity")


def run_export(args: argparse.Namespace, ctx: Context) -> int:
    """Run ``camnoise export``."""
    src = Path(args.result)
    exporter = plugins.get_exporter(args.format)  # a broken plugin fails before any work
    with about(src):
        result = report.load_result(src)
    default = src.with_name(f"{src.name.removesuffix('.json')}.{args.format}{exporter.suffix}")
    dest = Path(args.output) if args.output else default
    meta = {k: v for k, v in (("maker", args.maker), ("model", args.model), ("iso", args.iso),
                              ("min_count", args.min_count),
                              ("max_intensity", args.max_intensity)) if v is not None}
    ctx.protect.append(src)

    def write(path: Path, protect: tuple[Path, ...]) -> Path:
        with about(src):
            return plugins.run_exporter(args.format, result, path, protect=list(protect),
                                        **meta)

    doc = {"command": "export", "format": args.format, "input": str(src), "output": str(dest),
           "kind": plugins.result_kind(result)}
    return ctx.emit(Output(doc, f"{args.format}: wrote {dest}", {dest: write}))
