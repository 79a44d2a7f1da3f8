"""What the command modules share: reading and naming inputs, the shared options."""

from __future__ import annotations

import argparse
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from camnoise._argtypes import finite_float, positive_float, positive_int
from camnoise.cli._context import DEFAULT_OUT, Context, Parser, about
from camnoise.errors import CamnoiseWarning, ReadError
from camnoise.io.readers import RAW_SUFFIXES, Frame, read_image
from camnoise.io.scaling import scene_linear_to_unit

__all__: list[str] = []

#: The estimator plugin ``--method`` selects by default.
DEFAULT_METHOD = "liu2006"
IMAGE_SUFFIXES = frozenset({".png", ".tif", ".tiff", ".jpg", ".jpeg", ".exr", ".pgm", ".ppm",
                            ".bmp"}) | RAW_SUFFIXES


def read(ctx: Context, path: Path) -> np.ndarray:
    """Read an image for the single-image commands: in [0, 1], developed RGB if raw.

    8/16-bit images stay as decoded for the built-in estimator and filters (a float64
    copy of 10 MP is 240 MB); other integers become float32; plugins get normalized floats.
    """
    args = ctx.args
    with about(path):
        frame = read_image(path, bit_depth=args.bit_depth, raw_mode="rgb", nonfinite="keep")
        notes: list[str] = []
        array = None
        if args.scale is None and args.exposure is None and getattr(
                args, "method", DEFAULT_METHOD) == DEFAULT_METHOD:
            array = _as_decoded(frame)
        if array is None:
            array, notes = scene_linear_to_unit(frame, scale=args.scale,
                                                exposure=args.exposure,
                                                nonfinite=args.nonfinite, cli=True)
    occupied = frame.meta.get("occupied_bits")
    if args.bit_depth is None and occupied is not None and occupied <= 14:
        guess = next(b for b in (10, 12, 14) if occupied <= b)
        warnings.warn(
            f"{path.name}: 16-bit image whose largest code is {int(frame.data.max())} (only "
            f"{occupied} of 16 bits used, intensities up to {_top(array):.3f}); if it "
            f"holds {guess}-bit data pass --bit-depth {guess}", CamnoiseWarning, stacklevel=2)
    ctx.notes += [f"{path.name}: {n}" for n in notes]
    ctx.meta[path] = frame.meta
    return array


def _top(a: np.ndarray) -> float:
    """Return an image's largest value in normalized units (integers by their dtype's max)."""
    top = float(a.max())
    return top / np.iinfo(a.dtype).max if np.issubdtype(a.dtype, np.integer) else top


def _as_decoded(frame: Frame) -> np.ndarray | None:
    """Return an integer frame as decoded (normalized by its dtype's max) or as float32."""
    d = frame.data
    if not np.issubdtype(d.dtype, np.unsignedinteger):
        return None
    top = float(np.iinfo(d.dtype).max)
    if d.dtype in (np.uint8, np.uint16) and not np.any(frame.offset) and np.all(
            frame.scale == 1.0 / top):
        return d
    return frame.to_float(np.float32)


def expand_images(args_paths: Sequence[str]) -> list[Path]:
    """Image paths, with each directory replaced by the image files inside it (sorted)."""
    out: list[Path] = []
    for p in map(Path, args_paths):
        if not p.is_dir():
            out.append(p)
            continue
        found = sorted(q for q in p.iterdir() if q.is_file() and q.suffix.lower() in
                       IMAGE_SUFFIXES)
        if not found:
            msg = f"{p}: directory holds no image files"
            raise ReadError(msg)
        out += found
    return out


def unique_stems(paths: Sequence[Path]) -> list[str]:
    """File stems, numbered where two inputs share one (``a``, ``a-1``...)."""
    seen: dict[str, int] = {}
    out = []
    for p in paths:
        stem = p.stem or "image"
        k = seen.get(stem, 0)
        seen[stem] = k + 1
        out.append(stem if k == 0 else f"{stem}-{k}")
    return out


def common_options() -> argparse.ArgumentParser:
    """``--json``, ``--quiet``, ``--debug``, ``--seed``, ``--rows``: every command has them."""
    common = Parser(add_help=False)
    g = common.add_argument_group("common options")
    g.add_argument("--json", action="store_true",
                   help="print the result as a JSON document on stdout instead of a table")
    g.add_argument("-q", "--quiet", action="store_true",
                   help="no progress bars or messages on stderr (warnings and errors are still "
                        "shown)")
    g.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    g.add_argument("--seed", type=int, default=0,
                   help="random seed; the same seed gives the same result (default 0)")
    g.add_argument("--rows", type=positive_int, default=16,
                   help="rows of the printed table (default 16)")
    return common


def _output_options(*, raw_cfa: bool) -> argparse.ArgumentParser:
    outopt = Parser(add_help=False)
    outopt.add_argument("--out", metavar="DIR",
                        help=f"directory for JSON, PNG and HTML outputs (default ./{DEFAULT_OUT})")
    outopt.add_argument("--no-write", action="store_true", help="print only; write no files")
    outopt.add_argument("--bit-depth", type=positive_int, default=None,
                        help="declared bit depth of integer inputs (e.g. 12 for 12-bit data "
                             "in 16-bit PNGs)")
    if raw_cfa:
        outopt.add_argument("--raw-mode", choices=("rgb", "cfa"), default="cfa",
                            help="camera raw frames of a stack: keep the four CFA sites "
                                 "(default) or develop them to linear RGB")
    lin = outopt.add_argument_group(
        "scene-linear (float, e.g. OpenEXR) inputs",
        "Values are mapped onto [0, 1]: by --scale and/or --exposure, else (values above 1) "
        "by an automatic white point at the 99.9th percentile; the rest is clipped.")
    lin.add_argument("--scale", type=positive_float, default=None,
                     help="multiply the input's values by this")
    lin.add_argument("--exposure", type=finite_float, default=None, metavar="EV",
                     help="multiply the input's values by 2**EV")
    lin.add_argument("--nonfinite", choices=("raise", "clip"), default="raise",
                     help="NaN/Inf samples: fail (default) or treat them as clipped")
    return outopt


def estimator_options() -> argparse.ArgumentParser:
    """``--components`` and ``--method``: the commands that run the single-image estimator."""
    estopt = Parser(add_help=False)
    estopt.add_argument("--components", type=positive_int, default=None, metavar="M",
                        help="prior components per channel for the estimator (default: the "
                             "shipped prior's; fewer is faster and coarser)")
    estopt.add_argument("--method", default=DEFAULT_METHOD, metavar="NAME",
                        help=f"estimator plugin (default {DEFAULT_METHOD}; any installed one: "
                             "list them with 'camnoise plugins')")
    return estopt


#: A command: ``run(args, ctx) -> exit status``.
Command = Callable[[argparse.Namespace, Context], int]
#: A usage check run after parsing: ``check(args, parser)`` calls ``parser.error``.
UsageCheck = Callable[[argparse.Namespace, argparse.ArgumentParser], None]


def add_command(subparsers: Any, name: str, help_: str, run: Command, *, out: bool = True,
                estimator: bool = False, raw_cfa: bool = False,
                check: UsageCheck | None = None) -> argparse.ArgumentParser:
    """Add sub-command ``name`` with the shared options; ``run(args, ctx)`` executes it.

    ``out``: output and input options; ``raw_cfa``: ``--raw-mode``; ``estimator``:
    ``--components`` and ``--method``.
    """
    parents = [common_options()]
    if out:
        parents.append(_output_options(raw_cfa=raw_cfa))
    if estimator:
        parents.append(estimator_options())
    p = subparsers.add_parser(name, help=help_, description=help_, parents=parents)
    p.set_defaults(run=run, check=check)
    return p
