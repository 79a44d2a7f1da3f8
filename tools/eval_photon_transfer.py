"""Coverage of the photon-transfer fit on simulated series of known gain and read noise.

Each run simulates a flat-field series (lab.synthetic): STEPS
exposure levels from 0.5 % to 120 % of full scale (the last ones clip) × 3
ISOs (100, 400, 1600; gain ∝ ISO, read noise partly before the gain), FRAMES
raw frames of PLANE² pixels per CFA plane, measured with the default stack
options; σ² = a·x + b is fitted per ISO and CFA plane by
camnoise.stacks.series.measure_series.  Printed: the fraction of runs whose
95 % intervals contain the true a and the true b, per ISO and plane, and
over all; also the median relative error and the median relative standard
error.

    python tools/eval_photon_transfer.py [--runs 50] [--steps 12] [--frames 4] [--plane 32]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # camnoise of this checkout

from lab.synthetic import RawCamera, photon_transfer_series

from camnoise.stacks.series import measure_series


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--plane", type=int, default=32)
    args = ap.parse_args(argv)

    cam = RawCamera(gain=(0.45, 0.5, 0.5, 0.55), read_noise=(3.0, 2.8, 2.8, 3.2))
    levels = tuple(float(v) for v in np.geomspace(0.005, 1.2, args.steps))
    hits: dict[tuple[float, str], list[tuple[bool, bool]]] = {}
    rel: dict[str, list[float]] = {"a": [], "b": [], "a_se": [], "b_se": []}
    t0 = time.perf_counter()
    for run in range(args.runs):
        stacks, cams = photon_transfer_series(
            cam,
            levels=levels,
            n_frames=args.frames,
            plane_shape=(args.plane, args.plane),
            rng=20261217 + run,
        )
        res = measure_series(stacks)
        for iso in res.isos:
            a, b = cams[iso].line()
            for i, (plane, fit) in enumerate(res.planes[iso].items()):
                (a0, a1), (b0, b1) = fit.intervals(0.95)
                hits.setdefault((iso, plane), []).append((a0 <= a[i] <= a1, b0 <= b[i] <= b1))
                rel["a"].append(abs(fit.a / a[i] - 1))
                rel["b"].append(abs(fit.b / b[i] - 1))
                rel["a_se"].append(fit.a_se / a[i])
                rel["b_se"].append(fit.b_se / b[i])
    dt = time.perf_counter() - t0
    print(
        f"{args.runs} runs x {args.steps} steps x 3 ISOs, {args.frames} frames of "
        f"{args.plane}x{args.plane} px per CFA plane ({dt:.0f} s)"
    )
    print(f"{'ISO':>6} {'plane':>5} | {'a in 95 %':>9} | {'b in 95 %':>9}")
    all_a, all_b = [], []
    for (iso, plane), h in sorted(hits.items()):
        ca = float(np.mean([x[0] for x in h]))
        cb = float(np.mean([x[1] for x in h]))
        all_a += [x[0] for x in h]
        all_b += [x[1] for x in h]
        print(f"{iso:6g} {plane:>5} | {ca:9.0%} | {cb:9.0%}")
    both = float(np.mean(np.array(all_a) & np.array(all_b)))
    print(
        f"all: a {np.mean(all_a):.1%}, b {np.mean(all_b):.1%}, both {both:.1%} ({len(all_a)} fits)"
    )
    print(
        f"median |error|: a {np.median(rel['a']):.2%}, b {np.median(rel['b']):.2%}; "
        f"median relative standard error: a {np.median(rel['a_se']):.2%}, "
        f"b {np.median(rel['b_se']):.2%}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
