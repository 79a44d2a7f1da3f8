"""``camnoise profile``: a camera's noise profile from a series session or from raw photos."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from camnoise._argtypes import positive_float
from camnoise.cli._common import add_command
from camnoise.cli._context import Context, Output, about
from camnoise.errors import InvalidInputError
from camnoise.io.readers import read_raw
from camnoise.outputs.consumers import darktable_verify
from camnoise.outputs.profile import (
    CameraProfile,
    camera_profile,
    check_dng_camera,
    write_camera_profile,
)
from camnoise.outputs.ptc_report import format_series_table, plot_series
from camnoise.outputs.rawprofile import format_raw_table, raw_profile
from camnoise.single.estimate import estimate_nlf
from camnoise.stacks.series_session import load_series_session, measure_series_session

__all__ = ["add_parser", "run_profile"]


def add_parser(subparsers: Any, name: str, help_: str) -> None:
    """Add ``profile`` to the top-level parser's sub-commands."""
    p = add_command(subparsers, name, help_, run_profile)
    p.add_argument("inputs", nargs="+", metavar="SESSION_DIR | RAW",
                   help="series session ([series] in session.toml), an EMVA 1288 session, or "
                        "raw photos of one camera (any scenes; grouped by EXIF ISO)")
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
    p.add_argument("--iso", type=positive_float, default=None,
                   help="raw photos: their ISO where the files do not record it")


def run_profile(args: argparse.Namespace, ctx: Context) -> int:
    """Measure the series (or the raw photos), fit per ISO and plane, write the profiles."""
    if len(args.inputs) > 1 or not Path(args.inputs[0]).is_dir():
        return _run_raw(args, ctx)
    folder = Path(args.inputs[0])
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
    files = {out / "photon_transfer.png": plot_series(result, title=ss.name)} if out else {}
    return _emit(ctx, args, profile, document, text, files, args.dng, out)


def _emit(ctx: Context, args: argparse.Namespace, profile: CameraProfile,
          document: dict[str, Any], text: str, files: dict[Path, Any], dng: Any,
          out: Path | None) -> int:
    """Add the profile's files (darktable, DNG) and the darktable check; emit the output."""
    status = 0
    if args.check_consumers:
        verdict = darktable_verify(profile.darktable_document())
        document["darktable"] = {"ok": verdict.ok, "n_profiles": verdict.n_profiles,
                                 "errors": list(verdict.errors)}
        text += (f"\ndarktable: {'accepted' if verdict.ok else 'REJECTED'} "
                 f"({verdict.n_profiles} profiles)")
        status = 0 if verdict.ok else 1
    if out is not None:
        files = {out / "noiseprofiles.json": lambda path, protect: write_camera_profile(
            profile, path.parent, dng_template=dng, protect=protect), **files}
    return ctx.emit(Output(document, text, files, status=status))


def _run_raw(args: argparse.Namespace, ctx: Context) -> int:
    """Estimate each raw photo, combine the shots of an ISO, write the profile."""
    paths = [Path(p) for p in args.inputs]
    ctx.protect += paths + ([Path(args.dng)] if args.dng else [])
    out = None if args.no_write else ctx.out_dir()
    shots, cameras = [], set()
    for path in ctx.bar(paths, total=len(paths), desc="profile"):
        with about(path):
            frame = read_raw(path)
            iso = args.iso or frame.meta.get("iso")
            if not iso:
                msg = f"{path.name} records no ISO: pass --iso"
                raise InvalidInputError(msg)
            nlf = estimate_nlf(frame, rng=args.seed)
        m = frame.meta  # a DNG may name the camera only as "<maker> <model>"
        cam = m.get("camera", "").split(" ", 1) if not m.get("maker") else [m["maker"]]
        cameras.add((cam[0] or None, m.get("model") or (cam[1] if len(cam) > 1 else None)))
        shots.append((path.name, float(iso), nlf.fit, nlf.params["raw"]))
    maker = args.maker or next(iter(cameras))[0]
    model = args.model or next(iter(cameras))[1]
    if not maker or not model or (len(cameras) > 1 and not (args.maker and args.model)):
        msg = (f"the profile needs one camera's maker and model as darktable names them; the "
               f"files give {sorted(str(c) for c in cameras)}: pass --maker and --model")
        raise InvalidInputError(msg)
    if args.dng and out is not None and not args.force:
        check_dng_camera(args.dng, maker, model)
    profile, per_iso = raw_profile(shots, maker=maker, model=model)
    text = "\n\n".join(format_raw_table(r["combined"], title=f"{maker} {model}, ISO {iso}: "
                                        f"{len(r['shots'])} raw photo(s)", disagree=r["disagree"])
                       for iso, r in per_iso.items())
    document = {"command": "profile", "inputs": [str(p) for p in paths], "iso": per_iso,
                "profile": profile.to_dict()}
    dng = args.dng or next((p for p in paths if p.suffix.lower() == ".dng"), None)
    return _emit(ctx, args, profile, document, text, {}, dng, out)
