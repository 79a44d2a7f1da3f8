"""``camnoise stack`` and ``camnoise compare``: exposure stacks, and one image against one."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

from camnoise._argtypes import fraction as _fraction
from camnoise._argtypes import nonneg_float as _nonneg_float
from camnoise._argtypes import positive_int as _positive_int
from camnoise.cli._common import (
    _IMAGE_SUFFIXES,
    PROG,
    _about,
    _Ctx,
    _estimator,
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
                    run_stack, raw_cfa=True, check=_check_stack)
    s.add_argument("inputs", nargs="+", metavar="SESSION_DIR|FRAME",
                   help="one calibration-session directory (results go into its results/ "
                        "unless --out is given), a saved stack JSON, or frame files")
    s.add_argument("--dng", action="store_true",
                   help="also fit a DNG NoiseProfile (needs a linear raw stack)")
    s.add_argument("--darktable", action="store_true",
                   help="also write a darktable noiseprofiles.json (needs --maker/--model/--iso)")
    s.add_argument("--maker", help="camera maker for --darktable")
    s.add_argument("--model", help="camera model for --darktable")
    s.add_argument("--iso", type=_nonneg_float, help="ISO for --darktable")
    _add_stack_options(s)
    s.add_argument("--min-count", type=_positive_int, default=1000,
                   help="profile fits use bins with at least this many pixels (default 1000)")
    s.add_argument("--max-intensity", type=_fraction, default=0.9,
                   help="profile fits use bins below this intensity (default 0.9)")

    c = add_command(subparsers, "compare",
                    "compare a single-image estimate with a stack measurement",
                    run_compare, estimator=True, raw_cfa=True)
    c.add_argument("image", metavar="IMAGE")
    c.add_argument("session", metavar="SESSION_DIR|STACK_JSON")
    _add_stack_options(c)
    c.add_argument("--uncertainty", action="store_true", help="compare the posterior band too")
    c.add_argument("--channel-map", metavar="EST=REF,...", type=_channel_map, default=None,
                   help="pair channels explicitly, e.g. R=Y,G=Y,B=Y (estimate channel = "
                        "reference channel); default: by name, a one-channel side against "
                        "every channel of the other, CFA sites by colour letter")
    for p in (s, c):
        p.add_argument("--no-resume", action="store_true",
                       help="a session folder: ignore a checkpoint of an interrupted run and "
                            "start over")


def _channel_map(text: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for item in text.split(","):
        a, sep, b = item.partition("=")
        if not sep or not a.strip() or not b.strip():
            msg = f"expected EST=REF pairs separated by commas (e.g. R=Y,G=Y,B=Y), got {text!r}"
            raise argparse.ArgumentTypeError(msg)
        out.setdefault(a.strip(), []).append(b.strip())
    return out


def _add_stack_options(p: argparse.ArgumentParser) -> None:
    from camnoise.stacks.options import DRIFT_MODES, REGISTRATION_MODES

    p.add_argument("--registration", choices=REGISTRATION_MODES, default=None,
                   help="align frames to the first by phase correlation before measuring "
                        "(frame inputs; a session sets it in session.toml; default none)")
    p.add_argument("--drift", choices=DRIFT_MODES, default=None,
                   help="frame-to-frame brightness drift: correct it where significant "
                        "(default), only measure it, or ignore it (frame inputs)")


def _stack_options(args: argparse.Namespace) -> Any:
    """StackOptions from --registration/--drift (None: the defaults)."""
    from camnoise.stacks.options import StackOptions

    given: dict[str, Any] = {k: getattr(args, k) for k in ("registration", "drift")
                             if getattr(args, k, None) is not None}
    return StackOptions(**given) if given else None


def _check_stack(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    if args.darktable:
        missing = [f"--{k}" for k in ("maker", "model", "iso") if getattr(args, k) in (None, "")]
        if missing:
            parser.error(f"stack --darktable needs {', '.join(missing)}")


# --------------------------------------------------------------------------- stack
@dataclasses.dataclass
class _Source:
    """What a stack argument names, resolved before any work.

    ``kind`` is ``"result"`` (a saved JSON: a stack, or a known NLF used as
    truth), ``"session"`` (a calibration-session folder) or ``"frames"``.
    """

    kind: str
    name: str
    inputs: list[Path]
    frames: list[Path] = dataclasses.field(default_factory=list)
    session: Any = None
    result: Any = None


def _stack_source(args: argparse.Namespace, ctx: _Ctx, *, allow_nlf: bool = False) -> _Source:
    """Resolve the stack inputs (a saved JSON, a session folder or frame files); no work."""
    from camnoise.outputs import report

    inputs = [Path(p) for p in args.inputs]
    ctx.protect += inputs
    if len(inputs) == 1 and inputs[0].suffix.lower() == ".json" and inputs[0].is_file():
        with _about(inputs[0]):
            st = report.load_result(inputs[0])
        from camnoise.nlf import NLF, StackNLF

        ok = (StackNLF, NLF) if allow_nlf else (StackNLF,)
        if not isinstance(st, ok):
            what = "a stack measurement or a known NLF" if allow_nlf else "a stack measurement"
            msg = f"{inputs[0]} holds a {type(st).__name__}, not {what}"
            raise InvalidInputError(msg)
        return _Source("result", inputs[0].stem.removesuffix(".stack"), inputs, result=st)
    if len(inputs) == 1 and inputs[0].is_dir():
        d = inputs[0]
        from camnoise.stacks import session

        if (d / "session.toml").is_file():
            with _about(d):
                sess = session.load_session(d)
            ctx.protect += list(sess.frames)
            return _Source("session", sess.name, inputs, frames=list(sess.frames), session=sess)
        frames = sorted(p for p in d.iterdir() if p.suffix.lower() in _IMAGE_SUFFIXES)
        if len(frames) < 2:
            msg = f"{d}: found {len(frames)} image files; a stack needs at least 2 frames"
            raise ReadError(msg)
        ctx.protect += frames
        return _Source("frames", d.name, inputs, frames=frames)
    for p in inputs:
        if p.is_dir():
            msg = f"{p} is a directory; give one session directory or several frame files"
            raise InvalidInputError(msg)
    return _Source("frames", inputs[0].stem, inputs, frames=inputs)


def _resume_note(src: _Source, ctx: _Ctx) -> None:
    """Say where an interrupted session run resumes (read from its checkpoint, if any)."""
    ckpt = src.session.path / ".checkpoint.npz"
    if not ckpt.is_file():
        return
    n_total = len(src.frames)
    try:
        import numpy as np

        with np.load(ckpt, allow_pickle=False) as z:
            info = json.loads(bytes(z["info"]).decode("utf-8"))
        k = int(info["n_done"])
        second = int(info.get("pass_no", 1)) > 1
    except (OSError, ValueError, KeyError, TypeError):
        ctx.info(f"{src.name}: resuming from the checkpoint {ckpt.name} "
                 "(pass --no-resume to start over)")
        return
    ctx.info(f"{src.name}: resuming from frame {k} of {n_total}"
             + (" (second pass)" if second else "") + " (pass --no-resume to start over)")


def _measure(src: _Source, args: argparse.Namespace, ctx: _Ctx, *,
             write_session: bool) -> Any:
    """Measure the source's StackNLF (or return the saved one)."""
    if src.kind == "result":
        return src.result
    if src.kind == "session":
        from camnoise.stacks import session

        if _stack_options(args) is not None:
            msg = ("--registration and --drift apply to frame inputs; a session sets them "
                   "in its session.toml ([stack] registration = ..., drift = ...)")
            raise InvalidInputError(msg)

        resume = not getattr(args, "no_resume", False)
        if resume:
            _resume_note(src, ctx)
        with _about(src.inputs[0]):
            res = session.measure_session(src.inputs[0], progress=ctx.show_progress(),
                                          write=write_session, resume=resume)
        ctx.session = res
        for p in res.written:
            ctx.wrote(Path(p))
        return res.stack
    from camnoise.io.readers import read_stack
    from camnoise.stacks.stack import measure_stack_nlf

    paths = src.frames
    with _about(paths[0].parent if len(paths) > 1 else paths[0]):
        return measure_stack_nlf(read_stack(paths, bit_depth=args.bit_depth,
                                            raw_mode=args.raw_mode or "cfa"),
                                 _stack_options(args), progress=ctx.show_progress())


def _stack_out_dir(args: argparse.Namespace, ctx: _Ctx, src: _Source) -> Path | None:
    """Where a stack's outputs go: ``--out``; for a session, by default its ``results/``."""
    if args.no_write:
        return None
    if src.kind == "session" and not args.out:
        d = src.session.path / "results"
        if d.exists() and not d.is_dir():
            msg = f"{d} exists and is not a directory; remove it or pass --out"
            raise InvalidInputError(msg)
        return d
    return ctx.out_dir()


def run_stack(args: argparse.Namespace, ctx: _Ctx) -> int:
    """Run ``camnoise stack``."""
    from camnoise.outputs import report, tables

    src = _stack_source(args, ctx)
    name = src.name
    out = _stack_out_dir(args, ctx, src)
    if out is not None:
        planned = [out / f"{name}.stack.json", out / f"{name}.stack.png",
                   out / f"{name}.report.html", out / f"{name}.emva.png"]
        if args.dng:
            planned.append(out / f"{name}.dng_noiseprofile.json")
        if args.darktable:
            planned.append(out / "noiseprofiles.json")
        into_session = src.kind == "session" and not args.out
        if into_session:
            planned += [out / "nlf.json", out / "nlf.png"]
        ctx.plan(planned)
    st = _measure(src, args, ctx, write_session=out is not None and not args.out)
    if ctx.session is not None and ctx.session.written:  # the session's own figure
        sess = ctx.session
        report.plot_stack_vs_single(
            st, sess.truth, path=ctx.wrote(sess.session.path / "results" / "nlf.png"),
            title=f"{sess.session.name}: stack NLF"
            + (" (line: true NLF)" if sess.truth is not None else ""), protect=ctx.protect)
    inputs = src.inputs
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
        figures = [report.Figure(png, "σ per bin with confidence interval")]
        emva = ctx.session.emva if ctx.session is not None else None
        if emva is not None:
            figures.append(report.Figure(
                report.plot_emva(emva, path=ctx.wrote(out / f"{name}.emva.png"), title=name,
                                 protect=ctx.protect),
                "EMVA 1288: photon transfer and signal-to-noise ratio"))
        report.render_html(f"camnoise: stack measurement {name}", [
            report.Section(f"{name}: stack NLF", table="\n\n".join(texts),
                           figures=tuple(figures)),
        ], path=ctx.wrote(out / f"{name}.report.html"), protect=ctx.protect,
            meta={"frames": st.n_frames})
    ctx.finish(document, "\n\n".join(texts))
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
    from camnoise.nlf import NLF, PosteriorNLF
    from camnoise.outputs import report, tables
    from camnoise.outputs.compare import compare

    image_path = Path(args.image)
    ctx.protect.append(image_path)
    args.inputs = [args.session]
    src = _stack_source(args, ctx, allow_nlf=True)
    name = src.name
    stem = image_path.stem
    out = None if args.no_write else ctx.out_dir()
    if out is not None:
        ctx.plan([out / f"{stem}.compare.{k}" for k in ("json", "png", "html")])
    st = _measure(src, args, ctx, write_session=False)
    inputs = src.inputs
    image = _read(image_path, args)
    with _about(image_path):
        if args.uncertainty:
            single = _posterior(args)(image, rng=args.seed, progress=ctx.show_progress())
        else:
            single = _estimator(args)(image, rng=args.seed)
    with _about(image_path):
        cmp = compare(single, st, channel_map=args.channel_map)
    base = single.map if isinstance(single, PosteriorNLF) else single
    ref_kind = "known NLF" if isinstance(st, NLF) else "stack"
    table = tables.format_comparison(cmp, rows=args.rows,
                                     title=f"{image_path.name} vs {name} ({ref_kind})")
    if out is not None:
        doc = report.make_document("compare", cmp, inputs=[image_path, *inputs],
                                   command=ctx.args.argv, method=base.method,
                                   params=base.params, extra={"estimate": single, "stack": st})
        ctx.wrote(report.write_json(out / f"{stem}.compare.json", doc, protect=ctx.protect))
        truth = ctx.session.truth if ctx.session is not None else None
        png = report.plot_comparison(cmp, truth=truth,
                                     path=ctx.wrote(out / f"{stem}.compare.png"),
                                     title=f"{image_path.name} vs {name}", protect=ctx.protect)
        report.render_html(f"camnoise: {image_path.name} against {ref_kind} {name}", [
            report.Section(f"{image_path.name}: single image against {ref_kind} {name}",
                           table=table,
                           figures=(report.Figure(png, f"{ref_kind} σ (with its interval); "
                                                       "single-image NLF"),)),
        ], path=ctx.wrote(out / f"{stem}.compare.html"), protect=ctx.protect)
    document = report.make_document("compare", cmp, inputs=[image_path, *inputs],
                                    command=ctx.args.argv, method=base.method, params=base.params)
    ctx.finish(document, table)
    return 0
