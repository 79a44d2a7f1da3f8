"""``camnoise denoise`` and ``camnoise edges``: filters driven by the NLF."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from camnoise.apply import denoise_bilateral, detect_edges
from camnoise.cli._common import add_command, read
from camnoise.cli._context import Context, Output, about
from camnoise.outputs import report

__all__ = ["add_parser", "run_filter"]


def add_parser(subparsers: Any, name: str, help_: str) -> None:
    """Add ``denoise`` or ``edges`` (``name``) to the top-level parser's sub-commands."""
    a = add_command(subparsers, name, help_, run_filter)
    a.add_argument("image", metavar="IMAGE")
    a.add_argument("--nlf", metavar="JSON",
                   help="NLF from 'camnoise estimate' or 'stack' (default: estimate it)")
    a.add_argument("-o", "--output", metavar="FILE",
                   help="output image; its suffix picks the format (.png, .tif, .tiff, "
                        ".jpg, .jpeg; default <image>.<kind>.png in --out)")
    if name == "denoise":
        a.add_argument("--bits", type=int, choices=(8, 16), default=8,
                       help="output bit depth (default 8)")
        a.add_argument("--range-noise", choices=("residual", "input"), default="residual",
                       help="bilateral range σ 1.95·σ of the noise left after the Wiener "
                            "step (default) or of the input's noise (the paper's formula "
                            "read literally)")


def run_filter(args: argparse.Namespace, ctx: Context) -> int:
    """Run ``camnoise denoise`` or ``camnoise edges``."""
    which = "denoised" if args.command == "denoise" else "edges"
    path = Path(args.image)
    nlf_path = Path(args.nlf) if args.nlf else None
    ctx.protect += [path] if nlf_path is None else [path, nlf_path]
    if args.output:
        out = Path(args.output)
        ctx.plan([out], flag="-o")
    else:
        out = ctx.out_dir() / f"{path.stem}.{which}.png"
        ctx.plan([out])
    bits = args.bits if which == "denoised" else 8
    fmt = report.image_format(out, bits=bits)  # refuse a suffix we cannot write, before work
    summary: dict[str, Any] = {"input": str(path), "output": str(out), "format": fmt,
                               "nlf": str(nlf_path or "estimated from the image")}
    with ctx.steps(3, which.removesuffix("d")) as step:
        image = read(ctx, path)
        nlf = None
        if nlf_path is not None:
            with about(nlf_path):
                nlf = report.load_result(nlf_path)
        step()
        with about(path):
            if which == "denoised":
                res = denoise_bilateral(image, nlf, range_noise=args.range_noise, rng=args.seed)
                summary["range_noise"] = args.range_noise
                del image
                # the output's codes in place, then one integer copy (a 12 MP float64 image
                # is 288 MB)
                res *= 255.0 if bits == 8 else 65535.0
                codes = np.rint(res, out=res).astype(np.uint8 if bits == 8 else np.uint16)
                del res
            else:
                edges = detect_edges(image, nlf, rng=args.seed)
                summary.update(edge_pixels=int(edges.sum()), edge_fraction=float(edges.mean()))
                codes = np.where(edges, np.uint8(255), np.uint8(0))
            data = report.encode_image(codes, fmt, bits=bits)
        step()
    doc = report.make_document(which, summary, inputs=[path], command=ctx.argv,
                               method=f"liu2006-{which}", params={"seed": args.seed})
    return ctx.emit(Output(doc, "\n".join(f"{k}: {v}" for k, v in summary.items()),
                           {out: data}))
