"""``camnoise denoise`` and ``camnoise edges``: filters driven by the NLF."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from camnoise.cli._common import _about, _Ctx, _read, add_command

__all__ = ['add_parser', 'run_denoise', 'run_edges']


def add_parser(subparsers: Any) -> None:
    """Add ``denoise`` and ``edges`` to the top-level parser's sub-commands."""
    for name, help_, run in (
            ("denoise", "noise-adaptive bilateral denoising (Liu et al. §6)", run_denoise),
            ("edges", "Canny edges with noise-adaptive thresholds", run_edges)):
        a = add_command(subparsers, name, help_, run)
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
                           help="bilateral range σ 1.95·σ of the noise left after the "
                                "Wiener step (default) or of the input's noise (the "
                                "paper's formula read literally)")


def run_denoise(args: argparse.Namespace, ctx: _Ctx) -> int:
    """Run ``camnoise denoise``."""
    return _cmd_apply(args, ctx, "denoised")


def run_edges(args: argparse.Namespace, ctx: _Ctx) -> int:
    """Run ``camnoise edges``."""
    return _cmd_apply(args, ctx, "edges")


# --------------------------------------------------------------------------- apply
def _load_nlf_arg(args: argparse.Namespace) -> Any:
    if not args.nlf:
        return None
    from camnoise.outputs import report

    p = Path(args.nlf)
    with _about(p):
        return report.load_result(p)


def _cmd_apply(args: argparse.Namespace, ctx: _Ctx, which: str) -> int:
    from camnoise import apply
    from camnoise.outputs import report

    path = Path(args.image)
    ctx.protect.append(path)
    if args.nlf:
        ctx.protect.append(Path(args.nlf))
    if args.output:
        out = Path(args.output)
        ctx.plan([out], flag="-o")
    else:
        out = ctx.out_dir() / f"{path.stem}.{which}.png"
        ctx.plan([out])
    bits = 16 if which == "denoised" and args.bits == 16 else 8
    fmt = report.image_format(out, bits=bits)  # refuse a suffix we cannot write, before work
    steps = iter(ctx.bar(range(3), total=3, desc=which.removesuffix("d")))
    next(steps, None)
    image = _read(path, args)
    nlf = _load_nlf_arg(args)
    next(steps, None)
    with _about(path):
        if which == "denoised":
            res: Any = apply.denoise_bilateral(
                image, nlf, range_noise=args.range_noise, rng=args.seed
            )
            data = report.encode_image(res, fmt, bits=bits)
        else:
            res = apply.detect_edges(image, nlf, rng=args.seed)
            data = report.encode_image(res.astype(float), fmt, bits=8)
    next(steps, None)
    for _ in steps:  # close the bar
        pass
    ctx.wrote(report.write_png(out, data, protect=ctx.protect))
    summary: dict[str, Any] = {"input": str(path), "output": str(out), "format": fmt,
                               "nlf": str(args.nlf) if args.nlf else "estimated from the image"}
    if which == "edges":
        summary["edge_pixels"] = int(res.sum())
        summary["edge_fraction"] = float(res.mean())
    else:
        summary["range_noise"] = args.range_noise
    doc = report.make_document(which, summary, inputs=[path], command=ctx.args.argv,
                               method=f"liu2006-{which}", params={"seed": args.seed})
    ctx.finish(doc, "\n".join(f"{k}: {v}" for k, v in summary.items()))
    return 0
