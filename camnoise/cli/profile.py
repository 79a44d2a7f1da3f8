"""``camnoise profile``: a camera's noise profile from a photon-transfer series session."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from camnoise.cli._common import add_command
from camnoise.cli._context import Context, Output, about
from camnoise.errors import InvalidInputError
from camnoise.outputs.consumers import darktable_verify
from camnoise.outputs.profile import camera_profile, check_dng_camera, write_camera_profile
from camnoise.outputs.ptc_report import format_series_table, plot_series
from camnoise.stacks.series_session import load_series_session, measure_series_session

__all__ = ["add_parser", "run_profile"]


def add_parser(subparsers: Any, name: str, help_: str) -> None:
    """Add ``profile`` to the top-level parser's sub-commands."""
    p = add_command(subparsers, name, help_, run_profile)
    p.add_argument("session", metavar="SESSION_DIR",
                   help="series session ([series] in session.toml) or an EMVA 1288 session")
    p.add_argument("--maker", help="camera maker as in the raw files' EXIF (default: session)")
    p.add_argument("--model", help="camera model as in the raw files' EXIF (default: session)")
    p.add_argument("--dng", metavar="DNG",
                   help="also write a copy of this DNG per ISO with the NoiseProfile tag set "
                        "(needs exiftool; the file itself is only read); refused when "
                        "its make/model are not the session's camera")
    p.add_argument("--force", action="store_true",
                   help="write the --dng copies even when the DNG is of another camera")
    p.add_argument("--check", action="store_true", dest="check_consumers",
                   help="load the noiseprofiles.json in darktable-cli and report its verdict")


def run_profile(args: argparse.Namespace, ctx: Context) -> int:
    """Measure the series, fit per ISO and plane, write the profiles and the report."""
    folder = Path(args.session)
    ctx.protect.append(folder)
    out = None if args.no_write else ctx.out_dir()
    with about(folder):
        ss = load_series_session(folder)
        ctx.protect += [Path(f) for s in ss.stacks for f in s.frames]
        if ss.emva is not None:
            ctx.protect.append(ss.emva)
    maker = args.maker or ss.maker
    model = args.model or ss.model or ss.camera
    if not maker or not model:
        msg = (f"{folder}: the profile needs the camera maker and model as the raw files' EXIF "
               "has them: set maker/model in [session] or pass --maker/--model")
        raise InvalidInputError(msg)
    if args.dng:
        ctx.protect.append(Path(args.dng))
        if out is not None and not args.force:  # before the measurement, not after
            check_dng_camera(args.dng, maker, model)
    with about(folder):
        result = measure_series_session(ss, progress=ctx.show_progress())
    profile = camera_profile(result.colours, maker=maker, model=model,
                             comment=f"camnoise profile of session {ss.name}")
    text = format_series_table(result, title=f"{ss.name}: photon transfer ({maker} {model})")
    document: dict[str, Any] = {"command": "profile", "session": ss.name,
                                "series": result.to_dict(), "profile": profile.to_dict()}
    status = 0
    if args.check_consumers:
        verdict = darktable_verify(profile.darktable_document())
        document["darktable"] = {"ok": verdict.ok, "n_profiles": verdict.n_profiles,
                                 "errors": list(verdict.errors)}
        text += (f"\ndarktable: {'accepted' if verdict.ok else 'REJECTED'} "
                 f"({verdict.n_profiles} profiles)")
        status = 0 if verdict.ok else 1
    files: dict[Path, Any] = {}
    if out is not None:
        files[out / "noiseprofiles.json"] = lambda path, protect: write_camera_profile(
            profile, path.parent, dng_template=args.dng, protect=protect)
        files[out / "photon_transfer.png"] = plot_series(result, title=ss.name)
    return ctx.emit(Output(document, text, files, status=status))
