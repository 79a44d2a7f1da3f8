"""Calibrate the repeatability verdict on simulated cameras (issue 6).

Each trial simulates one camera (a saturated DoRF curve, σs, σc drawn at random)
and K shots of it with *different content* (BSDS500 images from the shared data,
or generated scenes with --scenes), then runs
:func:`camnoise.outputs.repeat.repeatability_from_images` with the real estimator.

Reported:
* false-alarm rate: fraction of same-camera pairs over the split-half threshold
  (target ≈ 1 - quantile = 5 %), and the fraction of all-same-camera trials whose
  verdict is "inconsistent";
* detection: one shot replaced by another camera (σs and σc × factor, or another
  CRF); fraction of trials where exactly that shot is flagged as the outlier.

Usage::

    nice -n 10 env OMP_NUM_THREADS=1 python tools/eval_repeat.py --trials 12 --components 5
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # camnoise of this checkout

from lab.protocols import DEFAULT_DATA

from camnoise import EstimateOptions, estimate_nlf, read_image
from camnoise.model import simulate
from camnoise.model.crf import load_crfs
from camnoise.outputs import repeat
from camnoise.outputs.demo import make_scene


def _images(data: Path | None, n: int, rng: np.random.Generator, scenes: bool) -> list:
    if scenes or data is None:
        return [make_scene((321, 481), rng=int(rng.integers(1 << 30))) for _ in range(n)]
    files = sorted((data / "images" / "BSDS500_images" / "test").glob("*.jpg"))
    pick = rng.choice(len(files), n, replace=False)
    return [read_image(files[i]).array for i in pick]


def _trial(t: int, args: argparse.Namespace, rng: np.random.Generator, data: Path | None,
           saturated: np.ndarray, kw: dict, acc: dict) -> None:
    crf = int(rng.choice(saturated))
    ss, sc = float(rng.uniform(0.01, 0.08)), float(rng.uniform(0.002, 0.02))
    imgs = _images(data, args.shots + 1, rng, args.scenes)
    shots = [simulate.simulate_noise(im, crf=crf, sigma_s=ss, sigma_c=sc, rng=rng)
             for im in imgs[: args.shots]]
    rep = repeat.repeatability_from_images(shots, rng=t, **kw)
    iu = np.triu_indices(args.shots, 1)
    ok = np.isfinite(rep.relative[iu])
    bad = set(rep.disagreeing_pairs)
    acc["fa_pairs"] += [(int(i), int(j)) in bad for i, j in zip(*iu, strict=True)]
    acc["fa_trials"].append(rep.verdict == "inconsistent")
    acc["thresholds"].append(rep.threshold)
    acc["same_dist"] += list(rep.relative[iu][ok])
    found = []
    for f in args.factors:
        odd = simulate.simulate_noise(imgs[-1], crf=crf, sigma_s=ss * f, sigma_c=sc * f,
                                      rng=rng)
        r2 = repeat.repeatability_from_images([*shots[:-1], odd], rng=t, **kw)
        acc["det"][f].append(r2.outliers == (args.shots - 1,))
        found.append(acc["det"][f][-1])
    other = int(rng.choice(saturated[saturated != crf]))
    odd = simulate.simulate_noise(imgs[-1], crf=other, sigma_s=ss, sigma_c=sc, rng=rng)
    r3 = repeat.repeatability_from_images([*shots[:-1], odd], rng=t, **kw)
    acc["det_crf"].append(r3.outliers == (args.shots - 1,))
    print(f"trial {t}: crf {crf} σs={ss:.3f} σc={sc:.4f} threshold {100 * rep.threshold:.1f}% "
          f"same-camera verdict {rep.verdict}; max pair {100 * np.nanmax(rep.relative):.1f}%; "
          f"detected x{args.factors}: {found}, other CRF {other}: {acc['det_crf'][-1]}",
          flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--trials", type=int, default=12)
    ap.add_argument("--shots", type=int, default=5)
    ap.add_argument("--components", type=int, default=None, help="estimator m (default prior's)")
    ap.add_argument("--factors", type=float, nargs="+", default=[1.25, 1.5])
    ap.add_argument("--scenes", action="store_true", help="generated scenes instead of BSDS500")
    ap.add_argument("--seed", type=int, default=20261213)
    ap.add_argument("--splits", choices=("auto", "always"), default="auto",
                    help="'always': split-half reference even with enough shots for "
                         "leave-one-out (the 2-4 shot mode)")
    args = ap.parse_args(argv)
    data = args.data if args.data.is_dir() else None
    rng = np.random.default_rng(args.seed)
    kw: dict = {"estimate": estimate_nlf}
    if args.components is not None:
        kw["options"] = EstimateOptions(components=args.components)
    if args.splits == "always":
        kw["splits"] = repeat.SPLITS
        kw["min_loo"] = 10**9  # never leave-one-out
    saturated = np.flatnonzero(load_crfs().saturated)
    acc: dict = {"fa_pairs": [], "fa_trials": [], "thresholds": [], "same_dist": [],
                 "det": {f: [] for f in args.factors}, "det_crf": []}
    failed = 0
    t0 = time.perf_counter()
    for t in range(args.trials):
        try:
            _trial(t, args, rng, data, saturated, kw, acc)
        except Exception as exc:  # an estimator failure must not end the evaluation
            failed += 1
            print(f"trial {t}: failed: {type(exc).__name__}: {exc}", flush=True)
    el = time.perf_counter() - t0
    content = "generated scenes" if args.scenes or data is None else "BSDS500 test"
    print()
    print(f"estimator m={args.components or 'prior default'}; {args.trials} trials x "
          f"{args.shots} shots; content: {content}; failed trials: {failed}")
    th = np.array(acc["thresholds"])
    print(f"threshold (relative RMS distance): median {100 * np.median(th):.1f}%, "
          f"range {100 * th.min():.1f}-{100 * th.max():.1f}%")
    print(f"same-camera pair distance: median {100 * np.median(acc['same_dist']):.1f}%")
    print(f"false alarms: {100 * np.mean(acc['fa_pairs']):.1f}% of {len(acc['fa_pairs'])} "
          f"same-camera pairs flagged as disagreeing; {np.sum(acc['fa_trials'])}/"
          f"{len(acc['fa_trials'])} same-camera trials 'inconsistent'")
    for f in args.factors:
        d = acc["det"][f]
        print(f"detection, noise x{f}: {np.sum(d)}/{len(d)} trials flag exactly the odd shot")
    print(f"detection, other CRF: {np.sum(acc['det_crf'])}/{len(acc['det_crf'])}")
    print(f"elapsed {el:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
