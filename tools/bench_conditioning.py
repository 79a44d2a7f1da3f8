"""Condition number of the MAP problem's Hessian on typical inputs (issue 8).

For each input the estimator is run, its MAP problem is rebuilt from the
returned samples with the same options (``camnoise.single.envelope.lower_envelope``
and ``camnoise.single.problem.build_problem``), solved, and the Hessian of the objective at the
solution is computed by central differences of the analytic gradient.  Three
figures per input:

* ``cond_whitened``: the Hessian in the estimator's parameters z (prior
  coefficients scaled by 1/sqrt(eigenvalue), so the prior term is ‖z‖²/2);
* ``cond_raw``: the same Hessian in raw PCA coefficients x = sqrt(v)·z,
  ``H_x = D⁻¹ H_z D⁻¹`` (what an unscaled parameterization would face);
* ``cond_reduced``: the whitened Hessian on the null space of the active
  constraints (what the constrained solver actually sees), with the number
  of active constraints.

Inputs: Table-1 synthetic images (CBSD68, crf row 59, σs = 0.10, σc = 0.04,
demosaic, 8-bit) and real pairs (noisy frames).  Usage::

    OMP_NUM_THREADS=1 nice -n 10 python tools/bench_conditioning.py --n-images 6 --n-pairs 6
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import _protocols as P


def fd_hessian(grad, x: np.ndarray, eps: float = 1e-5) -> np.ndarray:
    n = x.size
    H = np.zeros((n, n))
    for i in range(n):
        d = np.zeros(n)
        d[i] = eps
        H[:, i] = (grad(x + d) - grad(x - d)) / (2 * eps)
    return 0.5 * (H + H.T)


def cond(H: np.ndarray) -> tuple[float, float, float]:
    ev = np.linalg.eigvalsh(H)
    c = float(ev[-1] / ev[0]) if ev[0] > 0 else float("inf")
    return c, float(ev[0]), float(ev[-1])


def analyse(image: np.ndarray, prior) -> dict:
    import dataclasses

    from camnoise.single.envelope import lower_envelope
    from camnoise.single.estimate import estimate_nlf
    from camnoise.single.problem import build_problem

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        nlf = estimate_nlf(image, rng=0)
    # the first-pass problem (training prior centre) on the estimate's samples
    opts = dataclasses.replace(nlf.fit.options, components=nlf.params["components"])
    env = lower_envelope(nlf.samples, opts)
    prob = build_problem(env, nlf.fit.problem.n_channels, prior=prior, options=opts)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sol = prob.solve()
    x = sol["x"]
    H = fd_hessian(prob.gradient, x)
    cw = cond(H)
    sq = np.tile(np.sqrt(prior.eigenvalues[: prob.m]), prob.n_channels)
    Hx = H / np.outer(sq, sq)
    cr = cond(Hx)
    A, b = prob.constraint_matrix()
    slack = A @ x + b
    act = A[slack < 1e-8 * max(1.0, float(np.abs(b).max()))]
    if act.shape[0]:
        _, sv, vt = np.linalg.svd(act)
        rank = int(np.sum(sv > 1e-10 * sv[0]))
        N = vt[rank:].T
    else:
        rank, N = 0, np.eye(x.size)
    cred = cond(N.T @ H @ N) if N.shape[1] else (float("nan"),) * 3
    return {
        "n_params": x.size, "cond_whitened": cw[0], "eig_min": cw[1], "eig_max": cw[2],
        "cond_raw": cr[0], "n_active": int(act.shape[0]), "active_rank": rank,
        "cond_reduced": cred[0], "success": sol["success"],
    }


def stress_images(seed: int = 8) -> list[tuple[str, np.ndarray]]:
    """Synthetic edge cases: a noise-free piecewise-affine scene, its 8-bit version, σ = 0.3."""
    rng = np.random.default_rng(seed)
    tile = 40
    rr, cc = np.mgrid[0:tile, 0:tile] / tile - 0.5
    img = np.empty((240, 320, 3))
    for i in range(6):
        for j in range(8):
            lvl = rng.uniform(0.05, 0.95, 3)
            g = rng.uniform(-0.03, 0.03, 2)
            img[i * tile:(i + 1) * tile, j * tile:(j + 1) * tile] = (
                lvl + (g[0] * rr + g[1] * cc)[:, :, None]
            )
    img = np.clip(img, 0, 1)
    noisy = np.clip(img + 0.3 * rng.standard_normal(img.shape), 0, 1)
    return [("clean-float", img), ("clean-8bit", np.round(img * 255).astype(np.uint8)),
            ("sigma0.3", noisy)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=P.DEFAULT_DATA)
    ap.add_argument("--n-images", type=int, default=6)
    ap.add_argument("--n-pairs", type=int, default=6)
    ap.add_argument("--no-stress", action="store_true", help="skip the synthetic edge cases")
    args = ap.parse_args(argv)

    from camnoise.model.prior import load_prior

    prior = load_prior()
    cases = []
    if args.n_images:
        cases += [("table1", c) for c in P.table1_cases(args.data, args.n_images)]
    if args.n_pairs:
        cases += [("real", c) for c in P.real_pair_cases(args.data, args.n_pairs)]
    if not args.no_stress:
        cases += [("stress", P.Case(n, im, lambda e: {})) for n, im in stress_images()]
    rows = []
    print("| input | params | cond (whitened z) | λmin .. λmax | cond (raw PCA x) | "
          "active constraints (rank) | cond reduced | solver ok |")
    print("|---|---|---|---|---|---|---|---|")
    for kind, c in cases:
        try:
            r = analyse(c.image, prior)
        except Exception as exc:  # report, don't stop
            print(f"| {kind}:{c.name} | failed: {type(exc).__name__}: {exc} |")
            continue
        r["kind"] = kind
        rows.append(r)
        print(f"| {kind}:{c.name} | {r['n_params']} | {r['cond_whitened']:.3g} | "
              f"{r['eig_min']:.3g} .. {r['eig_max']:.3g} | {r['cond_raw']:.3g} | "
              f"{r['n_active']} ({r['active_rank']}) | {r['cond_reduced']:.3g} | "
              f"{r['success']} |")
    for key in ("cond_whitened", "cond_raw", "cond_reduced"):
        v = np.array([r[key] for r in rows if r["kind"] != "stress"])
        print(f"median {key} (typical inputs): {np.median(v):.3g}  (max {np.max(v):.3g})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
