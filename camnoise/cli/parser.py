"""The top-level parser, the table of commands and ``main(argv) -> int``.

Only the module (``add_parser(subparsers, name, help_)``) of the running command is
imported: a new command is one module and one line in :data:`COMMANDS`.  Exit status: 0,
1 on a data or estimation failure (one ``camnoise: error: ...`` line), 2 usage, 130 interrupted.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import sys
import traceback
import warnings
from collections.abc import Sequence
from typing import Any, TextIO

from camnoise._version import __version__
from camnoise.cli._context import PROG, Context, Parser, one_line
from camnoise.errors import CamnoiseError, CamnoiseWarning

__all__ = ["COMMANDS", "build_parser", "main"]

#: Command -> (module of camnoise.cli that implements it, one-line help), in the
#: order ``camnoise --help`` lists them.
COMMANDS: dict[str, tuple[str, str]] = {
    "estimate": ("estimate", "estimate the NLF of each image; print a table, write JSON + "
                             "plots"),
    "posterior": ("estimate", "estimate with credible bands (same as estimate --uncertainty)"),
    "stack": ("stack", "ground-truth NLF from an exposure stack (session directory or "
                       "frames)"),
    "compare": ("compare", "compare a single-image estimate with a stack measurement"),
    "profile": ("profile", "camera noise profile from a photon-transfer series or from "
                           "ordinary raw photos (per ISO): darktable noiseprofiles.json, DNG "
                           "NoiseProfile, report"),
    "repeatability": ("repeat", "do shots of one camera and setting give the same NLF? (exit "
                                "0 with a verdict, 1 if they cannot be compared)"),
    "simulate": ("simulate", "add the noise of a simulated camera to a clean image (or a "
                             "stack)"),
    "demo": ("demo", "run the whole job on a generated example and write a report"),
    "denoise": ("apply", "noise-adaptive bilateral denoising (Liu et al. §6)"),
    "edges": ("apply", "Canny edges with noise-adaptive thresholds"),
    "report": ("report", "one HTML report from saved JSON results"),
    "batch": ("batch", "measure the NLF of many inputs on Dask into a resumable Parquet "
                       "results table (one row per input; a re-run skips finished inputs)"),
    "export": ("export", "write a saved stack result as a camera noise profile with an "
                         "exporter plugin, e.g. --format darktable or --format dng"),
    "plugins": ("plugins", "list the estimator, reader and exporter plugins (group, version, "
                           "package, whether each loads); exit 1 if one does not load"),
}


def build_parser(command: str | None = None) -> Parser:
    """Return the argument parser, with the options of ``command`` (the others by name only)."""
    p = Parser(
        prog=PROG,
        description="Camera noise level functions (noise σ against intensity per channel): "
                    "single-image estimation (Liu et al., CVPR 2006), ground truth from "
                    "exposure stacks, camera-profile exports. Intensities and σ are in "
                    "normalized units of full scale, [0, 1].",
        epilog="Start with:  camnoise demo",
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for name, (module, help_) in COMMANDS.items():
        if name == command:
            importlib.import_module(f"camnoise.cli.{module}").add_parser(sub, name, help_)
        else:
            sub.add_parser(name, help=help_)
    p.commands = dict(sub.choices)
    return p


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
    Parser.stdout, Parser.stderr = out, err
    parser = build_parser(next((a for a in argv if not a.startswith("-")), None))
    try:
        args, extras = parser.parse_known_args(argv)
        if extras:  # an unknown option belongs to the sub-command: show its usage
            parser.commands.get(args.command, parser).error(
                f"unrecognized arguments: {' '.join(extras)}")
        if not args.command:
            parser.print_usage(err)
            err.write(f"{PROG}: error: a command is required (see camnoise --help)\n")
            return 2
        if args.check is not None:
            args.check(args, parser)
    except SystemExit as exc:  # --help, --version (0) and usage errors (2)
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    ctx = Context(args, [PROG, *argv], out, err)

    def show(message: Any, category: Any, filename: str, lineno: int, file: Any = None,
             line: Any = None) -> None:
        err.write(f"{PROG}: warning: {message}\n")

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always", CamnoiseWarning)
            warnings.showwarning = show
            return int(args.run(args, ctx))
    except (CamnoiseError, OSError, MemoryError) as exc:
        if isinstance(exc, BrokenPipeError):
            # The reader went away (e.g. `camnoise estimate x.png | head -3`): stop quietly.
            with contextlib.suppress(Exception):
                os.dup2(os.open(os.devnull, os.O_WRONLY), out.fileno())
            return 1
        if args.debug:
            traceback.print_exc(file=err)
        err.write(f"{PROG}: error: {one_line(exc)}\n")
        return 1
    except KeyboardInterrupt:
        err.write(f"{PROG}: interrupted\n")
        return 130
