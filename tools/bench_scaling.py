"""Time against image size (1, 4, 12, 24 MP) for the default and the full-image estimator.

A CBSD68 image (``--image-dir`` for others, e.g. BSDS500 train for tuning) is
upsampled (bicubic) to each size, then gets synthetic CCD noise
(crf row 59, σs = 0.10, σc = 0.04, RGGB demosaic, 8-bit; simulated in row
strips to bound memory), so the true NLF is known
(:func:`camnoise.model.simulate.true_nlf`).  For each size: median wall time over
``--repeats`` runs of ``estimate_nlf`` with its defaults and with
``--full KNOB=VALUE`` (default ``max_pixels=None``: every pixel examined) and
optionally ``--sweep N ...`` (``max_pixels=N``), ``--tol T ...``
(``examine_tol=T``, the adaptive examination's stopping tolerance; ``none``:
the fixed budget), the tiles the adaptive examination used, the RMS error against the true
NLF averaged over ``--images``, each setting's error relative to the
full-image error, and the time as a ratio to skimage ``estimate_sigma`` on the
same images.  Runs are interleaved (warm-up, then rounds in shuffled order) so
that load from other processes hits all settings alike.

Bars (issue 8): at 12 MP ≤ 1 s median with error no worse than the full-image
estimate by more than 5 %; 24 MP costs ≤ 1.5× the 12 MP time.

Usage::

    OMP_NUM_THREADS=1 nice -n 10 python tools/bench_scaling.py --repeats 3
"""

from __future__ import annotations

import argparse
import ast
import resource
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

SIZES_MP = (1, 4, 12, 24)


def make_image(clean: np.ndarray, mp: float, seed: int) -> np.ndarray:
    """Upsample ``clean`` to about ``mp`` megapixels (same aspect), add CCD noise, uint8."""
    import cv2

    h, w = clean.shape[:2]
    s = np.sqrt(mp * 1e6 / (h * w))
    H, W = int(round(h * s / 2) * 2), int(round(w * s / 2) * 2)
    big = cv2.resize(clean, (W, H), interpolation=cv2.INTER_CUBIC)
    out = np.empty((H, W, 3), dtype=np.uint8)
    strip = 512  # even, so the RGGB phase is the same in every strip
    for k, r in enumerate(range(0, H, strip)):
        noisy = simulate_noise(
            big[r:r + strip], crf=P.TABLE1_CRF_ROW, sigma_s=P.TABLE1_SIGMA_S,
            sigma_c=P.TABLE1_SIGMA_C, demosaic=True, quantize=8, rng=seed * 100 + k,
        )
        out[r:r + strip] = np.round(noisy * 255).astype(np.uint8)
    return out


def parse_kv(items: list[str]) -> dict:
    out = {}
    for it in items:
        k, _, v = it.partition("=")
        try:
            out[k] = ast.literal_eval(v)
        except (ValueError, SyntaxError):
            out[k] = v
    return out


def time_methods(img: np.ndarray, methods: dict, repeats: int, rng_order) -> dict:
    """Warm-up once, then ``repeats`` rounds over all methods in shuffled order."""
    times: dict[str, list[float]] = {m: [] for m in methods}
    out: dict[str, object] = {}
    names = list(methods)
    for rnd in range(repeats + 1):
        for m in rng_order.permutation(names) if rnd else names:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                t0 = time.perf_counter()
                out[m] = methods[m](img)
                dt = time.perf_counter() - t0
            if rnd:
                times[m].append(dt)
    return {m: (out[m], float(np.median(times[m]))) for m in names}


def tiles_used(nlf) -> float:
    """Tiles the adaptive examination used (nan when the image was examined in one go)."""
    d = getattr(nlf, "diagnostics", {}) or {}
    return float(d["examine_tiles"]) if "examine_tiles" in d else float("nan")


def summarize_row(shape, per) -> dict:
    row = {"mp": shape[0] * shape[1] / 1e6, "shape": shape, "methods": {}}
    for m, v in per.items():
        row["methods"][m] = {
            "time_s": float(np.median(v["t"])), "rms": float(np.mean(v["rms"])),
            "max": float(np.mean(v["max"])), "times": v["t"], "rms_each": v["rms"],
            "tiles": v.get("tiles", []),
        }
    row["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return row


def run_interleaved(args, methods: dict, truth, order) -> list[dict]:
    """All sizes and images generated first; every round times every (size, image,
    method) once in a shuffled order, so load drift hits all sizes alike."""
    imgs = {}
    for mp in args.sizes:
        for k, stem in enumerate(args.images):
            clean = read_clean(args, stem)
            imgs[(mp, k)] = make_image(clean, mp, seed=int(mp * 10) + 1000 * k)
    print(f"{len(imgs)} images generated", file=sys.stderr)
    keys = [(mp, k, m) for (mp, k) in imgs for m in methods]
    times: dict[tuple, list[float]] = {key: [] for key in keys}
    est: dict[tuple, object] = {}
    for rnd in range(args.repeats + 1):
        for i in order.permutation(len(keys)) if rnd else range(len(keys)):
            mp, k, m = keys[i]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                t0 = time.perf_counter()
                est[keys[i]] = methods[m](imgs[(mp, k)])
                dt = time.perf_counter() - t0
            if rnd:
                times[keys[i]].append(dt)
        print(f"round {rnd} done", file=sys.stderr)
    rows = []
    for mp in args.sizes:
        per = {m: {"t": [], "rms": [], "max": [], "tiles": []} for m in methods}
        for k in range(len(args.images)):
            for m in methods:
                e = P.nlf_errors(est[(mp, k, m)], truth)
                per[m]["tiles"].append(tiles_used(est[(mp, k, m)]))
                per[m]["t"].append(float(np.median(times[(mp, k, m)])))
                per[m]["rms"].append(e["rms"])
                per[m]["max"].append(e["max"])
        rows.append(summarize_row(imgs[(mp, 0)].shape[:2], per))
    return rows


def read_clean(args, stem: str) -> np.ndarray:
    """The clean image ``stem`` of ``--image-dir`` (any extension)."""
    d = args.image_dir if args.image_dir is not None else args.data / "images" / "CBSD68"
    hits = sorted(d.glob(f"{stem}.*"))
    if not hits:
        msg = f"no image {stem}.* in {d}"
        raise OSError(msg)
    return P.read_rgb(hits[0])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=P.DEFAULT_DATA)
    ap.add_argument("--images", nargs="*", default=["101085", "216081", "33039"],
                    help="CBSD68 image stems (errors are averaged over them)")
    ap.add_argument("--sizes", type=float, nargs="*", default=list(SIZES_MP))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--full", nargs="*", default=["max_pixels=None"],
                    help="estimate_nlf keywords of the full-image setting")
    ap.add_argument("--default", nargs="*", default=[],
                    help="estimate_nlf keywords of the setting under test (default: none)")
    ap.add_argument("--sweep", type=int, nargs="*", default=[],
                    help="also run max_pixels=N for each N")
    ap.add_argument("--tol", nargs="*", default=[],
                    help="also run examine_tol=T for each T (a float, or 'none': the fixed "
                         "max_pixels budget in one go)")
    ap.add_argument("--image-dir", type=Path, default=None,
                    help="folder of the clean images (default: CBSD68 in --data; tune on "
                         "BSDS500 train)")
    ap.add_argument("--no-full", action="store_true", help="skip the full-image setting")
    ap.add_argument("--interleave-sizes", action="store_true",
                    help="generate every size first and interleave all sizes in each timing "
                         "round (robust size ratios on a loaded machine; needs the memory "
                         "for all images at once)")
    ap.add_argument("--no-peer", action="store_true", help="skip the skimage reference")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)

    truth = P.table1_truth()
    settings = {"default": parse_kv(args.default)}
    if not args.no_full:
        settings["full"] = parse_kv(args.full)
    for n in args.sweep:
        settings[f"max_pixels={n}"] = {"max_pixels": n}
    for t in args.tol:
        tol = None if t.lower() == "none" else float(t)
        settings[f"examine_tol={tol}"] = {"examine_tol": tol}
    methods = {name: (lambda img, kw=kw: camnoise.estimate_nlf(
                   img, rng=0, options=camnoise.EstimateOptions(**kw)))
               for name, kw in settings.items()}
    if not args.no_peer:
        methods["peer:skimage"] = peers.available_peers(["skimage"])["skimage"]
    order = np.random.default_rng(0)
    rows = []
    if args.interleave_sizes:
        rows = run_interleaved(args, methods, truth, order)
    for mp in [] if args.interleave_sizes else args.sizes:
        per: dict[str, dict[str, list]] = {
            m: {"t": [], "rms": [], "max": [], "tiles": []} for m in methods}
        shape = None
        for k, stem in enumerate(args.images):
            clean = read_clean(args, stem)
            img = make_image(clean, mp, seed=int(mp * 10) + 1000 * k)
            shape = img.shape[:2]
            for m, (est, t) in time_methods(img, methods, args.repeats, order).items():
                per[m]["t"].append(t)
                per[m]["tiles"].append(tiles_used(est))
                e = P.nlf_errors(est, truth)
                per[m]["rms"].append(e["rms"])
                per[m]["max"].append(e["max"])
            del img
        rows.append(summarize_row(shape, per))
        print(f"{rows[-1]['mp']:.1f} MP done", file=sys.stderr)

    print(f"images {args.images} (CBSD68, upsampled, Table-1 noise); settings {settings}; "
          f"time = median over images of the median of {args.repeats} interleaved runs; "
          "RMS = mean over images")
    names = [m for m in methods if not m.startswith("peer:")]
    hdr = "| MP | setting | time (s) | RMS | RMS / full RMS | tiles (median, max) |"
    if not args.no_peer:
        hdr += " time / skimage |"
    print(hdr)
    print("|" + "---|" * (hdr.count("|") - 1))
    for r in rows:
        ms = r["methods"]
        for m in names:
            v = ms[m]
            rel = v["rms"] / ms["full"]["rms"] if "full" in ms else float("nan")
            tl = np.asarray(v["tiles"], dtype=float)
            tiles = (f"{np.median(tl):.0f}, {np.max(tl):.0f}" if tl.size and np.isfinite(tl).all()
                     else "")
            line = (f"| {r['mp']:.1f} | {m} | {v['time_s']:.3f} | {v['rms']:.4f} | {rel:.3f} | "
                    f"{tiles} |")
            if not args.no_peer:
                line += f" {v['time_s'] / ms['peer:skimage']['time_s']:.3f} |"
            print(line)
        if not args.no_peer:
            print(f"| {r['mp']:.1f} | peer:skimage | {ms['peer:skimage']['time_s']:.3f} | "
                  f"{ms['peer:skimage']['rms']:.4f} | | | 1 |")
    by = {round(r["mp"]): r["methods"] for r in rows}
    if 12 in by and 24 in by:
        for m in names:
            ratio = by[24][m]["time_s"] / by[12][m]["time_s"]
            print(f"24 MP / 12 MP time ({m}): {ratio:.2f}  (bar <= 1.5)")
    if 12 in by:
        for m in names:
            d = by[12][m]
            line = f"12 MP {m}: {d['time_s']:.3f} s (bar <= 1 s)"
            if "full" in by[12]:
                rel = d["rms"] / by[12]["full"]["rms"]
                line += f", RMS / full-image RMS = {rel:.3f} (bar <= 1.05)"
            print(line)
    print(f"peak RSS {max(r['peak_rss_mb'] for r in rows):.0f} MB")
    write_json(args.json, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
