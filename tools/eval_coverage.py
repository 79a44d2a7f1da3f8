"""Calibration and validation of the posterior bands (issue 5).

Synthetic mode (default): clean BSDS500 images go through a random saturated
DoRF CRF, CCD noise of random σs, σc, RGGB mosaic + bilinear demosaic and 8-bit
quantization (camnoise.model.simulate); the true NLF (camnoise.model.simulate.true_nlf) is
known.  For every image the posterior is sampled and we record, in each bin
where the MAP is supported by data (``valid``), whether the truth lies inside
the equal-tailed band at several credibilities.

  --split train --inflation 1 --calibrate
        sample the raw posterior on BSDS500 *train* and fit the band inflation c
        that makes the pooled 90 % band cover 90 % (exact offline: the inflated
        band is median + c (q - median)); prints it and the coverage it predicts
        at every level.  Put it in camnoise.single.posterior.DEFAULT_INFLATION.
  --split test
        validate the shipped defaults on BSDS500 *test* (never used for fitting).
  --temperature / --model-error / --inflation
        try other calibrations (likelihood tempering, model-error floor).

Reproduce the figures of tools/results/posterior-coverage.md:

  python tools/eval_coverage.py --split train --n-images 24 --seed 101 --inflation 1 \
      --calibrate
  python tools/eval_coverage.py --split test --n-images 32 --seed 7 \
      --plot tools/results/posterior-coverage.png
  python tools/eval_coverage.py --real --n-images 25

Real mode (--real): on real_pairs/nam_cbdnet, the fraction of measured bins
(σ of noisy − mean per intensity bin, 32 bins with ≥ 300 px) inside the 90 %
band rebinned to 32 bins by averaging.

Writes a JSON of the per-image records and (with --plot) a PNG.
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

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tools"))

LEVELS = (0.5, 0.68, 0.8, 0.9, 0.95)
SIGMA_S_RANGE = (0.0, 0.16)  # the paper's grid range (camnoise.model.prior.SIGMA_S_GRID)
SIGMA_C_RANGE = (0.01, 0.06)


def _images(data: Path, split: str) -> list[Path]:
    d = data / "images" / "BSDS500_images" / split
    files = sorted(d.glob("*.jpg"))
    if not files:
        msg = f"no images under {d}"
        raise SystemExit(msg)
    return files


def _cases(data: Path, split: str, n: int, seed: int):
    """Yield (name, noisy uint8 image, true NLF, params) for ``n`` seeded cases."""
    from camnoise.model.crf import load_crfs
    from camnoise.model.simulate import simulate_noise, true_nlf

    files = _images(data, split)
    g = np.random.default_rng(seed)
    order = g.permutation(len(files))[:n]
    rows = load_crfs().saturated_rows
    for k, i in enumerate(order):
        crf = int(g.choice(rows))
        ss = float(g.uniform(*SIGMA_S_RANGE))
        sc = float(g.uniform(*SIGMA_C_RANGE))
        from _protocols import read_rgb

        clean = read_rgb(files[i])
        noisy = simulate_noise(clean, crf=crf, sigma_s=ss, sigma_c=sc, demosaic=True,
                               quantize=8, rng=seed * 10007 + k)
        img8 = np.rint(noisy * 255).astype(np.uint8)
        truth = true_nlf(crf, ss, sc, demosaic=True)
        yield files[i].stem, img8, truth, {"crf": crf, "sigma_s": ss, "sigma_c": sc}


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
    import camnoise.single.posterior as cp
    from camnoise.single.posterior import DEFAULT_TEMPERATURE, sample_posterior

    cp._MAX_DRAWS = 2000  # finer PIT ranks than the library default keeps

    T = DEFAULT_TEMPERATURE if args.temperature is None else args.temperature
    records = []
    t_all = time.perf_counter()
    for name, img, truth, params in _cases(args.data, args.split, args.n_images, args.seed):
        t0 = time.perf_counter()
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            post = sample_posterior(img, rng=args.seed + len(records),
                                    sampler=_sampler_options(args, T))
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
    out = {"mode": "synthetic", "split": args.split, "temperature": T,
           "model_error": args.model_error if args.model_error is not None
           else cp.DEFAULT_MODEL_ERROR,
           "inflation": args.inflation if args.inflation is not None else cp.DEFAULT_INFLATION,
           "seed": args.seed,
           "n_images": len(records), "seconds_total": time.perf_counter() - t_all,
           "records": records}
    out["table"] = _table(records)
    if args.calibrate:
        out["calibration"] = _calibrate(records, out["inflation"])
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


def _coverage_c(records: list[dict], level: float, c: float) -> float:
    """Pooled coverage of the band of draws inflated by c about the median."""
    hit, n = 0, 0
    for r in records:
        if not r["n_valid"]:
            continue
        e = np.asarray(r["err"])
        dl = np.asarray(r["dev_levels"][str(level)]["dl"])
        du = np.asarray(r["dev_levels"][str(level)]["du"])
        hit += int(np.sum((e >= -c * dl) & (e <= c * du)))
        n += e.size
    return hit / max(n, 1)


def _sampler_options(args: argparse.Namespace, T: float) -> Any:
    """The sampler settings of the command line (defaults where not given)."""
    from camnoise.single.posterior import PosteriorOptions

    kw: dict[str, Any] = {"temperature": T, "max_seconds": args.max_seconds,
                          "model_error": args.model_error}
    if args.inflation is not None:
        kw["inflation"] = args.inflation
    return PosteriorOptions(**kw)


def _calibrate(records: list[dict], inflation0: float) -> dict:
    """Fit the inflation c (relative to the run's) that makes the 90 % band cover 90 %
    (``inflation``), and the c closest to calibrated over all levels
    (``inflation_all_levels``, the library default since 2026-12-16).

    The band of draws inflated by c about the median is median + c (q - median)
    exactly, so coverage(c) is computed from the stored deviations, for every
    level; bisection on c for the pooled 90 % coverage.
    """
    lo, hi = 0.5, 50.0
    for _ in range(50):
        mid = np.sqrt(lo * hi)
        if _coverage_c(records, 0.9, mid) < 0.9:
            lo = mid
        else:
            hi = mid
    c = float(hi)
    # The band's shape is not that of the raw posterior (one c cannot calibrate every
    # level): also the c with the least mean |coverage − level| over all LEVELS.
    grid = np.exp(np.linspace(np.log(1.0), np.log(20.0), 241))
    miss = [np.mean([abs(_coverage_c(records, L, g) - L) for L in LEVELS]) for g in grid]
    c_all = float(grid[int(np.argmin(miss))])
    return {
        "inflation_relative": c,
        "inflation": c * inflation0,
        "inflation_all_levels": c_all * inflation0,
        "predicted_coverage_all_levels": {str(L): _coverage_c(records, L, c_all)
                                          for L in LEVELS},
        "predicted_coverage": {str(L): _coverage_c(records, L, c) for L in LEVELS},
        "coverage_vs_c": {f"{cc:g}": _coverage_c(records, 0.9, cc)
                          for cc in (1, 2, 3, 4, 5, 6, 8)},
    }


# --------------------------------------------------------------------------- real pairs
def run_real(args) -> dict:
    from _protocols import real_pairs

    from camnoise.single.posterior import DEFAULT_TEMPERATURE, sample_posterior

    T = DEFAULT_TEMPERATURE if args.temperature is None else args.temperature
    records = []
    for idx, noisy, gt, cnt in real_pairs(args.data, args.n_images):
        t0 = time.perf_counter()
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            post = sample_posterior(noisy, rng=int(idx),
                                    sampler=_sampler_options(args, T))
        dt = time.perf_counter() - t0
        nb = gt.shape[1]
        C = post.median.shape[0]

        def reb(a, C=C, nb=nb):
            return a.reshape(C, nb, -1).mean(axis=2)

        lo, hi, med, mp = reb(post.lower), reb(post.upper), reb(post.median), reb(post.map.sigma)
        ok = np.isfinite(gt) & (gt > 0)
        ins = (gt >= lo) & (gt <= hi)
        wgt = cnt.astype(float)
        rec = {
            "pair": idx, "seconds": dt, "n_bins": int(ok.sum()),
            "inside_90": float(ins[ok].mean()),
            "inside_90_weighted": float(np.sum(wgt[ok] * ins[ok]) / np.sum(wgt[ok])),
            "below": float((gt[ok] < lo[ok]).mean()),
            "above": float((gt[ok] > hi[ok]).mean()),
            "median_rel_err": float(np.sum(wgt[ok] * np.abs(med[ok] - gt[ok]) / gt[ok])
                                    / np.sum(wgt[ok])),
            "map_rel_err": float(np.sum(wgt[ok] * np.abs(mp[ok] - gt[ok]) / gt[ok])
                                 / np.sum(wgt[ok])),
            "stop_reason": post.diagnostics["stop_reason"],
            "n_tau": post.diagnostics["n_tau"],
            "tau_max": post.diagnostics["tau_max"],
            "acceptance": post.diagnostics["acceptance_fraction"],
            "warnings": [str(x.message) for x in w],
        }
        records.append(rec)
        print(f"pair {idx}: bins={rec['n_bins']} inside90={rec['inside_90']:.2f} "
              f"below={rec['below']:.2f} above={rec['above']:.2f} "
              f"rel(median)={rec['median_rel_err']:.3f} {dt:.1f}s", flush=True)
    n_in = sum(r["inside_90"] * r["n_bins"] for r in records)
    n_all = sum(r["n_bins"] for r in records)
    return {
        "mode": "real", "temperature": T, "n_pairs": len(records), "records": records,
        "pooled_inside_90": n_in / max(n_all, 1),
        "median_inside_90": float(np.median([r["inside_90"] for r in records])),
        "pooled_below": sum(r["below"] * r["n_bins"] for r in records) / max(n_all, 1),
        "pooled_above": sum(r["above"] * r["n_bins"] for r in records) / max(n_all, 1),
        "median_rel_err_median": float(np.median([r["median_rel_err"] for r in records])),
    }


# --------------------------------------------------------------------------- plot
def plot(out: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from camnoise._atomic import atomic_path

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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    p.add_argument("--split", default="test", choices=("train", "val", "test"))
    p.add_argument("--n-images", type=int, default=30)
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--temperature", type=float, default=None)
    p.add_argument("--model-error", type=float, default=None)
    p.add_argument("--inflation", type=float, default=None)
    p.add_argument("--max-seconds", type=float, default=None,
                   help="wall-clock budget of each chain (default: none, reproducible)")
    p.add_argument("--calibrate", action="store_true")
    p.add_argument("--real", action="store_true")
    p.add_argument("--out", type=Path, default=None, help="JSON output")
    p.add_argument("--plot", type=Path, default=None, help="PNG output (synthetic mode)")
    args = p.parse_args(argv)
    out = run_real(args) if args.real else run_synthetic(args)
    if not args.real:
        print(json.dumps(out["table"], indent=1))
        if args.calibrate:
            print("calibration:", json.dumps(out["calibration"]))
    else:
        print(json.dumps({k: v for k, v in out.items() if k != "records"}, indent=1))
    if args.out:
        from camnoise._atomic import atomic_write_json
        from camnoise.nlf import jsonable

        atomic_write_json(args.out, jsonable(out))
    if args.plot and not args.real:
        plot(out, args.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
