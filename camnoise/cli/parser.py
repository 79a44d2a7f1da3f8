"""The top-level parser, the command registry and ``main(argv) -> int``.

Each sub-command lives in its own module of :mod:`camnoise.cli`, which
exposes ``add_parser(subparsers)``; the module adds its commands with
:func:`camnoise.cli._common.add_command`, which stores the function that runs
each one.  A new command is one new module and one line in
:data:`COMMAND_MODULES`.

Exit status: 0 on success, 1 on a data or estimation failure (one
``camnoise: error: ...`` line; ``--debug`` shows the traceback), 2 on a usage
error, 130 when interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import traceback
import warnings
from collections.abc import Sequence
from typing import Any, TextIO

from camnoise._version import __version__
from camnoise.cli import (
    apply,
    batch,
    estimate,
    export,
    plugins,
    profile,
    repeat,
    report,
    simulate,
    stack,
)
from camnoise.cli._common import PROG, _Ctx, _one_line, _Parser
from camnoise.errors import CamnoiseError, CamnoiseWarning

__all__ = ["COMMAND_MODULES", "build_parser", "main"]

#: The command modules, in the order ``camnoise --help`` lists their commands.
COMMAND_MODULES: tuple[Any, ...] = (
    estimate,
    stack,
    profile,
    repeat,
    simulate,
    apply,
    report,
    batch,
    export,
    plugins,
)


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser (subcommands and their options)."""
    p = _Parser(
        prog=PROG,
        description="Camera noise level functions (noise σ against intensity per channel): "
                    "single-image estimation (Liu et al., CVPR 2006), ground truth from "
                    "exposure stacks, camera-profile exports. Intensities and σ are in "
                    "normalized units of full scale, [0, 1].",
        epilog="Start with:  camnoise demo",
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for module in COMMAND_MODULES:
        module.add_parser(sub)
    p.commands = dict(sub.choices)  # type: ignore[attr-defined]
    return p


# --------------------------------------------------------------------------- main
def main(argv: Sequence[str] | None = None, *, stdout: TextIO | None = None,
         stderr: TextIO | None = None) -> int:
    """Run the command line; return the exit status (0 ok, 1 failure, 2 usage).

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name (default ``sys.argv[1:]``).
    stdout, stderr : text streams, optional
        Where results and messages go (default ``sys.stdout``/``sys.stderr``).
    """
    out = stdout or sys.stdout
    err = stderr or sys.stderr
    argv = list(sys.argv[1:] if argv is None else argv)
    _Parser.stdout, _Parser.stderr = out, err
    parser = build_parser()
    try:
        args, extras = parser.parse_known_args(argv)
        if extras:
            # An unknown option belongs to the sub-command: show its usage, not the top one.
            sub = getattr(parser, "commands", {}).get(getattr(args, "command", None), parser)
            sub.error(f"unrecognized arguments: {' '.join(extras)}")
    except SystemExit as exc:  # --help, --version (0) and usage errors (2)
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    if not args.command:
        parser.print_usage(err)
        err.write(f"{PROG}: error: a command is required (see camnoise --help)\n")
        return 2
    try:
        if args.check is not None:
            args.check(args, parser)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else 2
    args.argv = ["camnoise", *argv]
    ctx = _Ctx(args, out, err)

    def _show(message: Any, category: Any, filename: str, lineno: int, file: Any = None,
              line: Any = None) -> None:
        err.write(f"{PROG}: warning: {message}\n")

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always", CamnoiseWarning)
            warnings.showwarning = _show
            return int(args.run(args, ctx))
    except CamnoiseError as exc:
        if args.debug:
            traceback.print_exc(file=err)
        err.write(f"{PROG}: error: {_one_line(exc)}\n")
        return 1
    except BrokenPipeError:
        # The reader went away (e.g. `camnoise estimate x.png | head -3`): stop quietly.
        with contextlib.suppress(Exception):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, out.fileno())
        return 1
    except KeyboardInterrupt:
        err.write(f"{PROG}: interrupted\n")
        return 130
    except (OSError, MemoryError) as exc:
        if args.debug:
            traceback.print_exc(file=err)
        err.write(f"{PROG}: error: {_one_line(exc)}\n")
        return 1

