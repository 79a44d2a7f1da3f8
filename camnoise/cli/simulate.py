"""``camnoise simulate`` and ``camnoise demo``: a simulated camera of known noise."""

from __future__ import annotations

import argparse
import functools
import json
from pathlib import Path
from typing import Any

from camnoise._argtypes import nonneg_float, positive_int
from camnoise._atomic import atomic_write_bytes
from camnoise._validate import as_rng
from camnoise.cli._common import add_command, method_of, read
from camnoise.cli._context import DEFAULT_OUT, Context, Output, about
from camnoise.model.crf import get_crf
from camnoise.model.simulate import simulate_noise, true_nlf
from camnoise.outputs import demo, report
from camnoise.plugins import run_estimator

__all__ = ["add_parser", "run_demo", "run_simulate"]


def add_parser(subparsers: Any, name: str, help_: str) -> None:
    """Add ``simulate`` or ``demo`` (``name``) to the top-level parser's sub-commands."""
    if name == "demo":
        d = add_command(subparsers, name, help_, run_demo, out=False, estimator=True)
        d.add_argument("--out", metavar="DIR",
                       help=f"output directory (default ./{DEFAULT_OUT})")
        return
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


# --------------------------------------------------------------------------- simulate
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
             + ([out / "session.toml"] if n > 1 else []))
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
                               method="true", params=params, extra={"outputs": names})
    sec = report.result_section(truth, f"true NLF of the simulated camera ({curve.name}, "
                                       f"σs={args.sigma_s:g}, σc={args.sigma_c:g})",
                                name=f"true NLF: {curve.name}", rows=args.rows, is_truth=True)
    with ctx.steps(n, "simulate") as step:

        def frame(dest: Path, protect: tuple[Path, ...]) -> Path:
            """Simulate the next frame as it is written: one frame in memory at a time."""
            with about(path):
                noisy = simulate_noise(image, crf=curve, sigma_s=args.sigma_s,
                                       sigma_c=args.sigma_c, demosaic=demosaic,
                                       quantize=args.bits, rng=gen)
            step()
            return atomic_write_bytes(dest, report.encode_png(noisy, bits=args.bits),
                                      protect=protect)

        files: dict[Path, Any] = dict.fromkeys((out / f for f in names), frame)
        if n > 1:  # the frames form a calibration session of known truth: `camnoise stack OUT`
            crf = curve.index if curve.index >= 0 else json.dumps(str(args.crf))
            files[out / "session.toml"] = (
                "# Written by camnoise simulate: a simulated stack of known NLF.\n"
                f"[session]\nname = {json.dumps(stem + '-simulated')}\n"
                f"camera = {json.dumps(f'simulated ({curve.name})')}\nkind = \"processed\"\n"
                f"frames = [{json.dumps(f'{stem}.noisy.*.png')}]\n\n"
                f"[truth]\ncrf = {crf}\nsigma_s = {args.sigma_s!r}\n"
                f"sigma_c = {args.sigma_c!r}\ndemosaic = {str(demosaic).lower()}\n")
        files[out / f"{stem}.true_nlf.json"] = doc
        files[out / f"{stem}.true_nlf.png"] = sec.figures[0].png
        return ctx.emit(Output(doc, sec.table, files))


# --------------------------------------------------------------------------- demo
def run_demo(args: argparse.Namespace, ctx: Context) -> int:
    """Run ``camnoise demo``."""
    method = method_of(args)
    out = ctx.out_dir()
    # The demo's own files: rerunning it replaces them (no input can be among them).
    names = ("demo_clean.png", "demo_noisy.png", "demo.json", "demo_nlf.png",
             "demo_samples.png", "demo_report.html")
    ctx.plan([out / n for n in names])
    ctx.info("generating a test scene, simulating a camera of known noise, estimating its NLF"
             " ...")
    with ctx.steps(3, "demo") as step:
        res = demo.run_demo(functools.partial(run_estimator, method.name,
                                              options=method.options),
                            rng=args.seed, progress=step)
    cam = res.camera
    title = (f"demo: simulated camera {cam['crf_name']} (DoRF row {cam['crf_index']}), "
             f"σs={cam['sigma_s']:g}, σc={cam['sigma_c']:g}, RGGB demosaic, 8-bit")
    sec = report.result_section(res.estimate, title, name="estimate vs truth", truth=res.truth,
                                rows=args.rows)
    noisy = report.encode_png(res.noisy)
    files: dict[Path, Any] = {out / "demo_clean.png": report.encode_png(res.clean),
                              out / "demo_noisy.png": noisy}
    doc = report.make_document(
        "demo", res.estimate, inputs=[report.input_record(out / "demo_noisy.png", data=noisy)],
        command=ctx.argv, extra={"truth": res.truth, "errors": res.errors, "camera": cam,
                                 "timings_s": res.timings, "seed": args.seed})
    files[out / "demo.json"] = doc
    for kind, fig in zip(("nlf", "samples"), sec.figures, strict=False):
        files[out / f"demo_{kind}.png"] = fig.png
    errors = [f"{k}: RMS {v['rms']:.5f}, max {v['max']:.5f} over all bins; mean relative "
              f"error {100 * (v['rel_valid'] or 0):.1f}% over {v['valid_bins']} supported bins"
              for k, v in res.errors.items()]
    files[out / "demo_report.html"] = report.render_html(
        "camnoise demo: noise level function from one image", [
            report.Section("What this is", text=(
                "A procedurally generated piecewise-smooth scene was put through a simulated "
                "camera of known noise (CCD shot and read noise, a real camera response curve "
                "from the DoRF database, RGGB mosaic and bilinear demosaicing, 8-bit output). "
                "camnoise estimated the noise level function from the single noisy image "
                "(Liu et al., CVPR 2006) and compares it here with the exact one.")),
            report.Section("Estimate against truth", text="\n\n".join(errors), table=sec.table,
                           figures=(report.Figure(noisy, "the simulated camera's image"),
                                    *sec.figures))],
        meta={"seed": args.seed})
    return ctx.emit(Output(doc, sec.table, files))
