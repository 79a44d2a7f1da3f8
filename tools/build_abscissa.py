"""Build camnoise/data/nlf_abscissa.json: the clean-to-observed abscissa map of the prior.

A segment's mean is the mean of *noisy* pixels, ``E f(clip(L + n))``, while the
NLF (and the prior, and the Table-1 truth) is indexed by the *clean*
intensity ``I = f(L)``.  The two differ where the response is curved or the
noise is clipped: for the paper's camera (crf row 59, σs 0.10, σc 0.04) the
mean-abscissa curve lies up to 0.006 below the clean one in the dark half.
The MAP therefore compares the envelope with the curve *as an image measures
it*.

Over the prior's training cameras (190 saturated DoRF curves × the paper's
9 × 6 (σs, σc) grid × the two demosaic channel factors; exact quadrature) this
tool fits, per bin k, a least-squares linear map from the prior coefficients
β of the clean curve to the mean-abscissa curve::

    τ_obs(I_k) ≈ a_k + Σ_i P_ki β_i        (β over all m_max stored components)

using only the cameras for which bin k is reachable by a mean.  The MAP uses
``a + P[:, :m] β_m`` at the envelope points and reports ``τ̄ + W β`` on the
clean abscissa.

    python tools/build_abscissa.py [--data ../shared/data] [--cache moments.npz]

``--cache`` reads (or, if the file does not exist, writes) the quadrature
moments, which do not depend on the prior, so a rebuild after a new prior
only refits the maps.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from _blas import one_blas_thread  # tools/ is on sys.path when run as a script

one_blas_thread()

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

_FINE = 1024  # clean-intensity grid of the moments


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data",
                    help="shared data folder (default: the repo's ../shared/data)")
    ap.add_argument("-o", "--output", type=Path,
                    default=REPO / "camnoise" / "data" / "nlf_abscissa.json")
    ap.add_argument("--crf-step", type=int, default=1,
                    help="use every n-th saturated CRF (the fit has 17 unknowns per bin)")
    ap.add_argument("--cache", type=Path, default=None,
                    help="moments cache (.npz): read if present, else written")
    a = ap.parse_args(argv)

    from _protocols import write_data_file

    from camnoise.model.crf import load_crfs
    from camnoise.model.prior import SIGMA_C_GRID, SIGMA_S_GRID, load_prior
    from camnoise.model.simulate import DEMOSAIC_FACTORS, QUAD_NODES, _moments
    from camnoise.nlf import bin_centers

    t0 = time.perf_counter()
    crfs = load_crfs(a.data / "crf")
    prior = load_prior()
    x = bin_centers()
    fine = (np.arange(_FINE) + 0.5) / _FINE
    SS, SC = np.meshgrid(SIGMA_S_GRID, SIGMA_C_GRID, indexing="ij")
    clean_rows: list = []
    obs_rows: list = []
    reach_rows: list = []
    if a.cache is not None and a.cache.is_file():
        with np.load(a.cache) as z:
            clean_rows, obs_rows, reach_rows = list(z["clean"]), list(z["obs"]), list(z["reach"])
    for row in crfs.saturated_rows[:: a.crf_step] if not clean_rows else []:
        f = crfs[int(row)]
        tau_c = _moments(f, SS, SC, x, QUAD_NODES)[1].reshape(-1, x.size)
        mu, sd = _moments(f, SS, SC, fine, QUAD_NODES)
        mu = mu.reshape(-1, _FINE)
        sd = sd.reshape(-1, _FINE)
        for j in range(mu.shape[0]):
            o = np.argsort(mu[j], kind="stable")
            obs = np.interp(x, mu[j][o], sd[j][o])
            reach = (x >= mu[j].min()) & (x <= mu[j].max())
            clean_rows.append(tau_c[j])
            obs_rows.append(obs)
            reach_rows.append(reach)
    if a.cache is not None and not a.cache.is_file():
        np.savez(a.cache, clean=np.asarray(clean_rows), obs=np.asarray(obs_rows),
                 reach=np.asarray(reach_rows))
    fac = np.unique(np.round(np.asarray(DEMOSAIC_FACTORS, dtype=np.float64), 12))
    Xc = np.concatenate([p * np.asarray(clean_rows) for p in fac])
    Xo = np.concatenate([p * np.asarray(obs_rows) for p in fac])
    R = np.concatenate([np.asarray(reach_rows)] * fac.size)
    W = np.asarray(prior.components)  # (m_max, 256)
    beta = (Xc - prior.mean) @ W.T
    F = np.concatenate([np.ones((beta.shape[0], 1)), beta], axis=1)
    coef = np.zeros((F.shape[1], x.size))
    rms = np.zeros(x.size)
    for k in range(x.size):
        sel = R[:, k]
        if sel.sum() < 2 * F.shape[1]:
            coef[1:, k] = W[:, k]  # unreachable: no shift
            coef[0, k] = prior.mean[k]
            continue
        c, *_ = np.linalg.lstsq(F[sel], Xo[sel, k], rcond=None)
        coef[:, k] = c
        rms[k] = np.sqrt(np.mean((F[sel] @ c - Xo[sel, k]) ** 2))
    shift = np.sqrt(np.mean(np.where(R, Xo - Xc, 0.0) ** 2))
    doc = {
        "schema_version": 1,
        "description": "tau_obs(I_k) = offset[k] + P[k] @ beta (beta: coefficients of the clean "
                       "curve on the prior's components); see tools/build_abscissa.py",
        "prior_m_max": int(W.shape[0]),
        "n_rows": int(Xc.shape[0]),
        "fit_rms_median": float(np.median(rms)),
        "fit_rms_max": float(rms.max()),
        "shift_rms": float(shift),
        "offset": [float(f"{v:.8g}") for v in coef[0]],
        "P": [[float(f"{v:.8g}") for v in coef[1:, k]] for k in range(x.size)],
    }
    write_data_file(a.output, doc, f"{Xc.shape[0]} rows; clean->mean shift RMS {shift:.5f}; "
                    f"linear-map residual RMS median {np.median(rms):.2e}, max {rms.max():.2e}",
                    t0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
