"""Noise profiles from ordinary raw photos: one camera, one or several shots per ISO.

The shots of an ISO are combined (:func:`camnoise.single.raw.combine_fits`); a shot off
by over :data:`DISAGREE_Z` standard errors is named.  Export via
:func:`camnoise.outputs.profile.camera_profile`.  Units: normalized raw.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.special import ndtri

from camnoise.errors import InvalidInputError
from camnoise.outputs.profile import CameraProfile, camera_profile
from camnoise.single.raw import RawFit, combine_fits
from camnoise.stacks.ptc import PhotonTransferFit

__all__ = ["DISAGREE_Z", "format_raw_table", "raw_profile"]

DISAGREE_Z = 3.0
"""A shot disagrees when |ln a − ln a(others)| exceeds this many combined standard errors."""


def raw_profile(shots: list[tuple[str, float, RawFit, dict[str, Any]]], *, maker: str,
                model: str, credibility: float = 0.9) -> tuple[CameraProfile, dict[str, Any]]:
    """Build the profile of ``shots``: (label, ISO, fit, the estimate's ``params["raw"]``).

    Returns the profile and, per ISO, the combined summary (``format_raw_table``), the
    shots' own and the labels of those that disagree (with three shots or more).
    InvalidInputError without shots.
    """
    if not shots:
        msg = "a raw profile needs at least one shot"
        raise InvalidInputError(msg)
    z = float(ndtri((1 + credibility) / 2))

    def sd(v: dict[str, Any]) -> float:  # of ln a, from the interval
        return float(np.log(v["a_interval"][1] / v["a_interval"][0]) / (2 * z))

    fits, report = {}, {}
    for iso in sorted({s[1] for s in shots}):
        group = [s for s in shots if s[1] == iso]
        comb, summ = combine_fits([s[2] for s in group], credibility)
        odd = []
        for label, _, _, own in group if len(group) > 2 else ():
            rest = combine_fits([s[2] for s in group if s[0] != label], credibility)[1]
            z_a = [abs(np.log(own["colours"][c]["a"] / r["a"])) / np.hypot(
                sd(own["colours"][c]), sd(r)) for c, r in rest["colours"].items()]
            if max(z_a) > DISAGREE_Z:
                odd.append(label)
        report[f"{iso:g}"] = {"combined": summ, "disagree": odd,
                              "shots": {s[0]: s[3] for s in group}}
        fits[float(iso)] = {c: PhotonTransferFit(
            plane=c, a=v["a"], b=v["b"], cov_ab=0.0, n_points=v["n_points"], iso=float(iso),
            a_se=(v["a_interval"][1] - v["a_interval"][0]) / (2 * z),
            b_se=(v["b_interval"][1] - v["b_interval"][0]) / (2 * z),
            dof=max(v["n_points"] - 3, 1), fit_range=tuple(v["range"]), saturated=False,
            saturation=comb.hi[comb.colours.index(c)], chi2_reduced=float("nan"),
            notes=(f"single-image fit of {comb.shots} shot(s), {v['n_blocks']} blocks; fixed "
                   f"pattern p = {v['p']:.4f} (not in the profile)",))
            for c, v in summ["colours"].items()}
    comment = f"camnoise: {len(shots)} raw photo(s), single-image fits"
    return camera_profile(fits, maker=maker, model=model, comment=comment), report


def format_raw_table(raw: dict[str, Any], *, title: str = "", disagree: Any = ()) -> str:
    """Text table of a raw fit's summary (``NLF.params["raw"]`` or a posterior's)."""
    pct = round(100 * raw["credibility"])
    lines = [title] * bool(title) + [
        f"sigma^2 = a*x + b (+ (p*x)^2 fixed pattern), x raw above black over white - black; "
        f"{pct} % intervals ({raw['interval_method']}), {raw['shots']} shot(s)",
        f"{'plane':>5} {'a':>10} {'interval':>24} {'b':>10} {'interval':>24} {'sqrt a':>7} "
        f"{'p':>6} {'blocks':>7} {'points':>6}  x range"]
    for name, v in raw["colours"].items():
        (a0, a1), (b0, b1) = v["a_interval"], v["b_interval"]
        lines.append(f"{name:>5} {v['a']:10.4g} [{a0:10.4g}, {a1:10.4g}] {v['b']:10.3g} "
                     f"[{b0:10.3g}, {b1:10.3g}] {np.sqrt(v['a']):7.4f} {v['p']:6.4f} "
                     f"{v['n_blocks']:7d} {v['n_points']:6d}  {v['range'][0]:.4f}-"
                     f"{v['range'][1]:.3f}")
    if disagree:
        lines.append(f"shots that disagree with the others: {', '.join(disagree)}")
    return "\n".join(lines)
