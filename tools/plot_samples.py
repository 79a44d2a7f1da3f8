"""Figure like Liu et al. 2006 Fig. 6: samples, lower envelope, estimated and true NLFs.

    python tools/plot_samples.py IMAGE -o fig6.png                 # a real image
    python tools/plot_samples.py --simulate CLEAN -o fig6.png      # simulated camera, truth shown
        [--crf 59 --sigma-s 0.10 --sigma-c 0.04 --white]

Per channel: every noise sample (σ̂ against mean intensity, grey dots), the
lower envelope (black), the MAP estimate (channel colour, solid where valid,
dashed where the prior extrapolates) and the true NLF when simulated (dotted).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab.files import atomic_path
from lab.protocols import keywords

import camnoise
from camnoise.model.simulate import simulate_noise, true_nlf


def read_rgb(path: Path) -> np.ndarray:
    import cv2

    a = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if a is None:
        msg = f"cannot read {path}"
        raise OSError(msg)
    if a.ndim == 3:
        a = a[:, :, 2::-1]
    return np.ascontiguousarray(a)


def figure(est, truth=None, title: str = ""):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    env = est.fit.envelope
    C = est.n_channels
    colours = {"R": "tab:red", "G": "tab:green", "B": "tab:blue", "Y": "k"}
    fig, axes = plt.subplots(1, C, figsize=(4.2 * C, 3.6), squeeze=False, sharey=True)
    s = est.samples
    n_s = len(s.channels)
    for c in range(C):
        ax = axes[0, c]
        cs = c if n_s > 1 else 0
        m = s.channel == cs
        ax.plot(s.intensity[m], s.sigma[m], ".", ms=1.5, color="0.7", label="samples")
        g = env.channel == cs
        o = np.argsort(env.intensity[g])
        ax.plot(env.intensity[g][o], env.sigma[g][o], "k.-", lw=0.8, ms=3, label="lower envelope")
        col = colours.get(est.channels[c], "k")
        sig = np.where(est.valid[c], est.sigma[c], np.nan)
        ax.plot(est.intensity, est.sigma[c], "--", color=col, lw=1)
        ax.plot(est.intensity, sig, "-", color=col, lw=2, label="estimate")
        if truth is not None:
            ax.plot(truth.intensity, truth.sigma[c], ":", color="k", lw=1.5, label="true")
        ax.set_xlim(0, 1)
        top = max(float(est.sigma.max()), float(truth.sigma.max()) if truth is not None else 0)
        ax.set_ylim(0, 1.6 * top)
        ax.set_xlabel("intensity")
        ax.set_title(f"{title} {est.channels[c]}".strip())
    axes[0, 0].set_ylabel("noise σ")
    axes[0, 0].legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    return fig


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    ap.add_argument("image", type=Path)
    ap.add_argument("-o", "--output", type=Path, required=True)
    ap.add_argument("--simulate", action="store_true", help="treat IMAGE as clean; add noise")
    ap.add_argument("--crf", type=int, default=59)
    ap.add_argument("--sigma-s", type=float, default=0.10)
    ap.add_argument("--sigma-c", type=float, default=0.04)
    ap.add_argument("--white", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--kw", default="", help="EstimateOptions fields, e.g. components=5")
    a = ap.parse_args(argv)

    img = read_rgb(a.image)
    truth = None
    if a.simulate:
        noisy = simulate_noise(img, crf=a.crf, sigma_s=a.sigma_s, sigma_c=a.sigma_c,
                               demosaic=not a.white, quantize=8, rng=a.seed)
        img = np.round(noisy * 255).astype(np.uint8)
        truth = true_nlf(a.crf, a.sigma_s, a.sigma_c, demosaic=not a.white)
    est = camnoise.estimate_nlf(img, options=camnoise.EstimateOptions(**keywords(a.kw)))
    fig = figure(est, truth, title=a.image.stem)
    with atomic_path(a.output) as tmp:
        fig.savefig(tmp, dpi=110, format=a.output.suffix.lstrip(".") or "png")
    if truth is not None:
        d = est.sigma - truth.sigma
        rms = np.sqrt((d**2).mean(axis=1)).mean()
        print(f"RMS {rms:.4f}  max {np.abs(d).max(axis=1).mean():.4f}")
    print(f"wrote {a.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
