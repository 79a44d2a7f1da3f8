"""Check the exact demosaiced NLF against a Monte Carlo of the simulated camera.

For each of the 256 bin centres (or every ``--step``-th), a flat patch goes
through ``camnoise.model.simulate.simulate_noise`` (RGGB mosaic, bilinear demosaic
in the linear domain, the response, no quantization); the interior pixels'
noise is pooled over the four CFA position classes
(``lab.montecarlo.measure_demosaic_mc``) and compared with
``camnoise.model.demosaic_truth.tau_demosaic`` (which ``true_nlf`` returns) and with
the constant-factor curve (``DEMOSAIC_FACTORS`` x the white NLF).

    python tools/check_demosaic_truth.py                 # crf row 59, σs 0.10, σc 0.04
    python tools/check_demosaic_truth.py --side 1008 --json out.json

Prints per-bin relative errors, the Monte Carlo standard error (batch means),
and a summary: max |error| over bins and channels, RMS, and the largest
|error| / standard error.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from lab.blas import one_blas_thread  # tools/ is sys.path[0] when run as a script

one_blas_thread()

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab.files import write_text  # noqa: E402
from lab.montecarlo import measure_demosaic_mc  # noqa: E402

from camnoise.model.crf import get_crf  # noqa: E402
from camnoise.model.demosaic_truth import demosaic_moments  # noqa: E402
from camnoise.model.simulate import DEMOSAIC_FACTORS, tau_white  # noqa: E402
from camnoise.nlf import bin_centers  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--crf", type=int, default=59, help="0-based DoRF row")
    ap.add_argument("--sigma-s", type=float, default=0.10)
    ap.add_argument("--sigma-c", type=float, default=0.04)
    ap.add_argument("--side", type=int, default=1008,
                    help="interior side of each flat patch (samples per bin = side²)")
    ap.add_argument("--step", type=int, default=1, help="use every step-th bin")
    ap.add_argument("--seed", type=int, default=20261217)
    ap.add_argument("--target-se", type=float, default=0.0012,
                    help="repeat bins whose relative standard error exceeds this")
    ap.add_argument("--max-repeats", type=int, default=4)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)

    f = get_crf(a.crf)
    idx = np.arange(0, 256, a.step)
    I = bin_centers()[idx]
    t0 = time.perf_counter()
    _, var, between = demosaic_moments(f, a.sigma_s, a.sigma_c, intensity=I)
    exact = np.sqrt(var)
    t1 = time.perf_counter()
    factor = np.asarray(DEMOSAIC_FACTORS)[:, None] * tau_white(
        f, a.sigma_s, a.sigma_c, intensity=I)
    gen = np.random.default_rng(a.seed)
    within, total, se = measure_demosaic_mc(f, a.sigma_s, a.sigma_c, I, n_side=a.side,
                                            rng=gen)
    # Heavy-tailed (clipped) bins: repeat with new patches until the standard
    # error is below --target-se (at most --max-repeats patches per bin).
    n_patch = np.ones(idx.size, dtype=int)
    var_sum, tot_sum, se2_sum = within**2, total**2, (se * within**2) ** 2
    for _ in range(a.max_repeats - 1):
        # Relative SE of the pooled σ: sqrt(Σ_p (se_p v_p)²) / Σ_p v_p.
        todo = np.flatnonzero((np.sqrt(se2_sum) / var_sum).max(axis=0) > a.target_se)
        if todo.size == 0:
            break
        w2, t2_, s2 = measure_demosaic_mc(f, a.sigma_s, a.sigma_c, I[todo], n_side=a.side,
                                          rng=gen)
        var_sum[:, todo] += w2**2
        tot_sum[:, todo] += t2_**2
        se2_sum[:, todo] += (s2 * w2**2) ** 2
        n_patch[todo] += 1
    within = np.sqrt(var_sum / n_patch)
    total = np.sqrt(tot_sum / n_patch)
    se = np.sqrt(se2_sum) / var_sum
    t2 = time.perf_counter()
    err = within / exact - 1.0
    err_tot = total / np.sqrt(var + between) - 1.0
    err_fac = within / factor - 1.0
    print(f"crf {a.crf} ({f.name}), σs {a.sigma_s}, σc {a.sigma_c}: {idx.size} bins, "
          f"{a.side ** 2} samples per bin and channel; exact {t1 - t0:.1f} s, "
          f"Monte Carlo {t2 - t1:.1f} s")
    print("  bin      I    ch   exact    MC/exact-1   SE     MC/factor-1  total/exact_tot-1")
    for j, k in enumerate(idx):
        for c, name in enumerate("RGB"):
            print(f"  {k:3d}  {I[j]:.4f}  {name}  {exact[c, j]:.6f}  {err[c, j]:+.5f}  "
                  f"{se[c, j]:.5f}  {err_fac[c, j]:+.5f}  {err_tot[c, j]:+.5f}")
    z = np.abs(err) / se
    summary = {
        "crf": a.crf, "sigma_s": a.sigma_s, "sigma_c": a.sigma_c,
        "samples_per_bin": a.side ** 2, "patches_per_bin_max": int(n_patch.max()),
        "bins_repeated": int((n_patch > 1).sum()), "n_bins": int(idx.size), "seed": a.seed,
        "exact_max_abs_rel_err": float(np.abs(err).max()),
        "exact_rms_rel_err": float(np.sqrt((err**2).mean())),
        "exact_max_err_over_se": float(z.max()),
        "exact_frac_within_2se": float((z <= 2).mean()),
        "median_rel_se": float(np.median(se)),
        "max_rel_se": float(se.max()),
        "total_max_abs_rel_err": float(np.abs(err_tot).max()),
        "factor_max_abs_rel_err": float(np.abs(err_fac).max()),
        "factor_max_abs_err": float(np.abs(within - factor).max()),
        "factor_rms_abs_err": float(np.sqrt(((within - factor) ** 2).mean())),
        "between_max_rel": float((np.sqrt(1 + between / var) - 1).max()),
        "exact_seconds": t1 - t0, "mc_seconds": t2 - t1,
    }
    print(json.dumps(summary, indent=1))
    if a.json is not None:
        doc = {"summary": summary, "intensity": I.tolist(), "exact": exact.tolist(),
               "mc_within": within.tolist(), "mc_total": total.tolist(),
               "mc_se": se.tolist(), "factor": factor.tolist()}
        write_text(a.json, json.dumps(doc) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
