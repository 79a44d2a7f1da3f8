"""``camnoise estimate`` and ``camnoise posterior``: the NLF of single images."""

from __future__ import annotations

import argparse
import dataclasses
import traceback
import warnings
from pathlib import Path
from typing import Any

from camnoise._argtypes import fraction
from camnoise.cli._common import DEFAULT_METHOD, add_command, expand_images, read, unique_stems
from camnoise.cli._context import Context, Output, about, one_line
from camnoise.errors import CamnoiseError, CamnoiseWarning, InvalidInputError
from camnoise.nlf import NLF, PosteriorNLF
from camnoise.outputs import report, tables
from camnoise.plugins import get_estimator, run_estimator, run_posterior
from camnoise.single.confidence import confidence_notes, confidence_warning
from camnoise.single.options import EstimateOptions

__all__ = ["Method", "add_parser", "method_of", "run_estimate"]


def add_parser(subparsers: Any, name: str, help_: str) -> None:
    """Add ``estimate`` or ``posterior`` (``name``) to the top-level parser's sub-commands."""
    p = add_command(subparsers, name, help_, run_estimate, estimator=True)
    p.add_argument("images", nargs="+", metavar="IMAGE", help="image files or directories")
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
    paths = expand_images(args.images)
    ctx.protect += paths
    stems = unique_stems(paths)
    out = None if args.no_write else ctx.out_dir()
    if len(args.images) == 1:  # the report is named after its input, or the first and how many
        one = Path(args.images[0])
        name = (one.name if one.is_dir() else one.stem) or "report"
    else:
        name = f"{stems[0]}+{len(stems) - 1}"
    if out is not None:
        ctx.plan([out / f"{stem}.{kind}" for stem in stems for kind in
                  ("nlf.json", "nlf.png", "samples.png",
                   *(("draws.npz",) if args.uncertainty and args.keep_draws else ()))]
                 + [out / f"{name}.report.html"]
                 + ([out / f"{name}.summary.csv"] if args.csv else []))
    done: list[_Estimate] = []
    failed = 0
    for path, stem in ctx.bar(list(zip(paths, stems, strict=True)), total=len(paths),
                              desc="estimate"):
        try:
            image = read(ctx, path)
            with about(path):
                result = (run_posterior(method.name, image, rng=args.seed,
                                        options=method.options, credibility=args.credibility,
                                        progress=ctx.show_progress(),
                                        keep_draws=args.keep_draws)
                          if args.uncertainty else
                          run_estimator(method.name, image, rng=args.seed,
                                        options=method.options))
        except CamnoiseError as exc:
            if len(paths) == 1:
                raise
            failed += 1  # in a batch, report the image and go on with the others
            if args.debug:
                traceback.print_exc(file=ctx.stderr)
            ctx.error(one_line(exc))
            continue
        done.append(_Estimate(path, stem, result))
        line = confidence_warning(done[-1].nlf.confidence)
        if line is not None:
            warnings.warn(f"{path.name}: {line}", CamnoiseWarning, stacklevel=1)
        for note in confidence_notes(done[-1].nlf.confidence):
            ctx.info(f"note: {path.name}: {note}")
    if not done:
        msg = f"no image could be estimated ({failed} failed)"
        raise CamnoiseError(msg)
    output = _output(done, paths, name, out, args, ctx)
    output.status = 1 if failed else 0
    return ctx.emit(output)


def _output(done: list[_Estimate], paths: list[Path], name: str, out: Path | None,
            args: argparse.Namespace, ctx: Context) -> Output:
    """Tables, JSON documents, plots, draws and the HTML report of the estimates."""
    files: dict[Path, Any] = {}
    texts, sections, results = [], [], []
    for e in done:
        nlf = e.nlf
        sec = report.result_section(e.result, f"{e.path.name}: {e.kind} ({nlf.method})",
                                    name=e.path.name, rows=args.rows, figures=out is not None)
        texts.append(sec.table)
        saved, extra = e.result, {}
        if isinstance(e.result, PosteriorNLF) and e.result.draws is not None:
            # The draws go to a compact side file; the JSON keeps the bands.
            saved = dataclasses.replace(e.result, draws=None)
            if out is not None:
                files[out / f"{e.stem}.draws.npz"] = report.encode_draws(e.result.draws)
                extra["draws_file"] = f"{e.stem}.draws.npz"
        results.append({"input": str(e.path), "result": saved})
        if out is None:
            continue
        files[out / f"{e.stem}.nlf.json"] = report.make_document(
            "estimate", saved, inputs=[e.path], command=ctx.argv, method=nlf.method,
            params=nlf.params, extra=extra)
        for kind, fig in zip(("nlf", "samples"), sec.figures, strict=False):
            files[out / f"{e.stem}.{kind}.png"] = fig.png
        sections.append(sec)
    rows = tables.summary_rows([(e.path.name, e.result) for e in done])
    summary = None
    if len(rows) > 1:
        summary = tables.format_summary_table(rows, title=f"summary ({len(rows)} images)")
        texts.insert(0, summary)
        sections.insert(0, report.Section("Summary", table=summary))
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
        extra={"summary": rows} if summary else None)
    return Output(document, "\n\n".join(texts), files)
