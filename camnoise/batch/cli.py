"""Command line of the batch tools: ``camnoise batch``, ``repeatability --from``, ``report``.

Dask, pyarrow and the estimator are imported only when a batch command runs.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from camnoise import batch
from camnoise._argtypes import fraction as _fraction
from camnoise._argtypes import positive_int as _positive_int
from camnoise.batch.table import read_results
from camnoise.errors import CamnoiseError

__all__ = ["add_parser", "add_repeatability_options", "add_report_options", "cmd_batch",
           "cmd_repeatability", "cmd_report", "is_results", "repeatability_usage"]

_DESCRIPTION = (
    "measure the NLF of many inputs on Dask into a resumable Parquet results table "
    "(one row per input; a re-run skips finished inputs)"
)


def add_parser(subparsers: Any, *, parents: list[argparse.ArgumentParser]) -> Any:
    """Add the ``batch`` subcommand to ``subparsers`` (with the common ``parents``)."""
    b = subparsers.add_parser("batch", help=_DESCRIPTION, description=_DESCRIPTION,
                              parents=parents)
    b.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="image files, folders (recursive), globs, @list files or .txt lists; "
                        "calibration-session folders for --job stack")
    b.add_argument("--out", required=True, metavar="RESULTS",
                   help="results folder (Parquet dataset); rows already there are kept")
    b.add_argument("--job", choices=("estimate", "posterior", "stack"),
                   default="estimate", help="what to compute per input (default estimate)")
    b.add_argument("--scheduler", metavar="ADDRESS",
                   help="tcp://HOST:PORT of a running Dask scheduler, or 'synchronous' to run "
                        "in this process (default: a local cluster)")
    b.add_argument("--workers", type=_positive_int, default=None,
                   help="worker processes of the local cluster (default: the usable CPUs)")
    b.add_argument("--inputs-per-task", type=_positive_int, default=None, metavar="N",
                   help="inputs grouped into one Dask task (default: automatic, about "
                        "0.5 s of work per task)")
    b.add_argument("--split-half", action="store_true",
                   help="also estimate each image's halves (repeatability thresholds for "
                        "groups of 2-4 shots; doubles the cost)")
    b.add_argument("--credibility", type=_fraction, default=0.9,
                   help="posterior band mass for --job posterior (default 0.9)")
    b.add_argument("--max-steps", type=_positive_int, default=5000,
                   help="posterior chain step budget (default 5000)")
    b.add_argument("--retry-errors", action="store_true",
                   help="compute inputs whose earlier row is an error again")
    b.add_argument("--partition-rows", type=_positive_int, default=256,
                   help="rows per partition file (default 256; a partition is also written "
                        "every 10 s)")
    b.add_argument("--bit-depth", type=_positive_int, default=None,
                   help="declared bit depth of integer inputs")
    b.add_argument("--raw-mode", choices=("rgb", "cfa"), default="rgb",
                   help="camera raw files: linear RGB (default) or CFA sites (stack and "
                        "session jobs only)")
    return b


def cmd_batch(args: argparse.Namespace, ctx: Any) -> int:
    """Run ``camnoise batch``; print the summary (text or ``--json``)."""
    if args.raw_mode == "cfa" and args.job in ("estimate", "posterior"):
        ctx.stderr.write("camnoise batch: error: --raw-mode cfa is for --job stack/session; "
                         "single-image estimates need developed RGB (--raw-mode rgb)\n")
        return 2
    if args.scheduler is not None and args.workers is not None:
        ctx.stderr.write("camnoise batch: error: --workers sizes the local cluster; it cannot "
                         "be combined with --scheduler\n")
        return 2
    try:
        run, interrupted = batch.run, batch.BatchInterrupted
    except ImportError as exc:
        msg = (f"camnoise batch needs Dask ({exc}); install it with "
               "pip install 'camnoise[batch]'")
        raise CamnoiseError(msg) from None
    est: dict[str, Any] = {}
    if getattr(args, "components", None) is not None:
        est["components"] = args.components
    options = batch.BatchOptions(job=args.job, seed=args.seed, estimate=est,
                                 credibility=args.credibility, max_steps=args.max_steps,
                                 split_half=args.split_half, raw_mode=args.raw_mode,
                                 bit_depth=args.bit_depth)
    try:
        with sigterm_as_interrupt():
            summary = run(args.inputs, out=args.out, options=options, scheduler=args.scheduler,
                          workers=args.workers, retry_errors=args.retry_errors,
                          partition_rows=args.partition_rows, group=args.inputs_per_task,
                          progress=ctx.show_progress())
    except interrupted as exc:
        _print_summary(ctx, exc.summary)
        ctx.stderr.write("camnoise: interrupted; finished rows are in the table, run the same "
                         "command again to finish\n")
        return 130
    _print_summary(ctx, summary)
    if summary.n_failed:
        _name_failures(ctx, summary)
    return 1 if summary.n_failed else 0


_MAX_NAMED = 20  # failed inputs named on stderr; the table holds every one


def _name_failures(ctx: Any, summary: Any) -> None:
    """Name this run's failed inputs and their errors on stderr, and where the rest are."""
    t = read_results(summary.out, columns=["path", "status", "error", "run_id"], dedupe=False)
    rows = [r for r in t.to_pylist() if r["status"] == "error" and r["run_id"] == summary.run_id]
    for r in rows[:_MAX_NAMED]:
        ctx.stderr.write(f"camnoise: failed: {r['path']}: {r['error']}\n")
    more = f" ({len(rows) - _MAX_NAMED} more)" if len(rows) > _MAX_NAMED else ""
    ctx.stderr.write(
        f"camnoise: {summary.n_failed} input(s) failed{more}; every row is in {summary.out} "
        "(pyarrow: pyarrow.parquet.read_table(path).to_pylist(), status 'error')\n")


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises KeyboardInterrupt like SIGINT (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGTERM)

    def handler(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _print_summary(ctx: Any, summary: Any) -> None:
    if ctx.args.json:
        ctx.out(json.dumps(summary.to_dict(), indent=2))
    else:
        ctx.out(summary.text())


# --------------------------------------------------------------------------- repeatability
def add_repeatability_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--from RESULTS`` and ``--group-by`` to the ``repeatability`` subcommand."""
    parser.add_argument("--from", dest="from_results", metavar="RESULTS",
                        help="judge the shots of a batch results table, per group, instead "
                             "of image files")
    parser.add_argument("--group-by", default="maker,model,iso", metavar="COLS",
                        help="columns that define a group with --from (default "
                             "maker,model,iso)")


def repeatability_usage(args: argparse.Namespace) -> str | None:
    """Return the usage error of a ``repeatability`` command line, or None."""
    if getattr(args, "from_results", None) and args.images:
        return "repeatability takes image files or --from RESULTS, not both"
    if not getattr(args, "from_results", None) and not args.images:
        return "repeatability needs image files or --from RESULTS"
    return None


def cmd_repeatability(args: argparse.Namespace, ctx: Any) -> int:
    """Run ``camnoise repeatability --from RESULTS``; print each group's verdict.

    Exit 0 when some group has a verdict, 1 when none has (as for image files).
    """
    groups = batch.repeatability_by_group(args.from_results, group_by=args.group_by,
                                          quantile=args.quantile)
    if ctx.args.json:
        ctx.out(json.dumps({"groups": [g.to_dict() for g in groups]}, indent=2,
                           allow_nan=False))
    else:
        ctx.out(batch.format_groups(groups))
    if all(g.verdict == "insufficient" for g in groups):
        ctx.stderr.write(f"camnoise: error: no repeatability verdict: all {len(groups)} "
                         "group(s) are insufficient (see the reasons above)\n")
        return 1
    return 0


# --------------------------------------------------------------------------- report
def is_results(paths: list[str]) -> bool:
    """Whether ``paths`` is one batch results folder (holds ``part-*.parquet``)."""
    if len(paths) != 1:
        return False
    p = Path(paths[0])
    return p.is_dir() and any(p.glob("part-*.parquet"))


def add_report_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--group-by`` to the ``report`` subcommand (for a results folder)."""
    parser.add_argument("--group-by", default="maker,model,iso", metavar="COLS",
                        help="for a batch results folder: one page per group of these "
                             "columns (default maker,model,iso)")


def cmd_report(args: argparse.Namespace, ctx: Any) -> int:
    """Write ``camnoise report RESULTS``: an index page and one page per group."""
    results = Path(args.documents[0])
    index = Path(args.output) if args.output else ctx.out_dir() / "batch-report" / "index.html"
    files = batch.write_group_report(results, index, group_by=args.group_by,
                                     title=args.title, protect=[results])
    doc = {"output": str(index), "pages": [str(p) for p in files[1:]],
           "results": str(results)}
    if ctx.args.json:
        ctx.out(json.dumps(doc, indent=2))
    else:
        ctx.out(f"wrote {index} and {len(files) - 1} group pages")
    return 0
