"""The programs that read camnoise's profiles: darktable and exiftool.

:func:`darktable_verify` has darktable load a ``noiseprofiles.json``;
:func:`write_dng_noise_profile` / :func:`read_dng_noise_profile` set and read the DNG
``NoiseProfile`` tag with exiftool (on a *copy*).  Both optional: :func:`find_tool`.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from camnoise._atomic import atomic_path, check_output_path
from camnoise._typing import PathLike
from camnoise.errors import InvalidInputError, ReadError

__all__ = ["DarktableVerdict", "darktable_verify", "dng_camera", "find_tool",
           "read_dng_noise_profile", "write_dng_noise_profile"]

_DT_DONE = re.compile(r"verifying noiseprofile completed")
_DT_MODEL = re.compile(r"\[noiseprofile\] found (\d+) profiles$", re.MULTILINE)
_DT_ERROR = re.compile(r"\[noiseprofile\] error: (.*)")


def find_tool(name: str) -> str | None:
    """Path of an installed program (``darktable-cli``, ``exiftool``), or None."""
    return shutil.which(name)


@dataclass(frozen=True)
class DarktableVerdict:
    """What darktable said about a noise-profile file.

    ``n_profiles`` sums its per-model "found N profiles" lines (its "total" line
    counts models); 0 when it rejected the file.
    """

    ok: bool
    n_profiles: int
    errors: tuple[str, ...]
    log: str


def darktable_verify(profiles: PathLike | dict[str, Any], *,
                     timeout: float = 300.0) -> DarktableVerdict:
    """Have darktable load and verify a ``noiseprofiles.json`` (a file, or its document).

    darktable-cli exports a tiny PNG in a throw-away configuration directory;
    the ``[noiseprofile]`` lines of its log carry the verdict.
    """
    exe = _need("darktable-cli", "darktable")
    from PIL import Image

    with tempfile.TemporaryDirectory(prefix="camnoise-dt-") as tmp:
        t = Path(tmp)
        if isinstance(profiles, dict):
            src = t / "noiseprofiles.json"
            src.write_text(json.dumps(profiles, indent=2), encoding="utf-8")
        else:
            src = Path(profiles).resolve()
            if not src.is_file():
                msg = f"{src}: no such noise-profile file"
                raise ReadError(msg)
        img = t / "probe.png"
        Image.fromarray(np.full((16, 16, 3), 128, np.uint8)).save(img)
        cmd = [exe, str(img), str(t / "out.jpg"), "--core", "--noiseprofiles", str(src), "-d",
               "control", "--configdir", str(t / "config"), "--cachedir", str(t / "cache")]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                              check=False, cwd=t)
    text = proc.stdout + proc.stderr
    lines = [ln.strip() for ln in text.splitlines() if "noiseprofile" in ln]
    log = "\n".join(lines)
    if not lines:
        msg = f"darktable-cli printed no noise-profile verification (exit {proc.returncode})"
        raise ReadError(msg)
    errors = tuple(m.group(1).strip() for m in _DT_ERROR.finditer(text))
    ok = bool(_DT_DONE.search(text)) and not errors
    n = sum(int(m.group(1)) for m in _DT_MODEL.finditer(text)) if ok else 0
    return DarktableVerdict(ok, n, errors, log)


def write_dng_noise_profile(source: PathLike, dest: PathLike, values: Sequence[float], *,
                            protect: Sequence[PathLike] = ()) -> Path:
    """Write ``NoiseProfile`` (S0 O0 S1 O1 …) into a copy of a DNG with exiftool.

    The source is only read; the tagged copy is renamed onto ``dest``.
    """
    exe = _need("exiftool", "libimage-exiftool-perl")
    vals = [float(v) for v in values]
    if not vals or len(vals) % 2 or not all(v == v and abs(v) != float("inf") for v in vals):
        msg = f"NoiseProfile needs pairs of finite numbers (S, O) per plane; got {values!r}"
        raise InvalidInputError(msg)
    if any(v < 0 for v in vals[1::2]) or any(v <= 0 for v in vals[0::2]):
        msg = f"NoiseProfile needs S > 0 and O >= 0 in every plane; got {vals}"
        raise InvalidInputError(msg)
    src = Path(source)
    if not src.is_file():
        msg = f"{src}: no such DNG file"
        raise ReadError(msg)
    out = check_output_path(dest, (src, *protect))
    arg = " ".join(f"{v:.9g}" for v in vals)
    with atomic_path(out, protect=(src, *protect)) as tmp:
        shutil.copyfile(src, tmp)
        tmp.chmod(0o600)  # the copy of a read-only source must be writable
        # exiftool's default place is the raw SubIFD; a DNG whose raw image is IFD0 has none,
        # and then the tag goes into IFD0 (the DNG spec: the IFD of the raw data).
        for tag in ("NoiseProfile", "IFD0:NoiseProfile"):
            _run_exiftool(exe, ["-q", "-m", "-overwrite_original", f"-{tag}={arg}", str(tmp)],
                          f"write {tag} into a copy of {src}")
            if read_dng_noise_profile(tmp):
                break
        else:
            msg = f"exiftool wrote no NoiseProfile into a copy of {src} (is it a DNG?)"
            raise ReadError(msg)
    return out


def read_dng_noise_profile(path: PathLike) -> tuple[float, ...]:
    """Read the ``NoiseProfile`` tag with exiftool (empty when the file has none)."""
    exe = _need("exiftool", "libimage-exiftool-perl")
    out = _run_exiftool(exe, ["-n", "-s3", "-NoiseProfile", str(path)], f"read {path}")
    return tuple(float(v) for v in out.split())


def dng_camera(path: PathLike) -> tuple[str, str]:
    """Read a DNG's EXIF ``Make`` and ``Model`` (or ``UniqueCameraModel``) with exiftool."""
    exe = _need("exiftool", "libimage-exiftool-perl")
    if not Path(path).is_file():
        msg = f"{path}: no such DNG file"
        raise ReadError(msg)
    out = _run_exiftool(exe, ["-j", "-Make", "-Model", "-UniqueCameraModel", str(path)],
                        f"read {path}")
    try:
        tags = json.loads(out)[0]
    except (ValueError, IndexError, KeyError):
        tags = {}
    model = tags.get("Model") or tags.get("UniqueCameraModel") or ""
    return str(tags.get("Make") or ""), str(model)


def _need(name: str, package: str) -> str:
    """Return the path of program ``name``; a ReadError naming its Debian package if absent."""
    exe = find_tool(name)
    if exe is None:
        msg = f"{name} not found; install the Debian package '{package}'"
        raise ReadError(msg)
    return exe


def _run_exiftool(exe: str, args: list[str], what: str) -> str:
    """Run exiftool with ``args``; its stdout, or a ReadError saying it could not ``what``."""
    proc = subprocess.run([exe, *args], capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        msg = f"exiftool could not {what}: {proc.stderr}"
        raise ReadError(msg)
    return proc.stdout
