"""Repeatability: shots of one camera at one setting should give the same NLF.

The NLF belongs to the camera, not the scene (Liu et al. 2006, Fig. 8); each shot is
judged against a threshold from the data (``docs/cli-outputs.md``).  σ in normalized
units; relative distances are fractions.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from camnoise._typing import RNGLike
from camnoise._validate import as_rng
from camnoise.errors import EstimationError, InvalidInputError
from camnoise.nlf import NLF, FrozenResult, expect_dict

__all__ = ["SPLITS", "Repeatability", "consensus_thresholds", "nlf_distance", "repeatability",
           "repeatability_from_images", "split_half_distances", "split_needed"]

SPLITS = ("columns", "rows")
"""How an image is halved: ``columns`` = left/right halves, ``rows`` = top/bottom."""


@dataclass(frozen=True, eq=False)
class Repeatability(FrozenResult):
    """Pairwise agreement of the NLFs of n shots.

    ``rms`` and ``relative`` are (n, n), NaN under ``min_bins`` shared cells; ``thresholds``
    per shot, ``threshold`` their median; ``verdict`` one of "consistent", "inconsistent",
    "insufficient", ``reasons`` why.
    """

    labels: tuple[str, ...]
    rms: np.ndarray
    relative: np.ndarray
    n_bins: np.ndarray
    threshold: float
    threshold_source: str
    reference: np.ndarray
    disagreeing_pairs: tuple[tuple[int, int], ...] = ()
    outliers: tuple[int, ...] = ()
    verdict: str = "insufficient"
    nlfs: tuple[NLF, ...] = field(default_factory=tuple)
    thresholds: np.ndarray | None = None
    reasons: tuple[str, ...] = ()

    _ARRAYS: ClassVar[dict[str, Any]] = {
        "thresholds": np.float64, "rms": np.float64, "relative": np.float64,
        "n_bins": np.int64, "reference": np.float64,
    }
    _SHAPES: ClassVar[dict[str, tuple[str, ...]]] = {
        "rms": ("n", "n"), "relative": ("n", "n"), "n_bins": ("n", "n"), "thresholds": ("n",),
        "reference": ("k",),
    }

    def __post_init__(self) -> None:
        super().__post_init__()
        for name, conv in (("labels", str), ("outliers", int), ("reasons", str),
                           ("nlfs", lambda n: n)):
            object.__setattr__(self, name, tuple(conv(v) for v in getattr(self, name)))
        object.__setattr__(self, "disagreeing_pairs",
                           tuple((int(i), int(j)) for i, j in self.disagreeing_pairs))

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-compatible dict (the curves without their samples)."""
        d = super().to_dict()
        d["nlfs"] = [{"label": lab, **{k: v for k, v in n.to_dict().items() if k != "samples"}}
                     for lab, n in zip(self.labels, self.nlfs, strict=False)]
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Repeatability:
        """Rebuild from :meth:`to_dict` output (the curves without their samples)."""
        expect_dict(data, "Repeatability.from_dict")
        curves = [NLF.from_dict({k: v for k, v in n.items() if k != "label"})
                  for n in data.get("nlfs") or () if isinstance(n, dict)]
        return dataclasses.replace(super().from_dict({**data, "nlfs": ()}), nlfs=tuple(curves))


def nlf_distance(a: NLF, b: NLF, *, min_bins: int = 8) -> tuple[float, float, int]:
    """RMS of ``a - b`` and of ``(a - b) / mean`` over the shared valid cells, and their count.

    Both distances are NaN with fewer than ``min_bins`` shared cells.
    """
    if not (isinstance(a, NLF) and isinstance(b, NLF)) or a.channels != b.channels:
        what = [n.channels if isinstance(n, NLF) else type(n).__name__ for n in (a, b)]
        msg = f"cannot compare NLFs with channels {what[0]} and {what[1]}"
        raise InvalidInputError(msg)
    mask = a.valid & b.valid
    k = int(mask.sum())
    if k < max(int(min_bins), 1):
        return float("nan"), float("nan"), k
    d = a.sigma[mask] - b.sigma[mask]
    mean = np.maximum(0.5 * (a.sigma[mask] + b.sigma[mask]), 1e-12)
    return float(np.sqrt(np.mean(d**2))), float(np.sqrt(np.mean((d / mean) ** 2))), k


def split_half_distances(image: np.ndarray, *, estimate: Callable[..., NLF],
                         splits: Sequence[str] = SPLITS, min_bins: int = 8, rng: RNGLike = None,
                         **estimate_kwargs: Any) -> list[float]:
    """Relative distances between the NLFs ``estimate`` gives the two halves of one image.

    One per split of ``splits`` whose halves share ``min_bins`` cells and estimate.
    """
    gen = as_rng(rng)
    arr = np.asarray(image)
    out: list[float] = []
    for split in splits:
        if split not in SPLITS:
            msg = f"unknown split {split!r}; valid splits are {SPLITS}"
            raise InvalidInputError(msg)
        axis = 1 if split == "columns" else 0
        h = arr.shape[axis] // 2
        a, b = (arr[:, :h], arr[:, h:]) if axis else (arr[:h], arr[h:])
        try:
            na = estimate(a, rng=gen, **estimate_kwargs)
            nb = estimate(b, rng=gen, **estimate_kwargs)
        except EstimationError:
            continue  # a half too poor to estimate gives no reference distance
        rel = nlf_distance(na, nb, min_bins=min_bins)[1]
        if np.isfinite(rel):
            out.append(rel)
    return out


def _bound(mean: Any, sd: Any, k: Any, quantile: float) -> Any:
    """One-sided log-normal prediction bound ``exp(mean + t_{q, k-1} sd √(1 + 1/k))``."""
    from scipy.special import stdtrit  # t quantile (what stats.t.ppf calls); 16 MB: when needed

    return np.exp(mean + stdtrit(k - 1.0, quantile) * sd * np.sqrt(1.0 + 1.0 / k))


def _prediction_bound(d: np.ndarray, quantile: float, *, n_independent: int | None = None
                      ) -> float:
    """Prediction bound for a new draw like ``d`` (k >= 3 values).

    Distances below a tenth of their median are left out (they would widen every bound);
    ``n_independent``: the independent values ``d`` carries.
    """
    logd = np.log(np.maximum(d, 1e-12))
    kept = logd[logd >= np.median(logd) - np.log(10.0)]
    if kept.size >= 3:
        logd = kept
    k = logd.size if n_independent is None else max(min(int(n_independent), logd.size), 2)
    return float(_bound(logd.mean(), logd.std(ddof=1), float(k), quantile))


def _distance_matrices(nlfs: Sequence[NLF], min_bins: int
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`nlf_distance` of every pair, one shot against all later ones at a time."""
    n = len(nlfs)
    rms, rel = np.full((n, n), np.nan), np.full((n, n), np.nan)
    nb = np.zeros((n, n), np.int64)
    if n == 0:
        return rms, rel, nb
    for x in nlfs[1:]:
        nlf_distance(nlfs[0], x)  # same channels, or the error
    sig = np.stack([x.sigma.reshape(-1) for x in nlfs])
    val = np.stack([x.valid.reshape(-1) for x in nlfs])
    for i in range(n):
        rms[i, i] = rel[i, i] = 0.0
        nb[i, i] = int(val[i].sum())
        m = val[i] & val[i + 1:]
        k = m.sum(axis=1)
        d = np.where(m, sig[i] - sig[i + 1:], 0.0)
        mean = np.maximum(0.5 * (sig[i] + sig[i + 1:]), 1e-12)
        with np.errstate(invalid="ignore", divide="ignore"):
            r = np.sqrt((d**2).sum(axis=1) / k)
            q = np.sqrt((np.where(m, d / mean, 0.0) ** 2).sum(axis=1) / k)
        ok = k >= max(int(min_bins), 1)
        rms[i, i + 1:] = rms[i + 1:, i] = np.where(ok, r, np.nan)
        rel[i, i + 1:] = rel[i + 1:, i] = np.where(ok, q, np.nan)
        nb[i, i + 1:] = nb[i + 1:, i] = k
    return rms, rel, nb


def _pairs_among(rel: np.ndarray, members: np.ndarray) -> np.ndarray:
    """Return the finite distances among the shots ``members`` marks (each pair once)."""
    m = np.flatnonzero(members)
    sub = rel[np.ix_(m, m)][np.triu_indices(m.size, 1)]
    return sub[np.isfinite(sub)]


def _median_to(rel: np.ndarray, i: int, members: np.ndarray) -> float:
    """Median distance of shot ``i`` to the other shots ``members`` marks (inf: none)."""
    m = members.copy()
    m[i] = False
    d = rel[i, m]
    d = d[np.isfinite(d)]
    return float(np.median(d)) if d.size else float("inf")


def _bound_without(rel: np.ndarray, i: int, core: np.ndarray, quantile: float,
                   min_loo: int) -> float:
    """Prediction bound from the distances among the core shots other than ``i``.

    The whole core's when those give fewer than ``min_loo`` distances; NaN under 3.
    """
    others = core.copy()
    others[i] = False
    ref, k = _pairs_among(rel, others), int(others.sum())
    if ref.size < min_loo:
        ref, k = _pairs_among(rel, core), int(core.sum())
    return _prediction_bound(ref, quantile, n_independent=k - 1) if ref.size >= 3 else np.nan


def consensus_thresholds(rel: np.ndarray, quantile: float, *, min_loo: int = 6,
                         cap: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Each shot's threshold from the shots that agree, never from the shot judged; the core.

    Robust to odd shots, up to nearly half of them: a core of consistent shots grows
    from the four of smallest median distance under a strict bound, and each shot's
    threshold is the ``quantile`` bound of the distances among the core's other shots;
    a shot farther than ``cap`` never joins.  ``rel`` is (n, n), n >= 4; returns the
    thresholds (NaN where no bound exists) and the core mask.
    """
    n = rel.shape[0]
    everyone = np.ones(n, bool)
    central = np.array([_median_to(rel, i, everyone) for i in range(n)])
    core = np.zeros(n, bool)
    core[np.argsort(central, kind="stable")[:4]] = True
    strict = 1.0 - (1.0 - quantile) / 5.0
    for _ in range(2 * n + 2):
        new = np.array([_median_to(rel, i, core) <= min(cap, _bound_without(
            rel, i, core, strict, min_loo)) for i in range(n)])
        if new.sum() < 4 or (new == core).all():
            break
        core = new
    thr = np.array([_bound_without(rel, i, core, quantile, min_loo) for i in range(n)])
    return thr, core


def repeatability(nlfs: Sequence[NLF], *, labels: Sequence[str] | None = None,
                  reference: Iterable[float] | None = None, threshold: float | None = None,
                  quantile: float = 0.95, min_bins: int = 8, min_loo: int = 6,
                  max_threshold: float = 0.5) -> Repeatability:
    """Judge the NLFs of several shots: pairwise distances, disagreeing pairs, outliers.

    A shot's threshold is ``threshold``, else the leave-one-out bound (``min_loo``
    distances), else the split-half ``reference`` bound; an outlier exceeds it with over
    half of its comparisons; a threshold above ``max_threshold`` gives ``"insufficient"``.
    """
    nlfs = list(nlfs)
    if not all(isinstance(x, NLF) for x in nlfs):
        kinds = sorted({type(x).__name__ for x in nlfs if not isinstance(x, NLF)})
        msg = (f"repeatability expects one NLF per shot (from estimate_nlf), got "
               f"{', '.join(kinds)}; for the shots' images call repeatability_from_images")
        raise InvalidInputError(msg)
    n = len(nlfs)
    labs = [str(i) for i in range(n)] if labels is None else [str(s) for s in labels]
    if len(labs) != n or not 0 < quantile < 1:
        msg = f"got {len(labs)} labels for {n} NLFs and quantile {quantile} (need 0 < q < 1)"
        raise InvalidInputError(msg)
    if threshold is not None and (not np.isfinite(threshold) or threshold <= 0):
        msg = f"threshold must be a positive relative distance, got {threshold!r}"
        raise InvalidInputError(msg)
    ref = np.array([r for r in (reference or ()) if np.isfinite(r)], dtype=np.float64)
    rms, rel, nb = _distance_matrices(nlfs, min_bins)
    # Per-shot thresholds: with enough shots, from the shots that agree (the consensus
    # core), never from the shot judged; else from the split-half reference.
    robust = threshold is None and n >= _min_shots(min_loo)
    core = np.ones(n, bool)
    thr = np.full(n, np.nan)
    if robust:
        thr, core = consensus_thresholds(rel, quantile, min_loo=min_loo, cap=max_threshold)
    sources: list[str] = []
    for i in range(n):
        if threshold is not None:
            thr[i], source = threshold, "given"
        elif robust and np.isfinite(thr[i]):
            source = (f"{100 * quantile:g}% prediction bound from the distances among the "
                      "other shots that agree (the shot judged and the odd ones left out)")
        elif ref.size >= 3:
            thr[i], source = _prediction_bound(ref / np.sqrt(2.0), quantile), (
                f"split-half: {100 * quantile:g}% prediction bound from {ref.size} "
                "same-camera half-image distances / √2")
        else:
            msg = (f"repeatability needs a threshold: with {n} shots pass reference= (at least "
                   f"3 split-half distances, see split_half_distances; got {ref.size}), use at "
                   f"least {_min_shots(min_loo)} shots, or pass threshold=")
            raise InvalidInputError(msg)
        if source not in sources:
            sources.append(source)
    upper = np.triu(np.isfinite(rel), 1)
    comparable = list(zip(*np.nonzero(upper), strict=True))
    pairs = [(int(i), int(j)) for i, j in zip(*np.nonzero(
        upper & (rel > np.minimum(thr[:, None], thr[None, :]))), strict=True)]
    outliers: list[int] = []
    if robust:  # a shot beyond its threshold from most of the agreeing others
        outliers = [i for i in range(n) if _median_to(rel, i, core) > thr[i]]
    elif n >= 3:
        others = np.isfinite(rel) & ~np.eye(n, dtype=bool)
        n_others = others.sum(axis=1)
        n_over = (others & (rel > thr[:, None])).sum(axis=1)
        outliers = [int(i) for i in np.nonzero((n_others > 0) & (n_over > n_others / 2))[0]]
    lo, hi = float(np.min(thr)), float(np.max(thr))
    reasons = [(f"threshold {100 * lo:.1f}%" if hi - lo < 5e-4 else
                f"thresholds {100 * lo:.1f}% to {100 * hi:.1f}% per shot")
               + f" ({'; '.join(sources)})"]
    core_hi = float(np.max(thr[core])) if core.any() else hi
    if not comparable:
        verdict = "insufficient"
        reasons.append(f"no two shots share {min_bins} supported intensity bins")
    elif threshold is None and core_hi > max_threshold:
        verdict = "insufficient"
        reasons.append(f"thresholds up to {100 * core_hi:.0f}% exceed "
                       f"{100 * max_threshold:.0f}%: the estimates of the agreeing shots "
                       "scatter so much that no shot could fail; use more shots or plainer "
                       "scenes, or give a threshold")
    elif outliers or (len(comparable) == 1 and pairs):
        verdict = "inconsistent"
        odd = [labs[i] for i in outliers]
        worst = max((rel[i, j] for i, j in pairs), default=float("nan"))
        reasons.append((f"{len(odd)} shot(s) disagree with the others: {', '.join(odd)}"
                        if odd else "the two shots disagree")
                       + f" (largest distance {100 * worst:.1f}%)")
    else:
        verdict = "consistent"
        far = max(rel[i, j] for i, j in comparable)
        if pairs:
            reasons.append(f"{len(pairs)} of {len(comparable)} pairs over the threshold, as "
                           f"expected by chance at the {100 * quantile:g}% level; no shot "
                           f"disagrees with most others (largest distance {100 * far:.1f}%)")
        else:
            reasons.append(f"every pairwise distance within its threshold (largest "
                           f"{100 * far:.1f}%)")
    return Repeatability(
        labels=tuple(labs), rms=rms, relative=rel, n_bins=nb,
        threshold=float(np.median(thr)), threshold_source="; ".join(sources), reference=ref,
        disagreeing_pairs=tuple(pairs), outliers=tuple(outliers), verdict=verdict,
        nlfs=tuple(nlfs), thresholds=thr, reasons=tuple(reasons),
    )


def _min_shots(min_loo: int) -> int:
    """Fewest shots n for which n - 1 shots give ``min_loo`` pairwise distances."""
    k = 2
    while (k - 1) * k // 2 < min_loo:
        k += 1
    return k + 1


def split_needed(n_shots: int, *, min_loo: int = 6) -> bool:
    """Whether ``n_shots`` shots are too few for leave-one-out thresholds."""
    return (n_shots - 1) * (n_shots - 2) // 2 < min_loo


def repeatability_from_images(images: Sequence[np.ndarray], *, estimate: Callable[..., NLF],
                              labels: Sequence[str] | None = None,
                              splits: Sequence[str] | None = None, quantile: float = 0.95,
                              min_bins: int = 8, min_loo: int = 6, max_threshold: float = 0.5,
                              rng: RNGLike = None, progress: Callable[[str], None] | None = None,
                              **estimate_kwargs: Any) -> Repeatability:
    """Estimate each shot's NLF (and split halves when too few shots), then :func:`repeatability`.

    ``estimate(image, rng=..., **estimate_kwargs) -> NLF``; ``progress`` is called after
    each image.  EstimationError when the halves give fewer than 3 reference distances.
    """
    if len(images) < 2:
        msg = f"repeatability needs at least two shots, got {len(images)}"
        raise InvalidInputError(msg)
    gen = as_rng(rng)
    labs = [str(i) for i in range(len(images))] if labels is None else list(labels)
    if splits is None:
        splits = SPLITS if split_needed(len(images), min_loo=min_loo) else ()
    nlfs: list[NLF] = []
    reference: list[float] = []
    for lab, im in zip(labs, images, strict=True):
        img = getattr(im, "array", im)  # a Frame gives its array
        nlfs.append(estimate(img, rng=gen, **estimate_kwargs))
        if progress:
            progress(f"{lab}: estimated")
        if splits:
            reference += split_half_distances(img, estimate=estimate, splits=splits,
                                              min_bins=min_bins, rng=gen, **estimate_kwargs)
            if progress:
                progress(f"{lab}: halves estimated")
    if splits and len(reference) < 3:
        msg = (f"only {len(reference)} split-half reference distances (need 3; halves share "
               "too few supported bins); use larger images, more shots, or pass a threshold "
               "to repeatability()")
        raise EstimationError(msg, partial=nlfs)
    return repeatability(nlfs, labels=labs, reference=reference, quantile=quantile,
                         min_bins=min_bins, min_loo=min_loo, max_threshold=max_threshold)
