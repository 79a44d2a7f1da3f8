"""Benchmark: the default posterior for one 481x321 image (issue 5 speed bar: <= 5 s median).

Runs ``sample_posterior`` with its defaults on a BSDS500 test image put
through a simulated camera, several times, and reports the median wall time,
next to the MAP fit alone (``estimate_nlf``) in the same process on the same
input as the peer.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab.protocols import DEFAULT_DATA

from camnoise import estimate_nlf, sample_posterior
from camnoise.model.simulate import simulate_noise


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--image", default="100007", help="BSDS500 test image id")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--crf", type=int, default=59)
    p.add_argument("--sigma-s", type=float, default=0.10)
    p.add_argument("--sigma-c", type=float, default=0.04)
    p.add_argument("--progress", action="store_true")
    args = p.parse_args(argv)

    import cv2

    f = args.data / "images" / "BSDS500_images" / "test" / f"{args.image}.jpg"
    clean = cv2.imread(str(f), cv2.IMREAD_COLOR)[:, :, ::-1]
    noisy = simulate_noise(clean, crf=args.crf, sigma_s=args.sigma_s, sigma_c=args.sigma_c,
                           demosaic=True, quantize=8, rng=1)
    img = np.rint(noisy * 255).astype(np.uint8)
    print(f"image {args.image}: {img.shape[1]}x{img.shape[0]}")
    sample_posterior(img, rng=0)  # warm-up (imports, caches)
    t_post, t_map, diags = [], [], []
    for k in range(args.repeats):
        t = time.perf_counter()
        estimate_nlf(img, rng=k)
        t_map.append(time.perf_counter() - t)
        t = time.perf_counter()
        post = sample_posterior(img, rng=k, progress=args.progress)
        t_post.append(time.perf_counter() - t)
        d = post.diagnostics
        diags.append({k2: d[k2] for k2 in ("n_steps", "tau_max", "n_tau", "ess",
                                           "acceptance_fraction", "stop_reason", "seconds")})
        print(f"run {k}: posterior {t_post[-1]:.2f}s (chain {d['seconds']:.2f}s, "
              f"{d['n_steps']} steps, tau {d['tau_max']:.0f}, {d['n_tau']:.0f} tau, "
              f"ESS {d['ess']:.0f}, acc {d['acceptance_fraction']:.2f}, {d['stop_reason']}); "
              f"MAP {t_map[-1]:.2f}s", flush=True)
    out = {
        "image": args.image,
        "shape": list(img.shape),
        "repeats": args.repeats,
        "posterior_median_s": float(np.median(t_post)),
        "map_median_s": float(np.median(t_map)),
        "ratio_posterior_over_map": float(np.median(t_post) / np.median(t_map)),
        "posterior_s": t_post,
        "map_s": t_map,
        "diagnostics": diags,
    }
    print(json.dumps({k: v for k, v in out.items() if k != "diagnostics"}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
