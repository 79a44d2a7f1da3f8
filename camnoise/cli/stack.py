"""``camnoise stack``: the NLF of an exposure stack (frames, a session or a saved one)."""

from __future__ import annotations

import argparse
import dataclasses
import warnings
from pathlib import Path
from typing import Any, cast

from camnoise._argtypes import nonneg_float
from camnoise.cli._common import IMAGE_SUFFIXES, add_command
from camnoise.cli._context import Context, Output, about
from camnoise.errors import CamnoiseWarning, InvalidInputError, ReadError
from camnoise.io.readers import RAW_SUFFIXES, read_stack
from camnoise.nlf import NLF, StackNLF
from camnoise.outputs import report, tables
from camnoise.outputs.profile import stack_profile
from camnoise.stacks.checkpoint import read_progress
from camnoise.stacks.options import DRIFT_MODES, REGISTRATION_MODES, StackOptions
from camnoise.stacks.session import (
    DEFAULT_CHECKPOINT,
    Session,
    SessionResult,
    load_session,
    measure_session,
)
from camnoise.stacks.stack import measure_stack_nlf

__all__ = ["Measured", "Source", "add_parser", "add_stack_options", "measure", "run_stack",
           "source"]


def add_parser(subparsers: Any, name: str, help_: str) -> None:
    """Add ``stack`` to the top-level parser's sub-commands."""
    s = add_command(subparsers, name, help_, run_stack, raw_cfa=True, check=_check_stack)
    s.add_argument("inputs", nargs="+", metavar="SESSION_DIR|FRAME",
                   help="one calibration-session directory (results go into its results/ "
                        "unless --out is given), a saved stack JSON, or frame files")
    s.add_argument("--dng", action="store_true",
                   help="also fit a DNG NoiseProfile (needs a linear raw stack or an EMVA "
                        "session; the same fit as 'camnoise profile')")
    s.add_argument("--darktable", action="store_true",
                   help="also write a darktable noiseprofiles.json (needs --maker/--model/--iso)")
    s.add_argument("--maker", help="camera maker for --darktable")
    s.add_argument("--model", help="camera model for --darktable")
    s.add_argument("--iso", type=nonneg_float, help="ISO for --darktable")
    add_stack_options(s)


def add_stack_options(p: argparse.ArgumentParser) -> None:
    """Add ``--registration``, ``--drift`` and ``--no-resume`` (commands that measure stacks)."""
    p.add_argument("--registration", choices=REGISTRATION_MODES, default=None,
                   help="align frames to the first by phase correlation before measuring "
                        "(frame inputs; a session sets it in session.toml; default none)")
    p.add_argument("--drift", choices=DRIFT_MODES, default=None,
                   help="frame-to-frame brightness drift: correct it where significant "
                        "(default), only measure it, or ignore it (frame inputs)")
    p.add_argument("--no-resume", action="store_true",
                   help="a session folder: ignore a checkpoint of an interrupted run and "
                        "start over")


def _check_stack(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    missing = [flag for flag, v in (("--maker", args.maker), ("--model", args.model),
                                    ("--iso", args.iso)) if v in (None, "")]
    if args.darktable and missing:
        parser.error(f"stack --darktable needs {', '.join(missing)}")


@dataclasses.dataclass
class Source:
    """What a stack argument names, resolved before any work: frames, a session or a result."""

    name: str
    inputs: list[Path]
    frames: list[Path] = dataclasses.field(default_factory=list)
    session: Session | None = None
    result: StackNLF | NLF | None = None


@dataclasses.dataclass
class Measured:
    """A stack measurement, with what measuring a session gave besides."""

    stack: StackNLF | NLF
    session: SessionResult | None = None


def source(inputs: list[Path], ctx: Context, *, allow_nlf: bool = False) -> Source:
    """Resolve the stack inputs (a saved JSON, a session folder or frame files); no work."""
    ctx.protect += inputs
    one = inputs[0]
    if len(inputs) == 1 and one.suffix.lower() == ".json" and one.is_file():
        with about(one):
            st = report.load_result(one)
        if not isinstance(st, (StackNLF, NLF) if allow_nlf else StackNLF):
            what = "a stack measurement or a known NLF" if allow_nlf else "a stack measurement"
            msg = f"{one} holds a {type(st).__name__}, not {what}"
            raise InvalidInputError(msg)
        return Source(one.stem.removesuffix(".stack"), inputs, result=st)
    if len(inputs) == 1 and one.is_dir():
        if (one / "session.toml").is_file():
            with about(one):
                sess = load_session(one)
            ctx.protect += sess.frames
            return Source(sess.name, inputs, _distinct(list(sess.frames)), session=sess)
        frames = sorted(p for p in one.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if len(frames) < 2:
            msg = f"{one}: found {len(frames)} image files; a stack needs at least 2 frames"
            raise ReadError(msg)
        ctx.protect += frames
        return Source(one.name, inputs, _distinct(frames))
    for p in inputs:
        if p.is_dir():
            msg = f"{p} is a directory; give one session directory or several frame files"
            raise InvalidInputError(msg)
    return Source(one.stem, inputs, _distinct(inputs))


def _distinct(frames: list[Path]) -> list[Path]:
    """Refuse a frame file given twice (by another name too): a stack needs distinct exposures."""
    seen: dict[Any, int] = {}
    for k, p in enumerate(frames):
        try:
            st = p.stat()
            key: Any = (st.st_dev, st.st_ino)
        except OSError:
            key = str(p)
        if key in seen:
            j = seen[key]
            same = "" if frames[j] == p else f" ({frames[j]})"
            msg = (f"{p} is given twice, as frame {j}{same} and frame {k}: a stack measures "
                   "noise between repeated exposures; remove the duplicate")
            raise InvalidInputError(msg)
        seen[key] = k
    return frames


def measure(src: Source, args: argparse.Namespace, ctx: Context, *,
            write_session: bool, checkpoint: Path | None = None) -> Measured:
    """Measure the source's StackNLF (or return the saved one).

    A session's checkpoint is ``checkpoint`` (None: none, and no resuming).
    """
    given = {k: v for k, v in (("registration", args.registration), ("drift", args.drift))
             if v is not None}
    if src.result is not None:
        return Measured(src.result)
    if src.session is not None:
        if given:
            msg = ("--registration and --drift apply to frame inputs; a session sets them "
                   "in its session.toml ([stack] registration = ..., drift = ...)")
            raise InvalidInputError(msg)
        resume = not args.no_resume and checkpoint is not None
        if resume and checkpoint is not None:
            _say_where_it_resumes(src.session, checkpoint, ctx)
        with about(src.inputs[0]):
            res = measure_session(src.inputs[0], progress=ctx.show_progress(),
                                  write=write_session, resume=resume, checkpoint=checkpoint)
        ctx.written += res.written
        return Measured(res.stack, res)
    paths = src.frames
    with about(paths[0].parent if len(paths) > 1 else paths[0]):
        return Measured(measure_stack_nlf(read_stack(paths, bit_depth=args.bit_depth,
                                                      raw_mode=args.raw_mode),
                                           StackOptions(**given), progress=ctx.show_progress()))


def _say_where_it_resumes(session: Session, checkpoint: Path, ctx: Context) -> None:
    """Name the frame an interrupted run resumes from; refuse a checkpoint of another run."""
    with about(session.path):
        progress = read_progress(checkpoint)
    if progress is None:
        return
    if not progress.matches(session.frames, session.measure):
        msg = (f"{checkpoint} is the checkpoint of another run (other frames or settings); "
               "pass --no-resume to start over")
        raise InvalidInputError(msg)
    second = " (second pass)" if progress.pass_no > 1 else ""
    ctx.info(f"{session.name}: resuming from frame {progress.n_done} of {len(session.frames)}"
             f"{second} (pass --no-resume to start over)")


def run_stack(args: argparse.Namespace, ctx: Context) -> int:
    """Run ``camnoise stack``."""
    src = source([Path(p) for p in args.inputs], ctx)
    name = src.name
    into = src.session if src.session is not None and not args.out else None
    out = None if args.no_write else into.path / "results" if into else ctx.out_dir()
    if out is not None and out.exists() and not out.is_dir():
        msg = f"{out} exists and is not a directory; remove it or pass --out"
        raise InvalidInputError(msg)
    if out is not None:
        ctx.plan([out / f"{name}.{k}" for k in ("stack.json", "stack.png", "report.html",
                                                "emva.png")]
                 + ([out / f"{name}.dng_noiseprofile.json"] if args.dng else [])
                 + ([out / "noiseprofiles.json"] if args.darktable else [])
                 + ([out / "nlf.json", out / "nlf.png"] if into else []))
    # an interrupted session resumes from a checkpoint kept with the outputs
    ckpt = (None if out is None or src.session is None else
            src.session.path / DEFAULT_CHECKPOINT if into else out / f".{name}.checkpoint.npz")
    m = measure(src, args, ctx, write_session=out is not None and into is not None,
                checkpoint=ckpt)
    st = cast(StackNLF, m.stack)  # _source took a stack measurement only
    truth = m.session.truth if m.session is not None else None
    emva = m.session.emva if m.session is not None else None
    full_scale = report.full_scale_of(st.meta)
    sec = report.result_section(st, f"{name}: stack NLF", name=name, truth=truth,
                                rows=args.rows, figures=out is not None, full_scale=full_scale)
    sections, profiles = [sec], []
    extra: dict[str, Any] = {}
    files: dict[Path, Any] = {}
    written = m.session.written if m.session is not None else ()
    if into is not None and out is not None and out / "nlf.png" not in written:
        # The session's own figure, beside the results/nlf.json measure_session wrote.
        files[out / "nlf.png"] = report.plot_stack_vs_single(
            st, truth, title=f"{into.name}: stack NLF", full_scale=full_scale)
    if m.session is not None:
        extra.update(session=m.session.session.describe(), summary=m.session.summary)
        if truth is not None:
            extra["truth"] = truth
        sections.append(report.Section("Session summary", details=(report.Section(
            "What the session measured", tables=(report.Table(("entry", "value"), tuple(
                tuple(line.split(": ", 1))
                for line in tables.summary_lines(m.session.summary, indent=""))),)),)))
        if emva is not None:
            sections.insert(1, report.emva_section(emva, figures=out is not None))
            extra["emva"] = emva.to_dict()
    if args.dng or args.darktable:
        raw = (m.session.session.kind == "raw" if m.session is not None else
               all(p.suffix.lower() in RAW_SUFFIXES for p in src.inputs))
        if not raw:
            warnings.warn(f"{name}: the profile model is linear in *raw* signal; these frames "
                          "are not declared raw (session kind 'raw' or camera raw files), so "
                          "the fit describes processed data", CamnoiseWarning, stacklevel=1)
        with about(name):
            prof = stack_profile(st, iso=args.iso, maker=args.maker or "",
                                 model=args.model or "", comment=f"camnoise stack {name}")
        if args.dng:
            doc = prof.dng_document()
            extra["dng_noise_profile"] = doc
            profiles.append(("DNG NoiseProfile", f"{name}.dng_noiseprofile.json", doc))
            if out is not None:
                files[out / f"{name}.dng_noiseprofile.json"] = doc
        if args.darktable:
            doc = prof.darktable_document()
            extra["darktable"] = doc
            profiles.append(("darktable", "noiseprofiles.json", doc))
            if out is not None:
                files[out / "noiseprofiles.json"] = doc
    document = report.make_document("stack", st, inputs=src.inputs, command=ctx.argv,
                                    method="stack", params={"n_frames": st.n_frames},
                                    extra=extra)
    if profiles:
        sections.insert(1, report.profile_section(profiles))
    text = "\n\n".join(s.table or report.as_text(s) for s in sections)
    if out is not None:
        files[out / f"{name}.stack.json"] = document
        for kind, png in (kv for s in sections for kv in report.figures_of(s).items()):
            files[out / f"{name}.{kind}.png"] = png
        files[out / f"{name}.report.html"] = report.render_html(
            f"camnoise: stack measurement {name}", sections, meta={"frames": st.n_frames})
    return ctx.emit(Output(document, text, files))
