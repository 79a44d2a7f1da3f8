"""``camnoise simulate``: the noise of a simulated camera of known NLF on a clean image."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from camnoise._argtypes import nonneg_float, positive_int
from camnoise._atomic import atomic_write_bytes
from camnoise._validate import as_rng
from camnoise.cli._common import add_command, read
from camnoise.cli._context import Context, Output, about
from camnoise.model.crf import get_crf
from camnoise.model.simulate import simulate_stack, true_nlf
from camnoise.model.stack_truth import stack_truth
from camnoise.outputs import report

__all__ = ["add_parser", "run_simulate"]


def add_parser(subparsers: Any, name: str, help_: str) -> None:
    """Add ``simulate`` to the top-level parser's sub-commands."""
    si = add_command(subparsers, name, help_, run_simulate)
    si.add_argument("image", metavar="IMAGE")
    si.add_argument("--crf", required=True,
                    help="camera response: DoRF row 0..200, 'linear' or 'gamma<g>'")
    si.add_argument("--sigma-s", type=nonneg_float, required=True,
                    help="shot-noise scale σs (irradiance units)")
    si.add_argument("--sigma-c", type=nonneg_float, required=True,
                    help="independent noise σc (irradiance units)")
    si.add_argument("--frames", type=positive_int, default=1,
                    help="number of noisy frames (a stack); default 1")
    si.add_argument("--no-demosaic", action="store_true",
                    help="white noise per pixel instead of RGGB mosaic + demosaic")
    si.add_argument("--bits", type=int, choices=(8, 16), default=8,
                    help="output bit depth (default 8)")


def run_simulate(args: argparse.Namespace, ctx: Context) -> int:
    """Run ``camnoise simulate``."""
    path = Path(args.image)
    ctx.protect.append(path)
    out = ctx.out_dir()
    stem = path.stem
    n = args.frames
    names = [f"{stem}.noisy.png"] if n == 1 else [f"{stem}.noisy.{k:03d}.png" for k in range(n)]
    ctx.plan([out / f for f in names] + [out / f"{stem}.true_nlf.json",
                                         out / f"{stem}.true_nlf.png"]
             + ([out / "session.toml", out / f"{stem}.stack_truth.json"] if n > 1 else []))
    image = read(ctx, path)
    demosaic = not args.no_demosaic
    grey = image.ndim == 2 or image.shape[2] == 1
    if grey:
        image = image.reshape(image.shape[:2])
        if demosaic:
            ctx.info(f"{path.name} is greyscale: simulating a monochrome sensor (no colour "
                     "mosaic; pass --no-demosaic to say so)")
            demosaic = False
    with about(path):
        curve = get_crf(int(args.crf) if args.crf.strip().isdigit() else args.crf)
        truth = true_nlf(curve, args.sigma_s, args.sigma_c, demosaic=demosaic,
                         n_channels=1 if grey else 3)
    gen = as_rng(args.seed)
    params = {"crf": curve.name, "crf_index": curve.index, "sigma_s": args.sigma_s,
              "sigma_c": args.sigma_c, "demosaic": demosaic, "bits": args.bits,
              "frames": n, "seed": args.seed}
    doc = report.make_document("simulate", truth, inputs=[path], command=ctx.argv,
                               method="true", params=params,
                               extra={"outputs": names, "full_scale": 2**args.bits - 1})
    sec = report.result_section(truth, f"true NLF of the simulated camera ({curve.name}, "
                                       f"σs={args.sigma_s:g}, σc={args.sigma_c:g})",
                                name=f"true NLF: {curve.name}", rows=args.rows, is_truth=True,
                                full_scale=2**args.bits - 1)
    frames = simulate_stack(image, crf=curve, sigma_s=args.sigma_s, sigma_c=args.sigma_c,
                            n_frames=n, demosaic=demosaic, quantize=args.bits, rng=gen,
                            out=np.empty(image.shape))
    with ctx.steps(n, "simulate") as step:

        def frame(dest: Path, protect: tuple[Path, ...]) -> Path:
            """Simulate the next frame as it is written: one frame in memory at a time."""
            with about(path):
                noisy = next(frames)
            step()
            # the frame is on the output grid: its codes in place (the next frame overwrites
            # the buffer), then one integer copy
            noisy *= 255.0 if args.bits == 8 else 65535.0
            codes = np.rint(noisy, out=noisy).astype(np.uint8 if args.bits == 8 else np.uint16)
            return atomic_write_bytes(dest, report.encode_png(codes, bits=args.bits),
                                      protect=protect)

        files: dict[Path, Any] = dict.fromkeys((out / f for f in names), frame)
        if n > 1:  # the frames form a calibration session of known truth: `camnoise stack OUT`
            crf = curve.index if curve.index >= 0 else json.dumps(str(args.crf))
            with about(path):  # what a stack of these frames measures, from the clean scene
                files[out / f"{stem}.stack_truth.json"] = stack_truth(
                    image, crf=curve, sigma_s=args.sigma_s, sigma_c=args.sigma_c, n_frames=n,
                    demosaic=demosaic, quantize=args.bits).to_dict()
            files[out / "session.toml"] = (
                "# Written by camnoise simulate: a simulated stack of known NLF.\n"
                f"[session]\nname = {json.dumps(stem + '-simulated')}\n"
                f"camera = {json.dumps(f'simulated ({curve.name})')}\nkind = \"processed\"\n"
                f"frames = [{json.dumps(f'{stem}.noisy.*.png')}]\n\n"
                f"[truth]\ncrf = {crf}\nsigma_s = {args.sigma_s!r}\n"
                f"sigma_c = {args.sigma_c!r}\ndemosaic = {str(demosaic).lower()}\n"
                f"nlf = {json.dumps(f'{stem}.stack_truth.json')}\n")
        files[out / f"{stem}.true_nlf.json"] = doc
        files[out / f"{stem}.true_nlf.png"] = report.figures_of(sec)["nlf"]
        return ctx.emit(Output(doc, sec.table, files))
