"""``camnoise estimate`` and ``camnoise posterior``: the NLF of single images."""

from __future__ import annotations

import argparse
import dataclasses
import traceback
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from camnoise._argtypes import fraction
from camnoise.cli._common import DEFAULT_METHOD, add_command, expand_images, read, unique_stems
from camnoise.cli._context import Context, Output, about, one_line
from camnoise.errors import CamnoiseError, CamnoiseWarning, InvalidInputError
from camnoise.io.readers import read_image
from camnoise.nlf import NLF, PosteriorNLF
from camnoise.outputs import report, tables
from camnoise.outputs.rawprofile import format_raw_table
from camnoise.plugins import get_estimator, run_estimator, run_posterior
from camnoise.single.confidence import confidence_notes, confidence_warning
from camnoise.single.options import EstimateOptions

__all__ = ["Method", "add_parser", "method_of", "run_estimate"]


def add_parser(subparsers: Any, name: str, help_: str) -> None:
    """Add ``estimate`` or ``posterior`` (``name``) to the top-level parser's sub-commands."""
    p = add_command(subparsers, name, help_, run_estimate, estimator=True)
    p.add_argument("images", nargs="+", metavar="IMAGE", help="image files or directories")
    p.add_argument("--raw-mode", choices=("rgb", "cfa"), default="rgb",
                   help="rgb (default): develop camera raw files and estimate the picture's "
                        "NLF; cfa: the sensor's own noise, sigma^2 = a*x + b per colour plane "
                        "before demosaicing (any input then counts as linear sensor data)")
    if name == "estimate":
        p.add_argument("--uncertainty", action="store_true",
                       help="also sample the posterior (emcee) for credible bands")
    else:
        p.set_defaults(uncertainty=True)
    p.add_argument("--credibility", type=fraction, default=0.9,
                   help="credible band mass (default 0.9)")
    p.add_argument("--keep-draws", action="store_true",
                   help="with credible bands: also write the posterior draws to "
                        "<image>.draws.npz (the JSON holds the bands, not the draws)")
    p.add_argument("--keep-samples", action="store_true",
                   help="also write the noise samples to <image>.samples.npz (the JSON holds "
                        "the curve, its band and diagnostics, not the samples)")
    p.add_argument("--csv", action="store_true",
                   help="also write the summary table (one row per image) as CSV")


@dataclasses.dataclass(frozen=True)
class Method:
    """The estimator plugin ``--method`` names, with the options ``--components`` sets."""

    name: str
    options: EstimateOptions | None


def method_of(args: argparse.Namespace) -> Method:
    """Return the run's estimator plugin, loaded now: a missing one fails before any work."""
    if args.method != DEFAULT_METHOD and args.components is not None:
        msg = f"--components applies to --method {DEFAULT_METHOD} only, not {args.method!r}"
        raise InvalidInputError(msg)
    get_estimator(args.method)
    options = None if args.components is None else EstimateOptions(components=args.components)
    return Method(args.method, options)


@dataclasses.dataclass(frozen=True)
class _Estimate:
    """One image's result."""

    path: Path
    stem: str
    result: NLF | PosteriorNLF
    full_scale: float | None = None
    warnings: tuple[str, ...] = ()
    thumb: bytes | None = None
    blocks: Any = None  # the envelope's blocks, outlined on the thumbnail

    @property
    def nlf(self) -> NLF:
        return self.result.map if isinstance(self.result, PosteriorNLF) else self.result

    @property
    def kind(self) -> str:
        r = self.result
        return (f"posterior NLF, {100 * r.credibility:.0f}% band"
                if isinstance(r, PosteriorNLF) else "noise level function")


def run_estimate(args: argparse.Namespace, ctx: Context) -> int:
    """Run ``camnoise estimate`` (and ``posterior``, with ``args.uncertainty``)."""
    method = method_of(args)
    if args.raw_mode == "cfa":
        method = Method(method.name, dataclasses.replace(method.options or EstimateOptions(),
                                                         noise_model="poisson-gaussian"))
    paths = _once(expand_images(args.images))
    ctx.protect += paths
    stems = unique_stems(paths)
    out = None if args.no_write else ctx.out_dir()
    name = _report_name(stems)
    if out is not None:
        ctx.plan([out / f"{stem}.{kind}" for stem in stems for kind in
                  ("nlf.json", "nlf.png", "samples.png",
                   *(("draws.npz",) if args.uncertainty and args.keep_draws else ()),
                   *(("samples.npz",) if args.keep_samples else ()))]
                 + [out / f"{name}.report.html"]
                 + ([out / f"{name}.summary.csv"] if args.csv else []))
    # The run streams: each image's files are written once it is estimated, and only a
    # light result (no samples, fit or draws) and its rendered section are kept.
    done: list[_Estimate] = []
    sections: list[report.Section] = []
    failed = 0
    for path, stem in ctx.bar(list(zip(paths, stems, strict=True)), total=len(paths),
                              desc="estimate"):
        try:
            with about(path):  # cfa: raw files as CFA planes, other files as stored
                image = (read_image(path, bit_depth=args.bit_depth, raw_mode="cfa")
                         if args.raw_mode == "cfa" else read(ctx, path))
            with about(path), warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")  # kept for the report, then passed on
                result = (run_posterior(method.name, image, rng=args.seed,
                                        options=method.options, credibility=args.credibility,
                                        progress=ctx.show_progress(),
                                        keep_draws=args.keep_draws)
                          if args.uncertainty else
                          run_estimator(method.name, image, rng=args.seed,
                                        options=method.options))
            for w in caught:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        except CamnoiseError as exc:
            if len(paths) == 1:
                raise
            failed += 1  # in a batch, report the image and go on with the others
            if args.debug:
                traceback.print_exc(file=ctx.stderr)
            ctx.error(one_line(exc))
            continue
        base = result.map if isinstance(result, PosteriorNLF) else result
        blocks = None if base.samples is None else report.envelope_blocks(base.samples)
        # The thumbnail shows the picture: none for CFA planes.
        thumb = (report.thumbnail(image, blocks)
                 if out is not None and isinstance(image, np.ndarray) else None)
        del image
        est = _Estimate(path, stem, result, report.full_scale_of(ctx.meta.get(path, {})),
                        tuple(str(w.message) for w in caught), thumb, blocks)
        line = confidence_warning(est.nlf.confidence)
        if line is not None:
            warnings.warn(f"{path.name}: {line}", CamnoiseWarning, stacklevel=1)
        for note in confidence_notes(est.nlf.confidence):
            ctx.info(f"note: {path.name}: {note}")
        light, section, files = _image_output(est, len(done) + 1, out, args, ctx)
        del est, result
        ctx.write(files)
        done.append(light)
        sections.append(section)
    if not done:
        msg = f"no image could be estimated ({failed} failed)"
        raise CamnoiseError(msg)
    if _report_name([e.stem for e in done]) != name:  # named after the images estimated
        name = _report_name([e.stem for e in done])
        if out is not None:
            ctx.plan([out / f"{name}.report.html"] + ([out / f"{name}.summary.csv"]
                                                      if args.csv else []))
    output = _output(done, sections, paths, name, out, args, ctx)
    output.status = 1 if failed else 0
    return ctx.emit(output)


def _once(paths: list[Path]) -> list[Path]:
    """Keep a file given more than once once (a warning names it)."""
    seen: dict[Path, Path] = {}
    for p in paths:
        key = p.resolve()
        if key in seen:
            warnings.warn(f"{p} is given more than once (as {seen[key]}): estimated once",
                          CamnoiseWarning, stacklevel=1)
        else:
            seen[key] = p
    return list(seen.values())


def _report_name(stems: list[str]) -> str:
    """``<first>`` for one image, ``<first>+<n>`` for several (however they were given)."""
    return stems[0] if len(stems) == 1 else f"{stems[0]}+{len(stems) - 1}"


def _light(result: NLF | PosteriorNLF) -> NLF | PosteriorNLF:
    """Return the result without its noise samples, MAP fit and draws (what the JSON holds)."""
    if isinstance(result, PosteriorNLF):
        return dataclasses.replace(result, draws=None, map=dataclasses.replace(
            result.map, samples=None, fit=None))
    return dataclasses.replace(result, samples=None, fit=None)


def _image_output(e: _Estimate, k: int, out: Path | None, args: argparse.Namespace,
                  ctx: Context) -> tuple[_Estimate, report.Section, dict[Path, Any]]:
    """Return image ``k``'s light result, its report section (figures drawn now), its files."""
    nlf = e.nlf
    sec = report.result_section(e.result, f"{e.path.name}: {e.kind} ({nlf.method})",
                                name=e.path.name, rows=args.rows, figures=out is not None,
                                full_scale=e.full_scale, thumb=e.thumb,
                                outlined=0 if e.blocks is None else len(e.blocks),
                                warnings=e.warnings, anchor=f"image-{k}")
    light = dataclasses.replace(e, result=_light(e.result), thumb=None)
    files: dict[Path, Any] = {}
    if out is None:
        return light, sec, files
    # The samples and draws go to compact side files on request; the JSON keeps the
    # curve, the bands and the diagnostics.
    extra: dict[str, Any] = {"full_scale": e.full_scale, "warnings": list(e.warnings),
                             "envelope_blocks": e.blocks}
    draws = e.result.draws if isinstance(e.result, PosteriorNLF) else None
    if draws is not None:
        files[out / f"{e.stem}.draws.npz"] = report.encode_draws(draws)
        extra["draws_file"] = f"{e.stem}.draws.npz"
    if args.keep_samples and nlf.samples is not None:
        files[out / f"{e.stem}.samples.npz"] = report.encode_samples(nlf.samples)
        extra["samples_file"] = f"{e.stem}.samples.npz"
    files[out / f"{e.stem}.nlf.json"] = report.make_document(
        "estimate", light.result, inputs=[e.path], command=ctx.argv, method=nlf.method,
        params=nlf.params, extra=extra)
    for kind, png in report.figures_of(sec).items():
        if kind in ("nlf", "samples"):
            files[out / f"{e.stem}.{kind}.png"] = png
    return light, sec, files


def _output(done: list[_Estimate], sections: list[report.Section], paths: list[Path],
            name: str, out: Path | None, args: argparse.Namespace, ctx: Context) -> Output:
    """Return the summary, the HTML report, the CSV and the printed document."""
    files: dict[Path, Any] = {}
    texts = [sec.table if "raw" not in e.nlf.params else
             format_raw_table(e.result.diagnostics.get("raw", e.nlf.params["raw"]),
                              title=f"{e.path.name}: sensor noise profile")
             for e, sec in zip(done, sections, strict=True)]
    results = [{"input": str(e.path), "result": e.result} for e in done]
    rows = tables.summary_rows([(e.path.name, e.result) for e in done])
    if len(rows) > 1:
        sections = report.overview(sections)
        texts.insert(0, report.as_text(sections[0], f"summary ({len(rows)} images)"))
    if out is not None:
        files[out / f"{name}.report.html"] = report.render_html(
            "camnoise: single-image noise estimates", sections, meta={"images": len(paths)})
        if args.csv:
            files[out / f"{name}.summary.csv"] = tables.summary_csv(rows)
    document = report.make_document(
        "estimate", results if len(results) > 1 else results[0]["result"], inputs=paths,
        command=ctx.argv, method=done[0].nlf.method,
        params={"seed": args.seed, "uncertainty": args.uncertainty,
                "components": args.components},
        extra={"summary": rows} if len(rows) > 1 else None)
    return Output(document, "\n\n".join(texts), files)
