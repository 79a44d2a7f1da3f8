"""Run time against NLF error for the estimator's speed/accuracy knobs (issue 8).

For each knob setting (and for the peers, in the same process on the same
images) measure the median wall time of ``estimate_nlf`` over ``--repeats``
runs per image and the NLF error on

(a) the synthetic Table-1 protocol (CBSD68, crf row 59, σs = 0.10, σc = 0.04,
    demosaic, 8-bit; RMS over the 256 bins against ``true_nlf``), and
(b) the real pairs (32-bin GT from noisy − mean, ≥ 300 px a bin;
    pixel-weighted mean relative error; median over pairs).

Times are reported as ratios against the skimage peer (``estimate_sigma``)
on the same images.  The knobs are EstimateOptions fields; the variants measured
and removed (envelope bin widths, the trimmed envelope, the dictionary
extrapolation, the mean abscissa) are in tools/results/speed-accuracy-tradeoff.md.
Prints the table, the Pareto front of each protocol, and writes a PNG (default
``out/bench_tradeoff.png``, gitignored).

With both protocols it also prints the joint front: settings no other setting
beats on time and on every error at once ((a) mean RMS and mean max, (b)).
``--train`` runs protocol (a) on BSDS500 *train* images instead (for choosing
defaults without touching the validation sets).

Usage::

    OMP_NUM_THREADS=1 nice -n 10 python tools/bench_tradeoff.py --n-images 6 --n-pairs 8
    OMP_NUM_THREADS=1 nice -n 10 python tools/bench_tradeoff.py --train --n-pairs 0
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab import peers
from lab import protocols as P
from lab.files import write_json

import camnoise
from camnoise.model.simulate import simulate_noise

# Knob settings: EstimateOptions fields.  A setting naming a field EstimateOptions does
# not have is skipped with a message.
CONFIGS: dict[str, dict] = {
    "default": {},
    "full-image": {"max_pixels": None},
    "blocks=(16,)": {"block_sizes": (16,)},
    "blocks=(24,)": {"block_sizes": (24,)},
    "blocks=(32,)": {"block_sizes": (32,)},
    "blocks=(16,32)": {"block_sizes": (16, 32)},
    "blocks=(24,32)": {"block_sizes": (24, 32)},
    "blocks=(16,24,32,48)": {"block_sizes": (16, 24, 32, 48)},
    "m=3": {"components": 3},
    "m=5": {"components": 5},
    "m=7": {"components": 7},
    "m=12": {"components": 12},
    "envelope=min": {"envelope": "min"},
    "likelihood=liu2006": {"likelihood": "liu2006"},
    "m=5,blocks=(16,32)": {"components": 5, "block_sizes": (16, 32)},
    "fit_order=1": {"fit_order": 1},
    "max_pixels=40k": {"max_pixels": 40_000},
    "max_pixels=80k": {"max_pixels": 80_000},
    "max_pixels=120k": {"max_pixels": 120_000},
    "max_pixels=1M": {"max_pixels": 1_000_000},
    "max_pixels=4M": {"max_pixels": 4_000_000},
    "texture_subtraction=None": {"texture_subtraction": None},
    "extrapolation=prior": {"extrapolation": "prior"},
}


def usable_configs(names: list[str] | None) -> dict[str, dict]:
    import dataclasses

    params = {f.name for f in dataclasses.fields(camnoise.EstimateOptions)}
    out = {}
    for name, kw in CONFIGS.items():
        if names and name not in names:
            continue
        missing = [k for k in kw if k not in params]
        if missing:
            print(f"config {name!r} skipped: EstimateOptions has no {missing}", file=sys.stderr)
            continue
        out[name] = kw
    return out


def run(cases: list[P.Case], methods: dict, repeats: int, *, seed: int = 0) -> dict[str, dict]:
    """Return per method: per-case median times and scores.

    Per case, every method runs once untimed (warm-up), then ``repeats`` rounds in
    which every method runs once, in a shuffled order: load from other processes
    then hits all methods alike, and the per-case ratios stay meaningful.
    """
    order_rng = np.random.default_rng(seed)
    res: dict[str, dict] = {
        m: {"time": [], "scores": [], "warned": 0, "digest": []} for m in methods
    }
    names = list(methods)
    for case in cases:
        est: dict[str, object] = {}
        times: dict[str, list[float]] = {m: [] for m in names}
        warned: dict[str, bool] = dict.fromkeys(names, False)
        for rnd in range(repeats + 1):
            for m in order_rng.permutation(names) if rnd else names:
                if m in est and est[m] is None:
                    continue
                try:
                    with warnings.catch_warnings(record=True) as caught:
                        warnings.simplefilter("always")
                        t0 = time.perf_counter()
                        out = methods[m](case.image)
                        dt = time.perf_counter() - t0
                    warned[m] |= bool(caught)
                except Exception as exc:  # a failure is a figure, not a crash of the bench
                    print(f"  {m} failed on {case.name}: {type(exc).__name__}: {exc}",
                          file=sys.stderr)
                    est[m] = None
                    continue
                est[m] = out
                if rnd:
                    times[m].append(dt)
        for m in names:
            ok = est.get(m) is not None and times[m]
            res[m]["time"].append(float(np.median(times[m])) if ok else np.nan)
            res[m]["scores"].append(case.score(est[m]) if ok else None)
            res[m]["warned"] += int(warned[m])
            res[m]["digest"].append(
                hashlib.sha1(np.ascontiguousarray(est[m].sigma).tobytes()).hexdigest()
                if ok else None
            )
    return res


def merge_identical(res: dict) -> dict[str, list[str]]:
    """Fold settings whose curves equal another's on every case into it (same computation).

    Their times differ only by noise, so keeping them would put a copy of the same
    point on and off the Pareto front.  Returns {kept: [aliases]}; ``res`` is edited.
    """
    aliases: dict[str, list[str]] = {}
    seen: dict[tuple, str] = {}
    for m in list(res):
        key = tuple(res[m]["digest"])
        if None in key or m.startswith("peer:"):
            continue
        if key in seen:
            keep = seen[key]
            aliases.setdefault(keep, []).append(m)
            del res[m]
        else:
            seen[key] = m
    return aliases


def summarize(res: dict, key: str, agg: str, ref: str) -> dict[str, dict]:
    tref = np.asarray(res[ref]["time"])
    out = {}
    for m, r in res.items():
        t = np.asarray(r["time"])
        ok = np.isfinite(t)
        vals = [s[key] for s in r["scores"] if s is not None]
        err = float(np.median(vals) if agg == "median" else np.mean(vals)) if vals else np.nan
        ratio = float(np.median(t[ok] / tref[ok])) if ok.any() else np.nan
        out[m] = {
            "time_s": float(np.median(t[ok])) if ok.any() else np.nan,
            "ratio_vs_skimage": ratio,
            key: err,
            "n_failed": int((~ok).sum()),
            "n_warned": r["warned"],
        }
        if key == "rms":
            mx = [s["max"] for s in r["scores"] if s is not None]
            out[m]["max"] = float(np.mean(mx)) if mx else np.nan
    return out


def print_table(title: str, summ: dict, key: str) -> list[str]:
    pts = [(v["ratio_vs_skimage"], v[key]) for v in summ.values()]
    names = list(summ)
    front = [names[i] for i in P.pareto(pts) if np.isfinite(pts[i][0]) and np.isfinite(pts[i][1])]
    print(f"\n## {title}")
    extra = " | mean max" if key == "rms" else ""
    print(f"| method | median time (s) | time / skimage | {key}{extra} | front | failed "
          "| warned |")
    print("|---|---|---|---|---|---|---|" + ("---|" if key == "rms" else ""))
    for m, v in sorted(summ.items(), key=lambda kv: kv[1]["ratio_vs_skimage"]):
        mx = f" | {v['max']:.4f}" if key == "rms" else ""
        print(
            f"| {m} | {v['time_s']:.4f} | {v['ratio_vs_skimage']:.2f} | {v[key]:.4f}{mx} | "
            f"{'*' if m in front else ''} | {v['n_failed']} | {v['n_warned']} |"
        )
    print(f"Pareto front (fastest first): {front}")
    return front


def print_aliases(aliases: dict[str, list[str]]) -> None:
    for keep, al in aliases.items():
        print(f"identical curves on every case (same computation, times pooled out): "
              f"{keep} = {', '.join(al)}")


def train_cases(data: Path, n_images: int, *, seed: int = 60) -> list[P.Case]:
    """Protocol (a) on BSDS500 *train* images (for choosing defaults; same camera and scoring)."""
    files = sorted((data / "images" / "BSDS500_images" / "train").glob("*.jpg"))
    if not files:
        msg = f"no BSDS500 train images under {data / 'images'}"
        raise FileNotFoundError(msg)
    order = np.random.default_rng(seed).permutation(len(files))[:n_images]
    truth = P.table1_truth()
    cases = []
    for k, i in enumerate(order):
        noisy = simulate_noise(
            P.read_rgb(files[i]), crf=P.TABLE1_CRF_ROW, sigma_s=P.TABLE1_SIGMA_S,
            sigma_c=P.TABLE1_SIGMA_C, demosaic=True, quantize=8, rng=seed * 1000 + k,
        )
        img8 = np.round(noisy * 255).astype(np.uint8)
        cases.append(P.Case(files[i].stem, img8, lambda est, t=truth: P.nlf_errors(est, t)))
    return cases


def joint_front(a: dict, b: dict) -> list[str]:
    """Settings no other setting beats on both protocols at once.

    A setting is dominated when another one is at least as fast (mean of its
    two time ratios) and at least as accurate on (a) — both Table-1 scores, the
    mean RMS and the mean max (L∞), as the Table-1 bar has both — and on (b),
    and strictly better in one of the four.  Settings that ran on one protocol
    only are left out.
    """
    names = [m for m in a if m in b]
    pts = {m: ((a[m]["ratio_vs_skimage"] + b[m]["ratio_vs_skimage"]) / 2, a[m]["rms"],
               a[m].get("max", np.nan), b[m]["rel"]) for m in names}
    pts = {m: v for m, v in pts.items() if all(np.isfinite(x) for x in v)}

    def beats(p: tuple, q: tuple) -> bool:
        return all(x <= y for x, y in zip(p, q, strict=True)) and p != q

    front = [m for m in pts if not any(beats(pts[o], pts[m]) for o in pts if o != m)]
    return sorted(front, key=lambda m: pts[m][0])


def plot(path: Path, panels: list[tuple[str, dict, str, list[str]]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(6.5 * len(panels), 5))
    axes = np.atleast_1d(axes)
    for ax, (title, summ, key, front) in zip(axes, panels, strict=True):
        for m, v in summ.items():
            peer = m.startswith("peer:")
            on = m in front
            color = "tab:gray" if peer else ("tab:red" if on else "tab:blue")
            ax.scatter(v["ratio_vs_skimage"], v[key], marker="s" if peer else "o",
                       color=color, s=36 if (on or m == "default") else 16, zorder=3)
            if on or peer or m == "default":
                ax.annotate(m, (v["ratio_vs_skimage"], v[key]), fontsize=7,
                            xytext=(3, 3), textcoords="offset points",
                            fontweight="bold" if m == "default" else "normal")
        fx = [summ[m]["ratio_vs_skimage"] for m in front]
        fy = [summ[m][key] for m in front]
        ax.step(fx, fy, where="post", color="tab:red", lw=1)
        ax.set_yscale("log")
        ax.set_xscale("log")
        ax.set_xlabel("median time / skimage.estimate_sigma (same images, same run)")
        ax.set_ylabel(key)
        ax.set_title(f"{title}\nred: Pareto front; blue: other knob settings; grey: peers",
                     fontsize=9)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=P.DEFAULT_DATA)
    ap.add_argument("--n-images", type=int, default=6, help="Table-1 images (of 68)")
    ap.add_argument("--n-pairs", type=int, default=8, help="real pairs (of 25)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--configs", nargs="*", default=None, help="subset of config names")
    ap.add_argument("--peers", nargs="*", default=list(peers.PEERS),
                    help=f"peers of tools/lab/peers.py ({', '.join(peers.PEERS)})")
    ap.add_argument("--out", type=Path, default=P.REPO / "out" / "bench_tradeoff.png")
    ap.add_argument("--json", type=Path, default=None, help="also write the summary as JSON")
    ap.add_argument("--train", action="store_true",
                    help="protocol (a) on BSDS500 train images instead of CBSD68 (choosing "
                         "defaults); use with --n-pairs 0")
    ap.add_argument("--list", action="store_true", help="list the knob settings and exit")
    args = ap.parse_args(argv)

    if args.list:
        for name, kw in CONFIGS.items():
            print(f"{name}: {kw}")
        return 0
    configs = usable_configs(args.configs)
    runnable = peers.available_peers(args.peers)
    if "skimage" not in runnable:
        print("the skimage peer is the timing reference; it cannot be left out", file=sys.stderr)
        return 2
    methods = {name: (lambda img, kw=kw: camnoise.estimate_nlf(
                   img, rng=0, options=camnoise.EstimateOptions(**kw)))
               for name, kw in configs.items()}
    methods.update({f"peer:{n}": f for n, f in runnable.items()})

    panels = []
    summary = {}
    if args.n_images > 0:
        cases = (train_cases(args.data, args.n_images) if args.train
                 else P.table1_cases(args.data, args.n_images))
        print(f"Table-1 protocol: {len(cases)} {'BSDS500 train' if args.train else 'CBSD68'} "
              f"images, {args.repeats} repeats", file=sys.stderr)
        r = run(cases, methods, args.repeats)
        al = merge_identical(r)
        s = summarize(r, "rms", "mean", "peer:skimage")
        where = "BSDS500 train" if args.train else "CBSD68"
        front = print_table(f"(a) synthetic Table 1, {len(cases)} {where} images: mean RMS", s,
                            "rms")
        print_aliases(al)
        panels.append(("(a) Table 1 (mean RMS over 256 bins)", s, "rms", front))
        summary["table1"] = {"n": len(cases), "methods": s, "front": front}
    if args.n_pairs > 0:
        cases = P.real_pair_cases(args.data, args.n_pairs)
        print(f"real pairs: {len(cases)} pairs, {args.repeats} repeats", file=sys.stderr)
        r = run(cases, methods, args.repeats)
        al = merge_identical(r)
        s = summarize(r, "rel", "median", "peer:skimage")
        front = print_table(f"(b) real pairs, {len(cases)} pairs: median rel. error", s, "rel")
        print_aliases(al)
        panels.append(("(b) real pairs (median relative error)", s, "rel", front))
        summary["real_pairs"] = {"n": len(cases), "methods": s, "front": front}
    if "table1" in summary and "real_pairs" in summary:
        jf = joint_front(summary["table1"]["methods"], summary["real_pairs"]["methods"])
        summary["joint_front"] = jf
        print("\nJoint front (not beaten on time, (a) RMS, (a) max and (b) at once; fastest "
              f"first): {jf}")
        for m in ("default", *jf):
            if m in summary["table1"]["methods"] and m in summary["real_pairs"]["methods"]:
                ta, tb = summary["table1"]["methods"][m], summary["real_pairs"]["methods"][m]
                print(f"  {m}: time/skimage {ta['ratio_vs_skimage']:.2f} / "
                      f"{tb['ratio_vs_skimage']:.2f}, (a) RMS {ta['rms']:.4f}, max "
                      f"{ta.get('max', np.nan):.4f}, (b) rel {tb['rel']:.4f}"
                      f"{'  (on the joint front)' if m in jf else ''}")
    if panels:
        plot(args.out, panels)
        print(f"\nwrote {args.out}")
    write_json(args.json, summary)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
