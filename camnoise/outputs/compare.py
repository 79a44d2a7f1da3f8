"""Compare a single-image NLF (or posterior band) with a stack-measured NLF.

:func:`compare` returns a frozen :class:`Comparison`: L2 and L∞ errors on the
bins both curves support, the count-weighted relative error, the bias per
channel, the fraction of stack-measured bins inside the posterior band, and a
verdict.  It also carries the curves side by side (``plot_data``) so that the
report can draw the paper's Fig. 7d with uncertainty.

Units
-----
Intensities and σ are in normalized units of the input's full scale ([0, 1]).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from camnoise.errors import InvalidInputError
from camnoise.nlf import NLF, SCHEMA_VERSION, FrozenResult, PosteriorNLF, StackNLF

__all__ = ["VERDICTS", "Comparison", "compare", "reference_from_nlf"]

#: Verdicts :func:`compare` can return, from best to worst.
VERDICTS = ("agree", "biased", "disagree", "insufficient")


@dataclass(frozen=True, eq=False)
class Comparison(FrozenResult):
    """Single-image estimate against a stack measurement, per channel pair.

    Each row ``p`` of the arrays is one (estimate channel, stack channel) pair
    listed in ``pairs``.

    Attributes
    ----------
    pairs : tuple of (str, str)
        (estimate channel, stack channel) names, one per row.
    intensity : ndarray of shape (256,)
        Bin centres, normalized units.
    estimate : ndarray of shape (P, 256)
        The compared point estimate (posterior median or MAP, or the NLF's σ).
    lower, upper : ndarray of shape (P, 256) or None
        The posterior band at ``credibility`` (None for a plain NLF).
    map : ndarray of shape (P, 256)
        The MAP curve (equal to ``estimate`` for a plain NLF).
    estimate_valid : ndarray of shape (P, 256), bool
        Bins where the single-image estimate is supported by data.
    stack_sigma, stack_lower, stack_upper : ndarray of shape (P, 256)
        The stack σ and its confidence interval (NaN where not measured).
    stack_valid : ndarray of shape (P, 256), bool
        Bins the stack measured.
    mask : ndarray of shape (P, 256), bool
        Bins both support: the ones every figure below is computed on.
    n_bins : ndarray of shape (P,), int
        Number of bins in ``mask`` per pair.
    l2, linf : ndarray of shape (P,)
        RMS and maximum absolute error ``estimate - stack_sigma`` over ``mask``
        (NaN for a pair without common bins).
    rel_error : ndarray of shape (P,)
        Pixel-count-weighted mean of ``|estimate - stack| / stack`` over ``mask``.
    bias, rel_bias : ndarray of shape (P,)
        Mean signed error and count-weighted mean signed relative error.
    inside : ndarray of shape (P,) or None
        Fraction of masked bins whose stack σ lies inside [lower, upper].
    overlap : ndarray of shape (P,) or None
        Fraction of masked bins where the band and the stack's confidence
        interval overlap.
    summary : dict
        Overall figures (all pairs pooled): ``l2``, ``linf``, ``rel_error``,
        ``rel_bias``, ``inside``, ``overlap``, ``n_bins``.
    verdict : str
        One of :data:`VERDICTS`.
    reasons : tuple of str
        Why that verdict, in words.
    credibility : float or None
        Credibility of the band (None for a plain NLF).
    point : str
        ``"median"``, ``"map"`` or ``"nlf"``: which curve ``estimate`` is.
    thresholds : dict
        The thresholds the verdict used.
    notes : tuple of str
        How the channels were matched, and anything else worth knowing.
    """

    pairs: tuple[tuple[str, str], ...]
    intensity: np.ndarray
    estimate: np.ndarray
    lower: np.ndarray | None
    upper: np.ndarray | None
    map: np.ndarray
    estimate_valid: np.ndarray
    stack_sigma: np.ndarray
    stack_lower: np.ndarray
    stack_upper: np.ndarray
    stack_valid: np.ndarray
    mask: np.ndarray
    n_bins: np.ndarray
    l2: np.ndarray
    linf: np.ndarray
    rel_error: np.ndarray
    bias: np.ndarray
    rel_bias: np.ndarray
    inside: np.ndarray | None
    overlap: np.ndarray | None
    summary: dict[str, Any] = field(default_factory=dict)
    verdict: str = "insufficient"
    reasons: tuple[str, ...] = ()
    credibility: float | None = None
    point: str = "nlf"
    thresholds: dict[str, Any] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    schema_version: int = SCHEMA_VERSION

    _ARRAYS: ClassVar[dict[str, Any]] = {
        "intensity": np.float64,
        "estimate": np.float64,
        "lower": np.float64,
        "upper": np.float64,
        "map": np.float64,
        "estimate_valid": np.bool_,
        "stack_sigma": np.float64,
        "stack_lower": np.float64,
        "stack_upper": np.float64,
        "stack_valid": np.bool_,
        "mask": np.bool_,
        "n_bins": np.int64,
        "l2": np.float64,
        "linf": np.float64,
        "rel_error": np.float64,
        "bias": np.float64,
        "rel_bias": np.float64,
        "inside": np.float64,
        "overlap": np.float64,
    }

    def __post_init__(self) -> None:
        self._freeze_arrays()
        object.__setattr__(self, "pairs", tuple((str(a), str(b)) for a, b in self.pairs))
        object.__setattr__(self, "reasons", tuple(str(r) for r in self.reasons))
        object.__setattr__(self, "notes", tuple(str(r) for r in self.notes))
        if self.verdict not in VERDICTS:
            msg = f"Comparison.verdict must be one of {VERDICTS}, got {self.verdict!r}"
            raise InvalidInputError(msg)

    def per_channel(self) -> dict[str, dict[str, Any]]:
        """Per-pair figures keyed ``"est/stack"`` (``"R"`` when both names agree)."""
        out: dict[str, dict[str, Any]] = {}
        for p, (a, b) in enumerate(self.pairs):
            key = a if a == b else f"{a}/{b}"
            row: dict[str, Any] = {
                "n_bins": int(self.n_bins[p]),
                "l2": float(self.l2[p]),
                "linf": float(self.linf[p]),
                "rel_error": float(self.rel_error[p]),
                "bias": float(self.bias[p]),
                "rel_bias": float(self.rel_bias[p]),
            }
            if self.inside is not None and self.overlap is not None:
                row["inside"] = float(self.inside[p])
                row["overlap"] = float(self.overlap[p])
            out[key] = row
        return out

    def plot_data(self) -> dict[str, Any]:
        """Curves for the paper's Fig. 7d with uncertainty, one entry per channel pair.

        Returns
        -------
        dict
            ``{"intensity": (256,), "credibility": float | None, "channels": [
            {"estimate": name, "stack": name, "band": (lower, upper) | None,
            "median": (256,), "map": (256,), "estimate_valid": bool (256,),
            "stack": (256,) with NaN where unmeasured, "stack_ci": (lower, upper),
            "mask": bool (256,)} ...]}`` — plain arrays, ready to draw.
        """
        chans = []
        for p, (a, b) in enumerate(self.pairs):
            band = None
            if self.lower is not None and self.upper is not None:
                band = (self.lower[p], self.upper[p])
            chans.append({
                "estimate_channel": a,
                "stack_channel": b,
                "band": band,
                "median": self.estimate[p],
                "map": self.map[p],
                "estimate_valid": self.estimate_valid[p],
                "stack": np.where(self.stack_valid[p], self.stack_sigma[p], np.nan),
                "stack_ci": (np.where(self.stack_valid[p], self.stack_lower[p], np.nan),
                             np.where(self.stack_valid[p], self.stack_upper[p], np.nan)),
                "mask": self.mask[p],
            })
        return {"intensity": self.intensity, "credibility": self.credibility, "channels": chans}


# --------------------------------------------------------------------------- channels
def _match_channels(
    est: tuple[str, ...], stack: tuple[str, ...], channel_map: Mapping[Any, Any] | None
) -> tuple[list[tuple[int, int]], list[str]]:
    """Pair estimate channels with stack channels; returns index pairs and notes."""

    def idx(name: Any, names: tuple[str, ...], what: str) -> int:
        if isinstance(name, int | np.integer) and not isinstance(name, bool):
            if 0 <= int(name) < len(names):
                return int(name)
        elif str(name) in names:
            return names.index(str(name))
        msg = f"channel_map names {what} channel {name!r}, but the {what} has {names}"
        raise InvalidInputError(msg)

    if channel_map is not None:
        if not isinstance(channel_map, Mapping) or not channel_map:
            msg = "channel_map must be a non-empty mapping {estimate channel: stack channel}"
            raise InvalidInputError(msg)
        pairs = []
        for a, bs in channel_map.items():
            for b in (bs if isinstance(bs, list | tuple) else (bs,)):
                pairs.append((idx(a, est, "estimate"), idx(b, stack, "stack")))
        return pairs, ["channels paired by channel_map"]
    if set(est) == set(stack):
        return [(est.index(n), stack.index(n)) for n in stack], ["channels paired by name"]
    if len(stack) == 1:
        return [(c, 0) for c in range(len(est))], [
            f"the stack has one channel ({stack[0]}); every estimate channel {est} is "
            "compared with it"
        ]
    if len(est) == 1:
        return [(0, c) for c in range(len(stack))], [
            f"the estimate has one channel ({est[0]}); it is compared with every stack "
            f"channel {stack}"
        ]
    # CFA sites (R, Gr, Gb, B / G1, G2) against demosaiced R, G, B: match by first letter.
    lead = [s[:1].upper() for s in stack]
    est_up = [e.upper() for e in est]
    if all(lead_c in est_up for lead_c in lead):
        pairs = [(est_up.index(lead_c), j) for j, lead_c in enumerate(lead)]
        return pairs, [
            "stack CFA sites paired with estimate channels by colour letter: "
            + ", ".join(f"{stack[j]}->{est[i]}" for i, j in pairs)
        ]
    msg = (
        f"cannot pair the estimate's channels {est} with the stack's channels {stack}; "
        "pass channel_map={estimate channel: stack channel}, e.g. "
        f"{{{est[0]!r}: {stack[0]!r}}}"
    )
    raise InvalidInputError(msg)


# --------------------------------------------------------------------------- compare
def reference_from_nlf(nlf: NLF) -> StackNLF:
    """Wrap a known NLF (e.g. a simulated camera's truth) as an exact reference.

    Every bin is valid with a zero-width interval and a count of one, so a
    comparison weights all bins equally.
    """
    if not isinstance(nlf, NLF):
        msg = f"reference_from_nlf expects an NLF, got {type(nlf).__name__}"
        raise InvalidInputError(msg)
    sigma = np.asarray(nlf.sigma, dtype=np.float64)
    return StackNLF(np.asarray(nlf.intensity), sigma, sigma.copy(), sigma.copy(),
                    np.ones(sigma.shape, dtype=np.int64), np.ones(sigma.shape, dtype=bool),
                    channels=tuple(nlf.channels), n_frames=0, confidence=1.0,
                    meta={"reference": "known NLF", "method": nlf.method})


def _nanstat(fn: Any, a: np.ndarray, default: float = float("nan")) -> float:
    return float(fn(a)) if a.size else default


def compare(
    nlf_or_posterior: NLF | PosteriorNLF,
    stack_nlf: StackNLF,
    *,
    point: str = "median",
    channel_map: Mapping[Any, Any] | None = None,
    valid_only: bool = True,
    min_bins: int = 8,
    agree_rel_error: float = 0.15,
    disagree_rel_error: float = 0.30,
    min_inside: float = 0.5,
) -> Comparison:
    """Compare a single-image NLF or posterior with a stack-measured NLF.

    Parameters
    ----------
    nlf_or_posterior : NLF or PosteriorNLF
        The single-image result.  A posterior adds the band figures.
    stack_nlf : StackNLF or NLF
        The ground truth from repeated exposures, or a known NLF (a simulated
        camera's truth, see :func:`reference_from_nlf`).
    point : {"median", "map"}
        For a posterior, which curve the errors are computed on.
    channel_map : mapping, optional
        ``{estimate channel: stack channel (or list of them)}`` by name or
        index.  By default channels pair by name; a one-channel stack is
        compared with every estimate channel (and a one-channel estimate with
        every stack channel); CFA sites (``Gr``, ``Gb``...) pair with the
        estimate channel of their colour letter; otherwise an error asks for
        a map.
    valid_only : bool
        Use only bins where the estimate is supported by data (``valid``);
        with False, bins the prior extrapolates count too.
    min_bins : int
        Fewer common bins than this (over all pairs) gives ``"insufficient"``.
    agree_rel_error, disagree_rel_error : float
        Verdict thresholds on the count-weighted relative error (see Notes).
    min_inside : float
        For a posterior, the fraction of stack bins inside the band below
        which the band is called overconfident (the verdict is then not
        ``"agree"``).

    Returns
    -------
    Comparison
        Errors, bias, band coverage and verdict, with the curves for plotting.

    Raises
    ------
    InvalidInputError
        Wrong types, different intensity grids, channels that cannot be
        paired, or bad options.

    Notes
    -----
    Errors are taken on the bins both curves support: stack bins marked
    ``valid`` with a finite σ > 0, intersected with the estimate's ``valid``
    bins.  ``rel_error`` weights each bin by its stack pixel count, as in the
    project's real-pair protocol.

    Verdict, from the pooled figures:

    - ``"insufficient"``: fewer than ``min_bins`` common bins, or the
      reference's own interval (count-weighted relative half-width) is as
      wide as ``agree_rel_error``, so that no error could fail the check.
    - ``"agree"``: relative error ≤ ``agree_rel_error`` (15 % in σ, about
      ±30 % in variance: the level of the single-image method's errors on
      real data reported by Liu et al. and well inside the factor-of-two
      mistakes that change a denoiser's behaviour) and, for a posterior, at
      least ``min_inside`` of the stack bins inside the band (a calibrated
      90 % band holds ~90 %; below one half it is overconfident even
      allowing for the strong bin-to-bin correlation of one curve's errors).
    - ``"biased"``: not agree, and the error is mostly one-signed
      (|relative bias| ≥ 0.8 × relative error), the typical signature of
      correlated noise or in-camera denoising.
    - ``"disagree"``: everything else; also when the relative error exceeds
      ``disagree_rel_error`` with mixed signs.

    Examples
    --------
    >>> import numpy as np
    >>> from camnoise.nlf import NLF, StackNLF, bin_centers
    >>> x = bin_centers()
    >>> est = NLF(x, np.full((1, 256), 0.011), np.ones((1, 256), bool))
    >>> s = np.full((1, 256), 0.010)
    >>> st = StackNLF(x, s, 0.9 * s, 1.1 * s, np.full((1, 256), 1000), np.ones((1, 256), bool))
    >>> c = compare(est, st)
    >>> round(float(c.rel_error[0]), 3), c.verdict
    (0.1, 'agree')
    """
    ref_notes: list[str] = []
    if isinstance(stack_nlf, NLF):
        stack_nlf = reference_from_nlf(stack_nlf)
        ref_notes.append("the reference is a known NLF (exact: no interval, every bin counts "
                         "once)")
    if not isinstance(stack_nlf, StackNLF):
        msg = f"stack_nlf must be a StackNLF or a known NLF, got {type(stack_nlf).__name__}"
        raise InvalidInputError(msg)
    if isinstance(nlf_or_posterior, PosteriorNLF):
        post: PosteriorNLF | None = nlf_or_posterior
        base = nlf_or_posterior.map
        if point not in ("median", "map"):
            msg = f"point must be 'median' or 'map', got {point!r}"
            raise InvalidInputError(msg)
        est_curve = nlf_or_posterior.median if point == "median" else base.sigma
        used_point = point
    elif isinstance(nlf_or_posterior, NLF):
        post = None
        base = nlf_or_posterior
        est_curve = base.sigma
        used_point = "nlf"
    else:
        msg = (
            "nlf_or_posterior must be an NLF or a PosteriorNLF, got "
            f"{type(nlf_or_posterior).__name__}"
        )
        raise InvalidInputError(msg)
    for name, v in (("agree_rel_error", agree_rel_error),
                    ("disagree_rel_error", disagree_rel_error), ("min_inside", min_inside)):
        if not isinstance(v, int | float) or not np.isfinite(v) or v < 0:
            msg = f"{name} must be a finite number >= 0, got {v!r}"
            raise InvalidInputError(msg)
    if not isinstance(min_bins, int | np.integer) or min_bins < 1:
        msg = f"min_bins must be an integer >= 1, got {min_bins!r}"
        raise InvalidInputError(msg)
    x = np.asarray(base.intensity)
    xs = np.asarray(stack_nlf.intensity)
    if x.shape != xs.shape or not np.allclose(x, xs, rtol=0, atol=1e-9):
        msg = (
            f"the estimate and the stack use different intensity grids ({x.shape[0]} vs "
            f"{xs.shape[0]} bins); both must be on the shared 256-bin grid"
        )
        raise InvalidInputError(msg)
    st_shape = (len(stack_nlf.channels), xs.shape[0])
    for name in ("sigma", "lower", "upper", "count", "valid"):
        if np.shape(getattr(stack_nlf, name)) != st_shape:
            msg = (
                f"StackNLF.{name} has shape {np.shape(getattr(stack_nlf, name))}, expected "
                f"{st_shape} (channels x bins)"
            )
            raise InvalidInputError(msg)

    idx_pairs, notes = _match_channels(tuple(base.channels), tuple(stack_nlf.channels),
                                       channel_map)
    notes = [*notes, *ref_notes]
    ei = np.array([a for a, _ in idx_pairs])
    si = np.array([b for _, b in idx_pairs])
    est = np.asarray(est_curve, dtype=np.float64)[ei]
    mp = np.asarray(base.sigma, dtype=np.float64)[ei]
    ev = np.asarray(base.valid, dtype=bool)[ei]
    ss = np.asarray(stack_nlf.sigma, dtype=np.float64)[si]
    sl = np.asarray(stack_nlf.lower, dtype=np.float64)[si]
    su = np.asarray(stack_nlf.upper, dtype=np.float64)[si]
    sv = np.asarray(stack_nlf.valid, dtype=bool)[si] & np.isfinite(ss) & (ss > 0)
    cnt = np.asarray(stack_nlf.count, dtype=np.float64)[si]
    mask = sv & (ev if valid_only else True)
    lo = hi = None
    if post is not None:
        lo = np.asarray(post.lower, dtype=np.float64)[ei]
        hi = np.asarray(post.upper, dtype=np.float64)[ei]

    P = len(idx_pairs)
    n_bins = mask.sum(axis=1)
    l2 = np.full(P, np.nan)
    linf = np.full(P, np.nan)
    rel = np.full(P, np.nan)
    bias = np.full(P, np.nan)
    rbias = np.full(P, np.nan)
    inside = np.full(P, np.nan)
    overlap = np.full(P, np.nan)
    err_all, rel_all, w_all, in_all, ov_all = [], [], [], [], []
    for p in range(P):
        m = mask[p]
        if not m.any():
            continue
        e = est[p, m] - ss[p, m]
        r = e / ss[p, m]
        w = np.where(np.isfinite(cnt[p, m]) & (cnt[p, m] > 0), cnt[p, m], 1.0)
        l2[p] = np.sqrt(np.mean(e**2))
        linf[p] = np.max(np.abs(e))
        rel[p] = np.average(np.abs(r), weights=w)
        bias[p] = np.mean(e)
        rbias[p] = np.average(r, weights=w)
        err_all.append(e)
        rel_all.append(r)
        w_all.append(w)
        if post is not None and lo is not None and hi is not None:
            ins = (ss[p, m] >= lo[p, m]) & (ss[p, m] <= hi[p, m])
            s_lo = np.where(np.isfinite(sl[p, m]), sl[p, m], ss[p, m])
            s_hi = np.where(np.isfinite(su[p, m]), su[p, m], ss[p, m])
            ov = (s_hi >= lo[p, m]) & (s_lo <= hi[p, m])
            inside[p] = ins.mean()
            overlap[p] = ov.mean()
            in_all.append(ins)
            ov_all.append(ov)

    total = int(n_bins.sum())
    summary: dict[str, Any] = {"n_bins": total}
    if total:
        e_all = np.concatenate(err_all)
        r_all = np.concatenate(rel_all)
        ww = np.concatenate(w_all)
        summary.update(
            l2=float(np.sqrt(np.mean(e_all**2))),
            linf=float(np.max(np.abs(e_all))),
            rel_error=float(np.average(np.abs(r_all), weights=ww)),
            rel_bias=float(np.average(r_all, weights=ww)),
        )
        if post is not None:
            summary["inside"] = float(np.concatenate(in_all).mean())
            summary["overlap"] = float(np.concatenate(ov_all).mean())
        # The comparison's own resolution: the reference's relative interval half-width
        # (and the band's, for a posterior), count-weighted over the compared bins.
        ref_hw = np.concatenate([0.5 * (su[p, mask[p]] - sl[p, mask[p]]) / ss[p, mask[p]]
                                 for p in range(P)])
        ref_hw = np.where(np.isfinite(ref_hw), ref_hw, 0.0)
        summary["reference_rel_halfwidth"] = float(np.average(ref_hw, weights=ww))
        if post is not None and lo is not None and hi is not None:
            band_hw = np.concatenate([0.5 * (hi[p, mask[p]] - lo[p, mask[p]]) / ss[p, mask[p]]
                                      for p in range(P)])
            summary["band_rel_halfwidth"] = float(np.average(band_hw, weights=ww))
    verdict, reasons = _verdict(summary, total, post is not None, min_bins=min_bins,
                                agree=agree_rel_error, disagree=disagree_rel_error,
                                min_inside=min_inside)
    return Comparison(
        pairs=tuple((base.channels[a], stack_nlf.channels[b]) for a, b in idx_pairs),
        intensity=x,
        estimate=est,
        lower=lo,
        upper=hi,
        map=mp,
        estimate_valid=ev,
        stack_sigma=ss,
        stack_lower=sl,
        stack_upper=su,
        stack_valid=sv,
        mask=mask,
        n_bins=n_bins,
        l2=l2,
        linf=linf,
        rel_error=rel,
        bias=bias,
        rel_bias=rbias,
        inside=inside if post is not None else None,
        overlap=overlap if post is not None else None,
        summary=summary,
        verdict=verdict,
        reasons=tuple(reasons),
        credibility=None if post is None else float(post.credibility),
        point=used_point,
        thresholds={"min_bins": int(min_bins), "agree_rel_error": float(agree_rel_error),
                    "disagree_rel_error": float(disagree_rel_error),
                    "min_inside": float(min_inside)},
        notes=tuple(notes),
    )


def _verdict(
    s: dict[str, Any], total: int, has_band: bool, *, min_bins: int, agree: float,
    disagree: float, min_inside: float,
) -> tuple[str, list[str]]:
    if total < min_bins:
        return "insufficient", [
            f"only {total} bins are supported by both curves (need {min_bins}); widen the "
            "stack's intensity range or use an image with more smooth regions"
        ]
    rel, rb = s["rel_error"], s["rel_bias"]
    reasons = [f"relative error {100 * rel:.1f}% over {total} bins (bias {100 * rb:+.1f}%)"]
    hw = s.get("reference_rel_halfwidth", 0.0)
    if hw >= agree:
        # The reference itself is uncertain by more than the agreement tolerance: no error
        # could be told apart from it, so the check would always pass.
        reasons.append(f"the reference's own interval is ±{100 * hw:.1f}% (count-weighted), "
                       f"wider than the {100 * agree:.0f}% agreement tolerance: this "
                       "comparison cannot tell agreement from disagreement; use more frames")
        return "insufficient", reasons
    ok_err = rel <= agree
    ok_band = True
    if has_band:
        ok_band = s["inside"] >= min_inside
        reasons.append(f"{100 * s['inside']:.0f}% of stack bins inside the band")
    if ok_err and ok_band:
        reasons.append(f"error within the {100 * agree:.0f}% agreement tolerance (the "
                       f"reference resolves ±{100 * hw:.1f}%)")
        return "agree", reasons
    if not ok_band:
        reasons.append(f"band overconfident: fewer than {100 * min_inside:.0f}% of bins inside")
    if abs(rb) >= 0.8 * rel:
        side = "overestimates" if rb > 0 else "underestimates"
        reasons.append(f"the estimate systematically {side} the stack")
        return "biased", reasons
    if rel > disagree:
        reasons.append(f"error above {100 * disagree:.0f}%")
    return "disagree", reasons
