"""``camnoise compare``: a single-image estimate against a stack measurement or a known NLF."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from camnoise.cli._common import add_command, read
from camnoise.cli._context import Context, Output, about
from camnoise.cli.estimate import method_of
from camnoise.cli.stack import add_stack_options, measure, source
from camnoise.nlf import NLF, PosteriorNLF
from camnoise.outputs import report
from camnoise.outputs.compare import compare
from camnoise.plugins import run_estimator, run_posterior

__all__ = ["add_parser", "run_compare"]


def add_parser(subparsers: Any, name: str, help_: str) -> None:
    """Add ``compare`` to the top-level parser's sub-commands."""
    c = add_command(subparsers, name, help_, run_compare, estimator=True, raw_cfa=True)
    c.add_argument("image", metavar="IMAGE")
    c.add_argument("session", metavar="SESSION_DIR|STACK_JSON")
    c.add_argument("--uncertainty", action="store_true", help="compare the posterior band too")
    c.add_argument("--channel-map", metavar="EST=REF,...", type=_channel_map, default=None,
                   help="pair channels explicitly, e.g. R=Y,G=Y,B=Y (estimate channel = "
                        "reference channel); default: by name, a one-channel side against "
                        "every channel of the other, CFA sites by colour letter")
    add_stack_options(c)


def _channel_map(text: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for item in text.split(","):
        a, sep, b = item.partition("=")
        if not sep or not a.strip() or not b.strip():
            msg = f"expected EST=REF pairs separated by commas (e.g. R=Y,G=Y,B=Y), got {text!r}"
            raise argparse.ArgumentTypeError(msg)
        out.setdefault(a.strip(), []).append(b.strip())
    return out


def run_compare(args: argparse.Namespace, ctx: Context) -> int:
    """Run ``camnoise compare``."""
    method = method_of(args)
    image_path = Path(args.image)
    ctx.protect.append(image_path)
    src = source([Path(args.session)], ctx, allow_nlf=True)
    stem = image_path.stem
    out = None if args.no_write else ctx.out_dir()
    if out is not None:
        ctx.plan([out / f"{stem}.compare.{k}" for k in ("json", "png", "html")])
    m = measure(src, args, ctx, write_session=False,
                checkpoint=None if out is None else out / f".{src.name}.checkpoint.npz")
    image = read(ctx, image_path)
    with about(image_path):
        single: NLF | PosteriorNLF = (
            run_posterior(method.name, image, rng=args.seed, options=method.options,
                          progress=ctx.show_progress()) if args.uncertainty else
            run_estimator(method.name, image, rng=args.seed, options=method.options))
        cmp = compare(single, m.stack, channel_map=args.channel_map)
    base = single.map if isinstance(single, PosteriorNLF) else single
    ref_kind = "known NLF" if isinstance(m.stack, NLF) else "stack"
    sec = report.result_section(cmp, f"{image_path.name} vs {src.name} ({ref_kind})",
                                truth=m.session.truth if m.session is not None else None,
                                rows=args.rows, figures=out is not None,
                                full_scale=report.full_scale_of(ctx.meta.get(image_path, {})))
    inputs = [image_path, *src.inputs]
    files: dict[Path, Any] = {}
    if out is not None:
        files[out / f"{stem}.compare.json"] = report.make_document(
            "compare", cmp, inputs=inputs, command=ctx.argv, method=base.method,
            params=base.params, extra={"estimate": single, "stack": m.stack})
        files[out / f"{stem}.compare.png"] = report.figures_of(sec)["compare"]
        files[out / f"{stem}.compare.html"] = report.render_html(
            f"camnoise: {image_path.name} against {ref_kind} {src.name}", [sec])
    document = report.make_document("compare", cmp, inputs=inputs, command=ctx.argv,
                                    method=base.method, params=base.params)
    return ctx.emit(Output(document, sec.table, files))
