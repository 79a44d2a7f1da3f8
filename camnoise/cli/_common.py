"""What the command modules share: the run context, input helpers, option types.

Conventions: results (text tables, or ``--json``) go to stdout; progress
bars, warnings and errors go to stderr.  Exit status 0 on success, 1 on a
data or estimation failure (one ``camnoise: error: ...`` line naming the file
and the problem; ``--debug`` shows the traceback), 2 on a usage error.
Outputs are written atomically and never onto an input.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any, TextIO

from camnoise.errors import CamnoiseError, InvalidInputError, ReadError

__all__: list[str] = []

PROG = "camnoise"
DEFAULT_OUT = "camnoise-out"
_IMAGE_SUFFIXES = {".png", ".tif", ".tiff", ".jpg", ".jpeg", ".exr", ".pgm", ".ppm", ".bmp"}


# --------------------------------------------------------------------------- context
class _Ctx:
    """Output streams, progress bars and the paths outputs must not overwrite."""

    def __init__(self, args: argparse.Namespace, stdout: TextIO, stderr: TextIO) -> None:
        self.args = args
        self.stdout = stdout
        self.stderr = stderr
        self.protect: list[Path] = []
        self.written: list[Path] = []
        self.session: Any = None

    @property
    def quiet(self) -> bool:
        return bool(getattr(self.args, "quiet", False))

    def out(self, text: str = "") -> None:
        self.stdout.write(text + "\n")

    def info(self, text: str) -> None:
        if not self.quiet:
            self.stderr.write(f"{PROG}: {text}\n")

    def show_progress(self) -> bool:
        return not self.quiet and _isatty(self.stderr)

    def bar(self, iterable: Iterable[Any], *, total: int | None, desc: str) -> Iterator[Any]:
        """Iterate with a tqdm bar on stderr (only on a terminal and without --quiet)."""
        if not self.show_progress():
            yield from iterable
            return
        from tqdm.auto import tqdm

        with tqdm(iterable, total=total, desc=desc, file=self.stderr, leave=False) as bar:
            yield from bar

    def out_dir(self) -> Path:
        d = Path(getattr(self.args, "out", None) or DEFAULT_OUT)
        if d.exists() and not d.is_dir():
            msg = f"--out {d} exists and is not a directory"
            raise InvalidInputError(msg)
        return d

    def wrote(self, path: Path) -> Path:
        self.written.append(path)
        return path


def _isatty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def _json_out(ctx: _Ctx, document: Any) -> None:
    from camnoise.nlf import jsonable

    ctx.out(json.dumps(jsonable(document), indent=2, allow_nan=False))


def _finish(ctx: _Ctx, document: dict[str, Any], text: str) -> None:
    """Print the result (table or JSON) and list written files on stderr."""
    if ctx.args.json:
        _json_out(ctx, document)
    else:
        ctx.out(text)
    for p in ctx.written:
        ctx.info(f"wrote {p}")


def _with_file(path: Any, exc: CamnoiseError) -> CamnoiseError:
    """Return ``exc`` with the file name in its message if it is not there already."""
    text = str(exc)
    name = str(path)
    if name in text or Path(name).name in text:
        return exc
    new = type(exc).__new__(type(exc))
    new.args = (f"{name}: {text}",)
    new.__dict__.update(getattr(exc, "__dict__", {}))
    return new


@contextlib.contextmanager
def _about(path: Any) -> Iterator[None]:
    """Name ``path`` in any camnoise error raised inside."""
    try:
        yield
    except CamnoiseError as exc:
        named = _with_file(path, exc)
        if named is exc:
            raise
        raise named from exc


def _expand_images(args_paths: Sequence[str]) -> list[Path]:
    """Image paths, with each directory replaced by the image files inside it (sorted)."""
    out: list[Path] = []
    for a in args_paths:
        p = Path(a)
        if p.is_dir():
            kinds = _IMAGE_SUFFIXES | _raw_suffixes()
            found = sorted(q for q in p.iterdir() if q.is_file() and q.suffix.lower() in kinds)
            if not found:
                msg = f"{p}: directory holds no image files"
                raise ReadError(msg)
            out += found
        else:
            out.append(p)
    return out


def _raw_suffixes() -> set[str]:
    from camnoise.io.readers import RAW_SUFFIXES

    return set(RAW_SUFFIXES)


def _unique_stems(paths: Sequence[Path]) -> list[str]:
    seen: dict[str, int] = {}
    out = []
    for p in paths:
        stem = p.stem or "image"
        k = seen.get(stem, 0)
        seen[stem] = k + 1
        out.append(stem if k == 0 else f"{stem}-{k}")
    return out


def _read(path: Path, args: argparse.Namespace) -> Any:
    from camnoise.io.readers import read_image

    raw_mode = getattr(args, "raw_mode", None) or "rgb"
    with _about(path):
        frame = read_image(path, bit_depth=getattr(args, "bit_depth", None), raw_mode=raw_mode)
        return frame.array


#: The estimator plugin ``--method`` selects by default.
DEFAULT_METHOD = "liu2006"


def _estimator() -> Callable[..., Any]:
    """``estimate(image, *, rng, method, options) -> NLF`` through the estimator plugins."""
    from camnoise.plugins import run_estimator

    def estimate(image: Any, *, rng: Any = None, method: str = DEFAULT_METHOD,
                 options: Any = None) -> Any:
        return run_estimator(method, image, rng=rng, options=options)

    return estimate


def _posterior() -> Callable[..., Any]:
    """``posterior(image, *, credibility, rng, progress, method, options) -> PosteriorNLF``."""
    from camnoise.plugins import run_posterior

    def posterior(image: Any, *, credibility: float = 0.9, rng: Any = None,
                  progress: bool = False, method: str = DEFAULT_METHOD,
                  options: Any = None) -> Any:
        return run_posterior(method, image, rng=rng, options=options,
                             credibility=credibility, progress=progress)

    return posterior


def _load_method(run: Command) -> Command:
    """Wrap ``run`` so that the ``--method`` plugin is loaded before any work.

    A missing or broken plugin is one error line (exit 1), not one per image.
    """

    @functools.wraps(run)
    def wrapped(args: argparse.Namespace, ctx: _Ctx) -> int:
        from camnoise.plugins import get_estimator

        method = getattr(args, "method", None) or DEFAULT_METHOD
        if method != DEFAULT_METHOD and getattr(args, "components", None) is not None:
            msg = f"--components applies to --method {DEFAULT_METHOD} only, not {method!r}"
            raise InvalidInputError(msg)
        get_estimator(method)
        return run(args, ctx)

    return wrapped


def _estimate_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    kw: dict[str, Any] = {}
    if getattr(args, "method", None) not in (None, DEFAULT_METHOD):
        kw["method"] = args.method
    if getattr(args, "components", None) is not None:
        from camnoise.single.options import EstimateOptions

        kw["options"] = EstimateOptions(components=args.components)
    return kw


# --------------------------------------------------------------------------- parser
class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose usage errors go to the stream main() was given."""

    stdout: TextIO | None = None
    stderr: TextIO | None = None

    def _print_message(self, message: str, file: Any = None) -> None:
        if not message:
            return
        if file is None or file is sys.stdout:
            file = _Parser.stdout or sys.stdout
        elif file is sys.stderr:
            file = _Parser.stderr or sys.stderr
        file.write(message)


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        msg = f"expected a positive integer, got {text!r}"
        raise argparse.ArgumentTypeError(msg) from None
    if v < 1:
        msg = f"expected a positive integer, got {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return v


def _nonneg_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        msg = f"expected a number, got {text!r}"
        raise argparse.ArgumentTypeError(msg) from None
    if not v >= 0 or v == float("inf"):
        msg = f"expected a finite number >= 0, got {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return v


def _fraction(text: str) -> float:
    v = _nonneg_float(text)
    if not 0 < v < 1:
        msg = f"expected a number in (0, 1), got {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return v


# --------------------------------------------------------------------------- shared options
def _common_options() -> argparse.ArgumentParser:
    common = _Parser(add_help=False)
    g = common.add_argument_group("common options")
    g.add_argument("--json", action="store_true",
                   help="print the result as a JSON document on stdout instead of a table")
    g.add_argument("-q", "--quiet", action="store_true",
                   help="no progress bars or messages on stderr (errors still shown)")
    g.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    g.add_argument("--seed", type=int, default=0,
                   help="random seed; the same seed gives the same result (default 0)")
    g.add_argument("--rows", type=_positive_int, default=16,
                   help="rows of the printed table (default 16)")
    return common


def _output_options() -> argparse.ArgumentParser:
    outopt = _Parser(add_help=False)
    outopt.add_argument("--out", metavar="DIR",
                        help=f"directory for JSON, PNG and HTML outputs (default ./{DEFAULT_OUT})")
    outopt.add_argument("--no-write", action="store_true",
                        help="print only; write no files")
    outopt.add_argument("--bit-depth", type=_positive_int, default=None,
                        help="declared bit depth of integer inputs (e.g. 12 for 12-bit data "
                             "in 16-bit PNGs)")
    outopt.add_argument("--raw-mode", choices=("rgb", "cfa"), default=None,
                        help="camera raw files: develop to linear RGB, or keep the four CFA "
                             "sites (default: rgb for single images, cfa for stacks)")
    return outopt


def _estimator_options() -> argparse.ArgumentParser:
    estopt = _Parser(add_help=False)
    estopt.add_argument("--components", type=_positive_int, default=None, metavar="M",
                        help="prior components per channel for the estimator (default: the "
                             "shipped prior's; fewer is faster and coarser)")
    estopt.add_argument("--method", default=DEFAULT_METHOD, metavar="NAME",
                        help=f"estimator plugin (default {DEFAULT_METHOD}; others: skimage, "
                             "colom-buades, any installed; list them with 'camnoise plugins')")
    return estopt


#: A command: ``run(args, ctx) -> exit status``.
Command = Callable[[argparse.Namespace, "_Ctx"], int]
#: A usage check run after parsing: ``check(args, parser)`` calls ``parser.error``.
UsageCheck = Callable[[argparse.Namespace, argparse.ArgumentParser], None]


def add_command(subparsers: Any, name: str, help_: str, run: Command, *, out: bool = True,
                estimator: bool = False,
                check: UsageCheck | None = None) -> argparse.ArgumentParser:
    """Add sub-command ``name`` with the shared options; ``run`` executes it.

    Parameters
    ----------
    subparsers : argparse subparsers action
        From ``add_subparsers`` of the top-level parser.
    name, help_ : str
        Command name and one-line description.
    run : callable
        ``run(args, ctx) -> int``, stored as ``args.run``.
    out : bool
        Add the output and input options (``--out``, ``--no-write``,
        ``--bit-depth``, ``--raw-mode``).
    estimator : bool
        Add the single-image estimator's options (``--components``).
    check : callable, optional
        ``check(args, parser)``, run after parsing; it reports a usage error
        with ``parser.error`` (exit status 2).
    """
    parents = [_common_options(), _output_options()] if out else [_common_options()]
    if estimator:
        parents.append(_estimator_options())
        run = _load_method(run)
    p = subparsers.add_parser(name, help=help_, description=help_, parents=parents)
    p.set_defaults(run=run, check=check)
    return p


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__
