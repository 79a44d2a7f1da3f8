"""``camnoise profile``: a camera's noise profile from a photon-transfer series session."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from camnoise.cli._common import _about, _Ctx, add_command

__all__ = ["add_parser", "run_profile"]


def add_parser(subparsers: Any) -> None:
    """Add ``profile`` to the top-level parser's sub-commands."""
    p = add_command(
        subparsers,
        "profile",
        "camera noise profile from a photon-transfer series (all ISOs): darktable "
        "noiseprofiles.json, DNG NoiseProfile per ISO, EMVA-style report",
        run_profile,
    )
    p.add_argument("session", metavar="SESSION_DIR",
                   help="series session ([series] in session.toml) or an EMVA 1288 session")
    p.add_argument("--maker", help="camera maker as in the raw files' EXIF (default: session)")
    p.add_argument("--model", help="camera model as in the raw files' EXIF (default: session)")
    p.add_argument("--dng", metavar="DNG",
                   help="also write a copy of this DNG per ISO with the NoiseProfile tag set "
                        "(needs exiftool; the file itself is only read)")
    p.add_argument("--check", action="store_true", dest="check_consumers",
                   help="load the written noiseprofiles.json in darktable-cli and report its "
                        "verdict")


def run_profile(args: argparse.Namespace, ctx: _Ctx) -> int:
    """Measure the series, fit per ISO and plane, write the profiles and the report."""
    from camnoise.errors import InvalidInputError
    from camnoise.outputs.profile import camera_profile, write_camera_profile
    from camnoise.outputs.ptc_report import format_series_table, plot_series
    from camnoise.stacks.series_session import load_series_session, measure_series_session

    folder = Path(args.session)
    ctx.protect.append(folder)
    with _about(folder):
        ss = load_series_session(folder)
        ctx.protect += [Path(f) for s in ss.stacks for f in s.frames]
        if ss.emva is not None:
            ctx.protect.append(ss.emva)
        result = measure_series_session(ss, progress=ctx.show_progress())
    maker = args.maker or ss.maker
    model = args.model or ss.model or ss.camera
    if not maker or not model:
        msg = (f"{folder}: the profile needs the camera maker and model as the raw files' EXIF "
               "has them: set maker/model in [session] or pass --maker/--model")
        raise InvalidInputError(msg)
    profile = camera_profile(result.colours, maker=maker, model=model,
                             comment=f"camnoise profile of session {ss.name}")
    if args.dng:
        ctx.protect.append(Path(args.dng))
    table = format_series_table(result, title=f"{ss.name}: photon transfer ({maker} {model})")
    document: dict[str, Any] = {
        "command": "profile",
        "session": ss.name,
        "series": result.to_dict(),
        "profile": profile.to_dict(),
    }
    if not args.no_write:
        out = ctx.out_dir()
        for p in write_camera_profile(profile, out, dng_template=args.dng, protect=ctx.protect):
            ctx.wrote(p)
        ctx.wrote(plot_series(result, out / "photon_transfer.png", title=f"{ss.name}",
                              protect=ctx.protect))
        if args.check_consumers:
            from camnoise.outputs.consumers import darktable_verify

            verdict = darktable_verify(out / "noiseprofiles.json")
            document["darktable"] = {"ok": verdict.ok, "n_profiles": verdict.n_profiles,
                                     "errors": list(verdict.errors)}
            table += (f"\ndarktable: {'accepted' if verdict.ok else 'REJECTED'} "
                      f"({verdict.n_profiles} profiles)")
            if not verdict.ok:
                ctx.finish(document, table)
                return 1
    ctx.finish(document, table)
    return 0
