"""``camnoise stack`` and ``camnoise compare``: exposure stacks, and one image against one."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from camnoise.cli._common import (
    _IMAGE_SUFFIXES,
    PROG,
    _about,
    _Ctx,
    _estimate_kwargs,
    _estimator,
    _finish,
    _fraction,
    _nonneg_float,
    _positive_int,
    _posterior,
    _raw_suffixes,
    _read,
    add_command,
)
from camnoise.errors import InvalidInputError, ReadError

__all__ = ['add_parser', 'run_compare', 'run_stack']


def add_parser(subparsers: Any) -> None:
    """Add ``stack`` and ``compare`` to the top-level parser's sub-commands."""
    s = add_command(subparsers, "stack",
                    "ground-truth NLF from an exposure stack (session directory or frames)",
                    run_stack, check=_check_stack)
    s.add_argument("inputs", nargs="+", metavar="SESSION_DIR|FRAME",
                   help="one calibration-session directory, a saved stack JSON, or frame files")
    s.add_argument("--dng", action="store_true",
                   help="also fit a DNG NoiseProfile (needs a linear raw stack)")
    s.add_argument("--darktable", action="store_true",
                   help="also write a darktable noiseprofiles.json (needs --maker/--model/--iso)")
    s.add_argument("--maker", help="camera maker for --darktable")
    s.add_argument("--model", help="camera model for --darktable")
    s.add_argument("--iso", type=_nonneg_float, help="ISO for --darktable")
    s.add_argument("--min-count", type=_positive_int, default=1000,
                   help="profile fits use bins with at least this many pixels (default 1000)")
    s.add_argument("--max-intensity", type=_fraction, default=0.9,
                   help="profile fits use bins below this intensity (default 0.9)")

    c = add_command(subparsers, "compare",
                    "compare a single-image estimate with a stack measurement",
                    run_compare, estimator=True)
    c.add_argument("image", metavar="IMAGE")
    c.add_argument("session", metavar="SESSION_DIR|STACK_JSON")
    c.add_argument("--uncertainty", action="store_true", help="compare the posterior band too")


def _check_stack(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    if args.darktable:
        missing = [f"--{k}" for k in ("maker", "model", "iso") if getattr(args, k) in (None, "")]
        if missing:
            parser.error(f"stack --darktable needs {', '.join(missing)}")


# --------------------------------------------------------------------------- stack
def _measure_stack(args: argparse.Namespace, ctx: _Ctx) -> tuple[Any, list[Path], str]:
    """Measure a StackNLF from a session directory, a saved JSON, or frame files."""
    from camnoise.outputs import report

    inputs = [Path(p) for p in args.inputs]
    ctx.protect += inputs
    if len(inputs) == 1 and inputs[0].suffix.lower() == ".json" and inputs[0].is_file():
        with _about(inputs[0]):
            st = report.load_result(inputs[0])
        from camnoise.nlf import StackNLF

        if not isinstance(st, StackNLF):
            msg = f"{inputs[0]} holds a {type(st).__name__}, not a stack measurement"
            raise InvalidInputError(msg)
        return st, inputs, inputs[0].stem
    if len(inputs) == 1 and inputs[0].is_dir():
        d = inputs[0]
        from camnoise.stacks import session

        if (d / "session.toml").is_file():
            with _about(d):
                res = session.measure_session(d, progress=ctx.show_progress(), write=False)
            ctx.session = res
            return res.stack, inputs, res.session.name
        frames = sorted(p for p in d.iterdir() if p.suffix.lower() in _IMAGE_SUFFIXES)
        if len(frames) < 2:
            msg = f"{d}: found {len(frames)} image files; a stack needs at least 2 frames"
            raise ReadError(msg)
        ctx.protect += frames
        paths = frames
        name = d.name
    else:
        for p in inputs:
            if p.is_dir():
                msg = f"{p} is a directory; give one session directory or several frame files"
                raise InvalidInputError(msg)
        paths = inputs
        name = inputs[0].stem
    from camnoise.io.readers import read_stack
    from camnoise.stacks.stack import measure_stack_nlf

    with _about(paths[0].parent if len(paths) > 1 else paths[0]):
        st = measure_stack_nlf(read_stack(paths, bit_depth=args.bit_depth,
                                          raw_mode=args.raw_mode or "cfa"),
                               progress=ctx.show_progress())
    return st, inputs, name


def run_stack(args: argparse.Namespace, ctx: _Ctx) -> int:
    """Run ``camnoise stack``."""
    from camnoise.outputs import report, tables

    st, inputs, name = _measure_stack(args, ctx)
    out = None if args.no_write else ctx.out_dir()
    table = report.format_stack_table(st, rows=args.rows, title=f"{name}: stack NLF")
    extra: dict[str, Any] = {}
    texts = [table]
    truth = None
    if ctx.session is not None:
        truth = ctx.session.truth
        extra["session"] = ctx.session.session.describe()
        extra["summary"] = ctx.session.summary
        if truth is not None:
            extra["truth"] = truth
        texts.append("session summary:\n" + "\n".join(
            tables.summary_lines(ctx.session.summary, indent="  ")))
        emva = ctx.session.emva
        if emva is not None:
            extra["emva"] = emva.to_dict()
            texts.append(
                "EMVA 1288 photon transfer:\n"
                f"  K = {emva.K:.4g} ± {emva.K_stderr:.2g} DN/e-, dark noise σ_y = "
                f"{emva.sigma_y_dark:.4g} DN, σ_d = {emva.sigma_d:.4g} e-, saturation at "
                f"{emva.u_y_sat:.5g} DN")
    if args.dng or args.darktable:
        from camnoise.outputs import export

        raw = (ctx.session is not None and ctx.session.session.kind == "raw") or (
            ctx.session is None and all(p.suffix.lower() in _raw_suffixes() for p in inputs))
        if not raw:
            ctx.stderr.write(f"{PROG}: warning: {name}: the profile model is linear in *raw* "
                             "signal; these frames are not declared raw (session kind 'raw' or "
                             "camera raw files), so the fit describes processed data\n")

        fit_opts = {"min_count": args.min_count, "max_intensity": args.max_intensity}
        with _about(name):
            if args.dng:
                prof = export.dng_noise_profile(st, **fit_opts)
                extra["dng_noise_profile"] = prof.to_dict()
                texts.append(_dng_text(prof))
            if args.darktable:
                dt = export.darktable_profile(st, maker=args.maker, model=args.model,
                                              iso=args.iso, **fit_opts)
                extra["darktable"] = dt.to_dict()
                texts.append(_darktable_text(dt))
        if out is not None and args.dng:
            ctx.wrote(report.write_json(out / f"{name}.dng_noiseprofile.json", prof.to_dict(),
                                        protect=ctx.protect))
        if out is not None and args.darktable:
            ctx.wrote(export.write_darktable(out / "noiseprofiles.json", [dt],
                                             protect=ctx.protect))
    document = report.make_document("stack", st, inputs=inputs, command=ctx.args.argv,
                                    method="stack", params={"n_frames": st.n_frames},
                                    extra=extra)
    if out is not None:
        ctx.wrote(report.write_json(out / f"{name}.stack.json", document, protect=ctx.protect))
        png = report.plot_stack_vs_single(st, truth=truth,
                                          path=ctx.wrote(out / f"{name}.stack.png"),
                                          title=name, protect=ctx.protect)
        report.render_html(f"camnoise: stack measurement {name}", [
            report.Section("Stack NLF", table="\n\n".join(texts),
                           figures=(report.Figure(png, "σ per bin with confidence interval"),)),
        ], path=ctx.wrote(out / f"{name}.report.html"), protect=ctx.protect,
            meta={"frames": st.n_frames})
    _finish(ctx, document, "\n\n".join(texts))
    return 0


def _dng_text(prof: Any) -> str:
    lines = ["DNG NoiseProfile (N(x)² = S·x + O, x linear raw in [0, 1]):"]
    for p in prof.planes:
        lines.append(f"  {p.plane}: S = {p.slope:.6g} ± {p.slope_se:.2g}, "
                     f"O = {p.offset:.6g} ± {p.offset_se:.2g}  ({p.n_bins} bins, "
                     f"residual {100 * p.rel_residual_rms:.2f}% RMS"
                     + (", O clamped to 0" if p.offset_clamped else "") + ")")
    lines.append(f"  exiftool -NoiseProfile=\"{prof.exiftool_argument()}\"")
    return "\n".join(lines)


def _darktable_text(dt: Any) -> str:
    e = dt.entry()
    lines = [f"darktable noise profile {dt.maker} / {dt.model} (σ² = a·x + b):",
             "  " + json.dumps(e)]
    for f in dt.fits:
        lines.append(f"  {f.plane}: {f.n_bins} bins, residual {100 * f.rel_residual_rms:.2f}% RMS")
    lines += [f"  note: {n}" for n in dt.notes]
    return "\n".join(lines)


# --------------------------------------------------------------------------- compare
def run_compare(args: argparse.Namespace, ctx: _Ctx) -> int:
    """Run ``camnoise compare``."""
    from camnoise.outputs import report
    from camnoise.outputs.compare import compare

    image_path = Path(args.image)
    ctx.protect.append(image_path)
    args.inputs = [args.session]
    st, inputs, name = _measure_stack(args, ctx)
    image = _read(image_path, args)
    with _about(image_path):
        if args.uncertainty:
            single = _posterior()(image, rng=args.seed, progress=ctx.show_progress(),
                                      **_estimate_kwargs(args))
        else:
            single = _estimator()(image, rng=args.seed, **_estimate_kwargs(args))
    with _about(image_path):
        cmp = compare(single, st)
    from camnoise.nlf import PosteriorNLF

    base = single.map if isinstance(single, PosteriorNLF) else single
    summary = _comparison_summary(cmp)
    table = report.format_comparison_table(base, st, summary, rows=args.rows,
                                           title=f"{image_path.name} vs {name}")
    out = None if args.no_write else ctx.out_dir()
    stem = image_path.stem
    if out is not None:
        doc = report.make_document("compare", cmp, inputs=[image_path, *inputs],
                                   command=ctx.args.argv, method=base.method,
                                   params=base.params, extra={"estimate": single, "stack": st})
        ctx.wrote(report.write_json(out / f"{stem}.compare.json", doc, protect=ctx.protect))
        truth = ctx.session.truth if ctx.session is not None else None
        png = report.plot_stack_vs_single(st, single, truth=truth,
                                          path=ctx.wrote(out / f"{stem}.compare.png"),
                                          title=f"{image_path.name} vs {name}",
                                          protect=ctx.protect)
        report.render_html(f"camnoise: {image_path.name} against stack {name}", [
            report.Section("Single image against stack", table=table,
                           figures=(report.Figure(png, "stack σ with CI; single-image NLF"),)),
        ], path=ctx.wrote(out / f"{stem}.compare.html"), protect=ctx.protect)
    document = report.make_document("compare", cmp, inputs=[image_path, *inputs],
                                    command=ctx.args.argv, method=base.method, params=base.params)
    _finish(ctx, document, table)
    return 0


def _comparison_summary(cmp: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    per = cmp.per_channel() if hasattr(cmp, "per_channel") else {}
    for k, v in per.items():
        if isinstance(v, dict):
            out[str(k)] = {a: b for a, b in v.items()
                           if isinstance(b, int | float) and not isinstance(b, bool)}
        else:
            out[str(k)] = v
    verdict = getattr(cmp, "verdict", None)
    if verdict is not None:
        out["verdict"] = verdict
    return out
