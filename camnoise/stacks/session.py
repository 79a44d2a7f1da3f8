"""Calibration sessions: a folder with ``session.toml``, measured into ``results/nlf.json``.

A session holds ``session.toml`` (frames globs or an ``emva`` descriptor, ``[measure]``
options, ``[truth]``) and a ``MANIFEST``; format: ``calib_sessions/README.md``.  Long
stacks resume from ``results/.checkpoint.npz``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from camnoise._atomic import atomic_write_json, atomic_write_text
from camnoise._registry import parse_registry, sha256_file
from camnoise._typing import PathLike
from camnoise.errors import CamnoiseWarning, InvalidInputError, ReadError
from camnoise.model.crf import as_crf
from camnoise.model.simulate import DEMOSAIC_FACTORS
from camnoise.nlf import N_BINS, NLF, SCHEMA_VERSION, StackNLF, bin_centers, bin_index, jsonable
from camnoise.stacks.emva import EMVAResult, measure_emva, read_emva_descriptor
from camnoise.stacks.measure import measure_stack_nlf
from camnoise.stacks.options import StackOptions
from camnoise.stacks.session_frames import SessionFrames, glob_frames

__all__ = [
    "DEFAULT_CHECKPOINT",
    "SESSION_SCHEMA",
    "Session",
    "SessionResult",
    "load_manifest",
    "load_session",
    "measure_session",
    "write_manifest",
]

SESSION_SCHEMA = "camnoise.stacks.session-result"
#: Where :func:`measure_session` keeps its checkpoint, relative to the session folder.
DEFAULT_CHECKPOINT = Path("results") / ".checkpoint.npz"
_KINDS = ("raw", "processed")


@dataclass(frozen=True)
class Session:
    """A parsed ``session.toml`` of the folder ``path``.

    ``frames`` are the frame files in glob order, ``emva`` the EMVA 1288 descriptor,
    ``measure`` the ``[measure]`` options, ``truth`` the true NLF's parameters, if known.
    """

    path: Path
    name: str
    camera: str = ""
    lens: str = ""
    kind: str = "processed"
    notes: str = ""
    iso: float | None = None
    exposure: float | None = None
    frames: tuple[Path, ...] = ()
    emva: Path | None = None
    data_root: Path | None = None
    bit_depth: int | None = None
    measure: StackOptions = field(default_factory=StackOptions)
    truth: dict[str, Any] = field(default_factory=dict)

    def describe(self) -> dict[str, Any]:
        """JSON-compatible description (paths relative to the session)."""
        return {
            **{k: getattr(self, k) for k in ("name", "camera", "lens", "kind", "iso", "exposure",
                                             "notes")},
            "n_frames": len(self.frames),
            "emva": None if self.emva is None else _rel(self.emva, self.path),
            "bit_depth": self.bit_depth, "measure": self.measure.to_dict(),
            "truth": dict(self.truth),
        }


@dataclass(frozen=True, eq=False)
class SessionResult:
    """What :func:`measure_session` measured and wrote.

    ``stack`` is the temporal NLF (per bright step for EMVA), ``emva`` the EMVA 1288
    figures, ``truth`` the true NLF if declared, ``summary``, ``written`` the files.
    """

    stack: StackNLF
    session: Session
    emva: EMVAResult | None = None
    truth: NLF | None = None
    summary: dict[str, Any] = field(default_factory=dict)
    written: tuple[Path, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """Return the ``results/nlf.json`` document (JSON-compatible)."""
        return jsonable({
            "schema": SESSION_SCHEMA,
            "schema_version": SCHEMA_VERSION,
            "session": self.session.describe(),
            "summary": self.summary,
            "stack": self.stack.to_dict(),
            "emva": None if self.emva is None else self.emva.to_dict(),
            "truth": None if self.truth is None else self.truth.to_dict(),
        })


def _rel(p: Path, base: Path) -> str:
    try:
        return os.path.relpath(p, base).replace(os.sep, "/")
    except ValueError:  # pragma: no cover - different drives on Windows
        return str(p)


def _data_root(folder: Path, declared: str | None) -> Path | None:
    env = os.environ.get("CAMNOISE_SHARED_DATA")
    if env:
        return Path(env)
    if declared:
        return (folder / declared).resolve()
    return None


def read_session_toml(path: PathLike) -> tuple[Path, Path, dict[str, Any]]:
    """Return ``(folder, toml, doc)``: a session folder, its ``session.toml``, the parsed TOML."""
    p = Path(path)
    folder = p.parent if p.name == "session.toml" else p
    toml = folder / "session.toml"
    if not toml.is_file():
        msg = f"{folder} is not a calibration session: no session.toml"
        raise ReadError(msg)
    try:
        doc = tomllib.loads(toml.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        msg = f"{toml}: invalid TOML ({exc})"
        raise ReadError(msg) from None
    return folder, toml, doc


def measure_options(toml: Path, table: Any) -> StackOptions:
    """Parse a ``[measure]`` table; an :class:`InvalidInputError` names ``toml``."""
    try:
        return StackOptions.from_dict(table)
    except InvalidInputError as exc:
        msg = f"{toml}: [measure]: {exc}"
        raise InvalidInputError(msg) from None


def load_session(path: PathLike) -> Session:
    """Read a session folder's (or its ``session.toml``'s) description.

    Raises
    ------
    ReadError
        No ``session.toml``, invalid TOML, or frames/descriptor not found.
    InvalidInputError
        Invalid entries (unknown kind or measure option, both or neither of
        ``frames`` and ``emva``).
    """
    folder, toml, doc = read_session_toml(path)
    s = doc.get("session", {})
    if not isinstance(s, dict):
        msg = f"{toml}: [session] must be a table"
        raise InvalidInputError(msg)
    kind = s.get("kind", "processed")
    if kind not in _KINDS:
        msg = f"{toml}: kind must be one of {_KINDS}, got {kind!r}"
        raise InvalidInputError(msg)
    table = doc.get("measure", {})
    if not isinstance(table, dict):
        msg = f"{toml}: [measure] must be a table of stack options"
        raise InvalidInputError(msg)
    measure = measure_options(toml, table)
    pats = s.get("frames")
    emva = s.get("emva")
    if (pats is None) == (emva is None):
        msg = f"{toml}: give exactly one of 'frames' (globs) or 'emva' (descriptor path)"
        raise InvalidInputError(msg)
    root = _data_root(folder, s.get("data_root"))
    frames: list[Path] = []
    emva_path = None
    if pats is not None:
        frames = glob_frames(folder, pats, str(toml),
                             hint=" (generated sessions: run their tool first, see README.md)")
    else:
        base = root if root is not None else folder
        emva_path = (base / str(emva)).resolve()
        if not emva_path.is_file():
            msg = (
                f"{toml}: EMVA descriptor {emva_path} not found (data_root {base}; set "
                "CAMNOISE_SHARED_DATA to the shared data folder)"
            )
            raise ReadError(msg)
    return Session(
        path=folder, name=str(s.get("name", folder.name)), camera=str(s.get("camera", "")),
        lens=str(s.get("lens", "")), kind=kind, notes=str(s.get("notes", "")),
        iso=_float(s.get("iso")), exposure=_float(s.get("exposure")), frames=tuple(frames),
        emva=emva_path, data_root=root,
        bit_depth=None if s.get("bit_depth") is None else int(s["bit_depth"]),
        measure=measure, truth=dict(doc.get("truth", {})),
    )


def _float(v: Any) -> float | None:
    return None if v is None else float(v)


# --------------------------------------------------------------------------- manifest
def load_manifest(path: PathLike) -> dict[str, str]:
    """Parse a ``MANIFEST`` (``name sha256`` per line); a malformed line raises ReadError."""
    return parse_registry(path, what="manifest")


def write_manifest(path: PathLike, files: list[Path], base: Path, *, header: str = "") -> Path:
    """Write a ``name sha256`` registry of ``files`` (names relative to ``base``), atomically."""
    lines = [f"# {line}" for line in header.splitlines()] if header else []
    lines += [f"{_rel(f, base)} {sha256_file(f)}" for f in files]
    return atomic_write_text(path, "\n".join(lines) + "\n")


def _verify(session: Session, files: list[Path], base: Path) -> None:
    """Check the files that the session's ``MANIFEST`` lists."""
    man = session.path / "MANIFEST"
    reg = load_manifest(man) if man.is_file() else {}
    for f in files:
        name = _rel(f, base)
        if name in reg and (got := sha256_file(f)) != reg[name]:
            msg = f"{f}: sha256 {got} does not match MANIFEST entry {name!r} ({reg[name]})"
            raise ReadError(msg)


# --------------------------------------------------------------------------- measuring
def measure_session(
    path: PathLike,
    *,
    progress: bool = False,
    resume: bool = True,
    verify: bool = True,
    write: bool = True,
    stop_after: int | None = None,
    checkpoint: PathLike | None = DEFAULT_CHECKPOINT,
) -> SessionResult:
    """Measure a calibration session and write ``results/nlf.json``.

    Parameters
    ----------
    path : str or Path
        The session folder.
    progress : bool
        Progress bar on stderr.
    resume : bool
        Continue from the checkpoint if an earlier run was interrupted.
    verify : bool
        Check the frames against the entries ``MANIFEST`` lists.
    write : bool
        Write ``results/nlf.json``.
    stop_after : int, optional
        Stop after this many frames, leaving the checkpoint (raises
        :class:`~camnoise.stacks.measure.StackInterrupted`).
    checkpoint : str or Path, optional
        Relative to the session folder unless absolute (default
        ``results/.checkpoint.npz``); None keeps none.

    Returns
    -------
    SessionResult

    Raises
    ------
    ReadError
        Missing or corrupt session files, frames or manifest mismatches.
    InvalidInputError, StackMismatchError
        From the stack measurement.
    """
    session = load_session(path)
    emva_res = None
    if session.emva is not None:
        desc = read_emva_descriptor(session.emva)
        if verify:
            files = [f for s in desc.steps for f in s.paths]
            _verify(session, [session.emva, *files], session.data_root or session.path)
        emva_res = measure_emva(desc, progress=progress)
        stack = _emva_stack(emva_res, session)
    else:
        if verify:
            _verify(session, list(session.frames), session.path)
        frames = SessionFrames(session.frames, session.bit_depth, session.kind)
        stack = _with_meta(measure_stack_nlf(
            frames, session.measure, progress=progress,
            checkpoint=None if checkpoint is None else session.path / checkpoint,
            resume=resume, stop_after=stop_after,
        ), session)
    truth = _truth(session, stack)
    summary = _summary(stack, truth, emva_res)
    res = SessionResult(stack, session, emva_res, truth, summary)
    if not write:
        return res
    path = atomic_write_json(session.path / "results" / "nlf.json", res.to_dict())
    return dataclasses.replace(res, written=(path,))


def _with_meta(stack: StackNLF, session: Session) -> StackNLF:
    meta = dict(stack.meta)
    meta["frames"] = [_rel(Path(f), session.path) for f in meta.get("frames", [])]
    meta.update(camera=session.camera, lens=session.lens, iso=session.iso,
                exposure=session.exposure, session=session.name)
    return dataclasses.replace(stack, meta=meta)


def _emva_stack(res: EMVAResult, session: Session) -> StackNLF:
    """Build a StackNLF from the EMVA pairs: each unsaturated bright step in its bin."""
    from scipy.special import chdtri  # inverse upper-tail χ² (heavy: imported when needed)

    full = res.full_scale
    n_pix = int(res.meta["width"] * res.meta["height"])
    sum_v = np.zeros(N_BINS)
    cnt = np.zeros(N_BINS, dtype=np.int64)
    steps = np.zeros(N_BINS, dtype=np.int64)
    means = np.concatenate([res.dark_mean[:1], res.mean[: res.saturation_index + 1]])
    vars_ = np.concatenate([res.dark_var[:1], res.var[: res.saturation_index + 1]])
    for m, v in zip(means, vars_, strict=True):
        b = int(bin_index(np.array(m / full)))
        sum_v[b] += v * n_pix
        cnt[b] += n_pix
        steps[b] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        var = np.where(cnt > 0, sum_v / np.maximum(cnt, 1), np.nan) / full**2
        dof = cnt.astype(np.float64)  # one degree of freedom per pixel and pair
        lo = np.where(cnt > 0, np.sqrt(var * dof / chdtri(np.maximum(dof, 1), 0.025)), np.nan)
        hi = np.where(cnt > 0, np.sqrt(var * dof / chdtri(np.maximum(dof, 1), 0.975)), np.nan)
    sigma = np.sqrt(var)
    return StackNLF(
        bin_centers(), sigma[None], lo[None], hi[None], cnt[None], (cnt > 0)[None],
        channels=("Y",), n_frames=2, confidence=0.95,
        corrections={"source": "EMVA 1288 pairs (var(A-B)/2, dark pair of the first exposure "
                               "and bright pairs up to saturation)",
                     "steps_per_bin": steps.tolist()},
        meta={"camera": session.camera, "session": session.name, "bits": res.bits,
              "descriptor": _rel(Path(res.meta["descriptor"]), session.path),
              # the pairs above the dark offset: what a noise profile fits (stack_points)
              "photon_transfer": {"Y": res.photon_transfer_points().to_dict()}},
    )


def _truth(session: Session, stack: StackNLF) -> NLF | None:
    """Return the simulator's NLF as a stack sees it: σ against the *mean* noisy intensity.

    ``[truth] nlf`` names the file ``camnoise simulate`` wrote
    (:func:`camnoise.model.stack_truth.stack_truth`); else the smooth-region curve.
    """
    t = session.truth
    if not t:
        return None
    if t.get("nlf"):
        path = session.path / str(t["nlf"])
        try:
            nlf = NLF.from_dict(json.loads(path.read_text(encoding="utf-8")))
        except (OSError, ValueError) as exc:
            msg = f"{session.path / 'session.toml'}: [truth] nlf {path}: {exc}"
            raise ReadError(msg) from None
        n = nlf.params.get("n_frames")
        if n is not None and int(n) != stack.n_frames:
            warnings.warn(f"{session.name}: the true NLF is of a stack of {n} frames, this one "
                          f"has {stack.n_frames}", CamnoiseWarning, stacklevel=3)
        return nlf
    f = as_crf(t["crf"])
    ss, sc = float(t["sigma_s"]), float(t["sigma_c"])
    L = np.linspace(0.0, 1.0, 4097)
    z = np.linspace(-8.0, 8.0, 1601)
    w = np.exp(-0.5 * z * z)
    w /= w.sum()
    s = np.sqrt(L * ss * ss + sc * sc)
    y = f.forward(np.clip(L[:, None] + s[:, None] * z[None, :], 0.0, 1.0))
    mu = y @ w
    tau = np.sqrt(np.maximum((y * y) @ w - mu * mu, 0.0))
    order = np.argsort(mu, kind="stable")
    x = bin_centers()
    base = np.interp(x, mu[order], tau[order])
    C = len(stack.channels)
    factors = np.asarray(DEMOSAIC_FACTORS, np.float64)[:C] if t.get("demosaic") else np.ones(C)
    sigma = factors[:, None] * base[None, :]
    return NLF(x, sigma, np.ones_like(sigma, dtype=bool), channels=stack.channels,
               method="true", params={**t, "abscissa": "mean intensity"})


def _summary(stack: StackNLF, truth: NLF | None, emva: EMVAResult | None) -> dict[str, Any]:
    out: dict[str, Any] = {
        "n_frames": stack.n_frames,
        "channels": list(stack.channels),
        "valid_bins": [int(v) for v in stack.valid.sum(axis=1)],
        "median_sigma": [float(np.nanmedian(stack.sigma[c][stack.valid[c]]))
                         if stack.valid[c].any() else None for c in range(len(stack.channels))],
    }
    if truth is not None:
        v = stack.valid & truth.valid[: len(stack.channels)]
        tr = truth.sigma[: len(stack.channels)]
        inside = (stack.lower <= tr) & (tr <= stack.upper) & v
        rel = np.abs(stack.sigma - tr) / np.where(tr > 0, tr, np.nan)
        out["truth_coverage"] = float(inside.sum() / max(v.sum(), 1))
        out["truth_median_rel_error"] = (float(np.nanmedian(np.where(v, rel, np.nan)))
                                         if v.any() else None)
    if emva is not None:
        out["emva"] = {k: getattr(emva, k) for k in (
            "K", "sigma_y_dark", "sigma_d", "u_e_sat", "quantum_efficiency", "dsnu_dn",
            "prnu_percent")}
    return out
