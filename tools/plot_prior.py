"""Figure like Liu et al. (2006) Figs. 3/4: two CRFs, their derivatives and NLFs; the prior.

Usage::

    python tools/plot_prior.py [--rows 49 59] [--out out/prior.png]

Panels: (a) two DoRF response curves (0-based rows; the defaults are the
paper's crf(50) and crf(60) read 1-based), (b) their derivatives, (c) their
NLFs for sigma_s = 0.10, sigma_c = 0.04 (white noise and bilinear-demosaiced
G), (d) the prior's mean NLF with its first eigenvectors, (e) held-out
reconstruction error against m, (f) the derivative bounds.  Needs only the
installed package (the DoRF curves ship inside the prior).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab.files import atomic_path
from lab.protocols import REPO

from camnoise import load_prior
from camnoise.model.crf import get_crf
from camnoise.model.simulate import true_nlf


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, nargs=2, default=[49, 59],
                    help="two 0-based DoRF rows (default 49 59 = paper crf(50), crf(60) 1-based)")
    ap.add_argument("--sigma-s", type=float, default=0.10)
    ap.add_argument("--sigma-c", type=float, default=0.04)
    ap.add_argument("--n-eig", type=int, default=4)
    ap.add_argument("--out", type=Path, default=REPO / "out" / "prior.png")
    args = ap.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    prior = load_prior()
    x = np.linspace(0, 1, 1024)
    fig, ax = plt.subplots(2, 3, figsize=(13, 7.5), constrained_layout=True)
    colors = ["tab:blue", "tab:red"]
    for row, col in zip(args.rows, colors, strict=True):
        c = get_crf(row)
        label = f"row {row} ({c.name.split(':')[-1]})"
        ax[0, 0].plot(x, c.forward(x), color=col, label=label)
        ax[0, 1].semilogy(x[1:-1], np.maximum(c.derivative(x[1:-1]), 1e-3), color=col)
        white = true_nlf(c, args.sigma_s, args.sigma_c, demosaic=False)
        dem = true_nlf(c, args.sigma_s, args.sigma_c, demosaic=True)
        ax[0, 2].plot(white.intensity, white.sigma[0], color=col, label=f"row {row} white")
        ax[0, 2].plot(dem.intensity, dem.sigma[1], color=col, ls="--",
                      label=f"row {row} demosaiced G")
    ax[0, 0].set(title="(a) response curves f", xlabel="irradiance L", ylabel="brightness I")
    ax[0, 0].legend(fontsize=8)
    ax[0, 1].set(title="(b) derivatives f'", xlabel="irradiance L", ylabel="dI/dL")
    ax[0, 2].set(title=f"(c) NLFs, σs={args.sigma_s}, σc={args.sigma_c}",
                 xlabel="brightness I", ylabel="noise σ")
    ax[0, 2].legend(fontsize=8)

    I = prior.intensity
    ax[1, 0].plot(I, prior.mean, color="k", lw=2, label="mean τ̄")
    ax2 = ax[1, 0].twinx()
    for i in range(args.n_eig):
        ax2.plot(I, prior.components[i], lw=1, label=f"w{i + 1}")
    ax[1, 0].set(title="(d) mean NLF and first eigenvectors", xlabel="brightness I",
                 ylabel="σ")
    ax2.set_ylabel("eigenvector")
    h1, l1 = ax[1, 0].get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax[1, 0].legend(h1 + h2, l1 + l2, fontsize=8)

    held = prior.info["heldout"]
    ax[1, 1].semilogy(held["m"], held["rms"], "o-", label="held-out CRFs, mean RMS")
    ax[1, 1].semilogy(held["m"], held["rms_p95"], "s--", label="held-out, 95th pct")
    ax[1, 1].semilogy(held["m"], held["train_rms"], "^:", label="training, mean RMS")
    ax[1, 1].axvline(prior.m, color="gray", lw=1)
    ax[1, 1].set(title=f"(e) reconstruction error (chosen m = {prior.m})",
                 xlabel="m (components)", ylabel="RMS error (σ units)")
    ax[1, 1].legend(fontsize=8)

    ax[1, 2].plot(I[1:], prior.b_min, color="tab:blue", label="b_min, b_max (Tτ)")
    ax[1, 2].plot(I[1:], prior.b_max, color="tab:blue")
    ax[1, 2].plot(I[1:-1], prior.h_min, color="tab:orange", label="h_min, h_max (Kτ)")
    ax[1, 2].plot(I[1:-1], prior.h_max, color="tab:orange")
    ax[1, 2].set(title="(f) derivative bounds", xlabel="brightness I",
                 ylabel="difference per bin", ylim=(-0.01, 0.01))
    ax[1, 2].legend(fontsize=8)

    with atomic_path(args.out) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
