"""Is the estimate of a large image a property of the file, not of the seed?

For each large JPEG (default: the first frames of the Canon S95 burst, 3648×2736, the
adaptive examination's regime): the estimate with ``--seeds`` different ``rng`` values,
the relative RMS distance between every pair of seeds over their shared valid bins
(:func:`camnoise.outputs.repeat.nlf_distance`) and the largest relative difference in
one bin; the estimate of a PNG round trip of the decoded pixels against the original's;
and ``repeatability`` of the file against itself (two shots, one generator), the
distance its CLI reports.

    python tools/eval_determinism.py --data DATA                 # 2 frames, 5 seeds
    python tools/eval_determinism.py --data DATA --frames 4 --seeds 3
"""

from __future__ import annotations

import argparse
import itertools
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab.files import write_json
from lab.protocols import DEFAULT_DATA, read_rgb

import camnoise
from camnoise.outputs.repeat import nlf_distance, repeatability_from_images

BURST = Path("stacks") / "jpeg_burst_canon_s95_iso3200"


def png_round_trip(img: np.ndarray) -> np.ndarray:
    import cv2

    with tempfile.TemporaryDirectory() as d:
        p = str(Path(d) / "copy.png")
        cv2.imwrite(p, img[:, :, ::-1])
        return read_rgb(Path(p))


def max_bin(a: camnoise.NLF, b: camnoise.NLF) -> float:
    m = a.valid & b.valid
    if not m.any():
        return float("nan")
    return float(np.max(np.abs(a.sigma[m] - b.sigma[m]) / np.maximum(b.sigma[m], 1e-12)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--frames", type=int, default=2, help="burst frames to test (default 2)")
    ap.add_argument("--seeds", type=int, default=5, help="rng seeds per frame (default 5)")
    ap.add_argument("--json", type=Path, help="write the results here (atomically)")
    a = ap.parse_args(argv)

    files = sorted((a.data / BURST).glob("*.JPG"))[: a.frames]
    if not files:
        msg = f"no JPEG frames under {a.data / BURST}"
        raise SystemExit(msg)
    doc = []
    for f in files:
        img = read_rgb(f)
        ests = [camnoise.estimate_nlf(img, rng=s) for s in range(a.seeds)]
        pairs = [nlf_distance(x, y)[1] for x, y in itertools.combinations(ests, 2)]
        worst_bin = max(max_bin(x, y) for x, y in itertools.combinations(ests, 2))
        png = nlf_distance(camnoise.estimate_nlf(png_round_trip(img), rng=0), ests[0])[1]
        rep = repeatability_from_images([img, img], estimate=camnoise.estimate_nlf, rng=0)
        self_rel = float(rep.relative[0, 1])
        d = ests[0].diagnostics
        row = {"file": f.name, "shape": list(img.shape), "seed_rel_rms": pairs,
               "seed_rel_rms_median": float(np.median(pairs)), "seed_rel_rms_max": max(pairs),
               "seed_worst_bin": worst_bin, "png_round_trip": png, "repeatability_self": self_rel,
               "examine_tiles": d.get("examine_tiles"), "examine_stop": d.get("examine_stop")}
        doc.append(row)
        print(f"{f.name} {img.shape[1]}x{img.shape[0]}: seed-to-seed relative RMS median "
              f"{row['seed_rel_rms_median']:.2%} (max {row['seed_rel_rms_max']:.2%}, worst bin "
              f"{worst_bin:.1%}); PNG round trip {png:.2%}; repeatability self {self_rel:.2%}; "
              f"{d.get('examine_tiles')} tiles, {d.get('examine_stop')}", flush=True)
    write_json(a.json, doc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
