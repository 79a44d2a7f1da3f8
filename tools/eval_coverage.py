"""Calibration and validation of the posterior bands.

Synthetic cases: clean BSDS500 images go through a random saturated DoRF CRF,
CCD noise of random σs, σc, RGGB mosaic + bilinear demosaic and 8-bit
quantization (camnoise.model.simulate); the true NLF (camnoise.model.simulate.true_nlf)
is known.  Real cases: the pairs of real_pairs/nam_cbdnet and real_pairs/cc60_xu2018
(σ of noisy − mean per intensity bin, 32 bins with ≥ 300 px; the band rebinned to
32 by averaging), grouped by camera.

The one calibration command (re-run it whenever the estimator changes; ≈ 15 min of
sampling on a loaded 2-core machine, then a few minutes of fitting; a re-run with the
same CACHE_DIR reuses the draws, so empty it after an estimator change):

  python tools/eval_coverage.py --calibrate --fit-correction --fixed-reference --cache CACHE_DIR

samples the posterior with every calibrated term of the band model off
(``inflation=1``, ``discrepancy_gain=0``, ``extrapolation_growth=0``; the
effective counts of ``error_correlation`` stay on, they are part of the
sampled likelihood) and caches the draws in CACHE_DIR: 48 synthetic train cases
on the grain-free CC60 sources (seed 101; ``--train-source bsds``: BSDS500 train
photos, which carry grain of their own), every real pair (DSLR, phones), the
compact burst's frames, and the held-out BSDS500 test and grain-free Nam cases.
Then it fits offline, exactly (the band model acts on the draws), each term on its
own data:

  0. (``--fit-correction``) the processed-noise correction
     (camnoise.single.processed.COEFFICIENTS) on the DSLR pairs and the synthetic
     train cases, cross-validated by camera and by class (tools/eval_processing.py's
     fit); the cached draws are rescaled from the shipped correction to the fitted one;
  1. the inflation c (the c whose 90 % band covers 90 % of the measured bins) and the
     extrapolation growth g on the grain-free synthetic train cases only;
  2. the processing discrepancy's gain λ₁ on the DSLR pairs, the worst camera's 90 %
     coverage closest to 90 % (reference A₀ = exp(AREA_START) with
     ``--fixed-reference``, else fitted too; κ stays, chosen on the simulator), each
     camera also scored under a fit on the others;
  3. the white-noise factor (camnoise.single.bands.WHITE_INFLATION) on the phones,
     each phone also scored under a fit on the others.

It prints the values to put in camnoise.single.posterior (DEFAULT_*), bands and
processed, and every cached set's figures under the fitted and the shipped values.

Validation of the shipped defaults (never used for fitting):

  python tools/eval_coverage.py --split test --n-images 32 --seed 7
  python tools/eval_coverage.py --real            # by camera, all 79 pairs

Writes a JSON of the per-image records (--out) and (with --plot) a PNG.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
import warnings
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab.clean import clean_sources
from lab.files import atomic_path, plain, write_json
from lab.protocols import (
    DEFAULT_DATA,
    burst_cases,
    camera_cases,
    camera_of,
    class_of,
    coverage_cases,
    image_files,
    read_rgb,
    real_cases,
)

import camnoise
from camnoise.model.simulate import simulate_noise
from camnoise.single import bands, processed
from camnoise.single import posterior as cp
from camnoise.single.options import is_white

LEVELS = (0.5, 0.68, 0.8, 0.9, 0.95)
#: Curve draws kept per posterior for the PIT ranks (finer than the library's default).
PIT_DRAWS = 2000


def _pit(post, truth_sigma: np.ndarray) -> np.ndarray:
    """Rank of the truth among the draws per (channel, bin): u in [0, 1]."""
    d = post.draws  # (D, C, B)
    below = (d < truth_sigma[None]).mean(axis=0)
    ties = (d == truth_sigma[None]).mean(axis=0)
    return below + 0.5 * ties


def _coverage_of(u: np.ndarray, level: float) -> np.ndarray:
    a = (1 - level) / 2
    return (u >= a) & (u <= 1 - a)


def run_synthetic(args) -> dict:
    records = []
    t_all = time.perf_counter()
    cases = (clean_cases(args.data, args.n_images, args.seed, "nam") if args.split == "clean"
             else coverage_cases(args.data, args.split, args.n_images, args.seed))
    for name, img, truth, params in cases:
        t0 = time.perf_counter()
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            post = camnoise.sample_posterior(img, rng=args.seed + len(records),
                                             sampler=_sampler_options(args, PIT_DRAWS))
        dt = time.perf_counter() - t0
        valid = post.map.valid
        u = _pit(post, truth.sigma)
        lo, hi = post.lower, post.upper
        # Deviations from the median, per level, for the offline fit of the inflation c
        # (the band of inflated draws is exactly median + c (q - median)).
        dev_levels = {}
        for c in LEVELS:
            q_lo, q_hi = post.band(c)
            dev_levels[str(c)] = {"dl": (post.median - q_lo)[valid].tolist(),
                                  "du": (q_hi - post.median)[valid].tolist()}
        rec = {
            "name": name, **params, "seconds": dt,
            "n_valid": int(valid.sum()),
            "u": u[valid].tolist(),
            "channel": np.nonzero(valid)[0].tolist(),
            "bin": np.nonzero(valid)[1].tolist(),
            "err": (truth.sigma - post.median)[valid].tolist(),
            "dev_levels": dev_levels,
            "map_rel_err": float(np.mean(np.abs(post.map.sigma - truth.sigma)[valid]
                                         / truth.sigma[valid])) if valid.any() else None,
            "band_rel_width": float(np.mean(((hi - lo) / np.maximum(truth.sigma, 1e-9))[valid]))
            if valid.any() else None,
            "stop_reason": post.diagnostics["stop_reason"],
            "n_tau": post.diagnostics["n_tau"],
            "ess": post.diagnostics["ess"],
            "acceptance": post.diagnostics["acceptance_fraction"],
            "warnings": [str(x.message) for x in w],
        }
        cov = {str(c): float(_coverage_of(u[valid], c).mean()) if valid.any() else None
               for c in LEVELS}
        rec["coverage"] = cov
        records.append(rec)
        print(f"{len(records):3d} {name:>8} crf={params['crf']:3d} ss={params['sigma_s']:.3f} "
              f"sc={params['sigma_c']:.3f} valid={rec['n_valid']:3d} "
              f"cov50={cov['0.5']} cov90={cov['0.9']} maprel={rec['map_rel_err']} "
              f"{rec['stop_reason']} ntau={rec['n_tau']:.0f} {dt:.1f}s", flush=True)
    out = {"mode": "synthetic", "split": args.split,
           "model_error": args.model_error if args.model_error is not None
           else cp.DEFAULT_MODEL_ERROR,
           "inflation": args.inflation if args.inflation is not None else cp.DEFAULT_INFLATION,
           "seed": args.seed,
           "n_images": len(records), "seconds_total": time.perf_counter() - t_all,
           "records": records}
    out["table"] = _table(records)
    return out


def _table(records: list[dict]) -> dict:
    u = np.concatenate([np.asarray(r["u"]) for r in records if r["n_valid"]])
    per_img = {str(c): [r["coverage"][str(c)] for r in records if r["n_valid"]] for c in LEVELS}
    tab = {}
    for c in LEVELS:
        pi = np.asarray(per_img[str(c)], dtype=float)
        tab[str(c)] = {
            "pooled": float(_coverage_of(u, c).mean()),
            "image_median": float(np.median(pi)),
            "image_q25": float(np.quantile(pi, 0.25)),
            "image_q75": float(np.quantile(pi, 0.75)),
            "image_mean": float(np.mean(pi)),
        }
    tab["n_bins"] = int(u.size)
    tab["n_images_with_valid_bins"] = len(per_img["0.5"])
    # Where the truth falls: below the band / above the band at 90 %.
    tab["below_90"] = float((u < 0.05).mean())
    tab["above_90"] = float((u > 0.95).mean())
    return tab


def _sampler_options(args: argparse.Namespace, n_draws: int | None = None) -> Any:
    """The sampler settings of the command line (defaults where not given)."""
    kw: dict[str, Any] = {"max_seconds": args.max_seconds, "model_error": args.model_error}
    if args.inflation is not None:
        kw["inflation"] = args.inflation
    if n_draws is not None:
        kw["n_draws"] = n_draws
    return camnoise.PosteriorOptions(**kw)


# --------------------------------------------------------------------------- real pairs
def run_real(args) -> dict:
    """The shipped defaults on every real pair, grouped by camera."""
    records = []
    for meta, noisy, gt, cnt in real_cases(args.data, ("nam", "cc60")):
        t0 = time.perf_counter()
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            post = camnoise.sample_posterior(noisy, rng=15, sampler=_sampler_options(args))
        dt = time.perf_counter() - t0
        rec = {**meta, "fold": camera_of(meta), "seconds": dt,
               **_real_figures(post.median, post.lower, post.upper, gt, cnt),
               "stop_reason": post.diagnostics["stop_reason"],
               "n_tau": post.diagnostics["n_tau"],
               "processing_excess": post.diagnostics.get("processing_excess"),
               "warnings": [str(x.message) for x in w]}
        records.append(rec)
        print(f"{meta['name']:>40}: bins={rec['n_bins']} inside90={rec['inside_90']:.2f} "
              f"above={rec['above']:.2f} below={rec['below']:.2f} "
              f"rel(median)={rec['median_rel_err']:.3f} {dt:.1f}s", flush=True)
    return {"mode": "real", "n_pairs": len(records), "records": records,
            "by_camera": _by_fold(records)}


def _reb(a: np.ndarray, nb: int = 32) -> np.ndarray:
    return a.reshape(a.shape[0], nb, -1).mean(axis=2)


def _real_figures(med, lo, hi, gt, cnt) -> dict:
    """Band figures of one real pair on its truth bins (32-bin protocol)."""
    L, H, M = _reb(lo), _reb(hi), _reb(med)
    ok = np.isfinite(gt) & (gt > 0)
    w = cnt[ok].astype(float)
    ins = (gt[ok] >= L[ok]) & (gt[ok] <= H[ok])
    return {"n_bins": int(ok.sum()), "inside_90": float(ins.mean()),
            "below": float((gt[ok] < L[ok]).mean()), "above": float((gt[ok] > H[ok]).mean()),
            "width": float(np.median((H[ok] - L[ok]) / gt[ok])),
            "median_rel_err": float(np.sum(w * np.abs(M[ok] - gt[ok]) / gt[ok]) / np.sum(w))}


def _by_fold(records: list[dict]) -> dict:
    groups: dict[str, list[dict]] = {}
    for r in records:
        groups.setdefault(r["fold"], []).append(r)
    groups["all"] = records
    out = {}
    for k, rs in groups.items():
        n = np.array([r["n_bins"] for r in rs], dtype=float)
        out[k] = {"n": len(rs),
                  "inside_90": float(np.sum(n * [r["inside_90"] for r in rs]) / n.sum()),
                  "above": float(np.sum(n * [r["above"] for r in rs]) / n.sum()),
                  "below": float(np.sum(n * [r["below"] for r in rs]) / n.sum()),
                  "width": float(np.median([r["width"] for r in rs])),
                  "median_rel_err": float(np.median([r["median_rel_err"] for r in rs]))}
    return out


# --------------------------------------------------------------------------- calibration
RAW = {"inflation": 1.0, "discrepancy_gain": 0.0, "extrapolation_growth": 0.0,
       "bit_depth": 32}
"""The band-model terms that the calibration fits, off while the draws are cached (a
32-bit floor is none; the input's own bit depth is cached and applied offline)."""
_CACHE_DRAWS = 400


def harvest(args: argparse.Namespace) -> list[Path]:
    """Cache raw posterior draws of the calibration and scoring cases under ``args.cache``.

    Fitted on: the synthetic train cases (``--train-source``) and the DSLR pairs.  Scored
    only: the phones, the compact burst's frames, BSDS500 test (32, seed 7) and the
    grain-free Nam sources (32, seed 7), the cases of ``--split test`` / ``--split clean``.
    """
    cache: Path = args.cache
    cache.mkdir(parents=True, exist_ok=True)
    opts = camnoise.PosteriorOptions(**RAW, n_draws=_CACHE_DRAWS)
    paths = []

    def keep(name: str, img, seed: int, truth, cnt, meta: dict) -> None:
        path = cache / f"{name}.npz"
        paths.append(path)
        if path.exists():
            return
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            post = camnoise.sample_posterior(img, rng=seed, sampler=opts)
        d = post.diagnostics
        bits = bands.bit_depth_of(img)
        C = post.draws.shape[1]
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez_compressed(
                fh, draws=post.draws.astype(np.float32), valid=post.map.valid, truth=truth,
                cnt=np.zeros(0) if cnt is None else cnt,
                correlation_area=np.asarray(post.map.diagnostics.get("correlation_area",
                                                                     [0.0])),
                ratio=processed.ratio_of(post.map, C), map_sigma=post.map.sigma,
                bits=-1 if bits is None else int(bits),
                meta=json.dumps(plain(meta)))
        print(f"cached {name} ({d['time_total_s']:.1f} s)", flush=True)

    cases = (clean_cases(args.data, args.n_images, args.seed) if args.train_source == "clean"
             else coverage_cases(args.data, "train", args.n_images, args.seed))
    tag = "clean_" if args.train_source == "clean" else ""
    for k, (name, img, truth, params) in enumerate(cases):
        keep(f"syn_train_{tag}{args.seed}_{k:02d}_{name}", img, args.seed + k, truth.sigma, None,
             {"kind": "syn", **params})
    for meta, noisy, gt, cnt in real_cases(args.data, ("nam", "cc60", "sidd")):
        kind = "real" if class_of(meta) == "DSLR" else "phone"
        keep(f"{kind}_{meta['set']}_{meta['name']}", noisy, 15, gt, cnt,
             {"kind": kind, "fold": camera_of(meta), **meta})
    for k, (meta, frame, gt, cnt) in enumerate(burst_cases(args.data)):
        keep(f"compact_{meta['name']}", frame, k, gt, cnt,
             {"kind": "compact", "fold": camera_of(meta), **meta})
    for split, cs in (("bsds", coverage_cases(args.data, "test", 32, 7)),
                      ("clean_nam", clean_cases(args.data, 32, 7, "nam"))):
        for k, (name, img, truth, params) in enumerate(cs):
            keep(f"test_{split}_7_{k:02d}_{name}", img, 7 + k, truth.sigma, None,
                 {"kind": "test", **params})
    _source_floors(args.data, cache)
    return paths


def _source_floors(data: Path, cache: Path) -> None:
    """Cache each held-out synthetic case's floor: the estimate of its scene rendered
    without noise (same curve, mosaic, demosaic, 8 bits), the source's own grain and
    texture as the estimator reads them (``NAME.floor.npy``)."""
    files = {f.stem: f for f in image_files(data, "test")}
    sources = {x.name: x.image for x in clean_sources(data, "nam", how="mosaic")}
    for split, load, cs in (("bsds", lambda n: read_rgb(files[n]),
                             coverage_cases(data, "test", 32, 7)),
                            ("clean_nam", lambda n: sources[n], clean_cases(data, 32, 7, "nam"))):
        for k, (name, _, _, params) in enumerate(cs):
            path = cache / f"test_{split}_7_{k:02d}_{name}.floor.npy"
            if path.exists():
                continue
            quiet = simulate_noise(load(name), crf=params["crf"], sigma_s=0.0, sigma_c=0.0,
                                   demosaic=True, quantize=8, rng=0)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    sig = camnoise.estimate_nlf(np.rint(quiet * 255).astype(np.uint8),
                                                rng=0).sigma
                except camnoise.CamnoiseError:
                    sig = np.zeros((3, 256))
            with atomic_path(path) as tmp, open(tmp, "wb") as fh:
                np.save(fh, sig)


def clean_cases(data: Path, n: int, seed: int, which: str = "cc60") -> Any:
    """Synthetic cases on grain-free scenes: ``(name, uint8 image, NLF, camera)``.

    The clean sources of ``which`` (:mod:`lab.clean`, 2 × 3 mosaics; "cc60" the fitting
    half, "nam" the scoring half) through the cameras of
    :func:`lab.protocols.camera_cases` (random saturated DoRF curve, σs,
    σc, RGGB mosaic, bilinear demosaic, 8 bits): the BSDS500 photos carry grain of their
    own, which reads as noise the truth does not hold.
    """
    sources = clean_sources(data, which, how="mosaic")
    return camera_cases([x.name for x in sources], lambda i: sources[i].image, n, seed)


SYNTHETIC_KINDS = ("syn", "test")
"""Cases scored on the 256-bin true NLF (the others on 32 truth bins of a real truth)."""


class Cached:
    """One cached case: raw draws and what the band model needs."""

    def __init__(self, path: Path) -> None:
        z = np.load(path)
        self.name = path.stem
        self.meta = json.loads(str(z["meta"]))
        self.kind = self.meta["kind"]
        self.fold = self.meta.get("fold")
        self.raw = z["draws"].astype(np.float64)
        self.valid = z["valid"].astype(bool)
        self.truth, self.cnt = z["truth"], z["cnt"]
        self.area = z["correlation_area"]
        self.ratio = z["ratio"] if "ratio" in z.files else np.ones(self.raw.shape[1:])
        self.map_sigma = z["map_sigma"] if "map_sigma" in z.files else None
        bits = int(z["bits"])
        self.floor = bands.quantization_floor(None if bits < 0 else bits)
        self.dist = bands.distance_to_measured(self.valid)
        fl = path.with_name(f"{path.stem}.floor.npy")
        self.floored = (np.hypot(self.truth, np.load(fl)) if fl.exists() else None)
        self.correct(None)

    def correct(self, coefficients: Any) -> None:
        """Give the draws the processed-noise correction of ``coefficients`` (None: as
        cached, the shipped one) in place of the one they carry."""
        self.draws = self.raw
        if coefficients is not None:
            pn = processed.processed_noise(self.area)
            r = processed.ProcessedNoise(pn.weight, pn.log_area,
                                         tuple(float(v) for v in coefficients)).ratio()
            if r.shape == self.ratio.shape:
                self.draws = self.raw * (r / self.ratio)[None]
        self.med = np.median(self.draws, axis=0)
        self.scores: dict = {}

    def features(self) -> dict:
        """The processed-noise correction's features (``eval_processing --features``)."""
        C = self.raw.shape[1]
        m = _reb(np.asarray(self.map_sigma)[:C] / self.ratio)
        synthetic = self.kind in SYNTHETIC_KINDS
        gt = _reb(self.truth) if synthetic else self.truth
        cnt = np.full(gt.shape, 1000) if synthetic else self.cnt
        meta = {k: v for k, v in self.meta.items() if k != "kind"}
        return {**meta, "map": m.tolist(), "gt": gt.tolist(), "cnt": cnt.tolist(),
                "area": [float(v) for v in self.area]}

    def band(self, p: dict, levels=LEVELS) -> dict:
        """Quantiles of the band-model draws at every level (C, 256)."""
        lam = p["gain"] * bands.processing_excess(self.area, p["reference"])
        white = p.get("white", 1.0) if p["gain"] > 0 and is_white(self.area) else 1.0
        d = bands.apply_band_model(
            self.draws, self.med, inflation=p["c"] * white, distance=self.dist,
            extrapolation_growth=p["g"], discrepancy=lam, floor=self.floor,
            rng=np.random.default_rng(0), discrepancy_skew=p.get("skew", 1.0))
        d.sort(axis=0)  # one sort serves every quantile (linear interpolation, as np.quantile)
        n = d.shape[0]

        def q(a: float) -> np.ndarray:
            pos = a * (n - 1)
            i = int(np.floor(pos))
            j = min(i + 1, n - 1)
            return d[i] + (pos - i) * (d[j] - d[i])

        out = {"median": q(0.5)}
        for L in levels:
            a = (1 - L) / 2
            out[L] = (q(a), q(1 - a))
        return out


def _case_score(cs: Cached, p: dict, where: str, floored: bool) -> tuple:
    """One case's hits per level, misses above / below and width of the 90 % band under p
    (memoized on the case: the folds of the fits score the same cases again)."""
    key = (tuple(sorted(p.items())), where, floored)
    if key in cs.scores:
        return cs.scores[key]
    b = cs.band(p)
    if cs.kind in SYNTHETIC_KINDS:
        t = cs.floored if floored and cs.floored is not None else cs.truth
        m = cs.valid if where == "measured" else (~cs.valid & (t > 0))
        q = b
    else:
        t = cs.truth
        m = np.isfinite(t) & (t > 0)
        q = {L: tuple(_reb(x) for x in b[L]) for L in LEVELS}
    hits = {L: ((t >= q[L][0]) & (t <= q[L][1]))[m] for L in LEVELS}
    lo, hi = q[0.9]
    width = float(np.median(((hi - lo) / t)[m])) if m.any() else None
    cs.scores[key] = out = (hits, (t > hi)[m], (t < lo)[m], width)
    return out


def _score(cases: list[Cached], p: dict, *, where: str = "measured",
           floored: bool = False) -> dict:
    """Pooled coverage per level, width and misses of ``cases`` under band parameters p
    (``floored``: against √(truth² + the source's floor²), synthetic cases)."""
    hits: dict[float, list[np.ndarray]] = {L: [] for L in LEVELS}
    above, below, widths = [], [], []
    for cs in cases:
        h, up, down, width = _case_score(cs, p, where, floored)
        for L in LEVELS:
            hits[L].append(h[L])
        above.append(up)
        below.append(down)
        if width is not None:
            widths.append(width)

    def frac(parts: list[np.ndarray]) -> float:
        x = np.concatenate(parts) if parts else np.zeros(0, dtype=bool)
        return float(x.mean()) if x.size else float("nan")

    out = {str(L): frac(hits[L]) for L in LEVELS}
    out.update({"above_90": frac(above), "below_90": frac(below),
                "width_90": float(np.median(widths)) if widths else float("nan"),
                "n_bins": int(sum(h.size for h in hits[0.9]))})
    return out


_GAINS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.75, 1.0)
_REFERENCES = (6.0, 7.0, 7.5, 8.0)
_WHITE = (1.0, 1.25, 1.5, 1.75, 2.0, 2.2, 2.4, 2.6, 2.8, 3.0)
_INFLATIONS = tuple(np.round(np.exp(np.linspace(0.0, np.log(8.0), 57)), 3))
_GROWTHS = (0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0)


def _folds(cases: list[Cached]) -> dict[str, list[Cached]]:
    out: dict[str, list[Cached]] = {}
    for c in cases:
        out.setdefault(str(c.fold), []).append(c)
    return out


def _fit_discrepancy(real: list[Cached], base: dict,
                     references: tuple[float, ...] = _REFERENCES) -> dict:
    """(gain, reference) whose 90 % band is closest to covering 90 % on every camera of
    ``real`` (the worst camera), the narrower band breaking near-ties (0.5 % of coverage
    per unit of width)."""
    best, arg = np.inf, {"gain": 0.0, "reference": base["reference"]}
    folds = _folds(real)
    for A0 in references:
        for lam in _GAINS:
            q = {**base, "gain": lam, "reference": A0}
            scores = [_score(cs, q) for cs in folds.values()]
            loss = (max(abs(sc["0.9"] - 0.9) for sc in scores)
                    + 0.005 * float(np.median([sc["width_90"] for sc in scores])))
            if loss < best:
                best, arg = loss, {"gain": lam, "reference": A0}
    return arg


def _fit_inflation(syn: list[Cached], base: dict, levels: tuple[float, ...] = (0.9,)) -> float:
    """The c closest to calibrated at ``levels`` (mean miss) on the measured bins of ``syn``:
    by default the 90 % band's (the band the library reports)."""
    def miss(i: int) -> float:
        sc = _score(syn, {**base, "c": float(_INFLATIONS[i])})
        return float(np.mean([abs(sc[str(L)] - L) for L in levels]))

    if len(levels) > 1:
        return float(_INFLATIONS[int(np.argmin([miss(i) for i in range(len(_INFLATIONS))]))])
    # one level: coverage grows with c, so bisect for the first c reaching it
    lo, hi, L = 0, len(_INFLATIONS) - 1, levels[0]
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if _score(syn, {**base, "c": float(_INFLATIONS[mid])})[str(L)] >= L:
            hi = mid
        else:
            lo = mid
    return float(_INFLATIONS[min((lo, hi), key=miss)])


def _fit_white(phones: list[Cached], base: dict) -> float:
    """The white-noise factor of the inflation whose 90 % band covers 90 % of ``phones``."""
    cov = [_score(phones, {**base, "white": w})["0.9"] for w in _WHITE]
    return float(_WHITE[int(np.argmin([abs(x - 0.9) for x in cov]))])


def _fit_growth(syn: list[Cached], base: dict) -> float:
    """The g whose 90 % band covers 90 % of the unmeasured bins of ``syn``."""
    cov = [_score(syn, {**base, "g": g}, where="extrapolated")["0.9"] for g in _GROWTHS]
    return float(_GROWTHS[int(np.argmin([abs(x - 0.9) for x in cov]))])


def shipped() -> dict:
    """The band parameters of the shipped defaults."""
    return {"c": cp.DEFAULT_INFLATION, "gain": cp.DEFAULT_DISCREPANCY_GAIN,
            "reference": cp.DEFAULT_DISCREPANCY_REFERENCE,
            "g": cp.DEFAULT_EXTRAPOLATION_GROWTH, "skew": cp.DEFAULT_DISCREPANCY_SKEW,
            "white": bands.WHITE_INFLATION}


def _group_key(c: Cached) -> str:
    """A synthetic case's set (its name up to the case number), else its kind."""
    if c.kind in SYNTHETIC_KINDS:
        m = re.match(r"(.*?_\d+)_\d\d_", c.name)
        return m.group(1) if m else c.name
    return c.kind


def _scores_by_group(cases: list[Cached], p: dict) -> dict:
    """Figures of ``cases`` under ``p`` by set (synthetic), kind and camera (real)."""
    groups: dict[str, list[Cached]] = {}
    for c in cases:
        groups.setdefault(_group_key(c), []).append(c)
        if c.kind not in SYNTHETIC_KINDS:
            groups.setdefault(f"{c.kind}: {c.fold}", []).append(c)
    out: dict = {}
    for k, cs in sorted(groups.items()):
        out[k] = {"n": len(cs), **_score(cs, p)}
        if cs[0].kind in SYNTHETIC_KINDS:
            out[k + " (extrapolated bins)"] = {"n": len(cs), **_score(cs, p, where="x")}
            if all(c.floored is not None for c in cs):
                out[k + " (truth with the source's floor)"] = {
                    "n": len(cs), **_score(cs, p, floored=True)}
    return out


def score_cache(cache: Path, p: dict | None = None) -> dict:
    """Figures of every cached case under band parameters ``p`` (default: the shipped ones),
    grouped by kind and by camera: the band model applied offline to the cached draws."""
    p = shipped() if p is None else p
    cases = [Cached(f) for f in sorted(cache.glob("*.npz"))]
    return {"params": p, **_scores_by_group(cases, p)}


def _correction(cases: list[Cached]) -> dict:
    """The processed-noise correction fitted on the cached synthetic train cases and DSLR
    pairs (eval_processing's fit, by camera and by class), and its MAP errors."""
    from eval_processing import _corrected_error, fit_correction_records

    recs = [dict(c.features(), fit=c.kind in ("syn", "real")) for c in cases
            if c.kind in ("syn", "real", "phone", "compact") and c.map_sigma is not None]
    out = fit_correction_records(recs, [], processed.AREA_START, processed.AREA_WIDTH)
    errs: dict[str, dict[str, list[float]]] = {}
    for r in recs:
        if "set" not in r:
            continue
        for key, b in (("shipped", processed.COEFFICIENTS), ("fitted", out["coefficients"])):
            e = _corrected_error(r, np.asarray(b), processed.AREA_START, processed.AREA_WIDTH)
            errs.setdefault(key, {}).setdefault(r["camera"], []).append(e)
            errs[key].setdefault(f"class {class_of(r)}", []).append(e)
    out["map_rel_in_sample"] = {k: {g: float(np.median(v)) for g, v in sorted(d.items())}
                                for k, d in errs.items()}
    return out


def calibrate(args: argparse.Namespace) -> dict:
    """Fit the band model on the cached cases (see the module docstring)."""
    if args.cached_only:
        paths = sorted(args.cache.glob("*.npz"))
    else:
        paths = harvest(args)
    tag = "syn_train_clean_" if args.train_source == "clean" else "syn_train_1"
    cases = [Cached(p) for p in paths]
    cases = [c for c in cases if c.kind != "syn" or c.name.startswith(tag)]
    before = _scores_by_group(cases, shipped())
    # 0. the processed-noise correction, refitted on the envelope of these draws
    corr = _correction(cases)
    coef = corr["coefficients"] if args.fit_correction else None
    for c in cases:
        c.correct(coef)
    syn = [c for c in cases if c.kind == "syn"]
    real = [c for c in cases if c.kind == "real"]
    p = {**shipped(), "gain": 0.0, "g": 0.0}
    # 1. the inflation c and the extrapolation growth g: synthetic train scenes only (no
    # processing: their correlation area is below any reference, the discrepancy is 0)
    p["c"] = _fit_inflation(syn, p)
    p["g"] = _fit_growth(syn, p)
    p["c"] = _fit_inflation(syn, p)
    # 2. the processing discrepancy: the DSLR pairs, c and g fixed; κ is not fitted here
    # (chosen on the processing simulator's JPEG settings), nor, with --fixed-reference,
    # A₀ (where the processed-noise correction starts, exp(AREA_START))
    refs = (round(float(np.exp(processed.AREA_START)), 2),) if args.fixed_reference \
        else _REFERENCES
    p.update(_fit_discrepancy(real, p, refs))
    # 3. white noise (the phones), the rest fixed
    phones = [c for c in cases if c.kind == "phone"]
    if phones:
        p["white"] = _fit_white(phones, p)
    # Cross-validation by camera: each camera scored with the discrepancy fitted on the
    # others (and with the processed-noise correction fitted without it, if refitted);
    # each phone with the white factor fitted on the other phones.
    folds = _folds(real)
    cv = {}
    for f, held in _folds(phones).items():
        q = {**p, "white": _fit_white([c for c in phones if c.fold != f], p)}
        cv[f] = {"fit_on_others": {"white": q["white"]}, **_score(held, q)}
    for f, held in folds.items():
        rest = [c for c in real if c.fold != f]
        q = {**p, **_fit_discrepancy(rest, p, refs)}
        if coef is not None:
            for c in held:
                c.correct(corr[f]["coefficients"])
        cv[f] = {"fit_on_others": {"gain": q["gain"], "reference": q["reference"]},
                 **_score(held, q)}
        for c in held:
            c.correct(coef)
    held_hits = sum(cv[f]["0.9"] * cv[f]["n_bins"] for f in folds)
    cv["all (out of fold)"] = {"0.9": held_hits / sum(cv[f]["n_bins"] for f in folds)}
    defaults = {"DEFAULT_INFLATION": p["c"], "DEFAULT_DISCREPANCY_GAIN": p["gain"],
                "DEFAULT_DISCREPANCY_REFERENCE": p["reference"],
                "DEFAULT_EXTRAPOLATION_GROWTH": p["g"],
                "bands.WHITE_INFLATION": p.get("white", bands.WHITE_INFLATION)}
    if coef is not None:
        defaults["processed.COEFFICIENTS"] = [round(float(v), 3) for v in coef]
    return {
        "fitted": p, "defaults": defaults, "correction": corr,
        "train_synthetic_without_band_model": _score(
            syn, {**p, "c": 1.0, "gain": 0.0, "g": 0.0}),
        "real_cv_by_camera": cv,
        "fitted_scores": _scores_by_group(cases, p),
        "shipped_scores": before,
        "n_synthetic": len(syn), "n_real": len(real),
    }


# --------------------------------------------------------------------------- plot
def plot(out: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    tab = out["table"]
    nom = np.array(LEVELS)
    pooled = np.array([tab[str(c)]["pooled"] for c in LEVELS])
    q25 = np.array([tab[str(c)]["image_q25"] for c in LEVELS])
    q75 = np.array([tab[str(c)]["image_q75"] for c in LEVELS])
    ax = axes[0]
    ax.plot([0, 1], [0, 1], "k:", lw=1, label="ideal")
    ax.fill_between(nom, q25, q75, color="C0", alpha=0.25, label="per-image IQR")
    ax.plot(nom, pooled, "o-", color="C0", label="pooled over bins")
    ax.add_patch(plt.Rectangle((0.88, 0.80), 0.04, 0.17, fill=False, ec="C3", lw=1))
    ax.add_patch(plt.Rectangle((0.48, 0.35), 0.04, 0.30, fill=False, ec="C3", lw=1,
                               label="bars (90 %: 80-97, 50 %: 35-65)"))
    ax.set_xlabel("nominal credibility")
    ax.set_ylabel("fraction of valid bins covering the true NLF")
    ax.set_title(f"{out['split']} split, {out['n_images']} images, "
                 f"inflation c={out['inflation']:.3g}")
    ax.set_xlim(0.4, 1)
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    ax = axes[1]
    u = np.concatenate([np.asarray(r["u"]) for r in out["records"] if r["n_valid"]])
    ax.hist(u, bins=20, range=(0, 1), density=True, color="C0", alpha=0.7)
    ax.axhline(1.0, color="k", ls=":")
    ax.set_xlabel("rank of the true σ among posterior draws (PIT)")
    ax.set_ylabel("density (uniform = calibrated)")
    ax.set_title("PIT histogram over valid bins")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--split", default="test", choices=("train", "val", "test", "clean"),
                   help="BSDS500 split of the synthetic cases, or clean: the grain-free Nam "
                        "sources (lab.clean, the scoring half)")
    p.add_argument("--n-images", type=int, default=30)
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--model-error", type=float, default=None)
    p.add_argument("--inflation", type=float, default=None)
    p.add_argument("--max-seconds", type=float, default=None,
                   help="wall-clock budget of each chain (default: none, reproducible)")
    p.add_argument("--calibrate", action="store_true",
                   help="fit the band model (train synthetic + real pairs by camera)")
    p.add_argument("--cache", type=Path, default=None,
                   help="with --calibrate: directory of cached raw draws (reused)")
    p.add_argument("--fit-correction", action="store_true",
                   help="with --calibrate: refit the processed-noise correction too")
    p.add_argument("--fixed-reference", action="store_true",
                   help="with --calibrate: A0 = exp(processed.AREA_START), not fitted")
    p.add_argument("--train-source", choices=("bsds", "clean"), default="clean",
                   help="with --calibrate: the synthetic training scenes, BSDS500 train "
                        "photos or the grain-free CC60 clean sources (lab.clean)")
    p.add_argument("--cached-only", action="store_true",
                   help="with --calibrate: fit on what the cache holds, sample nothing")
    p.add_argument("--score-cache", type=Path, default=None,
                   help="score the cached draws of a directory under the shipped band model")
    p.add_argument("--real", action="store_true")
    p.add_argument("--out", type=Path, default=None, help="JSON output")
    p.add_argument("--plot", type=Path, default=None, help="PNG output (synthetic mode)")
    args = p.parse_args(argv)
    print(f"# load {os.getloadavg()[0]:.2f} (1 min) at start; cpus {os.cpu_count()}",
          flush=True)
    if args.score_cache is not None:
        print(json.dumps(score_cache(args.score_cache), indent=1))
        return 0
    if args.calibrate:
        if args.cache is None:
            p.error("--calibrate needs --cache DIR (the raw draws are cached there)")
        if args.seed == p.get_default("seed"):
            args.seed = 101
        if args.n_images == p.get_default("n_images"):
            args.n_images = 48
        out = calibrate(args)
        print(json.dumps(out, indent=1))
    elif args.real:
        out = run_real(args)
        print(json.dumps(out["by_camera"], indent=1))
    else:
        out = run_synthetic(args)
        print(json.dumps(out["table"], indent=1))
    print(f"# load {os.getloadavg()[0]:.2f} (1 min) at end", flush=True)
    write_json(args.out, out)
    if args.plot and not args.real and not args.calibrate:
        plot(out, args.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
