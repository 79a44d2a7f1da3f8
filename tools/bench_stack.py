"""Benchmark measure_stack_nlf: peak memory and throughput against merely decoding the frames.

Generates N noisy frames of a W x H RGB scene as PNG or TIFF files in a temporary
directory, then, in fresh child processes (so peak RSS is per run), alternately

* decodes every frame with camnoise.io.readers.read_image (the peer), and
* runs measure_stack_nlf(read_stack(paths)) (the default options),

``--repeat`` times each, and reports medians, the time ratio stack/decode and
the peak resident memory of each child (VmHWM from /proc/self/status).

    nice -n 10 python tools/bench_stack.py --frames 29 --megapixels 24 --format png
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # camnoise of this checkout

from lab.protocols import REPO

from camnoise import StackOptions, measure_stack_nlf, read_image, read_stack
from camnoise.model.simulate import DEMOSAIC_FACTORS, bayer_mosaic, demosaic_bilinear


def make_frames(
    out: Path, n: int, rows: int, cols: int, fmt: str, bits: int, seed: int
) -> list[Path]:
    import cv2

    rng = np.random.default_rng(seed)
    full = 2**bits - 1
    r = np.linspace(0, 1, rows, dtype=np.float32)[:, None]
    c = np.linspace(0, 1, cols, dtype=np.float32)[None, :]
    scene = np.empty((rows, cols, 3), np.float32)
    for k in range(3):
        scene[:, :, k] = 0.1 + 0.8 * (0.5 * c + 0.3 * r + 0.2 * np.sin(6 * c + k) * np.cos(4 * r))
    # A few distinct noise fields, rolled per frame, keep generation cheap; every file differs.
    noises = [(rng.standard_normal((rows, cols, 3), dtype=np.float32) * 0.01) for _ in range(3)]
    paths = []
    for k in range(n):
        noise = np.roll(noises[k % 3], k, axis=0)
        img = np.clip(np.rint((scene + noise) * full), 0, full).astype(
            np.uint16 if bits > 8 else np.uint8
        )
        p = out / f"frame_{k:03d}.{fmt}"
        params = [cv2.IMWRITE_PNG_COMPRESSION, 1] if fmt == "png" else []
        if not cv2.imwrite(str(p), img[:, :, ::-1], params):
            msg = f"could not write {p}"
            raise OSError(msg)
        paths.append(p)
    return paths


def child(mode: str, paths: list[Path]) -> dict:
    t0 = time.perf_counter()
    if mode == "decode":
        for p in paths:
            f = read_image(p)
            _ = f.data.shape
        extra = {}
    else:
        res = measure_stack_nlf(read_stack(paths))
        extra = {"n_frames": res.n_frames, "valid_bins": int(res.valid.sum())}
    dt = time.perf_counter() - t0
    return {"mode": mode, "seconds": dt, "peak_mib": peak_rss_mib(), **extra}


def peak_rss_mib() -> float:
    """Peak resident memory of this process (VmHWM; ru_maxrss survives exec on Linux)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024.0
    except OSError:  # pragma: no cover - not Linux
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bars(seeds: int = 5) -> dict:
    """Coverage of the known NLF and error against N on simulated stacks (the issue's bars)."""
    A, B = 0.002, 1e-5
    rows, cols = 64, 1024
    scene = np.tile(np.linspace(0.1, 0.9, cols), (rows, 1))
    out: dict = {"white": {}, "demosaiced": {}}
    for n in (2, 8, 29, 100):
        cov, err = [], []
        for seed in range(seeds):
            rng = np.random.default_rng(1000 * n + seed)
            sig = np.sqrt(A * scene + B)
            frames = (scene + rng.standard_normal(scene.shape) * sig for _ in range(n))
            res = measure_stack_nlf(frames, StackOptions(drift="none"))
            tr = np.sqrt(A * res.intensity + B)
            v = res.valid[0]
            cov.append(float(np.mean((res.lower[0][v] <= tr[v]) & (tr[v] <= res.upper[0][v]))))
            err.append(float(np.sqrt(np.mean(((res.sigma[0][v] - tr[v]) / tr[v]) ** 2))))
        out["white"][n] = {
            "coverage": float(np.mean(cov)),
            "coverage_min": float(np.min(cov)),
            "rel_rms_error": float(np.mean(err)),
            "predicted_1_over_sqrt": float(1 / np.sqrt(2 * 256 * (n - 1))),
            "bins": int(v.sum()),
        }
        print(n, out["white"][n], file=sys.stderr)
    rgb = np.dstack([np.tile(np.linspace(0.15, 0.85, 512), (128, 1))] * 3)
    clean = demosaic_bilinear(bayer_mosaic(rgb))
    sig = np.sqrt(A * rgb + B)
    for n in (2, 8, 29):
        cov = []
        for seed in range(max(seeds // 2, 1)):
            rng = np.random.default_rng(77 + 1000 * n + seed)
            frames = [
                rgb
                + demosaic_bilinear(bayer_mosaic(rgb + rng.standard_normal(rgb.shape) * sig))
                - clean
                for _ in range(n)
            ]
            res = measure_stack_nlf(frames, StackOptions(drift="none"))
            for c in range(3):
                tr = DEMOSAIC_FACTORS[c] * np.sqrt(A * res.intensity + B)
                v = res.valid[c]
                cov.append(float(np.mean((res.lower[c][v] <= tr[v]) & (tr[v] <= res.upper[c][v]))))
        out["demosaiced"][n] = {
            "coverage": float(np.mean(cov)),
            "correlation_factor": res.corrections["correlation_factor"],
            "variance_heterogeneity": res.corrections["variance_heterogeneity"],
        }
        print(n, out["demosaiced"][n], file=sys.stderr)
    return out


def session_bars(data: Path | None, seeds: int = 3, frames: tuple[int, ...] = (8, 30),
                 scenes: tuple[str, ...] = ("demo", "101087", "119082")) -> dict:
    """Coverage of ``stack_truth`` by the 95 % intervals on ``camnoise simulate --frames N``
    sessions: 8-bit frames of a demosaiced CRF-59 camera (σs 0.1, σc 0.04), in process.

    The truth depends on the scene and N only, so it is computed once for all seeds.
    Scenes: the demo scene (160×240) and CBSD68 images under ``data`` (skipped without it).
    """
    from camnoise.model.simulate import simulate_stack
    from camnoise.model.stack_truth import stack_truth
    from camnoise.outputs.demo import make_scene

    out: dict = {}
    for name in scenes:
        if name == "demo":
            img = make_scene((160, 240), rng=3)
        elif data is not None and (data / "images" / "CBSD68" / f"{name}.png").exists():
            img = read_image(data / "images" / "CBSD68" / f"{name}.png").data
        else:
            continue
        for n in frames:
            truth = stack_truth(img, crf=59, sigma_s=0.1, sigma_c=0.04, n_frames=n)
            inside, total, per = 0, 0, []
            for seed in range(seeds):
                gen = simulate_stack(img, crf=59, sigma_s=0.1, sigma_c=0.04, n_frames=n,
                                     rng=seed)
                res = measure_stack_nlf((np.rint(f * 255).astype(np.uint8) for f in gen),
                                        prefetch=False)
                v = res.valid & truth.valid
                hit = (res.lower <= truth.sigma) & (truth.sigma <= res.upper) & v
                inside, total = inside + int(hit.sum()), total + int(v.sum())
                per.append(round(float(hit.sum() / max(v.sum(), 1)), 3))
            out[f"{name} N={n}"] = {"coverage": inside / max(total, 1), "per_seed": per,
                                    "bins_per_seed": total // seeds}
            print(name, n, out[f"{name} N={n}"], file=sys.stderr, flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=29)
    ap.add_argument("--megapixels", type=float, default=24.0)
    ap.add_argument("--format", choices=("png", "tiff"), default="png")
    ap.add_argument("--bits", type=int, choices=(8, 16), default=16)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=4)
    ap.add_argument("--dir", type=Path, default=None, help="reuse/keep frames here")
    ap.add_argument("--child", choices=("decode", "stack"), default=None, help=argparse.SUPPRESS)
    ap.add_argument(
        "--bars",
        action="store_true",
        help="instead: coverage/error figures on simulated stacks of known NLF",
    )
    ap.add_argument("--data", type=Path, default=None, help="shared data (CBSD68 scenes)")
    ap.add_argument("--seeds", type=int, default=3, help="seeds per simulated session (--bars)")
    args = ap.parse_args(argv)
    if args.bars:
        print(json.dumps({**bars(), "sessions": session_bars(args.data, args.seeds)},
                         indent=2))
        return 0

    if args.child:
        paths = sorted(args.dir.glob(f"frame_*.{args.format}"))
        print(json.dumps(child(args.child, paths)))
        return 0

    cols = round(float(np.sqrt(args.megapixels * 1e6 * 1.5)))
    rows = round(args.megapixels * 1e6 / cols)
    tmp = args.dir or Path(tempfile.mkdtemp(prefix="camnoise_bench_"))
    tmp.mkdir(parents=True, exist_ok=True)
    try:
        existing = sorted(tmp.glob(f"frame_*.{args.format}"))
        if len(existing) != args.frames:
            for p in existing:
                p.unlink()
            t0 = time.perf_counter()
            make_frames(tmp, args.frames, rows, cols, args.format, args.bits, args.seed)
            print(
                f"generated {args.frames} frames {rows}x{cols}x3 {args.bits}-bit {args.format} "
                f"in {time.perf_counter() - t0:.1f} s",
                file=sys.stderr,
            )
        runs: dict[str, list[dict]] = {"decode": [], "stack": []}
        for _ in range(args.repeat):
            for mode in ("decode", "stack"):
                out = subprocess.run(
                    [
                        sys.executable,
                        __file__,
                        "--child",
                        mode,
                        "--dir",
                        str(tmp),
                        "--format",
                        args.format,
                    ],
                    capture_output=True,
                    text=True,
                    check=True,
                    env={**os.environ, "PYTHONPATH": str(REPO)},
                )
                runs[mode].append(json.loads(out.stdout.strip().splitlines()[-1]))
                print(runs[mode][-1], file=sys.stderr)
        med = {m: statistics.median(r["seconds"] for r in runs[m]) for m in runs}
        peak = {m: max(r["peak_mib"] for r in runs[m]) for m in runs}
        ratios = [
            s["seconds"] / d["seconds"] for d, s in zip(runs["decode"], runs["stack"], strict=True)
        ]
        summary = {
            "frames": args.frames,
            "shape": [rows, cols, 3],
            "format": args.format,
            "bits": args.bits,
            "decode_median_s": med["decode"],
            "stack_median_s": med["stack"],
            "ratio_of_medians": med["stack"] / med["decode"],
            "median_paired_ratio": statistics.median(ratios),
            "peak_mib_decode": peak["decode"],
            "peak_mib_stack": peak["stack"],
            "decode_s": [r["seconds"] for r in runs["decode"]],
            "stack_s": [r["seconds"] for r in runs["stack"]],
        }
        print(json.dumps(summary, indent=2))
    finally:
        if args.dir is None:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
