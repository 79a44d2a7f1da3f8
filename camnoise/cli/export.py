"""``camnoise export``: write a saved result with an exporter plugin (``--format NAME``)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from camnoise._argtypes import fraction as _fraction
from camnoise._argtypes import nonneg_float as _nonneg_float
from camnoise._argtypes import positive_int as _positive_int
from camnoise.cli._common import _about, _Ctx, add_command

__all__ = ["add_parser", "run_export"]


def add_parser(subparsers: Any) -> None:
    """Add ``export`` to the top-level parser's sub-commands."""
    e = add_command(subparsers, "export",
                    "write a saved result (stack or NLF JSON) with an exporter plugin, e.g. "
                    "--format darktable or --format dng",
                    run_export, out=False)
    e.add_argument("result", metavar="RESULT_JSON", help="a JSON written by camnoise")
    e.add_argument("--format", required=True, metavar="NAME",
                   help="exporter plugin (built in: darktable, dng; list with "
                        "'camnoise plugins --kind exporter')")
    e.add_argument("-o", "--output", metavar="FILE",
                   help="output file (default: RESULT stem + the exporter's suffix)")
    e.add_argument("--maker", help="camera maker (darktable)")
    e.add_argument("--model", help="camera model (darktable)")
    e.add_argument("--iso", type=_nonneg_float, help="ISO (darktable)")
    e.add_argument("--min-count", type=_positive_int, default=None,
                   help="profile fits use bins with at least this many pixels")
    e.add_argument("--max-intensity", type=_fraction, default=None,
                   help="profile fits use bins below this intensity")


def run_export(args: argparse.Namespace, ctx: _Ctx) -> int:
    """Run ``camnoise export``."""
    from camnoise import plugins
    from camnoise.outputs import report

    src = Path(args.result)
    exporter = plugins.get_exporter(args.format)  # a broken plugin fails before any work
    with _about(src):
        result = report.load_result(src)
    default = src.with_name(f"{src.name.removesuffix('.json')}.{args.format}{exporter.suffix}")
    dest = Path(args.output) if args.output else default
    meta = {k: getattr(args, k) for k in ("maker", "model", "iso", "min_count", "max_intensity")
            if getattr(args, k) is not None}
    with _about(src):
        written = plugins.run_exporter(args.format, result, dest, protect=[src], **meta)
    ctx.wrote(written)
    doc = {"command": "export", "format": args.format, "input": str(src),
           "output": str(written), "kind": plugins.result_kind(result)}
    ctx.finish(doc, f"{args.format}: wrote {written}")
    return 0
