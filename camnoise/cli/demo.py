"""``camnoise demo``: the whole job on a generated scene through a simulated camera."""

from __future__ import annotations

import argparse
import dataclasses
import functools
from pathlib import Path
from typing import Any

from camnoise.cli._common import add_command
from camnoise.cli._context import DEFAULT_OUT, Context, Output
from camnoise.cli.estimate import method_of
from camnoise.outputs import demo, report
from camnoise.plugins import run_estimator

__all__ = ["add_parser", "run_demo"]


def add_parser(subparsers: Any, name: str, help_: str) -> None:
    """Add ``demo`` to the top-level parser's sub-commands."""
    d = add_command(subparsers, name, help_, run_demo, out=False, estimator=True)
    d.add_argument("--out", metavar="DIR", help=f"output directory (default ./{DEFAULT_OUT})")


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
    samples = res.estimate.samples
    blocks = None if samples is None else report.envelope_blocks(samples)
    sec = report.result_section(res.estimate, title, name="Estimate against truth",
                                truth=res.truth, rows=args.rows, full_scale=255,
                                thumb=report.thumbnail(res.noisy, blocks),
                                outlined=0 if blocks is None else len(blocks))
    noisy = report.encode_png(res.noisy)
    files: dict[Path, Any] = {out / "demo_clean.png": report.encode_png(res.clean),
                              out / "demo_noisy.png": noisy}
    doc = report.make_document(
        "demo", res.estimate, inputs=[report.input_record(out / "demo_noisy.png", data=noisy)],
        command=ctx.argv, extra={"truth": res.truth, "errors": res.errors, "camera": cam,
                                 "timings_s": res.timings, "seed": args.seed})
    files[out / "demo.json"] = doc
    for kind, png in report.figures_of(sec).items():
        if kind in ("nlf", "samples"):
            files[out / f"demo_{kind}.png"] = png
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
            dataclasses.replace(sec, text="\n\n".join([*errors, sec.text]))],
        meta={"seed": args.seed})
    return ctx.emit(Output(doc, "\n".join([sec.table, *errors]), files))
