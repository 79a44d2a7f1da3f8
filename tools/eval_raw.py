"""Single raw photo → noise profile: accuracy, interval coverage, agreement across shots, speed.

Parts (any combination; each prints its table and writes ``--out``/<part>.json):

``--synthetic``  synthetic raws of the clean scenes (lab.rawscenes: CC60 means and Nam
    ground truths, smoothed, linearized, mosaiced RGGB), at every cell of √a × √b over
    darktable's range, bit depth cycling 10/12/14, exposure 0.6–1.1 of full scale at the
    99th percentile (the brighter ones clip).  Per cell: median over scenes of a / a_true
    and b / b_true (R, G, B pooled), the share within the bar (a ±5 %; b ±15 % or 0.3 DN in
    σ at black), and the share of 90 % intervals holding the truth (Laplace intervals of
    the estimate; posterior intervals with ``--posterior``).
``--fmd``  the microscope camera's single frames against the 50-frame stack of their field
    (per-pixel mean and variance, frames rescaled to a common mean; σ² = a·x + b fitted
    over 24 equal-count bins; x = code / 255, b at code 0 in both).
``--emva``  EMVA 1288 CCD: each bright frame, with its dark frame as masked pixels (the
    black level and b), against the set's photon transfer (K, σ_y.dark); and all frames
    combined into one profile.
``--speed``  a 24 MP synthetic raw (a scene upsampled): estimate and posterior times.
``--smoke``  the real DNG: estimate and posterior (no truth).

    python tools/eval_raw.py --synthetic --fmd --emva --speed --smoke --data DATA [-n 79]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # camnoise of this checkout

from lab.files import write_json
from lab.rawscenes import (
    CELLS_SQRT_A,
    CELLS_SQRT_B,
    clean_scene,
    make_raw,
    scene_group,
    scene_paths,
)

import camnoise
from camnoise.errors import CamnoiseError
from camnoise.io import Frame
from camnoise.single.options import EstimateOptions
from camnoise.single.raw import combine_fits
from camnoise.stacks.emva import measure_emva, read_emva_descriptor

RAW = EstimateOptions(noise_model="poisson-gaussian")


def _intervals(res: Any) -> dict[str, Any]:
    """The a/b/p summary of an estimate or a posterior."""
    return (res.diagnostics["raw"] if isinstance(res, camnoise.PosteriorNLF)
            else res.params["raw"])["colours"]


def synthetic(data: Path, n: int, posterior: bool, seed: int, upsample: int) -> dict[str, Any]:
    allp = scene_paths(data)  # n evenly spaced: every camera of the scenes
    paths = [allp[i] for i in np.unique(np.linspace(0, len(allp) - 1, min(n, len(allp)))
                                        .round().astype(int))]
    scenes = [clean_scene(p, upsample=upsample) for p in paths]
    rows = []
    t0 = time.perf_counter()
    for ia, sa in enumerate(CELLS_SQRT_A):
        for ib, sb in enumerate(CELLS_SQRT_B):
            for k, sc in enumerate(scenes):
                bits = (10, 12, 14)[(k + ia + ib) % 3]
                exposure = float(np.linspace(0.6, 1.1, 6)[(k + 2 * ia + ib) % 6])
                r = make_raw(sc, sqrt_a=sa, sqrt_b=sb, bits=bits, exposure=exposure,
                             rng=seed + 1000 * ia + 100 * ib + k)
                try:
                    res = (camnoise.sample_posterior(r.frame, rng=k) if posterior
                           else camnoise.estimate_nlf(r.frame))
                except CamnoiseError as exc:
                    rows.append({"cell": [sa, sb], "scene": paths[k].name, "error": str(exc)})
                    continue
                fs = 2**bits - 1 - {10: 64, 12: 256, 14: 1024}[bits]
                for col, v in _intervals(res).items():
                    rows.append({
                        "cell": [sa, sb], "scene": paths[k].name, "group": scene_group(paths[k]),
                        "colour": col, "bits": bits, "exposure": exposure,
                        "a_ratio": v["a"] / r.a, "b_ratio": v["b"] / r.b,
                        "dn_black": (np.sqrt(max(v["b"], 0)) - np.sqrt(r.b)) * fs,
                        "a_in": v["a_interval"][0] <= r.a <= v["a_interval"][1],
                        "b_in": v["b_interval"][0] <= r.b <= v["b_interval"][1],
                        "a_width": (v["a_interval"][1] - v["a_interval"][0]) / r.a})
    summary = []
    print(f"synthetic raws: {len(scenes)} scenes (x{upsample}) x "
          f"{len(CELLS_SQRT_A) * len(CELLS_SQRT_B)} cells "
          f"({'posterior' if posterior else 'Laplace'} intervals), "
          f"{time.perf_counter() - t0:.0f} s")
    print(f"{'sqrt a':>7} {'sqrt b':>8} {'a/true':>7} {'b/true':>7} {'a ok':>5} {'b ok':>5} "
          f"{'a in90':>6} {'b in90':>6} {'fail':>4}")
    for sa in CELLS_SQRT_A:
        for sb in CELLS_SQRT_B:
            cell = [r for r in rows if r["cell"] == [sa, sb] and "error" not in r]
            fails = sum(1 for r in rows if r["cell"] == [sa, sb] and "error" in r)
            ar = np.array([r["a_ratio"] for r in cell])
            br = np.array([r["b_ratio"] for r in cell])
            dn = np.array([r["dn_black"] for r in cell])
            # the bar on the median over scenes: b within 15 % or 0.3 DN in σ at black
            med_b, med_dn = float(np.median(br)), float(np.median(np.abs(dn)))
            s = {"sqrt_a": sa, "sqrt_b": sb, "a_median": float(np.median(ar)),
                 "b_median": med_b, "dn_black_median": med_dn,
                 "a_bar": bool(abs(np.median(ar) - 1) <= 0.05),
                 "b_bar": bool(abs(med_b - 1) <= 0.15 or med_dn <= 0.3),
                 "a_ok": float(np.mean(np.abs(ar - 1) <= 0.05)),
                 "b_ok": float(np.mean((np.abs(br - 1) <= 0.15) | (np.abs(dn) <= 0.3))),
                 "a_cover": float(np.mean([r["a_in"] for r in cell])),
                 "b_cover": float(np.mean([r["b_in"] for r in cell])),
                 "a_width": float(np.median([r["a_width"] for r in cell])), "failed": fails}
            summary.append(s)
            print(f"{sa:7.4f} {sb:8.5f} {s['a_median']:7.3f} {med_b:7.3f} {s['a_ok']:5.2f} "
                  f"{s['b_ok']:5.2f} {s['a_cover']:6.2f} {s['b_cover']:6.2f} {fails:4d}"
                  f"{'' if s['a_bar'] and s['b_bar'] else '  <- bar'}")
    ok = [r for r in rows if "error" not in r]
    print(f"all: a in 90 % interval {np.mean([r['a_in'] for r in ok]):.3f}, b "
          f"{np.mean([r['b_in'] for r in ok]):.3f}; cells meeting the a/b bar: "
          f"{sum(s['a_bar'] for s in summary)}/{len(summary)}, "
          f"{sum(s['b_bar'] for s in summary)}/{len(summary)}")
    for g in sorted({r["group"] for r in ok}):
        sub = [r for r in ok if r["group"] == g]
        print(f"  {g:6s}: a median {np.median([r['a_ratio'] for r in sub]):.3f}, "
              f"a in90 {np.mean([r['a_in'] for r in sub]):.3f}, "
              f"b in90 {np.mean([r['b_in'] for r in sub]):.3f} ({len(sub)})")
    return {"summary": summary, "rows": rows}


def _stack_ptc(frames: np.ndarray, n_bins: int = 24) -> tuple[float, float]:
    """σ² = a x + b of a stack (N, M, N): frames rescaled to the mean level, equal-count bins."""
    f = frames.astype(np.float64)
    means = f.mean(axis=(1, 2))
    f = f * (means.mean() / means)[:, None, None]  # bleaching / drift
    mu, var = f.mean(axis=0).ravel(), f.var(axis=0, ddof=1).ravel()
    order = np.argsort(mu)
    xs, vs, ws = [], [], []
    for part in np.array_split(order, n_bins):
        xs.append(mu[part].mean())
        vs.append(var[part].mean())
        ws.append(part.size)
    x, v = np.array(xs), np.array(vs)
    w = np.array(ws) / np.maximum(v, 1e-12) ** 2
    A = np.stack([x, np.ones_like(x)], axis=1)
    a, b = np.linalg.solve(A.T @ (A * w[:, None]), A.T @ (w * v))
    return float(a), float(b)


def fmd(data: Path) -> dict[str, Any]:
    root = data / "stacks" / "fmd_confocal_jrice15" / "raw"
    out: dict[str, Any] = {}
    print("FMD microscope frames (x = code/255, b at code 0): single frame vs 50-frame stack")
    for field in ("1", "19"):
        paths = sorted((root / field).glob("*.png"))
        frames = np.stack([cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in paths])
        a_t, b_t = _stack_ptc(frames)
        a_t, b_t = a_t / 255.0, b_t / 255.0**2
        rows = []
        for p in paths:
            try:
                est = camnoise.estimate_nlf(camnoise.read_image(p), options=RAW)
            except CamnoiseError as exc:
                rows.append({"frame": p.name, "error": str(exc)})
                continue
            v = est.params["raw"]["colours"]["Y"]
            rows.append({"frame": p.name, "a_ratio": v["a"] / a_t, "b_ratio": v["b"] / b_t,
                         "a_in": v["a_interval"][0] <= a_t <= v["a_interval"][1],
                         "b_in": v["b_interval"][0] <= b_t <= v["b_interval"][1],
                         "a": v["a"], "b": v["b"], "a_interval": v["a_interval"],
                         "p": v["p"], "time_s": est.diagnostics["time_total_s"]})
        ok = [r for r in rows if "error" not in r]
        ar = np.array([r["a_ratio"] for r in ok])
        br = np.array([r["b_ratio"] for r in ok])
        a_all = np.array([r["a"] for r in ok])
        within = np.mean([abs(r["a_ratio"] - 1) <= 0.10 for r in ok])
        print(f"  field {field}: stack a = {a_t * 255:.3f} DN, b = {b_t * 255**2:.2f} DN² "
              f"(at code 0); frames: a/stack median {np.median(ar):.3f} "
              f"[{ar.min():.3f}, {ar.max():.3f}], within 10 %: {within:.2f}; b/stack median "
              f"{np.median(br):.3f} [{br.min():.3f}, {br.max():.3f}]; CV of a "
              f"{a_all.std() / a_all.mean():.3f}; a in its 90 % interval "
              f"{np.mean([r['a_in'] for r in ok]):.2f}; failed {len(rows) - len(ok)}")
        out[field] = {"stack_a": a_t, "stack_b": b_t, "rows": rows,
                      "a_median": float(np.median(ar)), "b_median": float(np.median(br)),
                      "a_cv": float(a_all.std() / a_all.mean())}
    return out


def emva(data: Path) -> dict[str, Any]:
    desc = read_emva_descriptor(data / "stacks" / "EMVA1288_ReferenceSet_001_CCD_12Bit"
                                / "EMVA1288_Data.txt")
    res = measure_emva(desc)
    full = 2**desc.bits - 1
    bright, dark = desc.pairs("bright"), desc.pairs("dark")
    rows, fits = [], []
    for sb, sd in zip(bright, dark, strict=True):
        img = cv2.imread(str(sb.paths[0]), cv2.IMREAD_UNCHANGED)
        d = cv2.imread(str(sd.paths[0]), cv2.IMREAD_UNCHANGED).astype(np.float64)
        black = float(d.mean())
        if img.mean() - black > 0.7 * (full - black) or img.mean() - black < 20:
            continue  # saturated steps, and steps within a few σ of black
        meta = {"channels": ("Y",), "black_level": [black], "white_level": float(full),
                "clip_low": 0.0, "clip_high": float(full),
                "masked": {"n": [d.size], "mean": [black], "var": [float(d.var())]}}
        frame = Frame(img, black, 1.0 / (full - black), meta)
        try:
            est = camnoise.estimate_nlf(frame, options=RAW)
        except CamnoiseError as exc:
            rows.append({"exposure_ns": sb.exposure_ns, "error": str(exc)})
            continue
        fits.append(est.fit)
        v = est.params["raw"]["colours"]["Y"]
        rows.append({"exposure_ns": sb.exposure_ns, "level": float(img.mean() - black) / full,
                     "a": v["a"] * (full - black), "a_interval":
                     [w * (full - black) for w in v["a_interval"]], "b_dn2": v["b"] * (full -
                                                                                       black) ** 2,
                     "p": v["p"]})
    ok = [r for r in rows if "error" not in r]
    a = np.array([r["a"] for r in ok])
    a_in = np.mean([r["a_interval"][0] <= res.K <= r["a_interval"][1] for r in ok])
    _, summ = combine_fits(fits)
    ca = summ["colours"]["Y"]
    bl = float(np.mean([r["b_dn2"] for r in ok]))
    print(f"EMVA CCD: photon transfer K = {res.K:.4f} DN/e-, sigma_y.dark = "
          f"{res.sigma_y_dark:.3f} DN; {len(ok)} single frames (dark frame as masked pixels): "
          f"a/K median {np.median(a) / res.K:.3f} [{a.min() / res.K:.3f}, {a.max() / res.K:.3f}],"
          f" CV {a.std() / a.mean():.3f}, K in the frame's 90 % interval {a_in:.2f}; mean b "
          f"{bl:.2f} DN² (sigma_y.dark² {res.sigma_y_dark**2:.2f}); combined: a/K "
          f"{ca['a'] * full / res.K:.3f} [{ca['a_interval'][0] * full / res.K:.3f}, "
          f"{ca['a_interval'][1] * full / res.K:.3f}], p {ca['p']:.4f}")
    return {"K": res.K, "sigma_y_dark": res.sigma_y_dark, "rows": rows, "combined": summ,
            "a_cv": float(a.std() / a.mean()), "a_median_over_K": float(np.median(a) / res.K)}


def speed(data: Path, repeats: int) -> dict[str, Any]:
    sc = clean_scene(scene_paths(data)[0])
    big = cv2.resize(sc.astype(np.float32), (6000, 4000), interpolation=cv2.INTER_CUBIC)
    frame = make_raw(np.clip(big, 0, None).astype(np.float64), sqrt_a=0.005, sqrt_b=0.0003,
                     bits=14, rng=1).frame
    t_est, t_post, c_est, c_post = [], [], [], []  # wall and CPU (this process) seconds
    for k in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        est = camnoise.estimate_nlf(frame, rng=k)
        t_est.append(time.perf_counter() - t)
        c_est.append(time.process_time() - c)
        t, c = time.perf_counter(), time.process_time()
        camnoise.sample_posterior(est, rng=k)
        t_post.append(time.perf_counter() - t)
        c_post.append(time.process_time() - c)
    out = {"megapixels": 24.0, "estimate_s": float(np.median(t_est)),
           "posterior_s": float(np.median(t_post)),
           "with_intervals_s": float(np.median(t_est) + np.median(t_post)),
           "estimate_cpu_s": float(np.median(c_est)), "posterior_cpu_s": float(np.median(c_post))}
    print(f"24 MP synthetic raw (medians of {repeats}): estimate {out['estimate_s']:.2f} s "
          f"(CPU {out['estimate_cpu_s']:.2f} s), posterior {out['posterior_s']:.2f} s (CPU "
          f"{out['posterior_cpu_s']:.2f} s), estimate + posterior {out['with_intervals_s']:.2f} s"
          f" (load {os.getloadavg()[0]:.2f})")
    return out


def smoke(data: Path) -> dict[str, Any]:
    p = data / "raw" / "Blackmagic.dng"
    t = time.perf_counter()
    frame = camnoise.read_raw(p)
    t_read = time.perf_counter() - t
    t = time.perf_counter()
    est = camnoise.estimate_nlf(frame)
    t_est = time.perf_counter() - t
    post = camnoise.sample_posterior(est, rng=0)
    out = {"read_s": t_read, "estimate_s": t_est, "colours": post.diagnostics["raw"]["colours"]}
    print(f"{p.name}: read {t_read:.2f} s, estimate {t_est:.2f} s; posterior:")
    for col, v in out["colours"].items():
        print(f"  {col}: sqrt a {np.sqrt(v['a']):.5f} [{np.sqrt(v['a_interval'][0]):.5f}, "
              f"{np.sqrt(v['a_interval'][1]):.5f}], b {v['b']:.3g} "
              f"[{v['b_interval'][0]:.3g}, {v['b_interval'][1]:.3g}], p {v['p']:.4f}, "
              f"{v['n_blocks']} blocks, {v['n_points']} points, x {v['range']}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path,
                    default=Path(os.environ.get("CAMNOISE_SHARED_DATA", "../shared/data")))
    ap.add_argument("--out", type=Path, default=Path("out/eval_raw"))
    for part in ("synthetic", "fmd", "emva", "speed", "smoke"):
        ap.add_argument(f"--{part}", action="store_true")
    ap.add_argument("-n", type=int, default=79, help="scenes for --synthetic")
    ap.add_argument("--posterior", action="store_true", help="posterior intervals (slower)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--upsample", type=int, default=4, help="scene upsampling for --synthetic")
    ap.add_argument("--seed", type=int, default=20261224)
    args = ap.parse_args(argv)
    print(f"load average {os.getloadavg()[0]:.2f}")
    runs = {"synthetic": lambda: synthetic(args.data, args.n, args.posterior, args.seed,
                                               args.upsample),
            "fmd": lambda: fmd(args.data), "emva": lambda: emva(args.data),
            "speed": lambda: speed(args.data, args.repeats), "smoke": lambda: smoke(args.data)}
    for name, run in runs.items():
        if getattr(args, name):
            tag = ("-posterior" if args.posterior else "") + (
                f"-x{args.upsample}" if name == "synthetic" else "")
            write_json(args.out / f"{name}{tag}.json", run())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
