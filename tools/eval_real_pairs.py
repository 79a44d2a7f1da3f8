"""Real camera noise: camnoise.estimate_nlf on the 25 Nam/CBDNet pairs.

Ground truth per pair: std of (noisy − mean) binned by the mean's intensity,
32 bins, bins with ≥ 300 pixels.  The estimate (from the noisy frame alone) is
rebinned to 32 bins by averaging its 256 bins; the error is the
pixel-count-weighted mean of |est − gt| / gt over the GT bins; the bar is on
the median over pairs.  skimage.restoration.estimate_sigma (a constant per
channel) is scored the same way for context.

    python tools/eval_real_pairs.py [--data ../shared/data] [--kw 'max_pixels=None']
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab import peers
from lab.protocols import DEFAULT_DATA, keywords, read_rgb, real_pair_error, real_pair_gt

import camnoise
from camnoise.nlf import bin_centers


def _rel_error(sigma: np.ndarray, gt: np.ndarray, cnt: np.ndarray) -> float:
    """Pixel-weighted relative error of curves ``sigma`` (C, 256) against the GT bins."""
    valid = np.ones(sigma.shape, dtype=bool)
    nlf = camnoise.NLF(bin_centers(), sigma, valid, channels="RGB"[: len(sigma)])
    return real_pair_error(nlf, gt, cnt)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--kw", default="", help="EstimateOptions fields, e.g. max_pixels=None")
    ap.add_argument("--no-peer", action="store_true", help="skip skimage estimate_sigma")
    a = ap.parse_args(argv)

    root = a.data / "real_pairs" / "nam_cbdnet"
    files = sorted((root / "Nam_patches").glob("*_noise.png"))
    if not files:
        print(f"no pairs under {root}", file=sys.stderr)
        return 1
    kwargs = keywords(a.kw)
    if not a.no_peer:
        missing = _missing_peer()
        if missing:
            print(f"skipping the skimage estimate_sigma peer: {missing}", file=sys.stderr)
            a.no_peer = True
    errs, peer = [], []
    print(f"{'pair':>5} {'rel err':>8} {'skimage':>8}  gt σ (DN, median bin)")
    for f in files:
        idx = f.name.split("_")[0]
        noisy = read_rgb(f)
        mean = read_rgb(root / "Nam_patch_GT" / f"{idx}_gt.png")
        gt, cnt = real_pair_gt(noisy, mean)
        est = camnoise.estimate_nlf(noisy, options=camnoise.EstimateOptions(**kwargs))
        e = _rel_error(est.sigma, gt, cnt)
        errs.append(e)
        p = float("nan")
        if not a.no_peer:
            p = _rel_error(peers.skimage(noisy).sigma, gt, cnt)
            peer.append(p)
        print(f"{idx:>5} {100 * e:7.1f}% {100 * p:7.1f}%  {255 * np.nanmedian(gt):.2f}",
              flush=True)
    print(f"median relative error: camnoise {100 * np.median(errs):.1f}%"
          + (f", skimage estimate_sigma {100 * np.median(peer):.1f}%" if peer else "")
          + f"  (mean {100 * np.mean(errs):.1f}%, worst {100 * np.max(errs):.1f}%)")
    return 0


def _missing_peer() -> str | None:
    """Why the skimage peer cannot run (it needs scikit-image and PyWavelets), or None."""
    for module, package in (("skimage.restoration", "scikit-image"), ("pywt", "PyWavelets")):
        try:
            __import__(module)
        except ImportError:
            return f"{package} is not installed (pip install {package})"
    return None


if __name__ == "__main__":
    raise SystemExit(main())
