"""Speed and memory of camnoise.estimate_nlf against skimage.restoration.estimate_sigma.

Both run in the same process on the same inputs: a 481×321 CBSD68 image and a
12 MP (4000×3000) upscale of it, each through the simulated Table-1 camera
(crf row 59, σs = 0.10, σc = 0.04, demosaic, 8-bit), and five 512×512 real noisy
crops of Nam et al.'s CC data (``real_pairs/nam_cbdnet``, patches 1, 6, 11, 16, 21;
timed as one loop over the five).  Prints the median wall
and process-CPU time of ``--repeats`` interleaved runs (after one warm-up),
the ratios to estimate_sigma, the load average while measuring,
and the peak memory of one 12 MP estimate (tracemalloc peak of NumPy/Python
allocations, and the peak RSS of a fresh child process).

    python tools/bench_estimate.py [--data ../shared/data] [--repeats 7] [--kw max_pixels=None]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab.protocols import DEFAULT_DATA, REPO, keywords, read_rgb, timed_cpu

import camnoise
from camnoise.model.simulate import simulate_noise

REAL_CROPS = (1, 6, 11, 16, 21)
"""The Nam patches timed as the 512×512 real case."""


def make_inputs(data: Path) -> dict[str, list[np.ndarray]]:
    import cv2

    f = sorted((data / "images" / "CBSD68").glob("*.png"))[0]
    clean = np.ascontiguousarray(cv2.imread(str(f), cv2.IMREAD_COLOR)[:, :, ::-1])
    if clean.shape[0] > clean.shape[1]:
        clean = np.ascontiguousarray(clean.transpose(1, 0, 2))
    big = cv2.resize(clean, (4000, 3000), interpolation=cv2.INTER_CUBIC)
    out = {}
    for name, im in (("481x321", clean), ("12MP", big)):
        noisy = simulate_noise(im, crf=59, sigma_s=0.10, sigma_c=0.04, demosaic=True,
                               quantize=8, rng=1)
        out[name] = [np.round(noisy * 255).astype(np.uint8)]
    crops = data / "real_pairs" / "nam_cbdnet" / "Nam_patches"
    out["512x512"] = [read_rgb(crops / f"{k:02d}_noise.png") for k in REAL_CROPS]
    return out


def median_times(
    fns: dict[str, Callable[[], object]], repeats: int
) -> dict[str, tuple[float, float]]:
    """Median (wall s, process CPU s) of each function, run interleaved.

    Every function runs once untimed, then ``repeats`` rounds in which each runs
    once: load from other processes hits all of them alike, so the ratio stays
    meaningful on a shared machine.  The CPU time (this process, all threads) is
    the figure that load from other processes distorts least.
    """
    for fn in fns.values():
        fn()
    walls: dict[str, list[float]] = {k: [] for k in fns}
    cpus: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            w, c = timed_cpu(fn)
            walls[k].append(w)
            cpus[k].append(c)
    return {k: (float(np.median(walls[k])), float(np.median(cpus[k]))) for k in fns}


def child_peak_rss(img: np.ndarray, kwargs: dict) -> tuple[float, float]:
    """Peak RSS (MB) of a fresh process that loads ``img`` and estimates once with the
    EstimateOptions fields ``kwargs``, and its RSS just before the estimate (imports,
    prior and the input loaded)."""
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "img.npy"
        np.save(path, img)
        # VmHWM (peak RSS of this address space) rather than ru_maxrss, which on
        # Linux keeps the forked parent's peak across exec.
        code = (
            "import ast, sys, numpy as np\n"
            "def hwm():\n"
            "    for line in open('/proc/self/status'):\n"
            "        if line.startswith('VmHWM:'):\n"
            "            return float(line.split()[1])\n"
            f"sys.path.insert(0, {str(REPO)!r})\n"
            "import camnoise\n"
            "import scipy.optimize, scipy.special\n"
            "camnoise.load_prior()\n"
            f"img = np.load({str(path)!r})\n"
            "options = camnoise.EstimateOptions(**ast.literal_eval(sys.argv[1]))\n"
            "base = hwm()\n"
            "camnoise.estimate_nlf(img, options=options)\n"
            "print(hwm(), base)\n"
        )
        out = subprocess.run([sys.executable, "-c", code, repr(kwargs)], capture_output=True,
                             text=True, check=True).stdout.split()
    return float(out[0]) / 1024, float(out[1]) / 1024


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--kw", default="", help="EstimateOptions fields, e.g. max_pixels=None")
    ap.add_argument("--no-rss", action="store_true", help="skip the child-process RSS figure")
    a = ap.parse_args(argv)
    from skimage.restoration import estimate_sigma  # the peer: the bare call, timed

    camnoise.load_prior()
    kwargs = keywords(a.kw)
    opts = camnoise.EstimateOptions(**kwargs)
    inputs = make_inputs(a.data)
    res = {}
    for name, imgs in inputs.items():
        rep = a.repeats if name != "12MP" else max(3, a.repeats // 2)
        load0 = os.getloadavg()[0]
        t = median_times({
            "est": lambda imgs=imgs: [camnoise.estimate_nlf(i, options=opts) for i in imgs],
            "sk": lambda imgs=imgs: [estimate_sigma(i.astype(np.float64) / 255,
                                                    channel_axis=-1) for i in imgs],
        }, rep)
        (t_est, c_est), (t_sk, c_sk) = t["est"], t["sk"]
        load = (load0 + os.getloadavg()[0]) / 2
        res[name] = {"estimate_nlf_s": t_est, "estimate_sigma_s": t_sk, "ratio": t_est / t_sk,
                     "estimate_nlf_cpu_s": c_est, "estimate_sigma_cpu_s": c_sk,
                     "cpu_ratio": c_est / c_sk, "load_average": load, "n_images": len(imgs)}
        print(f"{name:>8} ×{len(imgs)}: estimate_nlf {t_est:.3f} s (CPU {c_est:.3f} s), skimage "
              f"estimate_sigma {t_sk:.3f} s (CPU {c_sk:.3f} s), ratio {t_est / t_sk:.2f} "
              f"(CPU {c_est / c_sk:.2f}); medians of {rep} interleaved runs, load average "
              f"{load:.1f}", flush=True)
    img = inputs["12MP"][0]
    tracemalloc.start()
    camnoise.estimate_nlf(img, options=opts)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    res["12MP"]["tracemalloc_peak_MB"] = peak / 2**20
    print(f"12MP peak traced allocation during estimate_nlf: {peak / 2**20:.0f} MB")
    if not a.no_rss:
        p, b = child_peak_rss(img, kwargs)
        res["12MP"]["child_peak_rss_MB"] = p
        res["12MP"]["child_before_MB"] = b
        print(f"12MP fresh process: peak RSS {p:.0f} MB (before the estimate, with the input "
              f"loaded: {b:.0f} MB)")
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
