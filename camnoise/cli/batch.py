"""``camnoise batch``: many inputs on Dask into one resumable results table.

The command's options and its work live in :mod:`camnoise.batch.cli`; this
module registers it with the shared options of every command.
"""

from __future__ import annotations

from typing import Any

from camnoise.batch import cli as batch_cli
from camnoise.cli._common import common_options, estimator_options

__all__ = ["add_parser"]


def add_parser(subparsers: Any, name: str, help_: str) -> None:
    """Add ``batch`` to the top-level parser's sub-commands (its help is batch.cli's)."""
    b = batch_cli.add_parser(subparsers, parents=[common_options(), estimator_options()])
    b.set_defaults(run=batch_cli.cmd_batch, check=None)
