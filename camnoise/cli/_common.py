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
import os
import sys
import tempfile
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any, TextIO

from camnoise._argtypes import finite_float as _finite_float
from camnoise._argtypes import positive_float as _positive_float
from camnoise._argtypes import positive_int as _positive_int
from camnoise._atomic import check_output_path
from camnoise.errors import CamnoiseError, CamnoiseWarning, InvalidInputError, ReadError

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
        """Return the ``--out`` directory (default ``./camnoise-out``), checked to be writable."""
        d = Path(getattr(self.args, "out", None) or DEFAULT_OUT)
        if d.exists() and not d.is_dir():
            msg = f"--out {d} exists and is not a directory; give a directory"
            raise InvalidInputError(msg)
        _check_writable_dir(d, "--out")
        return d

    def plan(self, paths: Iterable[Path], *, flag: str = "--out") -> list[Path]:
        """Check every planned output before the work: never an input, and writable.

        Parameters
        ----------
        paths : iterable of Path
            The files the command will write.
        flag : str
            The option that chose them, named in the error message.

        Raises
        ------
        InvalidInputError
            An output is, or resolves to, an input, is a directory, or lies
            in a directory that cannot be created or written.
        """
        planned = [Path(p) for p in paths]
        seen: set[Path] = set()
        for p in planned:
            check_output_path(p, self.protect)
            parent = p.parent
            if parent not in seen:
                seen.add(parent)
                _check_writable_dir(parent, flag)
        old = [p for p in planned if p.is_file()]
        if old:
            names = ", ".join(p.name for p in old[:4]) + (", ..." if len(old) > 4 else "")
            self.info(f"replacing {len(old)} file{'s' if len(old) > 1 else ''} of an earlier "
                      f"run in {old[0].parent}: {names}")
        return planned

    def wrote(self, path: Path) -> Path:
        self.written.append(path)
        return path

    def finish(self, document: dict[str, Any], text: str) -> None:
        """Print the result (table or JSON) and list written files on stderr."""
        if self.args.json:
            _json_out(self, document)
        else:
            self.out(text)
        for note in getattr(self.args, "notes", ()):
            self.info(f"note: {note}")
        for p in self.written:
            self.info(f"wrote {p}")


def _check_writable_dir(d: Path, flag: str) -> None:
    """Raise unless files can be created in ``d`` (created later if missing); create nothing.

    The nearest existing ancestor must be a directory in which a file can be
    created: a probe file is made there and removed at once.
    """
    probe_dir = d
    while not probe_dir.exists():
        if probe_dir.parent == probe_dir:
            break
        probe_dir = probe_dir.parent
    if probe_dir.exists() and not probe_dir.is_dir():
        msg = (f"{flag}: cannot create {d}: {probe_dir} is a file, not a directory; "
               f"choose another {flag}")
        raise InvalidInputError(msg)
    try:
        fd, tmp = tempfile.mkstemp(prefix=".camnoise-probe.", dir=probe_dir)
    except OSError as exc:
        msg = (f"{flag}: cannot write into {d} ({exc.strerror or exc} in {probe_dir}); "
               f"choose a writable {flag}")
        raise InvalidInputError(msg) from None
    os.close(fd)
    os.unlink(tmp)


def _isatty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def _json_out(ctx: _Ctx, document: Any) -> None:
    from camnoise.nlf import jsonable

    ctx.out(json.dumps(jsonable(document), indent=2, allow_nan=False))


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
    from camnoise.io.scaling import scene_linear_to_unit

    with _about(path):
        frame = read_image(path, bit_depth=getattr(args, "bit_depth", None), raw_mode="rgb",
                           nonfinite="keep")
        array, notes = scene_linear_to_unit(
            frame, scale=getattr(args, "scale", None), exposure=getattr(args, "exposure", None),
            nonfinite=getattr(args, "nonfinite", "raise"), cli=True)
    occupied = frame.meta.get("occupied_bits")
    if getattr(args, "bit_depth", None) is None and occupied is not None and occupied <= 14:
        guess = next(b for b in (10, 12, 14) if occupied <= b)
        warnings.warn(
            f"{path.name}: 16-bit image whose largest code is {int(frame.data.max())} (only "
            f"{occupied} of 16 bits used, intensities up to {float(array.max()):.3f}); if it "
            f"holds {guess}-bit data pass --bit-depth {guess}", CamnoiseWarning, stacklevel=2)
    # Notes (white point, clipping) are shown with the result by _Ctx.finish.
    args.__dict__.setdefault("notes", []).extend(f"{path.name}: {n}" for n in notes)
    return array


#: The estimator plugin ``--method`` selects by default.
DEFAULT_METHOD = "liu2006"


def _estimator(args: argparse.Namespace) -> Callable[..., Any]:
    """``estimate(image, *, rng) -> NLF``: the ``--method`` plugin with the run's options."""
    from camnoise.plugins import run_estimator

    method, options = _method_options(args)

    def estimate(image: Any, *, rng: Any = None) -> Any:
        return run_estimator(method, image, rng=rng, options=options)

    return estimate


def _posterior(args: argparse.Namespace) -> Callable[..., Any]:
    """``posterior(image, *, credibility, rng, progress, **extra) -> PosteriorNLF``, likewise."""
    from camnoise.plugins import run_posterior

    method, options = _method_options(args)

    def posterior(image: Any, *, credibility: float = 0.9, rng: Any = None,
                  progress: bool = False, **extra: Any) -> Any:
        return run_posterior(method, image, rng=rng, options=options,
                             credibility=credibility, progress=progress, **extra)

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


def _method_options(args: argparse.Namespace) -> tuple[str, Any]:
    """Return the run's estimator plugin (``--method``) and its options (``--components``)."""
    method = getattr(args, "method", None) or DEFAULT_METHOD
    options = None
    if getattr(args, "components", None) is not None:
        from camnoise.single.options import EstimateOptions

        options = EstimateOptions(components=args.components)
    return method, options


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


def _output_options(*, raw_cfa: bool = False) -> argparse.ArgumentParser:
    outopt = _Parser(add_help=False)
    outopt.add_argument("--out", metavar="DIR",
                        help=f"directory for JSON, PNG and HTML outputs (default ./{DEFAULT_OUT})")
    outopt.add_argument("--no-write", action="store_true",
                        help="print only; write no files")
    outopt.add_argument("--bit-depth", type=_positive_int, default=None,
                        help="declared bit depth of integer inputs (e.g. 12 for 12-bit data "
                             "in 16-bit PNGs)")
    if raw_cfa:
        # Only stacks measure CFA sites: the single-image estimator's prior is for
        # developed (demosaiced, tone-mapped) images, so it is not offered there.
        outopt.add_argument("--raw-mode", choices=("rgb", "cfa"), default=None,
                            help="camera raw frames of a stack: keep the four CFA sites "
                                 "(default) or develop them to linear RGB; single images "
                                 "are always developed to RGB")
    lin = outopt.add_argument_group(
        "scene-linear (float, e.g. OpenEXR) inputs",
        "Values are mapped onto [0, 1]: by --scale and/or --exposure, else (values above 1) "
        "by an automatic white point at the 99.9th percentile; the rest is clipped.")
    lin.add_argument("--scale", type=_positive_float, default=None,
                     help="multiply the input's values by this")
    lin.add_argument("--exposure", type=_finite_float, default=None, metavar="EV",
                     help="multiply the input's values by 2**EV")
    lin.add_argument("--nonfinite", choices=("raise", "clip"), default="raise",
                     help="NaN/Inf samples: fail (default) or treat them as clipped")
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
                estimator: bool = False, raw_cfa: bool = False,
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
        ``--bit-depth``, the scene-linear options).
    raw_cfa : bool
        Add ``--raw-mode`` (commands that measure stacks of raw frames).
    estimator : bool
        Add the single-image estimator's options (``--components``).
    check : callable, optional
        ``check(args, parser)``, run after parsing; it reports a usage error
        with ``parser.error`` (exit status 2).
    """
    parents = ([_common_options(), _output_options(raw_cfa=raw_cfa)] if out
               else [_common_options()])
    if estimator:
        parents.append(_estimator_options())
        run = _load_method(run)
    p = subparsers.add_parser(name, help=help_, description=help_, parents=parents)
    p.set_defaults(run=run, check=check)
    return p


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__
