"""``camnoise batch``: many inputs on Dask into one resumable results table.

The command's options and its work live in :mod:`camnoise.batch.cli`; this
module registers it with the shared options of every command.
"""

from __future__ import annotations

from typing import Any

from camnoise.batch import cli as batch_cli
from camnoise.cli._common import _common_options, _estimator_options

__all__ = ["add_parser"]


def add_parser(subparsers: Any) -> None:
    """Add ``batch`` to the top-level parser's sub-commands."""
    b = batch_cli.add_parser(subparsers, parents=[_common_options(), _estimator_options()])
    b.set_defaults(run=batch_cli.cmd_batch, check=None)
