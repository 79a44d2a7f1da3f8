"""``camnoise simulate`` and ``camnoise demo``: a simulated camera of known noise."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from camnoise._argtypes import nonneg_float as _nonneg_float
from camnoise._argtypes import positive_int as _positive_int
from camnoise.cli._common import DEFAULT_OUT, _about, _Ctx, _estimator, _read, add_command

__all__ = ['add_parser', 'run_demo', 'run_simulate']


def add_parser(subparsers: Any) -> None:
    """Add ``simulate`` and ``demo`` to the top-level parser's sub-commands."""
    si = add_command(subparsers, "simulate",
                     "add the noise of a simulated camera to a clean image (or a stack)",
                     run_simulate)
    si.add_argument("image", metavar="IMAGE")
    si.add_argument("--crf", required=True,
                    help="camera response: DoRF row 0..200, 'linear' or 'gamma<g>'")
    si.add_argument("--sigma-s", type=_nonneg_float, required=True,
                    help="shot-noise scale σs (irradiance units)")
    si.add_argument("--sigma-c", type=_nonneg_float, required=True,
                    help="independent noise σc (irradiance units)")
    si.add_argument("--frames", type=_positive_int, default=1,
                    help="number of noisy frames (a stack); default 1")
    si.add_argument("--no-demosaic", action="store_true",
                    help="white noise per pixel instead of RGGB mosaic + demosaic")
    si.add_argument("--bits", type=int, choices=(8, 16), default=8,
                    help="output bit depth (default 8)")

    d = add_command(subparsers, "demo",
                    "run the whole job on a generated example and write a report",
                    run_demo, out=False, estimator=True)
    d.add_argument("--out", metavar="DIR", help=f"output directory (default ./{DEFAULT_OUT})")


# --------------------------------------------------------------------------- simulate
def run_simulate(args: argparse.Namespace, ctx: _Ctx) -> int:
    """Run ``camnoise simulate``."""
    from camnoise._validate import as_rng
    from camnoise.model import crf as _crf
    from camnoise.model import simulate
    from camnoise.outputs import report

    path = Path(args.image)
    ctx.protect.append(path)
    out = ctx.out_dir()
    stem = path.stem
    names = ([f"{stem}.noisy.png"] if args.frames == 1 else
             [f"{stem}.noisy.{k:03d}.png" for k in range(args.frames)])
    planned = [out / n for n in names]
    planned += [out / f"{stem}.true_nlf.json", out / f"{stem}.true_nlf.png"]
    if args.frames > 1:
        planned.append(out / "session.toml")
    ctx.plan(planned)
    image = _read(path, args)
    demosaic = not args.no_demosaic
    with _about(path):
        curve = _crf.get_crf(_crf_arg(args.crf))
        gen = as_rng(args.seed)
        grey = image.ndim == 2 or image.shape[2] == 1
        if grey and image.ndim == 3:
            image = image[..., 0]
        if grey and demosaic:
            ctx.info(f"{path.name} is greyscale: simulating a monochrome sensor (no colour "
                     "mosaic; pass --no-demosaic to say so)")
            demosaic = False
        truth = simulate.true_nlf(curve, args.sigma_s, args.sigma_c, demosaic=demosaic,
                                  n_channels=1 if grey else 3)
        frames = []
        for k in ctx.bar(range(args.frames), total=args.frames, desc="simulate"):
            noisy = simulate.simulate_noise(image, crf=curve, sigma_s=args.sigma_s,
                                            sigma_c=args.sigma_c, demosaic=demosaic,
                                            quantize=args.bits, rng=gen)
            name = f"{stem}.noisy.png" if args.frames == 1 else f"{stem}.noisy.{k:03d}.png"
            report.write_png(out / name, report.encode_png(noisy, bits=args.bits),
                             protect=ctx.protect)
            ctx.wrote(out / name)
            frames.append(name)
    params = {"crf": curve.name, "crf_index": curve.index, "sigma_s": args.sigma_s,
              "sigma_c": args.sigma_c, "demosaic": demosaic, "bits": args.bits,
              "frames": args.frames, "seed": args.seed}
    if args.frames > 1:
        # The frames form a calibration session with a known truth: `camnoise stack OUT`.
        crf_value = curve.index if curve.index >= 0 else json.dumps(str(args.crf))
        toml = (
            "# Written by camnoise simulate: a simulated stack of known NLF.\n"
            f"[session]\nname = {json.dumps(stem + '-simulated')}\n"
            f"camera = {json.dumps(f'simulated ({curve.name})')}\nkind = \"processed\"\n"
            f"frames = [{json.dumps(f'{stem}.noisy.*.png')}]\n\n"
            f"[truth]\ncrf = {crf_value}\nsigma_s = {args.sigma_s!r}\n"
            f"sigma_c = {args.sigma_c!r}\ndemosaic = {str(demosaic).lower()}\n"
        )
        from camnoise._atomic import atomic_write_text

        ctx.wrote(atomic_write_text(out / "session.toml", toml, protect=tuple(ctx.protect)))
    doc = report.make_document("simulate", truth, inputs=[path], command=ctx.args.argv,
                               method="true", params=params, extra={"outputs": frames})
    ctx.wrote(report.write_json(out / f"{stem}.true_nlf.json", doc, protect=ctx.protect))
    report.plot_nlf(truth, path=ctx.wrote(out / f"{stem}.true_nlf.png"),
                    title=f"true NLF: {curve.name}", protect=ctx.protect, is_truth=True)
    text = report.format_nlf_table(truth, rows=args.rows,
                                   title=f"true NLF of the simulated camera ({curve.name}, "
                                         f"σs={args.sigma_s:g}, σc={args.sigma_c:g})")
    ctx.finish(doc, text)
    return 0


def _crf_arg(value: str) -> int | str:
    return int(value) if value.strip().isdigit() else value


# --------------------------------------------------------------------------- demo
def run_demo(args: argparse.Namespace, ctx: _Ctx) -> int:
    """Run ``camnoise demo``."""
    from camnoise.outputs import demo as _demo
    from camnoise.outputs import report

    out = ctx.out_dir()
    # The demo's own files: rerunning it replaces them (no input can be among them).
    ctx.plan([out / n for n in ("demo_clean.png", "demo_noisy.png", "demo.json",
                                "demo_nlf.png", "demo_samples.png", "demo_report.html")])
    estimate = _estimator(args)
    ctx.info("generating a test scene, simulating a camera of known noise, estimating its NLF"
             " ...")
    steps = iter(ctx.bar(range(3), total=3, desc="demo"))
    next(steps, None)
    res = _demo.run_demo(rng=args.seed,
                         estimate=estimate,
                         progress=lambda _msg: next(steps, None))
    for _ in steps:  # close the bar
        pass
    cam = res.camera
    title = (f"demo: simulated camera {cam['crf_name']} (DoRF row {cam['crf_index']}), "
             f"σs={cam['sigma_s']:g}, σc={cam['sigma_c']:g}, RGGB demosaic, 8-bit")
    table = report.format_nlf_table(res.estimate, rows=args.rows, title=title, truth=res.truth)
    wrote = ctx.wrote
    report.write_png(wrote(out / "demo_clean.png"), report.encode_png(res.clean))
    report.write_png(wrote(out / "demo_noisy.png"), report.encode_png(res.noisy))
    doc = report.make_document(
        "demo", res.estimate, inputs=[report.input_record(out / "demo_noisy.png")],
        command=ctx.args.argv, extra={"truth": res.truth, "errors": res.errors, "camera": cam,
                                      "timings_s": res.timings, "seed": args.seed},
    )
    wrote(report.write_json(out / "demo.json", doc))
    nlf_png = report.plot_nlf(res.estimate, truth=res.truth, path=wrote(out / "demo_nlf.png"),
                              title="estimate vs truth")
    figs = [report.Figure(report.encode_png(res.noisy), "the simulated camera's image"),
            report.Figure(nlf_png, "estimated NLF (solid where supported by data) vs truth "
                                   "(dotted)")]
    if res.estimate.samples is not None:
        figs.append(report.Figure(report.plot_samples(res.estimate,
                                                      path=wrote(out / "demo_samples.png")),
                                  "noise samples and their lower envelope"))
    err_lines = [f"{k}: RMS {v['rms']:.5f}, max {v['max']:.5f} over all bins; mean relative "
                 f"error {100 * (v['rel_valid'] or 0):.1f}% over {v['valid_bins']} supported "
                 "bins" for k, v in res.errors.items()]
    report.render_html("camnoise demo: noise level function from one image", [
        report.Section("What this is", text=(
            "A procedurally generated piecewise-smooth scene was put through a simulated "
            "camera of known noise (CCD shot and read noise, a real camera response curve "
            "from the DoRF database, RGGB mosaic and bilinear demosaicing, 8-bit output). "
            "camnoise estimated the noise level function from the single noisy image "
            "(Liu et al., CVPR 2006) and compares it here with the exact one.")),
        report.Section("Estimate against truth", text="\n\n".join(err_lines), table=table,
                       figures=tuple(figs)),
    ], path=wrote(out / "demo_report.html"), meta={"seed": args.seed})
    ctx.finish(doc, table)
    return 0
