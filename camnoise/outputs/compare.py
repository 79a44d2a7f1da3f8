"""Compare a single-image NLF (or posterior band) with a stack-measured NLF.

:func:`compare` runs :func:`pair_channels`, :func:`metrics` and :func:`verdict`; its
:class:`Comparison` carries the curves side by side (the paper's Fig. 7d).  Units:
normalized, [0, 1].
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from camnoise.errors import InvalidInputError
from camnoise.nlf import NLF, SCHEMA_VERSION, FrozenResult, PosteriorNLF, StackNLF

__all__ = ["VERDICTS", "Comparison", "compare", "metrics", "pair_channels",
           "reference_from_nlf", "verdict"]

#: Verdicts :func:`compare` can return, from best to worst.
VERDICTS = ("agree", "biased", "disagree", "insufficient")

_PAIRED = ("estimate", "lower", "upper", "estimate_valid", "stack_sigma",
           "stack_lower", "stack_upper", "stack_valid", "mask")
_PER_PAIR = ("n_bins", "l2", "linf", "rel_error", "bias", "rel_bias", "inside", "overlap")


@dataclass(frozen=True, eq=False)
class Comparison(FrozenResult):
    """Single-image estimate against a stack measurement, one row ``p`` per channel pair.

    Attributes
    ----------
    pairs : tuple of (str, str)
        (estimate channel, stack channel) names, one per row.
    intensity : ndarray of shape (256,)
        Bin centres, normalized units.
    estimate, lower, upper : ndarray of shape (P, 256)
        The compared curve and the posterior band (None for a plain NLF).
    estimate_valid, stack_valid, mask : ndarray of shape (P, 256), bool
        Bins the estimate supports, bins the stack measured, and both.
    stack_sigma, stack_lower, stack_upper : ndarray of shape (P, 256)
        The stack σ and its confidence interval (NaN where not measured).
    n_bins, l2, linf, bias : ndarray of shape (P,)
        Bins in ``mask``; RMS, maximum absolute and mean signed error over them.
    rel_error, rel_bias : ndarray of shape (P,)
        Count-weighted mean of ``|estimate - stack| / stack`` and of the signed ratio.
    inside, overlap : ndarray of shape (P,) or None
        For a posterior: fraction of masked bins inside the band, and overlapping it.
    summary : dict
        The figures pooled over all pairs (see :func:`metrics`).
    verdict, reasons : str, tuple of str
        One of :data:`VERDICTS`, and why, in words.
    credibility : float or None
        Credibility of the band (None for a plain NLF).
    point : str
        ``"median"``, ``"map"`` or ``"nlf"``: which curve ``estimate`` is.
    thresholds : dict
        The thresholds the verdict used.
    notes : tuple of str
        How the channels were paired, and anything else worth knowing.
    """

    pairs: tuple[tuple[str, str], ...]
    intensity: np.ndarray
    estimate: np.ndarray
    lower: np.ndarray | None
    upper: np.ndarray | None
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
        **{k: (np.bool_ if k in ("estimate_valid", "stack_valid", "mask") else np.float64)
           for k in _PAIRED},
        **{k: (np.int64 if k == "n_bins" else np.float64) for k in _PER_PAIR},
    }
    _SHAPES: ClassVar[dict[str, tuple[str, ...]]] = {
        "intensity": ("B",), **dict.fromkeys(_PAIRED, ("P", "B")),
        **dict.fromkeys(_PER_PAIR, ("P",)),
    }

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "pairs", tuple((str(a), str(b)) for a, b in self.pairs))
        object.__setattr__(self, "reasons", tuple(str(r) for r in self.reasons))
        object.__setattr__(self, "notes", tuple(str(r) for r in self.notes))
        if len(self.pairs) != self.estimate.shape[0] or self.verdict not in VERDICTS:
            msg = (f"Comparison needs one pair per row ({self.estimate.shape[0]}, got "
                   f"{len(self.pairs)}) and a verdict in {VERDICTS} (got {self.verdict!r})")
            raise InvalidInputError(msg)

    def per_channel(self) -> dict[str, dict[str, Any]]:
        """Per-pair figures keyed ``"est/stack"`` (``"R"`` when both names agree)."""
        names = [n for n in _PER_PAIR if getattr(self, n) is not None]
        return {(a if a == b else f"{a}/{b}"): {n: getattr(self, n)[p].item() for n in names}
                for p, (a, b) in enumerate(self.pairs)}


def pair_channels(est: tuple[str, ...], ref: tuple[str, ...],
                  channel_map: Mapping[Any, Any] | None = None
                  ) -> tuple[list[tuple[int, int]], str]:
    """Pair the estimate's channels ``est`` with the reference's ``ref``.

    ``channel_map`` is ``{estimate channel: reference channel (or a list)}``; by default
    channels pair by name, a one-channel side with every channel, CFA sites by colour
    letter.  Returns the (estimate, reference) index pairs and how, in words;
    InvalidInputError when no rule pairs them.
    """

    def index(name: Any, names: tuple[str, ...], what: str) -> int:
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
        return [(index(a, est, "estimate"), index(b, ref, "stack"))
                for a, bs in channel_map.items()
                for b in (bs if isinstance(bs, list | tuple) else (bs,))
                ], "channels paired by channel_map"
    if set(est) == set(ref):
        return [(est.index(n), j) for j, n in enumerate(ref)], "channels paired by name"
    if len(ref) == 1:
        return [(i, 0) for i in range(len(est))], (
            f"the stack has one channel ({ref[0]}); every estimate channel {est} is "
            "compared with it")
    if len(est) == 1:
        return [(0, j) for j in range(len(ref))], (
            f"the estimate has one channel ({est[0]}); it is compared with every stack "
            f"channel {ref}")
    lead = [s[:1].upper() for s in ref]  # CFA sites (R, Gr, Gb, B) against R, G, B
    upper = [e.upper() for e in est]
    if all(c in upper for c in lead):
        pairs = [(upper.index(c), j) for j, c in enumerate(lead)]
        return pairs, ("stack CFA sites paired with estimate channels by colour letter: "
                       + ", ".join(f"{ref[j]}->{est[i]}" for i, j in pairs))
    msg = (f"cannot pair the estimate's channels {est} with the stack's channels {ref}; "
           "pass channel_map={estimate channel: stack channel}, e.g. "
           f"{{{est[0]!r}: {ref[0]!r}}}")
    raise InvalidInputError(msg)


def metrics(estimate: np.ndarray, ref: np.ndarray, ref_lower: np.ndarray,
            ref_upper: np.ndarray, count: np.ndarray, mask: np.ndarray,
            band: tuple[np.ndarray, np.ndarray] | None = None) -> dict[str, Any]:
    """Score ``estimate`` against ``ref`` on ``mask``, per pair and pooled.

    All arrays are (P, B): estimate, reference σ and interval, pixel counts (weights),
    the bins to score and optionally the band.  Returns per-pair (P,) ``n_bins``, ``l2``,
    ``linf``, ``rel_error``, ``bias``, ``rel_bias`` (and ``inside``, ``overlap`` with a
    band), and ``"summary"``: the same pooled, with ``reference_rel_halfwidth``.
    """
    n = mask.sum(axis=1)
    total = int(n.sum())
    w = np.where(mask, np.where(np.isfinite(count) & (count > 0), count, 1.0), 0.0)

    def per_pair(v: np.ndarray, weights: np.ndarray) -> np.ndarray:
        return np.where(n > 0, (v * weights).sum(axis=1) / weights.sum(axis=1), np.nan)

    with np.errstate(invalid="ignore", divide="ignore"):
        err = np.where(mask, estimate - ref, 0.0)
        rel = np.where(mask, err / ref, 0.0)
        out: dict[str, Any] = {
            "n_bins": n, "l2": np.sqrt(per_pair(err**2, mask)),
            "linf": np.where(n > 0, np.abs(err).max(axis=1), np.nan),
            "rel_error": per_pair(np.abs(rel), w), "bias": per_pair(err, mask),
            "rel_bias": per_pair(rel, w),
        }
        summary: dict[str, Any] = {"n_bins": total}
        if total:
            summary.update(l2=float(np.sqrt((err**2).sum() / total)),
                           linf=float(np.abs(err).max()),
                           rel_error=float((w * np.abs(rel)).sum() / w.sum()),
                           rel_bias=float((w * rel).sum() / w.sum()))
        if band is not None:
            lo, hi = band
            inside = mask & (ref >= lo) & (ref <= hi)
            r_lo = np.where(np.isfinite(ref_lower), ref_lower, ref)
            r_hi = np.where(np.isfinite(ref_upper), ref_upper, ref)
            overlap = mask & (r_hi >= lo) & (r_lo <= hi)
            out.update(inside=per_pair(inside, mask), overlap=per_pair(overlap, mask))
            if total:
                summary.update(inside=float(inside.sum() / total),
                               overlap=float(overlap.sum() / total))
        if total:
            # The comparison's own resolution: the reference's relative interval half-width
            # (and the band's), count-weighted over the compared bins.
            hw = np.where(mask, 0.5 * (ref_upper - ref_lower) / ref, 0.0)
            summary["reference_rel_halfwidth"] = float(
                (w * np.where(np.isfinite(hw), hw, 0.0)).sum() / w.sum())
            if band is not None:
                bhw = np.where(mask, 0.5 * (band[1] - band[0]) / ref, 0.0)
                summary["band_rel_halfwidth"] = float((w * bhw).sum() / w.sum())
    out["summary"] = summary
    return out


def verdict(summary: dict[str, Any], *, has_band: bool, min_bins: int = 8,
            agree: float = 0.15, disagree: float = 0.30, min_inside: float = 0.5
            ) -> tuple[str, list[str]]:
    """Judge the pooled figures of :func:`metrics`; return the verdict and its reasons.

    See :func:`compare` for the rules.
    """
    total = summary["n_bins"]
    if total < min_bins:
        return "insufficient", [
            f"only {total} bins are supported by both curves (need {min_bins}); widen the "
            "stack's intensity range or use an image with more smooth regions"]
    rel, rb = summary["rel_error"], summary["rel_bias"]
    reasons = [f"relative error {100 * rel:.1f}% over {total} bins (bias {100 * rb:+.1f}%)"]
    hw = summary["reference_rel_halfwidth"]
    if hw >= agree:  # no error could be told apart from the reference's own uncertainty
        reasons.append(f"the reference's own interval is ±{100 * hw:.1f}% (count-weighted), "
                       f"wider than the {100 * agree:.0f}% agreement tolerance: this "
                       "comparison cannot tell agreement from disagreement; use more frames")
        return "insufficient", reasons
    ok_band = not has_band or summary["inside"] >= min_inside
    if has_band:
        reasons.append(f"{100 * summary['inside']:.0f}% of stack bins inside the band")
    if rel <= agree and ok_band:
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


def reference_from_nlf(nlf: NLF) -> StackNLF:
    """Wrap a known NLF (e.g. a simulated camera's truth) as an exact reference.

    Every bin is valid with a zero-width interval and a count of one, so a
    comparison weights all bins equally.
    """
    s = nlf.sigma
    return StackNLF(nlf.intensity, s, s, s, np.ones(s.shape, np.int64), np.ones(s.shape, bool),
                    channels=nlf.channels, n_frames=0, confidence=1.0,
                    meta={"reference": "known NLF", "method": nlf.method})


def compare(nlf_or_posterior: NLF | PosteriorNLF, stack_nlf: StackNLF | NLF, *,
            point: str = "median", channel_map: Mapping[Any, Any] | None = None,
            valid_only: bool = True, min_bins: int = 8, agree_rel_error: float = 0.15,
            disagree_rel_error: float = 0.30, min_inside: float = 0.5) -> Comparison:
    """Compare a single-image NLF or posterior with a stack-measured NLF.

    Parameters
    ----------
    nlf_or_posterior : NLF or PosteriorNLF
        The single-image result.  A posterior adds the band figures.
    stack_nlf : StackNLF or NLF
        The ground truth from repeated exposures, or a known NLF (see
        :func:`reference_from_nlf`).
    point : {"median", "map"}
        For a posterior, which curve the errors are computed on.
    channel_map : mapping, optional
        See :func:`pair_channels`.
    valid_only : bool
        Score only bins the estimate's data support; False adds extrapolated bins.
    min_bins, agree_rel_error, disagree_rel_error, min_inside
        The verdict's thresholds (see Notes).

    Raises
    ------
    InvalidInputError
        Wrong types, channels that cannot be paired, or bad options.

    Notes
    -----
    Errors use the common valid bins, weighted by stack pixel count. Verdict:
    ``"insufficient"`` (fewer than ``min_bins`` bins, or a reference as wide
    as ``agree_rel_error``); ``"agree"`` (error ≤ ``agree_rel_error``, 15 %
    as in Liu et al., and for a posterior ≥ ``min_inside`` inside the band);
    ``"biased"`` (|bias| ≥ 0.8 × error); else ``"disagree"``.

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
    notes = []
    if isinstance(stack_nlf, NLF):
        stack_nlf = reference_from_nlf(stack_nlf)
        notes.append("the reference is a known NLF (exact: no interval, every bin counts once)")
    if not isinstance(stack_nlf, StackNLF):
        msg = f"stack_nlf must be a StackNLF or a known NLF, got {type(stack_nlf).__name__}"
        raise InvalidInputError(msg)
    post = nlf_or_posterior if isinstance(nlf_or_posterior, PosteriorNLF) else None
    base = post.map if post is not None else nlf_or_posterior
    if not isinstance(base, NLF):
        msg = ("nlf_or_posterior must be an NLF or a PosteriorNLF, got "
               f"{type(nlf_or_posterior).__name__}")
        raise InvalidInputError(msg)
    if post is not None and point not in ("median", "map"):
        msg = f"point must be 'median' or 'map', got {point!r}"
        raise InvalidInputError(msg)
    thresholds = {"agree_rel_error": agree_rel_error, "disagree_rel_error": disagree_rel_error,
                  "min_inside": min_inside}
    for name, v in thresholds.items():
        if not isinstance(v, int | float) or not np.isfinite(v) or v < 0:
            msg = f"{name} must be a finite number >= 0, got {v!r}"
            raise InvalidInputError(msg)
    if not isinstance(min_bins, int | np.integer) or min_bins < 1:
        msg = f"min_bins must be an integer >= 1, got {min_bins!r}"
        raise InvalidInputError(msg)

    pairs, how = pair_channels(base.channels, stack_nlf.channels, channel_map)
    ei = np.array([a for a, _ in pairs])
    si = np.array([b for _, b in pairs])
    used = "nlf" if post is None else point
    est = base.sigma if post is None or point == "map" else post.median
    ss = stack_nlf.sigma[si]
    sv = stack_nlf.valid[si] & np.isfinite(ss) & (ss > 0)
    mask = sv & base.valid[ei] if valid_only else sv
    band = None if post is None else (post.lower[ei], post.upper[ei])
    m = metrics(est[ei], ss, stack_nlf.lower[si], stack_nlf.upper[si],
                stack_nlf.count[si].astype(np.float64), mask, band)
    per: dict[str, Any] = {k: m.get(k) for k in _PER_PAIR}
    judged, reasons = verdict(m["summary"], has_band=post is not None, min_bins=min_bins,
                              agree=agree_rel_error, disagree=disagree_rel_error,
                              min_inside=min_inside)
    return Comparison(
        pairs=tuple((base.channels[a], stack_nlf.channels[b]) for a, b in pairs),
        intensity=base.intensity, estimate=est[ei],
        lower=None if band is None else band[0], upper=None if band is None else band[1],
        estimate_valid=base.valid[ei], stack_sigma=ss,
        stack_lower=stack_nlf.lower[si], stack_upper=stack_nlf.upper[si], stack_valid=sv,
        mask=mask, **per, summary=m["summary"], verdict=judged,
        reasons=tuple(reasons), credibility=None if post is None else float(post.credibility),
        point=used, thresholds={"min_bins": int(min_bins),
                                **{k: float(v) for k, v in thresholds.items()}},
        notes=(how, *notes),
    )
