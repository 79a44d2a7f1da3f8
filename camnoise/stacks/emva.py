"""EMVA 1288 photon transfer from a descriptor's pairs: gain K, dark noise, saturation, NLF.

References
----------
EMVA Standard 1288, "Standard for Characterization of Image Sensors and
Cameras", Release 3.0, European Machine Vision Association (2010).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from camnoise._typing import PathLike
from camnoise.errors import EstimationError, InvalidInputError, ReadError
from camnoise.io.readers import read_image, read_stack
from camnoise.nlf import NLF, bin_centers, jsonable
from camnoise.stacks.measure import measure_stack_nlf
from camnoise.stacks.options import StackOptions
from camnoise.stacks.ptc import PTCPoints

__all__ = [
    "EMVADescriptor",
    "EMVAResult",
    "EMVAStep",
    "measure_emva",
    "pair_statistics",
    "read_emva_descriptor",
]

FIT_MAX = 0.7  # EMVA 1288: the fits end at 70 % of the dark-corrected saturation signal


@dataclass(frozen=True)
class EMVAStep:
    """One measurement point of a descriptor.

    ``kind`` is "bright" or "dark"; ``photons`` the mean photons per pixel (0
    when dark); ``paths`` the images (2 for a pair, more for a spatial stack).
    """

    kind: str
    exposure_ns: float
    photons: float
    paths: tuple[Path, ...]


@dataclass(frozen=True)
class EMVADescriptor:
    """A parsed ``EMVA1288_Data.txt``: bits, size (``n`` line), version, steps in file order."""

    path: Path
    bits: int
    width: int
    height: int
    version: str | None
    steps: tuple[EMVAStep, ...]

    def pairs(self, kind: str) -> list[EMVAStep]:
        """Temporal pairs (steps of exactly two images) of ``kind``."""
        return [s for s in self.steps if s.kind == kind and len(s.paths) == 2]

    def stacks(self, kind: str) -> list[EMVAStep]:
        """Spatial stacks (steps of more than two images) of ``kind``."""
        return [s for s in self.steps if s.kind == kind and len(s.paths) > 2]


def read_emva_descriptor(path: PathLike) -> EMVADescriptor:
    """Parse an EMVA 1288 descriptor file (``EMVA1288_Data.txt``).

    Lines: ``v <version>``, ``n <bits> <width> <height>``, ``b <exposure ns>
    <photons>`` or ``d <exposure ns>`` followed by ``i <image path>`` lines
    (relative to the descriptor; Windows backslashes accepted); ``#`` comments.

    Raises
    ------
    ReadError
        Missing file, or a malformed line (the message gives the line number).
    """
    p = Path(path)
    if not p.is_file():
        msg = f"cannot read EMVA descriptor {p}: no such file"
        raise ReadError(msg)
    base = p.parent
    bits = width = height = None
    version = None
    steps: list[EMVAStep] = []
    cur: dict[str, Any] | None = None

    def close() -> None:
        if cur is None:
            return
        if len(cur["paths"]) < 2:
            msg = (
                f"{p}:{cur['line']}: a measurement point needs at least 2 images, "
                f"got {len(cur['paths'])}"
            )
            raise ReadError(msg)
        steps.append(EMVAStep(cur["kind"], cur["exposure"], cur["photons"], tuple(cur["paths"])))

    with p.open(encoding="utf-8", errors="replace") as fh:
        for lineno, raw in enumerate(fh, 1):
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            tag, *rest = line.split(maxsplit=1)
            args = rest[0].split() if rest else []
            try:
                if tag == "v":
                    version = args[0] if args else None
                elif tag == "n":
                    bits, width, height = (int(v) for v in args[:3])
                elif tag in ("b", "d"):
                    close()
                    exposure = float(args[0])
                    photons = float(args[1]) if tag == "b" else 0.0
                    cur = {"kind": "bright" if tag == "b" else "dark", "exposure": exposure,
                           "photons": photons, "paths": [], "line": lineno}
                elif tag == "i":
                    if cur is None:
                        msg = f"{p}:{lineno}: image line before any 'b' or 'd' line"
                        raise ReadError(msg)
                    rel = rest[0].strip().replace("\\", "/")
                    cur["paths"].append(base / rel)
                else:
                    msg = f"{p}:{lineno}: unknown line type {tag!r}"
                    raise ReadError(msg)
            except (ValueError, IndexError):
                msg = f"{p}:{lineno}: malformed line {line!r}"
                raise ReadError(msg) from None
    close()
    if bits is None or width is None or height is None:
        msg = f"{p}: no 'n <bits> <width> <height>' line"
        raise ReadError(msg)
    if not steps:
        msg = f"{p}: no measurement points ('b'/'d' lines with images)"
        raise ReadError(msg)
    return EMVADescriptor(p, bits, width, height, version, tuple(steps))


def pair_statistics(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Mean (μ_A + μ_B)/2 and temporal variance var(A − B)/2 of a pair, DN (EMVA eq. 31-32)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        msg = f"pair frames differ in shape: {a.shape} vs {b.shape}"
        raise InvalidInputError(msg)
    d = a - b
    return float(0.5 * (a.mean() + b.mean())), float(np.mean((d - d.mean()) ** 2) / 2.0)


@dataclass(frozen=True, eq=False)
class EMVAResult:
    """EMVA 1288 temporal-noise results, in DN and electrons.

    Attributes
    ----------
    K, K_stderr : float
        System gain (DN/e⁻) and its standard error from the fit residuals.
    sigma_y_dark, sigma_d : float
        Temporal dark noise in DN and in e⁻.
    responsivity, quantum_efficiency : float
        R (DN per photon) and η = R / K (a fraction).
    saturation_index : int
        Index (into the bright steps sorted by photons) of the saturation point.
    u_y_sat, u_p_sat, u_e_sat : float
        Dark-corrected mean (DN), photons and capacity η μ_p.sat (e⁻) at saturation.
    fit_range : tuple of int
        First and last step index of the fits (inclusive).
    exposure_ns, photons, mean, var, dark_mean, dark_var : ndarray
        Per bright step: exposure, photons, μ_y, σ_y², and the dark pair's moments.
    bits : int
        Bit depth; full scale ``2**bits - 1`` DN.
    meta : dict
        Descriptor path, size, version.
    dsnu_dn, dsnu_e, prnu_percent : float or None
        DSNU (DN, e⁻) and PRNU (%, eq. 41) from the spatial stacks, when present.
    """

    K: float
    K_stderr: float
    sigma_y_dark: float
    sigma_d: float
    responsivity: float
    quantum_efficiency: float
    saturation_index: int
    u_y_sat: float
    u_p_sat: float
    u_e_sat: float
    fit_range: tuple[int, int]
    exposure_ns: np.ndarray
    photons: np.ndarray
    mean: np.ndarray
    var: np.ndarray
    dark_mean: np.ndarray
    dark_var: np.ndarray
    bits: int
    meta: dict[str, Any] = field(default_factory=dict)
    dsnu_dn: float | None = None
    dsnu_e: float | None = None
    prnu_percent: float | None = None

    def __post_init__(self) -> None:
        for name in ("exposure_ns", "photons", "mean", "var", "dark_mean", "dark_var"):
            a = np.array(getattr(self, name), dtype=np.float64)
            a.flags.writeable = False
            object.__setattr__(self, name, a)

    @property
    def full_scale(self) -> float:
        """``2**bits - 1`` DN."""
        return float(2**self.bits - 1)

    @property
    def dark_offset(self) -> float:
        """Mean dark level μ_y.dark (DN), averaged over the dark pairs."""
        return float(np.mean(self.dark_mean))

    def sigma_dn(self, mean_dn: Any) -> np.ndarray:
        """Implied temporal σ (DN) at mean level ``mean_dn`` (DN), by the photon transfer model."""
        m = np.asarray(mean_dn, dtype=np.float64)
        signal = np.maximum(m - self.dark_offset, 0.0)
        return np.sqrt(self.K * signal + self.sigma_y_dark**2)

    def to_nlf(self) -> NLF:
        """Return the photon-transfer NLF on the 256-bin grid, units of ``2**bits - 1``.

        Valid between the dark level and the saturation mean.
        """
        full = self.full_scale
        x = bin_centers()
        sig = self.sigma_dn(x * full) / full
        valid = (x * full >= self.dark_offset) & (x * full <= self.u_y_sat + self.dark_offset)
        return NLF(x, sig[None], valid[None], channels=("Y",), method="emva1288",
                   params={"K": self.K, "sigma_y_dark": self.sigma_y_dark,
                           "dark_offset": self.dark_offset, "bits": self.bits},
                   diagnostics={"u_e_sat": self.u_e_sat, "sigma_d": self.sigma_d})

    def photon_transfer_points(self) -> PTCPoints:
        """Return the pairs as photon-transfer points above the dark offset.

        Levels ``(μ_y − μ_y.dark) / (full − μ_y.dark)`` per bright step and 0 for
        the dark pairs, σ_y² in the same units, one degree of freedom per pixel
        and pair (the units of a DNG ``NoiseProfile`` with black at the dark offset).
        """
        fs = self.full_scale - self.dark_offset
        n_pix = float(self.meta.get("width", 1) * self.meta.get("height", 1))
        x = np.concatenate([np.zeros(1), (self.mean - self.dark_mean) / fs])
        var = np.concatenate([[float(np.mean(self.dark_var))], self.var]) / fs**2
        exposure = np.concatenate([[np.nan], self.exposure_ns * 1e-9])
        n = x.size
        return PTCPoints(x, var, np.full(n, n_pix), exposure, np.arange(n, dtype=np.float64))

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible summary (scalars and per-step arrays)."""
        out: dict[str, Any] = {"type": "EMVAResult"}
        for name in self.__dataclass_fields__:
            out[name] = jsonable(getattr(self, name))
        return out


def _fit_origin(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    sxx = float(np.dot(x, x))
    if sxx <= 0:
        msg = "photon transfer fit: no signal above the dark level in the fit range"
        raise EstimationError(msg)
    k = float(np.dot(x, y) / sxx)
    dof = max(len(x) - 1, 1)
    s2 = float(np.sum((y - k * x) ** 2)) / dof
    return k, math.sqrt(s2 / sxx)


def measure_emva(
    descriptor: EMVADescriptor | PathLike,
    *,
    spatial: bool = True,
    progress: bool = False,
) -> EMVAResult:
    """Photon transfer analysis of an EMVA 1288 data set (temporal noise).

    Parameters
    ----------
    descriptor : EMVADescriptor or path
        The data set.
    spatial : bool
        Also measure DSNU and PRNU from the spatial stacks (EMVA 1288 R3.0
        eqs. 36-41).
    progress : bool
        Show a tqdm bar over the pairs.

    Returns
    -------
    EMVAResult

    Raises
    ------
    ReadError
        Descriptor or image files missing or unreadable.
    EstimationError
        Too few steps or no signal to fit.

    Notes
    -----
    As the standard (§6): K fitted through the origin up to 70 % of saturation,
    σ_y.dark floored at 0.24 DN²; bright pairs matched to dark pairs by exposure.
    """
    d = descriptor if isinstance(descriptor, EMVADescriptor) else read_emva_descriptor(descriptor)
    bright = sorted(d.pairs("bright"), key=lambda s: (s.photons, s.exposure_ns))
    dark = d.pairs("dark")
    if len(bright) < 2 or not dark:
        msg = (
            f"{d.path}: need at least 2 bright pairs and 1 dark pair for photon transfer; got "
            f"{len(bright)} and {len(dark)}"
        )
        raise EstimationError(msg)

    def stats(step: EMVAStep) -> tuple[float, float]:
        a, b = (read_image(q, bit_depth=d.bits).data for q in step.paths)
        if a.shape != (d.height, d.width):
            msg = f"{step.paths[0]}: shape {a.shape}, the descriptor says {d.height}x{d.width}"
            raise ReadError(msg)
        return pair_statistics(a, b)

    todo: Any = [*dark, *bright]
    if progress:
        from tqdm import tqdm

        todo = tqdm(todo, unit="pair", desc="emva")
    measured = [stats(step) for step in todo]
    dark_stats = {s.exposure_ns: measured[k] for k, s in enumerate(dark)}
    dark_t = np.array(sorted(dark_stats))
    # each bright pair with the dark pair of the same (else the nearest) exposure time
    paired = [dark_stats[t if t in dark_stats else float(dark_t[np.argmin(np.abs(dark_t - t))])]
              for t in (s.exposure_ns for s in bright)]
    u_p_a = np.array([s.photons for s in bright])
    texp_a = np.array([s.exposure_ns for s in bright])
    u_y_a, s2_y_a = (np.array(v) for v in zip(*measured[len(dark):], strict=True))
    u_yd_a, s2_yd_a = (np.array(v) for v in zip(*paired, strict=True))

    Y = u_y_a - u_yd_a
    S = s2_y_a - s2_yd_a
    i_sat = int(np.argmax(s2_y_a))
    i_max = int(np.nonzero(FIT_MAX * Y[i_sat] >= Y)[0].max())
    if i_max < 1:
        msg = "photon transfer fit range holds fewer than 2 steps below 70 % of saturation"
        raise EstimationError(msg)
    sel = slice(0, i_max + 1)
    K, K_err = _fit_origin(Y[sel], S[sel])
    R, _ = _fit_origin(u_p_a[sel], Y[sel])
    dark_var = np.array([dark_stats[t][1] for t in dark_t])
    if len(dark_t) > 2:
        _slope, s2_dark = np.polyfit(dark_t, dark_var, 1)
    else:
        s2_dark = float(dark_var[0])
    s2_dark = max(float(s2_dark), 0.24)
    sigma_y_dark = math.sqrt(s2_dark)
    sigma_d = math.sqrt(max(s2_dark - 1.0 / 12.0, 0.0)) / K
    qe = R / K
    dsnu_dn = dsnu_e = prnu = None
    if spatial and d.stacks("dark"):
        s2_dark, mu_dark = _stack_spatial(d.stacks("dark")[0], d.bits)
        dsnu_dn = math.sqrt(max(s2_dark, 0.0))
        dsnu_e = dsnu_dn / K
        if d.stacks("bright"):
            s2_b, mu_b = _stack_spatial(d.stacks("bright")[0], d.bits)
            if mu_b > mu_dark:
                prnu = 100.0 * math.sqrt(max(s2_b - s2_dark, 0.0)) / (mu_b - mu_dark)
    return EMVAResult(
        K=K, K_stderr=K_err, sigma_y_dark=sigma_y_dark, sigma_d=sigma_d, responsivity=R,
        quantum_efficiency=qe, saturation_index=i_sat, u_y_sat=float(Y[i_sat]),
        u_p_sat=float(u_p_a[i_sat]), u_e_sat=float(qe * u_p_a[i_sat]), fit_range=(0, i_max),
        exposure_ns=texp_a, photons=u_p_a, mean=u_y_a, var=s2_y_a, dark_mean=u_yd_a,
        dark_var=s2_yd_a, bits=d.bits,
        meta={"descriptor": str(d.path), "width": d.width, "height": d.height,
              "version": d.version, "n_bright_pairs": len(bright), "n_dark_pairs": len(dark)},
        dsnu_dn=dsnu_dn, dsnu_e=dsnu_e, prnu_percent=prnu,
    )


def _stack_spatial(step: EMVAStep, bits: int) -> tuple[float, float]:
    """Spatial variance (temporal part removed) and mean of a stack's mean image, in DN."""
    full = float(2**bits - 1)
    res = measure_stack_nlf(
        read_stack(step.paths, bit_depth=bits), StackOptions(drift="none", min_pixels_per_bin=1)
    )
    sp = res.meta["spatial"][res.channels[0]]
    return (sp["spatial_sigma"] * full) ** 2, sp["mean"] * full
