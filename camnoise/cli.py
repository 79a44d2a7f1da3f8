"""Command-line interface: ``camnoise <command> ...``.

Each subcommand parses its arguments, calls the library and renders the
result with :mod:`camnoise.report`; there are no numerics here.

Conventions: results (text tables, or ``--json``) go to stdout; progress
bars, warnings and errors go to stderr.  Exit status 0 on success, 1 on a
data or estimation failure (one ``camnoise: error: ...`` line naming the file
and the problem; ``--debug`` shows the traceback), 2 on a usage error.
Outputs are written atomically and never onto an input.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import traceback
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any, TextIO

from camnoise._atomic import check_output_path
from camnoise._version import __version__
from camnoise.batch import cli as batch_cli
from camnoise.errors import CamnoiseError, CamnoiseWarning, InvalidInputError, ReadError

__all__ = ["main"]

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
        try:
            from tqdm.auto import tqdm
        except ImportError:  # pragma: no cover - tqdm is a dependency
            yield from iterable
            return
        with tqdm(iterable, total=total, desc=desc, file=self.stderr, leave=False) as bar:
            yield from bar

    def out_dir(self) -> Path:
        d = Path(getattr(self.args, "out", None) or DEFAULT_OUT)
        if d.exists() and not d.is_dir():
            msg = f"--out {d} exists and is not a directory"
            raise InvalidInputError(msg)
        return d

    def wrote(self, path: Path) -> Path:
        self.written.append(path)
        return path


def _isatty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def _json_out(ctx: _Ctx, document: Any) -> None:
    from camnoise.nlf import _jsonable

    ctx.out(json.dumps(_jsonable(document), indent=2, allow_nan=False))


def _finish(ctx: _Ctx, document: dict[str, Any], text: str) -> None:
    """Print the result (table or JSON) and list written files on stderr."""
    if ctx.args.json:
        _json_out(ctx, document)
    else:
        ctx.out(text)
    for p in ctx.written:
        ctx.info(f"wrote {p}")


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
    from camnoise.io import RAW_SUFFIXES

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
    from camnoise.io import read_image

    raw_mode = getattr(args, "raw_mode", None) or "rgb"
    with _about(path):
        frame = read_image(path, bit_depth=getattr(args, "bit_depth", None), raw_mode=raw_mode)
        return frame.array


def _estimator() -> Callable[..., Any]:
    try:
        from camnoise.estimate import estimate_nlf
    except ImportError as exc:
        msg = (
            "the single-image estimator (camnoise.estimate) is not available in this "
            f"installation ({exc}); reinstall camnoise"
        )
        raise CamnoiseError(msg) from None
    return estimate_nlf


def _estimate_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    kw: dict[str, Any] = {}
    if getattr(args, "components", None) is not None:
        kw["m"] = args.components
    return kw


# --------------------------------------------------------------------------- estimate
def _cmd_estimate(args: argparse.Namespace, ctx: _Ctx) -> int:
    from camnoise import report

    paths = _expand_images(args.images)
    ctx.protect += paths
    estimate = _estimator()
    uncertainty = bool(args.uncertainty)
    if uncertainty:
        from camnoise.posterior import sample_posterior
    out = None if args.no_write else ctx.out_dir()
    results: list[dict[str, Any]] = []
    texts: list[str] = []
    sections: list[Any] = []
    methods: list[str] = []
    stems = _unique_stems(paths)
    failed = 0
    for path, stem in ctx.bar(list(zip(paths, stems, strict=True)), total=len(paths),
                              desc="estimate"):
        try:
            image = _read(path, args)
            with _about(path):
                if uncertainty:
                    res = sample_posterior(image, credibility=args.credibility, rng=args.seed,
                                           progress=ctx.show_progress(),
                                           **_estimate_kwargs(args))
                    nlf = res.map
                else:
                    res = estimate(image, rng=args.seed, **_estimate_kwargs(args))
                    nlf = res
        except CamnoiseError as exc:
            if len(paths) == 1:
                raise
            # In a batch, report the image and go on with the others (exit status 1).
            failed += 1
            if args.debug:
                traceback.print_exc(file=ctx.stderr)
            ctx.stderr.write(f"{PROG}: error: {_one_line(exc)}\n")
            continue
        methods.append(nlf.method)
        title = f"{path.name}: noise level function ({nlf.method})"
        table = report.format_nlf_table(res, rows=args.rows, title=title)
        texts.append(table)
        entry = {"input": str(path), "result": res}
        results.append(entry)
        if out is not None:
            doc = report.make_document("estimate", res, inputs=[path], command=ctx.args.argv,
                                       method=nlf.method, params=nlf.params)
            ctx.wrote(report.write_json(out / f"{stem}.nlf.json", doc, protect=ctx.protect))
            figs = [report.Figure(report.plot_nlf(res, path=ctx.wrote(out / f"{stem}.nlf.png"),
                                                  title=path.name, protect=ctx.protect),
                                  "σ per channel; shaded: range supported by data")]
            if nlf.samples is not None:
                figs.append(report.Figure(
                    report.plot_samples(nlf, path=ctx.wrote(out / f"{stem}.samples.png"),
                                        title=path.name, protect=ctx.protect),
                    "noise samples, their lower envelope and the NLF"))
            sections.append(report.Section(path.name, table=table, figures=tuple(figs)))
    if not results:
        msg = f"no image could be estimated ({failed} failed)"
        raise CamnoiseError(msg)
    if out is not None:
        report.render_html("camnoise: single-image noise estimates", sections,
                           path=ctx.wrote(out / "report.html"), protect=ctx.protect,
                           meta={"images": len(paths)})
    document = report.make_document(
        "estimate", results if len(results) > 1 else results[0]["result"], inputs=paths,
        command=ctx.args.argv, method=methods[0],
        params={"seed": args.seed, "uncertainty": uncertainty, **_estimate_kwargs(args)},
    )
    _finish(ctx, document, "\n\n".join(texts))
    return 1 if failed else 0


# --------------------------------------------------------------------------- stack
def _session_module() -> Any:
    try:
        from camnoise import session
    except ImportError:
        return None
    return session


def _measure_stack(args: argparse.Namespace, ctx: _Ctx) -> tuple[Any, list[Path], str]:
    """Measure a StackNLF from a session directory, a saved JSON, or frame files."""
    from camnoise import report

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
        session = _session_module()
        if session is not None and (d / "session.toml").is_file():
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
    from camnoise.io import read_stack
    from camnoise.stack import measure_stack_nlf

    with _about(paths[0].parent if len(paths) > 1 else paths[0]):
        st = measure_stack_nlf(read_stack(paths, bit_depth=args.bit_depth,
                                          raw_mode=args.raw_mode or "cfa"),
                               progress=ctx.show_progress())
    return st, inputs, name


def _cmd_stack(args: argparse.Namespace, ctx: _Ctx) -> int:
    from camnoise import report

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
            report._summary_lines(ctx.session.summary, indent="  ")))
        emva = ctx.session.emva
        if emva is not None:
            extra["emva"] = emva.to_dict()
            texts.append(
                "EMVA 1288 photon transfer:\n"
                f"  K = {emva.K:.4g} ± {emva.K_stderr:.2g} DN/e-, dark noise σ_y = "
                f"{emva.sigma_y_dark:.4g} DN, σ_d = {emva.sigma_d:.4g} e-, saturation at "
                f"{emva.u_y_sat:.5g} DN")
    if args.dng or args.darktable:
        from camnoise import export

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
def _cmd_compare(args: argparse.Namespace, ctx: _Ctx) -> int:
    from camnoise import report
    from camnoise.compare import compare

    image_path = Path(args.image)
    ctx.protect.append(image_path)
    args.inputs = [args.session]
    st, inputs, name = _measure_stack(args, ctx)
    image = _read(image_path, args)
    with _about(image_path):
        if args.uncertainty:
            from camnoise.posterior import sample_posterior

            single = sample_posterior(image, rng=args.seed, progress=ctx.show_progress(),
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


# --------------------------------------------------------------------------- repeatability
def _cmd_repeatability(args: argparse.Namespace, ctx: _Ctx) -> int:
    if args.from_results:
        return batch_cli.cmd_repeatability(args, ctx)
    from camnoise import repeat, report

    paths = _expand_images(args.images)
    if len(paths) < 2:
        msg = f"repeatability needs at least two images, got {len(paths)}"
        raise InvalidInputError(msg)
    ctx.protect += paths
    estimate = _estimator()
    images = [_read(p, args) for p in paths]
    labels = [p.name for p in paths]
    split = args.threshold is None and repeat.split_needed(len(paths))
    steps = 5 * len(paths) if split else len(paths)
    bar = iter(ctx.bar(range(steps), total=steps, desc="repeatability"))

    est_kw = _estimate_kwargs(args)

    def est(image: Any, **kw: Any) -> Any:
        next(bar, None)
        return estimate(image, **kw, **est_kw)

    with _about(", ".join(labels)):
        if args.threshold is not None:
            nlfs = [est(im, rng=args.seed) for im in images]
            rep = repeat.repeatability(nlfs, labels=labels, threshold=args.threshold)
        else:
            rep = repeat.repeatability_from_images(images, labels=labels, estimate=est,
                                                   rng=args.seed, quantile=args.quantile)
    text = report.format_repeatability(rep, title="repeatability of the NLF across shots")
    out = None if args.no_write else ctx.out_dir()
    if out is not None:
        doc = report.make_document("repeatability", rep, inputs=paths, command=ctx.args.argv,
                                   method="split-half", params={"seed": args.seed,
                                                                "quantile": args.quantile})
        ctx.wrote(report.write_json(out / "repeatability.json", doc, protect=ctx.protect))
        png = report.plot_repeatability(list(rep.nlfs), labels, outliers=rep.outliers,
                                        path=ctx.wrote(out / "repeatability.png"),
                                        protect=ctx.protect)
        report.render_html("camnoise: repeatability", [
            report.Section("Pairwise NLF distances", table=text,
                           figures=(report.Figure(png, "NLF of each shot"),)),
        ], path=ctx.wrote(out / "repeatability.html"), protect=ctx.protect)
    document = report.make_document("repeatability", rep, inputs=paths, command=ctx.args.argv,
                                    method="split-half", params={"seed": args.seed,
                                                                 "quantile": args.quantile})
    _finish(ctx, document, text)
    if rep.verdict == "insufficient":
        ctx.stderr.write(f"{PROG}: error: the shots share too few supported bins to be compared "
                         "(need at least 8 common intensity bins)\n")
        return 1
    return 0


# --------------------------------------------------------------------------- simulate
def _cmd_simulate(args: argparse.Namespace, ctx: _Ctx) -> int:
    from camnoise import crf as _crf
    from camnoise import report, simulate
    from camnoise._validate import as_rng

    path = Path(args.image)
    ctx.protect.append(path)
    image = _read(path, args)
    demosaic = not args.no_demosaic
    with _about(path):
        curve = _crf.get_crf(_crf_arg(args.crf))
        gen = as_rng(args.seed)
        truth = simulate.true_nlf(curve, args.sigma_s, args.sigma_c, demosaic=demosaic,
                                  n_channels=3 if image.shape[2] == 3 else 1)
        out = ctx.out_dir()
        stem = path.stem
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
                    title=f"true NLF: {curve.name}", protect=ctx.protect)
    text = report.format_nlf_table(truth, rows=args.rows,
                                   title=f"true NLF of the simulated camera ({curve.name}, "
                                         f"σs={args.sigma_s:g}, σc={args.sigma_c:g})")
    _finish(ctx, doc, text)
    return 0


def _crf_arg(value: str) -> int | str:
    return int(value) if value.strip().isdigit() else value


# --------------------------------------------------------------------------- demo
def _cmd_demo(args: argparse.Namespace, ctx: _Ctx) -> int:
    from camnoise import _demo, report

    estimate = _estimator()
    ctx.info("generating a test scene, simulating a camera of known noise, estimating its NLF"
             " ...")
    est_kw = _estimate_kwargs(args)
    steps = iter(ctx.bar(range(3), total=3, desc="demo"))
    next(steps, None)
    res = _demo.run_demo(rng=args.seed,
                         estimate=lambda image, **kw: estimate(image, **kw, **est_kw),
                         progress=lambda _msg: next(steps, None))
    for _ in steps:  # close the bar
        pass
    out = ctx.out_dir()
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
    _finish(ctx, doc, table)
    return 0


# --------------------------------------------------------------------------- apply
def _load_nlf_arg(args: argparse.Namespace) -> Any:
    if not args.nlf:
        return None
    from camnoise import report

    p = Path(args.nlf)
    with _about(p):
        return report.load_result(p)


def _cmd_apply(args: argparse.Namespace, ctx: _Ctx, which: str) -> int:
    from camnoise import apply, report

    path = Path(args.image)
    ctx.protect.append(path)
    if args.nlf:
        ctx.protect.append(Path(args.nlf))
    out = Path(args.output) if args.output else ctx.out_dir() / f"{path.stem}.{which}.png"
    check_output_path(out, ctx.protect)  # before any work: never onto an input
    image = _read(path, args)
    nlf = _load_nlf_arg(args)
    with _about(path):
        if which == "denoised":
            res: Any = apply.denoise_bilateral(
                image, nlf, range_noise=args.range_noise, rng=args.seed
            )
            png = report.encode_png(res, bits=16 if args.bits == 16 else 8)
        else:
            res = apply.detect_edges(image, nlf, rng=args.seed)
            png = report.encode_png(res.astype(float), bits=8)
    ctx.wrote(report.write_png(out, png, protect=ctx.protect))
    summary: dict[str, Any] = {"input": str(path), "output": str(out),
                               "nlf": str(args.nlf) if args.nlf else "estimated from the image"}
    if which == "edges":
        summary["edge_pixels"] = int(res.sum())
        summary["edge_fraction"] = float(res.mean())
    else:
        summary["range_noise"] = args.range_noise
    doc = report.make_document(which, summary, inputs=[path], command=ctx.args.argv,
                               method=f"liu2006-{which}", params={"seed": args.seed})
    _finish(ctx, doc, "\n".join(f"{k}: {v}" for k, v in summary.items()))
    return 0


# --------------------------------------------------------------------------- report
def _cmd_report(args: argparse.Namespace, ctx: _Ctx) -> int:
    if batch_cli.is_results(args.documents):
        return batch_cli.cmd_report(args, ctx)
    from camnoise import report
    from camnoise.nlf import NLF, PosteriorNLF, StackNLF

    paths = [Path(p) for p in args.documents]
    ctx.protect += paths
    sections = []
    texts = []
    for p in paths:
        with _about(p):
            res = report.load_result(p)
        figs: tuple[Any, ...]
        if isinstance(res, StackNLF):
            table = report.format_stack_table(res, title=p.name)
            figs = (report.Figure(report.plot_stack_vs_single(res, title=p.name), p.name),)
        elif isinstance(res, NLF | PosteriorNLF):
            table = report.format_nlf_table(res, title=p.name)
            figs = (report.Figure(report.plot_nlf(res, title=p.name), p.name),)
            base = res.map if isinstance(res, PosteriorNLF) else res
            if base.samples is not None:
                figs += (report.Figure(report.plot_samples(base, title=p.name), "samples"),)
        else:
            msg = f"{p}: cannot report a {type(res).__name__}"
            raise InvalidInputError(msg)
        texts.append(table)
        sections.append(report.Section(p.name, table=table, figures=figs))
    out = Path(args.output) if args.output else ctx.out_dir() / "report.html"
    report.render_html(args.title, sections, path=ctx.wrote(out), protect=ctx.protect,
                       meta={"documents": len(paths)})
    summary = {"output": str(out), "documents": [str(p) for p in paths]}
    doc = report.make_document("report", summary, inputs=paths, command=ctx.args.argv,
                               method="html")
    _finish(ctx, doc, "\n\n".join(texts))
    return 0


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


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        msg = f"expected a positive integer, got {text!r}"
        raise argparse.ArgumentTypeError(msg) from None
    if v < 1:
        msg = f"expected a positive integer, got {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return v


def _nonneg_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        msg = f"expected a number, got {text!r}"
        raise argparse.ArgumentTypeError(msg) from None
    if not v >= 0 or v == float("inf"):
        msg = f"expected a finite number >= 0, got {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return v


def _fraction(text: str) -> float:
    v = _nonneg_float(text)
    if not 0 < v < 1:
        msg = f"expected a number in (0, 1), got {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return v


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser (subcommands and their options)."""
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

    outopt = _Parser(add_help=False)
    outopt.add_argument("--out", metavar="DIR",
                        help=f"directory for JSON, PNG and HTML outputs (default ./{DEFAULT_OUT})")
    outopt.add_argument("--no-write", action="store_true",
                        help="print only; write no files")
    outopt.add_argument("--bit-depth", type=_positive_int, default=None,
                        help="declared bit depth of integer inputs (e.g. 12 for 12-bit data "
                             "in 16-bit PNGs)")
    outopt.add_argument("--raw-mode", choices=("rgb", "cfa"), default=None,
                        help="camera raw files: develop to linear RGB, or keep the four CFA "
                             "sites (default: rgb for single images, cfa for stacks)")

    estopt = _Parser(add_help=False)
    estopt.add_argument("--components", type=_positive_int, default=None, metavar="M",
                        help="prior components per channel for the estimator (default: the "
                             "shipped prior's; fewer is faster and coarser)")

    p = _Parser(
        prog=PROG,
        description="Camera noise level functions (noise σ against intensity per channel): "
                    "single-image estimation (Liu et al., CVPR 2006), ground truth from "
                    "exposure stacks, camera-profile exports. Intensities and σ are in "
                    "normalized units of full scale, [0, 1].",
        epilog="Start with:  camnoise demo",
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    def add(name: str, help_: str, *, out: bool = True,
            estimator: bool = False) -> argparse.ArgumentParser:
        parents = [common, outopt] if out else [common]
        if estimator:
            parents.append(estopt)
        return sub.add_parser(name, help=help_, description=help_, parents=parents)

    e = add("estimate", "estimate the NLF of each image; print a table, write JSON + plots",
            estimator=True)
    e.add_argument("images", nargs="+", metavar="IMAGE", help="image files or directories")
    e.add_argument("--uncertainty", action="store_true",
                   help="also sample the posterior (emcee) for credible bands")
    e.add_argument("--credibility", type=_fraction, default=0.9,
                   help="credible band mass with --uncertainty (default 0.9)")

    po = add("posterior", "estimate with credible bands (same as estimate --uncertainty)",
             estimator=True)
    po.add_argument("images", nargs="+", metavar="IMAGE")
    po.add_argument("--credibility", type=_fraction, default=0.9,
                    help="credible band mass (default 0.9)")

    s = add("stack", "ground-truth NLF from an exposure stack (session directory or frames)")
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

    c = add("compare", "compare a single-image estimate with a stack measurement",
            estimator=True)
    c.add_argument("image", metavar="IMAGE")
    c.add_argument("session", metavar="SESSION_DIR|STACK_JSON")
    c.add_argument("--uncertainty", action="store_true", help="compare the posterior band too")

    r = add("repeatability", "do shots of one camera and setting give the same NLF? "
            "(exit 0 with a verdict, 1 if they cannot be compared)", estimator=True)
    r.add_argument("images", nargs="*", metavar="IMAGE",
                   help="shots (files or directories) of one camera at one setting")
    r.add_argument("--threshold", type=_fraction, default=None,
                   help="relative distance threshold (default: derived from split halves)")
    r.add_argument("--quantile", type=_fraction, default=0.95,
                   help="level of the split-half prediction bound (default 0.95)")
    batch_cli.add_repeatability_options(r)

    si = add("simulate", "add the noise of a simulated camera to a clean image (or a stack)")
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

    d = add("demo", "run the whole job on a generated example and write a report",
            out=False, estimator=True)
    d.add_argument("--out", metavar="DIR", help=f"output directory (default ./{DEFAULT_OUT})")

    for name, help_ in (("denoise", "noise-adaptive bilateral denoising (Liu et al. §6)"),
                        ("edges", "Canny edges with noise-adaptive thresholds")):
        a = add(name, help_)
        a.add_argument("image", metavar="IMAGE")
        a.add_argument("--nlf", metavar="JSON",
                       help="NLF from 'camnoise estimate' or 'stack' (default: estimate it)")
        a.add_argument("-o", "--output", metavar="FILE", help="output PNG")
        if name == "denoise":
            a.add_argument("--bits", type=int, choices=(8, 16), default=8,
                           help="output bit depth (default 8)")
            a.add_argument("--range-noise", choices=("residual", "input"), default="residual",
                           help="bilateral range σ 1.95·σ of the noise left after the "
                                "Wiener step (default) or of the input's noise (the "
                                "paper's formula read literally)")

    rp = add("report", "one HTML report from saved JSON results", out=True)
    rp.add_argument("documents", nargs="+", metavar="JSON")
    rp.add_argument("-o", "--output", metavar="FILE", help="output HTML file")
    rp.add_argument("--title", default="camnoise report", help="report title")
    batch_cli.add_report_options(rp)
    batch_cli.add_parser(sub, parents=[common, estopt])
    return p


_COMMANDS: dict[str, Callable[[argparse.Namespace, _Ctx], int]] = {
    "estimate": _cmd_estimate,
    "posterior": _cmd_estimate,
    "stack": _cmd_stack,
    "compare": _cmd_compare,
    "repeatability": _cmd_repeatability,
    "simulate": _cmd_simulate,
    "demo": _cmd_demo,
    "denoise": lambda a, c: _cmd_apply(a, c, "denoised"),
    "edges": lambda a, c: _cmd_apply(a, c, "edges"),
    "report": _cmd_report,
    "batch": batch_cli.cmd_batch,
}


def _check_usage(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    if args.command == "posterior":
        args.uncertainty = True
    if args.command == "repeatability" and (usage := batch_cli.repeatability_usage(args)):
        parser.error(usage)
    if args.command == "stack" and args.darktable:
        missing = [f"--{k}" for k in ("maker", "model", "iso") if getattr(args, k) in (None, "")]
        if missing:
            parser.error(f"stack --darktable needs {', '.join(missing)}")


# --------------------------------------------------------------------------- main
def main(argv: Sequence[str] | None = None, *, stdout: TextIO | None = None,
         stderr: TextIO | None = None) -> int:
    """Run the command line; return the exit status (0 ok, 1 failure, 2 usage).

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name (default ``sys.argv[1:]``).
    stdout, stderr : text streams, optional
        Where results and messages go (default ``sys.stdout``/``sys.stderr``).
    """
    out = stdout or sys.stdout
    err = stderr or sys.stderr
    argv = list(sys.argv[1:] if argv is None else argv)
    _Parser.stdout, _Parser.stderr = out, err
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version (0) and usage errors (2)
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    if not args.command:
        parser.print_usage(err)
        err.write(f"{PROG}: error: a command is required (see camnoise --help)\n")
        return 2
    try:
        _check_usage(args, parser)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else 2
    args.argv = ["camnoise", *argv]
    ctx = _Ctx(args, out, err)

    def _show(message: Any, category: Any, filename: str, lineno: int, file: Any = None,
              line: Any = None) -> None:
        err.write(f"{PROG}: warning: {message}\n")

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always", CamnoiseWarning)
            warnings.showwarning = _show
            return _COMMANDS[args.command](args, ctx)
    except CamnoiseError as exc:
        if args.debug:
            traceback.print_exc(file=err)
        err.write(f"{PROG}: error: {_one_line(exc)}\n")
        return 1
    except BrokenPipeError:
        # The reader went away (e.g. `camnoise estimate x.png | head -3`): stop quietly.
        with contextlib.suppress(Exception):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, out.fileno())
        return 1
    except KeyboardInterrupt:
        err.write(f"{PROG}: interrupted\n")
        return 130
    except (OSError, MemoryError) as exc:
        if args.debug:
            traceback.print_exc(file=err)
        err.write(f"{PROG}: error: {_one_line(exc)}\n")
        return 1


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__
