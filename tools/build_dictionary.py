"""Build camnoise/data/nlf_dictionary.json: simulated camera NLFs for extrapolation.

The single-image estimate only sees the intensities the image contains; the
PCA prior's Gaussian extrapolation beyond them is poor near the ends of the
range (where clipping bends the curves).  camnoise.single.estimate extrapolates
instead with the nearest physical curves: the exact R/B and G NLFs of the
bilinear-demosaiced camera (the camera of simulate_noise) for the 190 saturated
DoRF responses on a coarse (σs, σc) grid (lab.prior_build.training_set_demosaiced),
stored compactly as their own mean + K principal components + coefficients.

    python tools/build_dictionary.py [--components 16]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab.prior_build import training_set_demosaiced
from lab.protocols import REPO, write_data_file

from camnoise.model.crf import load_crfs

SIGMA_S = (0.02, 0.05, 0.08, 0.11, 0.14)
SIGMA_C = (0.01, 0.025, 0.04, 0.055)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    ap.add_argument("--components", type=int, default=16)
    ap.add_argument("-o", "--output", type=Path,
                    default=REPO / "camnoise" / "data" / "nlf_dictionary.json")
    a = ap.parse_args(argv)

    t0 = time.perf_counter()
    # The R (= B) and G curves are both candidates for any channel's neighbours.
    tau, params = training_set_demosaiced(load_crfs(), sigma_s=SIGMA_S, sigma_c=SIGMA_C)
    X = tau.reshape(-1, tau.shape[-1])
    P = np.repeat(params.reshape(-1, 3), 2, axis=0)
    keep = np.all(np.isfinite(X), axis=1) & (X.max(axis=1) > 0)
    X, P = X[keep], P[keep]
    mean = X.mean(axis=0)
    vt = np.linalg.svd(X - mean, full_matrices=False)[2]
    K = int(a.components)
    comps = vt[:K]
    coef = (X - mean) @ comps.T
    rec = mean + coef @ comps
    rel = np.sqrt(((rec - X) ** 2).mean(axis=1)) / X.mean(axis=1)
    doc = {
        "schema_version": 1,
        "description": ("R/B and G NLFs of the bilinear-demosaiced camera on the saturated "
                        "DoRF curves (tools/lab/prior_build.py, training_set_demosaiced) as "
                        "mean + components @ coefficients; σ units, 256 bins"),
        "demosaic": True,
        "sigma_s": list(SIGMA_S),
        "sigma_c": list(SIGMA_C),
        "n_curves": int(X.shape[0]),
        "reconstruction_rel_rms_median": float(np.median(rel)),
        "reconstruction_rel_rms_max": float(rel.max()),
        "mean": [float(f"{v:.7g}") for v in mean],
        "components": [[float(f"{v:.7g}") for v in row] for row in comps],
        "coefficients": [[float(f"{v:.6g}") for v in row] for row in coef],
        "params": [[int(r), float(ss), float(sc)] for r, ss, sc in P],
    }
    write_data_file(a.output, doc, f"{X.shape[0]} curves, {K} components, reconstruction "
                    f"rel RMS median {np.median(rel):.2e} max {rel.max():.2e}", t0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
