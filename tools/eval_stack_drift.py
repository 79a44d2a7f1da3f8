"""Flicker correction of dark raw stacks: variance error against a stable source.

For each mean level (fraction of full scale above black) and seed, the same
noise is measured from a stable source and with 2 % flicker per frame, on
simulated raw CFA planes (lab.synthetic).  Printed per level: the
largest relative variance error over the four planes (median and worst over
the seeds) for

* ``correct``: the default statistical drift correction,
* ``measure``: no correction (what a skipped correction gives; until the
  statistical rule, every stack below 2 % of full scale was skipped).

(The "first-frame" column of tools/results/stack-drift.md, the correction without
rescaling to the frames' mean level, was an ablation this tool no longer runs.)

    python tools/eval_stack_drift.py [--seeds 20] [--frames 6] [--plane 32]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # camnoise of this checkout

from lab.synthetic import RawCamera, flat_field_stack

from camnoise import StackOptions, measure_stack_nlf


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--plane", type=int, default=32, help="rows = columns per CFA plane")
    ap.add_argument("--flicker", type=float, default=0.02)
    args = ap.parse_args(argv)

    cam = RawCamera(gain=(0.45, 0.5, 0.5, 0.55), read_noise=(3.0, 2.8, 2.8, 3.2))
    a, b = cam.line()
    shape = (args.plane, args.plane)

    def pooled(res: object) -> np.ndarray:
        ok = (res.count > 0) & np.isfinite(res.sigma)  # type: ignore[attr-defined]
        w = np.where(ok, res.count, 0)  # type: ignore[attr-defined]
        return (w * np.where(ok, res.sigma, 0) ** 2).sum(1) / w.sum(1)  # type: ignore[attr-defined]

    def level(frames: list) -> np.ndarray:
        return np.mean([f.array.reshape(-1, 4).mean(0) for f in frames], axis=0)

    print(f"{args.frames} frames, {shape[0]}x{shape[1]} px per plane, flicker {args.flicker:.1%}, "
          f"{args.seeds} seeds; max |variance error| over planes, median / worst over seeds")
    print(f"{'level':>7} | {'correct':>15} | {'measure':>15}")
    for x in (0.003, 0.005, 0.01, 0.02, 0.05, 0.2):
        errs: dict[str, list[float]] = {"correct": [], "measure": []}
        for seed in range(args.seeds):
            rng = np.random.default_rng(1000 + seed)
            z = rng.standard_normal((args.frames, *shape, 4))
            stable = flat_field_stack(cam, x, n_frames=args.frames, plane_shape=shape, z=z)
            flick = flat_field_stack(cam, x, n_frames=args.frames, plane_shape=shape, z=z,
                                     flicker=args.flicker, rng=rng)
            x0, x1 = level(stable), level(flick)
            v0 = pooled(measure_stack_nlf(stable)) * (a * x1 + b) / (a * x0 + b)
            for drift in errs:
                v1 = pooled(measure_stack_nlf(flick, StackOptions(drift=drift)))
                errs[drift].append(float(np.max(np.abs(v1 / v0 - 1))))
        cells = [f"{np.median(e):6.2%} / {np.max(e):6.2%}" for e in errs.values()]
        print(f"{x:7.3f} | " + " | ".join(f"{c:>15}" for c in cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
