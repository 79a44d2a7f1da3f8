"""Benchmark denoise_bilateral and detect_edges on a 12 MP image.

The test image is a 4000×3000 mosaic of native-resolution BSDS500 test photos
(so every 128-pixel tile holds real detail; an upsampled photo would be
smoother and faster), with CCD noise at level L3 of ``eval_apply.py``
(σs = 0.10, σc = 0.02, DoRF row 59, RGGB demosaic, 8-bit).  The NLF is the
true one, so the figures exclude the estimate; ``--with-estimate`` also times
``estimate_nlf`` once.

Each function runs ``--repeat`` times (interleaved); the report gives medians
of the wall time and of the process CPU time (all threads; less sensitive to
other jobs on a shared machine), and ratios against peers run in the same
process on the same input: one ``cv2.bilateralFilter`` pass per band
(``denoise_bilateral_fixed``), the OpenCV calls the default denoise itself makes
(recorded once, replayed: the issue's "within 1.2× of the OpenCV calls it is made
of") and ``cv2.Canny`` on the uint8 luma (``detect_edges_median``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab.baselines import denoise_bilateral_fixed, detect_edges_median
from lab.protocols import DEFAULT_DATA, timed_cpu

import camnoise
from camnoise.apply import denoise_bilateral, detect_edges
from camnoise.model.simulate import simulate_noise, true_nlf


def mosaic(data: Path, rows: int = 3000, cols: int = 4000) -> np.ndarray:
    import cv2

    files = sorted((data / "images" / "BSDS500_images" / "test").glob("*.jpg"))
    tiles = []
    for f in files:
        a = cv2.imread(str(f), cv2.IMREAD_COLOR)
        if a is not None and a.shape[:2] == (321, 481):
            tiles.append(a[:, :, ::-1])
    per_row = -(-cols // 481)
    n_rows = -(-rows // 321)
    if len(tiles) < per_row * n_rows:
        msg = f"need {per_row * n_rows} landscape BSDS500 test images, found {len(tiles)}"
        raise SystemExit(msg)
    strips = [np.concatenate(tiles[k * per_row:(k + 1) * per_row], 1) for k in range(n_rows)]
    return np.concatenate(strips, 0)[:rows, :cols].astype(np.float64) / 255.0


def opencv_calls(fn) -> list[tuple[str, tuple, dict]]:
    """The OpenCV calls ``fn()`` makes (function name, arguments), recorded once."""
    import cv2

    names = ("bilateralFilter", "GaussianBlur", "boxFilter", "resize", "remap",
             "copyMakeBorder", "Canny", "Sobel", "cvtColor")
    calls: list[tuple[str, tuple, dict]] = []
    saved = {n: getattr(cv2, n) for n in names}

    def recorder(n):
        def call(*a, **k):
            calls.append((n, tuple(x.copy() if isinstance(x, np.ndarray) else x for x in a),
                          dict(k)))
            return saved[n](*a, **k)
        return call

    try:
        for n in names:
            setattr(cv2, n, recorder(n))
        fn()
    finally:
        for n, f in saved.items():
            setattr(cv2, n, f)
    return calls


def replay(calls: list[tuple[str, tuple, dict]]) -> None:
    """Run recorded OpenCV calls again (the peer: what a function is made of)."""
    import cv2

    for n, a, k in calls:
        getattr(cv2, n)(*a, **k)


def timed(fn, repeat: int) -> tuple[float, list[float]]:
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), ts


def accuracy(data: Path) -> int:
    """Deviation of the fast methods from method='exact' (8-bit DN).

    ``anchored+res`` is ``range_noise="residual"``
    against the exact filter with the same residual range σ map.
    """
    import cv2

    levels = [(0.02, 0.005), (0.05, 0.01), (0.10, 0.02), (0.16, 0.04)]
    files = sorted((data / "images" / "CBSD68").glob("*.png"))[:3]
    print("crops 128x128 at rows/cols 100:228 of the first 3 CBSD68 images, DoRF row 59, "
          "true NLF; deviation from method='exact' in 8-bit DN")
    print(f"{'level':>14} {'method':>13} {'max':>7} {'p99':>6} {'mean':>6} "
          f"{'RMSE vs clean':>14} {'exact RMSE':>11}")
    for ss, sc in levels:
        nlf = true_nlf(59, ss, sc)
        for method, rn in (("vst", "input"), ("anchored", "residual")):
            mx, p99, mean, rm, rme = [], [], [], [], []
            for k, f in enumerate(files):
                clean = cv2.imread(str(f))[100:228, 100:228, ::-1] / 255.0
                noisy = simulate_noise(clean, crf=59, sigma_s=ss, sigma_c=sc, rng=k + 1)
                ex = denoise_bilateral(noisy, nlf, method="exact", range_noise=rn)
                out = denoise_bilateral(noisy, nlf, method=method, range_noise=rn)
                d = np.abs(out - ex) * 255
                mx.append(d.max())
                p99.append(np.percentile(d, 99))
                mean.append(d.mean())
                rm.append(np.sqrt(np.mean((out - clean) ** 2)) * 255)
                rme.append(np.sqrt(np.mean((ex - clean) ** 2)) * 255)
            print(f"{f'({ss}, {sc})':>14} {method + ('+res' if rn == 'residual' else ''):>13}"
                  f" {max(mx):7.2f} {max(p99):6.2f} "
                  f"{np.mean(mean):6.3f} {np.mean(rm):14.3f} {np.mean(rme):11.3f}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--rows", type=int, default=3000)
    ap.add_argument("--cols", type=int, default=4000)
    ap.add_argument("--with-estimate", action="store_true")
    ap.add_argument("--accuracy", action="store_true",
                    help="only compare the fast methods with method='exact' on 128x128 crops")
    args = ap.parse_args(argv)
    if args.accuracy:
        return accuracy(args.data)

    import cv2

    clean = mosaic(args.data, args.rows, args.cols)
    noisy = simulate_noise(clean, crf=59, sigma_s=0.10, sigma_c=0.02, rng=1)
    nlf = true_nlf(59, 0.10, 0.02)
    mp = noisy.shape[0] * noisy.shape[1] / 1e6
    print(f"image {noisy.shape[1]}x{noisy.shape[0]} ({mp:.1f} MP), "
          f"cv2 threads {cv2.getNumThreads()}, repeat {args.repeat}", flush=True)
    # Interleave so that load changes hit all of them alike.
    fixed_key = "denoise_bilateral_fixed (peer: 3 cv2.bilateralFilter)"
    calls_key = "its OpenCV calls (peer: the default's cv2 calls, replayed)"
    calls = opencv_calls(lambda: denoise_bilateral(noisy, nlf))
    median_key = "detect_edges_median (peer: cv2.Canny)"
    jobs = {
        "denoise_bilateral (default: range_noise=residual, method=anchored)":
            lambda: denoise_bilateral(noisy, nlf),
        "denoise_bilateral (range_noise=input, method=vst)":
            lambda: denoise_bilateral(noisy, nlf, range_noise="input"),
        fixed_key: lambda: denoise_bilateral_fixed(noisy, range_sigma=0.065),
        calls_key: lambda: replay(calls),
        "detect_edges (adaptive)": lambda: detect_edges(noisy, nlf),
        median_key: lambda: detect_edges_median(noisy),
    }
    wall: dict[str, list[float]] = {k: [] for k in jobs}
    cpu: dict[str, list[float]] = {k: [] for k in jobs}
    for _ in range(args.repeat):
        for k, fn in jobs.items():
            w, c = timed_cpu(fn)
            wall[k].append(w)
            cpu[k].append(c)
    med = {k: statistics.median(v) for k, v in wall.items()}
    medc = {k: statistics.median(v) for k, v in cpu.items()}
    print(f"{'function':68s} {'wall s':>7} {'cpu s':>7} {'wall/peer':>9} {'cpu/peer':>8}"
          "  runs (wall)")
    for k in jobs:
        peer = median_key if k.startswith("detect_edges") else fixed_key
        print(f"{k:68s} {med[k]:7.2f} {medc[k]:7.2f} {med[k] / med[peer]:9.2f} "
              f"{medc[k] / medc[peer]:8.2f}  {', '.join(f'{t:.2f}' for t in wall[k])}")
    dk = next(iter(jobs))
    print(f"default denoise_bilateral / its {len(calls)} OpenCV calls replayed: wall "
          f"{med[dk] / med[calls_key]:.2f}, CPU {medc[dk] / medc[calls_key]:.2f} (bar 1.2); "
          f"load average {os.getloadavg()[0]:.1f}")
    if args.with_estimate:
        t, _ = timed(lambda: camnoise.estimate_nlf(noisy, rng=0), 1)
        print(f"estimate_nlf on the same image: {t:.2f} s (once)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
