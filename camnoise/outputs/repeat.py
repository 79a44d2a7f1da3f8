"""Repeatability: shots of one camera at one setting should give the same NLF.

The NLF belongs to the camera and its settings, not to the scene (Liu et al.
2006, Fig. 8), so single-image estimates from different shots should agree
within the estimator's own sampling spread.  This module measures

* the pairwise distance of the NLFs on the bins both shots support
  (:func:`nlf_distance`: RMS and relative RMS difference of σ);
* the estimator's spread on *one* camera, from the images themselves: each
  image is split into halves (left/right, top/bottom), each half is
  estimated, and the distance between the two halves -- same camera,
  different content -- is recorded (:func:`split_half_distances`);
* a verdict (:func:`repeatability`): a pair disagrees when its distance
  exceeds the threshold, a shot disagrees when it is over the threshold with
  most other shots.

Threshold
---------
A half image carries half the noise samples, so (for errors that scale as
``1/√n``) the difference of two half-image estimates has twice the variance of
the difference of two full-image estimates: split-half distances divided by
√2 are draws of the same-camera full-image distance.  The threshold is the
one-sided ``quantile`` (default 0.95) *prediction bound* for a new such draw,
treating log-distances as normal with the k reference values' mean and
standard deviation: ``exp(mean + t_{q, k-1} · sd · √(1 + 1/k))``.  Two full
images of the same camera exceed it with probability about ``1 - quantile``
(an empirical quantile of k ≈ 10 values would be exceeded far more often).

With five or more shots a better reference exists: the distances among the
*other* shots (same camera, different content, so they include the
estimator's content-dependent errors, which two halves of one image share
and therefore under-represent).  Each shot i then gets its own threshold, the
same prediction bound computed from the distances among the other n − 1
shots (leave-one-out, at least ``min_loo`` = 6 distances; the (n−1)(n−2)/2
distances among n − 1 shots are not independent, so the bound counts n − 1
values, not that many); the split-half
reference is used only for 2–4 shots.  Both are derived from the data at
hand, not guessed; tools/results/cli-reports.md reports how they calibrate on
simulated cameras.

Units: σ in normalized units of full scale; relative distances are fractions.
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

__all__ = [
    "SPLITS",
    "Repeatability",
    "nlf_distance",
    "repeatability",
    "repeatability_from_images",
    "split_half_distances",
    "split_needed",
]

SPLITS = ("columns", "rows")
"""How an image is halved: ``columns`` = left/right halves, ``rows`` = top/bottom."""

VERDICTS = ("consistent", "inconsistent", "insufficient")


@dataclass(frozen=True, eq=False)
class Repeatability(FrozenResult):
    """Pairwise agreement of the NLFs of several shots.

    Attributes
    ----------
    labels : tuple of str
        One label per shot (file names).
    rms : ndarray of shape (n, n)
        RMS difference of σ over the bins both shots support (normalized
        units); NaN where fewer than ``min_bins`` bins are shared.
    relative : ndarray of shape (n, n)
        RMS of the difference divided by the pair's mean σ, per bin.
    n_bins : ndarray of shape (n, n), int
        Shared (channel, bin) cells per pair.
    threshold : float
        Relative distance above which a pair disagrees.
    threshold_source : str
        How the threshold was obtained.
    reference : ndarray of shape (k,)
        Same-camera reference distances (split halves, relative), if any.
    disagreeing_pairs : tuple of (int, int)
        Pairs (i < j) whose relative distance exceeds the threshold.
    outliers : tuple of int
        Shots over the threshold with more than half of the shots they can be
        compared with (needs at least 3 shots).
    verdict : str
        ``"consistent"``, ``"inconsistent"`` (an outlier, or the only pair
        disagrees) or ``"insufficient"`` (fewer than two comparable shots).
    nlfs : tuple of NLF
        The compared curves, when kept.
    thresholds : ndarray of shape (n,)
        Each shot's own threshold (``threshold`` is their median).
    reasons : tuple of str
        Why that verdict, in words (with the thresholds it used).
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
        "thresholds": np.float64,
        "rms": np.float64,
        "relative": np.float64,
        "n_bins": np.int64,
        "reference": np.float64,
    }

    def __post_init__(self) -> None:
        self._freeze_arrays()
        object.__setattr__(self, "labels", tuple(str(s) for s in self.labels))
        object.__setattr__(self, "disagreeing_pairs",
                           tuple((int(i), int(j)) for i, j in self.disagreeing_pairs))
        object.__setattr__(self, "outliers", tuple(int(i) for i in self.outliers))
        object.__setattr__(self, "nlfs", tuple(self.nlfs))
        object.__setattr__(self, "reasons", tuple(str(r) for r in self.reasons))

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-compatible dict (the curves are summarized, not repeated)."""
        d = super().to_dict()
        d["nlfs"] = [{"label": lab, **n.to_dict()} for lab, n in
                     zip(self.labels, self.nlfs, strict=False)]
        for n in d["nlfs"]:
            n.pop("samples", None)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Repeatability:
        """Rebuild from :meth:`to_dict` output (the curves without their samples)."""
        expect_dict(data, "Repeatability.from_dict")
        curves = [{k: v for k, v in n.items() if k != "label"}
                  for n in data.get("nlfs") or () if isinstance(n, dict)]
        base = super().from_dict({**data, "nlfs": ()})
        return dataclasses.replace(base, nlfs=tuple(NLF.from_dict(n) for n in curves))


# --------------------------------------------------------------------------- distances
def _check_comparable(a: Any, b: Any) -> None:
    """Raise InvalidInputError unless ``a`` and ``b`` are NLFs on the same channels and grid."""
    for name, n in (("a", a), ("b", b)):
        if not isinstance(n, NLF):
            msg = f"{name} must be an NLF, got {type(n).__name__}"
            raise InvalidInputError(msg)
    if a.channels != b.channels or a.sigma.shape != b.sigma.shape:
        msg = f"cannot compare NLFs with channels {a.channels} and {b.channels}"
        raise InvalidInputError(msg)


def nlf_distance(a: NLF, b: NLF, *, min_bins: int = 8) -> tuple[float, float, int]:
    """Distance of two NLFs on the (channel, bin) cells both support.

    Parameters
    ----------
    a, b : NLF
        Curves with the same channels.
    min_bins : int
        Fewer shared cells than this gives NaN distances.

    Returns
    -------
    rms : float
        RMS of ``a.sigma - b.sigma`` (normalized units).
    relative : float
        RMS of ``(a - b) / ((a + b) / 2)`` (fraction).
    n : int
        Number of shared cells.

    Raises
    ------
    InvalidInputError
        Not NLFs, or different channels or grids.
    """
    _check_comparable(a, b)
    mask = a.valid & b.valid
    k = int(mask.sum())
    if k < max(int(min_bins), 1):
        return float("nan"), float("nan"), k
    d = a.sigma[mask] - b.sigma[mask]
    mean = np.maximum(0.5 * (a.sigma[mask] + b.sigma[mask]), 1e-12)
    return float(np.sqrt(np.mean(d**2))), float(np.sqrt(np.mean((d / mean) ** 2))), k


def _halves(image: np.ndarray, split: str) -> tuple[np.ndarray, np.ndarray]:
    if split == "columns":
        h = image.shape[1] // 2
        return image[:, :h], image[:, h:]
    if split == "rows":
        h = image.shape[0] // 2
        return image[:h], image[h:]
    msg = f"unknown split {split!r}; valid splits are {SPLITS}"
    raise InvalidInputError(msg)


def split_half_distances(
    image: np.ndarray,
    *,
    estimate: Callable[..., NLF],
    splits: Sequence[str] = SPLITS,
    min_bins: int = 8,
    rng: RNGLike = None,
    **estimate_kwargs: Any,
) -> list[float]:
    """Relative distances between NLF estimates of the two halves of one image.

    Parameters
    ----------
    image : ndarray of shape (M, N) or (M, N, C)
        The image (not modified).
    estimate : callable
        ``estimate(image, rng=..., **estimate_kwargs) -> NLF``.
    splits : sequence of {"columns", "rows"}
        Which halvings to use; each gives one distance.
    min_bins : int
        See :func:`nlf_distance`; halves sharing fewer bins give no distance.
    rng : int, Generator or None
        Seeds the estimates.

    Returns
    -------
    list of float
        One relative distance per split with enough shared bins (a split
        whose halves raise :class:`~camnoise.errors.EstimationError` gives
        none).
    """
    gen = as_rng(rng)
    arr = np.asarray(image)
    out: list[float] = []
    for split in splits:
        a, b = _halves(arr, split)
        try:
            na = estimate(a, rng=gen, **estimate_kwargs)
            nb = estimate(b, rng=gen, **estimate_kwargs)
        except EstimationError:
            continue  # a half too poor to estimate gives no reference distance
        _, rel, _ = nlf_distance(na, nb, min_bins=min_bins)
        if np.isfinite(rel):
            out.append(rel)
    return out


# --------------------------------------------------------------------------- verdict
def _prediction_bound(d: np.ndarray, quantile: float, *, n_independent: int | None = None
                      ) -> float:
    """One-sided log-normal prediction bound for a new draw like ``d`` (k >= 3 values).

    ``n_independent`` is the number of independent values the ``d`` carry when
    they are not independent: the m(m-1)/2 pairwise distances among m shots
    carry only m - 1 degrees of freedom, so the t quantile and the
    ``√(1 + 1/n)`` factor use ``n = m`` values, not ``m(m-1)/2``.
    """
    from scipy import stats

    logd = np.log(np.maximum(d, 1e-12))
    k = logd.size if n_independent is None else max(min(int(n_independent), logd.size), 2)
    t = float(stats.t.ppf(quantile, k - 1))
    return float(np.exp(logd.mean() + t * logd.std(ddof=1) * np.sqrt(1.0 + 1.0 / k)))


def _distance_matrices(nlfs: Sequence[NLF], min_bins: int
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`nlf_distance` of every pair, one shot against all later ones at a time."""
    n = len(nlfs)
    rms = np.full((n, n), np.nan)
    rel = np.full((n, n), np.nan)
    nb = np.zeros((n, n), np.int64)
    if n == 0:
        return rms, rel, nb
    for x in nlfs[1:]:
        _check_comparable(nlfs[0], x)
    sig = np.stack([np.asarray(x.sigma, np.float64).reshape(-1) for x in nlfs])
    val = np.stack([np.asarray(x.valid, bool).reshape(-1) for x in nlfs])
    need = max(int(min_bins), 1)
    for i in range(n):
        rms[i, i] = rel[i, i] = 0.0
        nb[i, i] = int(val[i].sum())
        if i + 1 == n:
            break
        m = val[i] & val[i + 1:]
        k = m.sum(axis=1)
        d = np.where(m, sig[i] - sig[i + 1:], 0.0)
        mean = np.maximum(0.5 * (sig[i] + sig[i + 1:]), 1e-12)
        with np.errstate(invalid="ignore", divide="ignore"):
            r = np.sqrt((d**2).sum(axis=1) / k)
            q = np.sqrt((np.where(m, d / mean, 0.0) ** 2).sum(axis=1) / k)
        ok = k >= need
        r, q = np.where(ok, r, np.nan), np.where(ok, q, np.nan)
        rms[i, i + 1:] = rms[i + 1:, i] = r
        rel[i, i + 1:] = rel[i + 1:, i] = q
        nb[i, i + 1:] = nb[i + 1:, i] = k
    return rms, rel, nb


def _leave_one_out_bounds(rel: np.ndarray, quantile: float) -> tuple[np.ndarray, np.ndarray]:
    """Return each shot's leave-one-out bound and the number of distances it used.

    :func:`_prediction_bound` (``n_independent = n - 1``) of the pairs not
    involving the shot, from the sums over all pairs less its row: O(n²).
    """
    from scipy import stats

    n = rel.shape[0]
    iu = np.triu(np.ones((n, n), bool), 1)
    fin = iu & np.isfinite(rel)
    logd = np.where(fin, np.log(np.maximum(np.where(fin, rel, 1.0), 1e-12)), 0.0)
    full = logd + logd.T
    cnt_pair = (fin | fin.T).sum(axis=1)
    count = int(fin.sum()) - cnt_pair
    s1 = logd.sum() - full.sum(axis=1)
    s2 = (logd**2).sum() - (full**2).sum(axis=1)
    bound = np.full(n, np.nan)
    ok = count >= 2
    if ok.any():
        c = count[ok].astype(np.float64)
        mean = s1[ok] / c
        var = np.maximum((s2[ok] - c * mean**2) / (c - 1.0), 0.0)
        k = np.maximum(np.minimum(float(n - 1), c), 2.0)
        t = stats.t.ppf(quantile, k - 1.0)
        bound[ok] = np.exp(mean + t * np.sqrt(var) * np.sqrt(1.0 + 1.0 / k))
    return bound, count


def repeatability(
    nlfs: Sequence[NLF],
    *,
    labels: Sequence[str] | None = None,
    reference: Iterable[float] | None = None,
    threshold: float | None = None,
    quantile: float = 0.95,
    min_bins: int = 8,
    min_loo: int = 6,
    max_threshold: float = 0.5,
) -> Repeatability:
    """Pairwise distances, disagreeing pairs and shots, and a verdict.

    Parameters
    ----------
    nlfs : sequence of NLF, or of images
        One estimate per shot (same camera and settings expected).  Images
        (ndarray or :class:`~camnoise.io.readers.Frame`) are estimated first:
        with neither ``threshold`` nor ``reference`` this is
        :func:`repeatability_from_images`.
    labels : sequence of str, optional
        Shot names; default ``"0"``, ``"1"``...
    reference : iterable of float, optional
        At least 3 same-camera split-half distances
        (:func:`split_half_distances`); the threshold is the ``quantile``
        prediction bound of their values divided by √2 (see the module notes).
    threshold : float, optional
        A relative distance given directly (overrides ``reference``).
    quantile : float
        Level of the prediction bound, in (0, 1).
    min_bins : int
        Minimum shared cells for a pair to be compared.
    min_loo : int
        With at least this many distances among the other shots (n >= 5 for
        the default 6), shot i's threshold is the ``quantile`` prediction
        bound of those distances (leave-one-out); otherwise the split-half
        ``reference`` is used.
    max_threshold : float
        A derived threshold above this relative distance means the shots'
        own estimates scatter so much that no shot could be found to differ:
        the verdict is then ``"insufficient"`` instead of ``"consistent"``
        (a check that cannot fail is not a check).  Not applied to a
        ``threshold`` given directly.

    Returns
    -------
    Repeatability
        ``thresholds`` holds each shot's threshold; a shot is an outlier
        when it exceeds its own threshold with more than half of the shots
        it can be compared with; a pair disagrees when its distance exceeds
        the smaller of the two shots' thresholds (the one whose reference
        does not contain the other shot if that one is odd).

    Raises
    ------
    InvalidInputError
        Neither ``threshold`` nor a non-empty ``reference``; bad labels or
        quantile.
    """
    nlfs = list(nlfs)
    if not all(isinstance(x, NLF) for x in nlfs):
        if nlfs and all(_is_image(x) for x in nlfs):
            images: list[np.ndarray] = [np.asarray(getattr(x, "array", x)) for x in nlfs]
            if threshold is None and reference is None:
                return repeatability_from_images(images, labels=labels, quantile=quantile,
                                                 min_bins=min_bins, min_loo=min_loo,
                                                 max_threshold=max_threshold)
            from camnoise.single.estimate import estimate_nlf

            nlfs = [estimate_nlf(im) for im in images]
        else:
            kinds = sorted({type(x).__name__ for x in nlfs if not isinstance(x, NLF)})
            msg = ("repeatability expects one NLF per shot (from estimate_nlf) or the shots' "
                   f"images (arrays or Frames, all of one kind); got {', '.join(kinds)}; for "
                   "images call repeatability_from_images(images)")
            raise InvalidInputError(msg)
    n = len(nlfs)
    labs = [str(i) for i in range(n)] if labels is None else [str(s) for s in labels]
    if len(labs) != n:
        msg = f"got {len(labs)} labels for {n} NLFs"
        raise InvalidInputError(msg)
    if not 0 < quantile < 1:
        msg = f"quantile must be in (0, 1), got {quantile}"
        raise InvalidInputError(msg)
    ref = np.array([r for r in (reference or ()) if np.isfinite(r)], dtype=np.float64)
    given = None
    if threshold is not None:
        given = float(threshold)
        if not np.isfinite(given) or given <= 0:
            msg = f"threshold must be a positive relative distance, got {threshold!r}"
            raise InvalidInputError(msg)
    rms, rel, nb = _distance_matrices(nlfs, min_bins)
    # Per-shot thresholds: the distances among the *other* shots when there are enough
    # of them (same camera, different content), else the split-half reference.
    thr = np.full(n, np.nan)
    sources: list[str] = []
    loo_bound, loo_count = _leave_one_out_bounds(rel, quantile)
    for i in range(n):
        if given is not None:
            thr[i] = given
            sources.append("given")
            continue
        if loo_count[i] >= min_loo:
            thr[i] = loo_bound[i]
            sources.append(f"leave-one-out: {100 * quantile:g}% prediction bound from the "
                           f"{loo_count[i]} distances among the other shots")
        elif ref.size >= 3:
            thr[i] = _prediction_bound(ref / np.sqrt(2.0), quantile)
            sources.append(f"split-half: {100 * quantile:g}% prediction bound from {ref.size} "
                           "same-camera half-image distances / √2")
        else:
            msg = (f"repeatability needs a threshold: with {n} shots pass reference= (at least "
                   f"3 split-half distances, see split_half_distances; got {ref.size}), use at "
                   f"least {_min_shots(min_loo)} shots, or pass threshold=")
            raise InvalidInputError(msg)
    upper = np.triu(np.isfinite(rel), 1)
    comparable = [(int(i), int(j)) for i, j in zip(*np.nonzero(upper), strict=True)]
    over_pair = upper & (rel > np.minimum(thr[:, None], thr[None, :]))
    pairs = [(int(i), int(j)) for i, j in zip(*np.nonzero(over_pair), strict=True)]
    outliers: list[int] = []
    if n >= 3:
        others = np.isfinite(rel) & ~np.eye(n, dtype=bool)
        n_others = others.sum(axis=1)
        n_over = (others & (rel > thr[:, None])).sum(axis=1)
        outliers = [int(i) for i in np.nonzero((n_others > 0) & (n_over > n_others / 2))[0]]
    distinct = sorted(set(sources), key=sources.index)
    lo, hi = float(np.min(thr)), float(np.max(thr))
    thr_text = (f"threshold {100 * lo:.1f}%" if hi - lo < 5e-4 else
                f"thresholds {100 * lo:.1f}% to {100 * hi:.1f}% per shot")
    reasons = [f"{thr_text} ({'; '.join(distinct)})"]
    if not comparable:
        verdict = "insufficient"
        reasons.append(f"no two shots share {min_bins} supported intensity bins")
    elif outliers or (len(comparable) == 1 and pairs):
        verdict = "inconsistent"
        worst = max((rel[i, j] for i, j in pairs), default=float("nan"))
        reasons.append(f"{len(outliers)} outlying shot(s), {len(pairs)} pair(s) over the "
                       f"threshold (largest distance {100 * worst:.1f}%)")
    elif given is None and hi > max_threshold:
        verdict = "insufficient"
        reasons.append(f"thresholds up to {100 * hi:.0f}% exceed {100 * max_threshold:.0f}%: "
                       "the estimates scatter so much that no shot could fail; use more "
                       "shots or plainer scenes, or give a threshold")
    else:
        verdict = "consistent"
        far = max((rel[i, j] for i, j in comparable), default=float("nan"))
        reasons.append(f"every pairwise distance within its threshold (largest "
                       f"{100 * far:.1f}%)")
    return Repeatability(
        labels=tuple(labs), rms=rms, relative=rel, n_bins=nb,
        threshold=float(np.median(thr)), threshold_source="; ".join(distinct), reference=ref,
        disagreeing_pairs=tuple(pairs), outliers=tuple(outliers), verdict=verdict,
        nlfs=tuple(nlfs), thresholds=thr, reasons=tuple(reasons),
    )


def _is_image(x: Any) -> bool:
    a = getattr(x, "array", x)
    return isinstance(a, np.ndarray) and a.ndim in (2, 3)


def _min_shots(min_loo: int) -> int:
    """Fewest shots n for which n - 1 shots give ``min_loo`` pairwise distances."""
    k = 2
    while (k - 1) * k // 2 < min_loo:
        k += 1
    return k + 1


def repeatability_from_images(
    images: Sequence[np.ndarray],
    *,
    labels: Sequence[str] | None = None,
    estimate: Callable[..., NLF] | None = None,
    splits: Sequence[str] | None = None,
    quantile: float = 0.95,
    min_bins: int = 8,
    min_loo: int = 6,
    max_threshold: float = 0.5,
    rng: RNGLike = None,
    progress: Callable[[str], None] | None = None,
    **estimate_kwargs: Any,
) -> Repeatability:
    """Estimate each shot's NLF, the split-half reference, and judge repeatability.

    Parameters
    ----------
    images : sequence of ndarray or Frame
        Shots of one camera at one setting (float in [0, 1] or uint8/uint16).
    labels : sequence of str, optional
        Shot names.
    estimate : callable, optional
        ``estimate(image, rng=..., **kw) -> NLF``; default
        :func:`camnoise.estimate_nlf`.
    splits : sequence of str, optional
        Halvings used for the split-half reference (see :data:`SPLITS`).
        Default: both, but only when there are too few shots for the
        leave-one-out reference (``split_needed(len(images))``); ``()``
        skips them.
    quantile, min_bins, min_loo, max_threshold
        See :func:`repeatability`.
    rng : int, Generator or None
        Seeds every estimate; the same seed gives the same result.
    progress : callable, optional
        Called with a short message after each estimate (for progress bars).
    **estimate_kwargs
        Passed to ``estimate``.

    Returns
    -------
    Repeatability
        With the full-image NLFs in ``nlfs``.

    Raises
    ------
    InvalidInputError
        Fewer than two images.
    EstimationError
        No image gave a split-half reference distance.
    """
    if len(images) < 2:
        msg = f"repeatability needs at least two shots, got {len(images)}"
        raise InvalidInputError(msg)
    if estimate is None:
        from camnoise.single.estimate import estimate_nlf

        estimate = estimate_nlf
    gen = as_rng(rng)
    labs = [str(i) for i in range(len(images))] if labels is None else list(labels)
    if splits is None:
        splits = SPLITS if split_needed(len(images), min_loo=min_loo) else ()
    nlfs: list[NLF] = []
    reference: list[float] = []
    images = [getattr(im, "array", im) for im in images]  # a Frame gives its array
    for lab, img in zip(labs, images, strict=True):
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


def split_needed(n_shots: int, *, min_loo: int = 6) -> bool:
    """Whether ``n_shots`` shots are too few for leave-one-out thresholds."""
    return (n_shots - 1) * (n_shots - 2) // 2 < min_loo
