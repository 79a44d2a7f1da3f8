"""Calibration and validation of the posterior bands.

Synthetic cases: clean BSDS500 images go through a random saturated DoRF CRF,
CCD noise of random σs, σc, RGGB mosaic + bilinear demosaic and 8-bit
quantization (camnoise.model.simulate); the true NLF (camnoise.model.simulate.true_nlf)
is known.  Real cases: the pairs of real_pairs/nam_cbdnet and real_pairs/cc60_xu2018
(σ of noisy − mean per intensity bin, 32 bins with ≥ 300 px; the band rebinned to
32 by averaging), grouped by camera.

The one calibration command (re-run it whenever the estimator changes):

  python tools/eval_coverage.py --calibrate --cache CACHE_DIR

samples the posterior with every calibrated term of the band model off
(``inflation=1``, ``discrepancy_gain=0``, ``extrapolation_growth=0``; the
effective counts of ``error_correlation`` stay on, they are part of the
sampled likelihood) on 24 BSDS500 *train* cases (seed 101) and on every real
pair, caches the draws in CACHE_DIR (a re-run reuses them), then fits offline,
exactly (the band model acts on the draws):

  1. the two-sided processing discrepancy (gain λ₁, reference area A₀) on the real
     pairs, cross-validated by camera (each camera's coverage from a fit on the
     others); the draws already carry the estimator's processed-noise correction
     (camnoise.single.processed), whose own constants are fitted outside this tool
     (tools/results/processing-simulator.md);
  2. the inflation c on the synthetic train cases (the c closest to calibrated
     over the 50/68/80/90/95 % bands, on measured bins), with 1. applied;
  3. the extrapolation growth g on the synthetic train cases' unmeasured bins.

It prints the values to put in camnoise.single.posterior (DEFAULT_*).

Validation of the shipped defaults (never used for fitting):

  python tools/eval_coverage.py --split test --n-images 32 --seed 7
  python tools/eval_coverage.py --real            # by camera, all 79 pairs

Writes a JSON of the per-image records (--out) and (with --plot) a PNG.
"""

from __future__ import annotations

import argparse
import json
import os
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
from lab.protocols import DEFAULT_DATA, camera_cases, camera_of, coverage_cases, real_cases

import camnoise
from camnoise.single import bands
from camnoise.single import posterior as cp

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
    """Cache raw posterior draws of the calibration cases under ``args.cache``."""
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
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez_compressed(
                fh, draws=post.draws.astype(np.float32), valid=post.map.valid, truth=truth,
                cnt=np.zeros(0) if cnt is None else cnt,
                correlation_area=np.asarray(post.map.diagnostics.get("correlation_area",
                                                                     [0.0])),
                bits=-1 if bits is None else int(bits),
                meta=json.dumps(plain(meta)))
        print(f"cached {name} ({d['time_total_s']:.1f} s)", flush=True)

    cases = (clean_cases(args.data, args.n_images, args.seed) if args.train_source == "clean"
             else coverage_cases(args.data, "train", args.n_images, args.seed))
    tag = "clean_" if args.train_source == "clean" else ""
    for k, (name, img, truth, params) in enumerate(cases):
        keep(f"syn_train_{tag}{args.seed}_{k:02d}_{name}", img, args.seed + k, truth.sigma, None,
             {"kind": "syn", **params})
    for meta, noisy, gt, cnt in real_cases(args.data, ("nam", "cc60")):
        keep(f"real_{meta['set']}_{meta['name']}", noisy, 15, gt, cnt,
             {"kind": "real", "fold": camera_of(meta), **meta})
    return paths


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


class Cached:
    """One cached case: raw draws and what the band model needs."""

    def __init__(self, path: Path) -> None:
        z = np.load(path)
        self.name = path.stem
        self.meta = json.loads(str(z["meta"]))
        self.kind = self.meta["kind"]
        self.fold = self.meta.get("fold")
        self.draws = z["draws"].astype(np.float64)
        self.med = np.median(self.draws, axis=0)
        self.valid = z["valid"].astype(bool)
        self.truth, self.cnt = z["truth"], z["cnt"]
        self.area = z["correlation_area"]
        bits = int(z["bits"])
        self.floor = bands.quantization_floor(None if bits < 0 else bits)
        self.dist = bands.distance_to_measured(self.valid)

    def band(self, p: dict, levels=LEVELS) -> dict:
        """Quantiles of the band-model draws at every level (C, 256)."""
        lam = p["gain"] * bands.processing_excess(self.area, p["reference"])
        d = bands.apply_band_model(
            self.draws, self.med, inflation=p["c"], distance=self.dist,
            extrapolation_growth=p["g"], discrepancy=lam, floor=self.floor,
            rng=np.random.default_rng(0))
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


def _score(cases: list[Cached], p: dict, *, where: str = "measured") -> dict:
    """Pooled coverage per level, width and misses of ``cases`` under band parameters p."""
    hits = {L: [] for L in LEVELS}
    above, below, widths = [], [], []
    for cs in cases:
        b = cs.band(p)
        if cs.kind in ("syn", "burst"):
            # synthetic: the true NLF; burst: the stack's σ on its valid bins (``cnt``)
            t = cs.truth
            m = cs.valid if where == "measured" else (~cs.valid & (t > 0))
            if cs.kind == "burst":
                m = m & (cs.cnt > 0) & np.isfinite(t)
            for L in LEVELS:
                lo, hi = b[L]
                hits[L].append(((t >= lo) & (t <= hi))[m])
            lo, hi = b[0.9]
            above.append((t > hi)[m])
            below.append((t < lo)[m])
            if m.any():
                widths.append(float(np.median(((hi - lo) / t)[m])))
        else:
            gt = cs.truth
            ok = np.isfinite(gt) & (gt > 0)
            for L in LEVELS:
                lo, hi = (_reb(x) for x in b[L])
                hits[L].append(((gt >= lo) & (gt <= hi))[ok])
            lo, hi = (_reb(x) for x in b[0.9])
            above.append((gt > hi)[ok])
            below.append((gt < lo)[ok])
            widths.append(float(np.median(((hi - lo) / gt)[ok])))
    def frac(parts: list[np.ndarray]) -> float:
        x = np.concatenate(parts) if parts else np.zeros(0, dtype=bool)
        return float(x.mean()) if x.size else float("nan")

    out = {str(L): frac(hits[L]) for L in LEVELS}
    out.update({"above_90": frac(above), "below_90": frac(below),
                "width_90": float(np.median(widths)) if widths else float("nan"),
                "n_bins": int(sum(h.size for h in hits[0.9]))})
    return out


_GAINS = (0.0, 0.25, 0.5, 0.75, 1.0, 1.25)
_REFERENCES = (6.0, 7.0, 8.0)
_INFLATIONS = tuple(np.round(np.exp(np.linspace(0.0, np.log(8.0), 29)), 3))
_GROWTHS = (0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0)


def _fit_discrepancy(real: list[Cached], base: dict) -> dict:
    """(gain, reference) whose pooled 90 % coverage of ``real`` is closest to 90 %,
    the narrower band breaking near-ties (0.5 % of coverage per unit of width)."""
    best, arg = np.inf, {"gain": 0.0, "reference": base["reference"]}
    for A0 in _REFERENCES:
        for lam in _GAINS:
            sc = _score(real, {**base, "gain": lam, "reference": A0})
            loss = abs(sc["0.9"] - 0.9) + 0.005 * sc["width_90"]
            if loss < best:
                best, arg = loss, {"gain": lam, "reference": A0}
    return arg


def _fit_inflation(syn: list[Cached], base: dict) -> float:
    """The c closest to calibrated over all levels on the measured bins of ``syn``."""
    miss = []
    for c in _INFLATIONS:
        sc = _score(syn, {**base, "c": float(c)})
        miss.append(np.mean([abs(sc[str(L)] - L) for L in LEVELS]))
    return float(_INFLATIONS[int(np.argmin(miss))])


def _fit_growth(syn: list[Cached], base: dict) -> float:
    """The g whose 90 % band covers 90 % of the unmeasured bins of ``syn``."""
    cov = [_score(syn, {**base, "g": g}, where="extrapolated")["0.9"] for g in _GROWTHS]
    return float(_GROWTHS[int(np.argmin([abs(x - 0.9) for x in cov]))])


def score_cache(cache: Path, p: dict | None = None) -> dict:
    """Figures of every cached case under band parameters ``p`` (default: the shipped ones),
    grouped by kind and by camera: the band model applied offline to the cached draws."""
    if p is None:
        p = {"c": cp.DEFAULT_INFLATION, "gain": cp.DEFAULT_DISCREPANCY_GAIN,
             "reference": cp.DEFAULT_DISCREPANCY_REFERENCE,
             "g": cp.DEFAULT_EXTRAPOLATION_GROWTH}
    cases = [Cached(f) for f in sorted(cache.glob("*.npz"))]
    groups: dict[str, list[Cached]] = {}
    for c in cases:
        key = c.name.rsplit("_", 2)[0] if c.kind == "syn" else c.kind
        groups.setdefault(key, []).append(c)
        if c.kind == "real":
            groups.setdefault(f"real: {c.fold}", []).append(c)
    out: dict = {"params": p}
    for k, cs in sorted(groups.items()):
        out[k] = {"n": len(cs), **_score(cs, p)}
        if cs[0].kind == "syn":
            out[k + " (extrapolated bins)"] = {"n": len(cs), **_score(cs, p, where="x")}
    return out


def calibrate(args: argparse.Namespace) -> dict:
    """Fit the band model on the cached cases (see the module docstring)."""
    if args.cached_only:
        tag = "clean_" if args.train_source == "clean" else "[0-9]"
        paths = (sorted(args.cache.glob(f"syn_train_{tag}*.npz"))
                 + sorted(args.cache.glob("real_*.npz")))
    else:
        paths = harvest(args)
    cases = [Cached(p) for p in paths]
    syn = [c for c in cases if c.kind == "syn"]
    real = [c for c in cases if c.kind == "real"]
    p = {"c": cp.DEFAULT_INFLATION, "gain": 0.0, "reference": cp.DEFAULT_DISCREPANCY_REFERENCE,
         "g": 0.0}
    # c, g and the discrepancy interact (the discrepancy also shifts some synthetic
    # images' bands, g widens the real pairs' unmeasured bins): two rounds of c and g
    # on synthetic train and the discrepancy on the real pairs, then c and g again.
    for _ in range(2):
        p["c"] = _fit_inflation(syn, p)
        p["g"] = _fit_growth(syn, p)
        p.update(_fit_discrepancy(real, p))
    p["c"] = _fit_inflation(syn, p)
    p["g"] = _fit_growth(syn, p)
    # Cross-validation by camera: each fold's coverage under a discrepancy fitted on
    # the other folds (c and g come from synthetic images only).
    folds = sorted({c.fold for c in real})
    cv = {}
    for f in folds:
        held = [c for c in real if c.fold == f]
        rest = [c for c in real if c.fold != f]
        q = {**p, **_fit_discrepancy(rest, p)}
        cv[f] = {"fit_on_others": {"gain": q["gain"], "reference": q["reference"]},
                 **_score(held, q)}
    held_hits = sum(cv[f]["0.9"] * cv[f]["n_bins"] for f in folds)
    cv["all (out of fold)"] = {"0.9": held_hits / sum(cv[f]["n_bins"] for f in folds)}
    out = {
        "fitted": p,
        "defaults": {"DEFAULT_INFLATION": p["c"], "DEFAULT_DISCREPANCY_GAIN": p["gain"],
                     "DEFAULT_DISCREPANCY_REFERENCE": p["reference"],
                     "DEFAULT_EXTRAPOLATION_GROWTH": p["g"]},
        "train_synthetic_measured": _score(syn, p),
        "train_synthetic_extrapolated": _score(syn, p, where="extrapolated"),
        "train_synthetic_without_band_model": _score(
            syn, {"c": 1.0, "gain": 0.0, "reference": p["reference"], "g": 0.0}),
        "real_in_sample": _score(real, p),
        "real_cv_by_camera": cv,
        "n_synthetic": len(syn), "n_real": len(real),
    }
    return out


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
    p.add_argument("--train-source", choices=("bsds", "clean"), default="bsds",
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
            args.n_images = 24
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
