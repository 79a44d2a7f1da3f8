"""``camnoise plugins``: every estimator, reader and exporter plugin, and whether it loads."""

from __future__ import annotations

import argparse
from typing import Any

from camnoise import plugins
from camnoise.cli._common import add_command
from camnoise.cli._context import Context, Output

__all__ = ["add_parser", "run_plugins"]


def add_parser(subparsers: Any, name: str, help_: str) -> None:
    """Add ``plugins`` to the top-level parser's sub-commands."""
    p = add_command(subparsers, name, help_, run_plugins, out=False)
    p.add_argument("--kind", choices=("estimator", "reader", "exporter"), action="append",
                   help="only this kind (repeatable; default all)")


def run_plugins(args: argparse.Namespace, ctx: Context) -> int:
    """Run ``camnoise plugins``."""
    infos = plugins.list_plugins(tuple(args.kind or plugins.GROUPS))
    rows = [("NAME", "GROUP", "VERSION", "PACKAGE", "LOADED")]
    rows += [(i.name, i.group, i.version, i.package, "yes" if i.loaded else "NO")
             for i in infos]
    widths = [max(len(r[k]) for r in rows) for k in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
             for r in rows]
    lines += [f"  {i.name}: {i.error}" for i in infos if not i.loaded]
    lines.append(f"plugin API version {plugins.PLUGIN_API_VERSION}")
    doc = {"command": "plugins", "api_version": plugins.PLUGIN_API_VERSION,
           "plugins": [i.to_dict() for i in infos]}
    return ctx.emit(Output(doc, "\n".join(lines), status=0 if all(i.loaded for i in infos)
                           else 1))
