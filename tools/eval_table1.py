"""Re-run the paper's Table 1 (Liu et al. 2006) with camnoise.estimate_nlf.

17 random CBSD68 images (fixed seed), CCD noise through a DoRF response with
RGGB mosaic + bilinear demosaic and 8-bit quantization; error against the
camera's true NLF (camnoise.model.simulate.true_nlf) over all 256 bins: RMS (L2) and
max (L∞) per channel, averaged over channels, then mean ± std over images.

    python tools/eval_table1.py                      # crf row 59 (paper's crf(60), 1-based)
    python tools/eval_table1.py --crf 60             # 0-based reading
    python tools/eval_table1.py --sweep              # other CRFs / noise levels / white noise
    python tools/eval_table1.py --images train       # BSDS500 train (for tuning)
    python tools/eval_table1.py --resize 768x512     # clean images upsampled (bicubic)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab.files import write_json
from lab.protocols import DEFAULT_DATA, image_files, keywords, read_rgb

import camnoise
from camnoise.model.simulate import simulate_noise, true_nlf


def run_case(
    files: list[Path], *, crf: int, sigma_s: float, sigma_c: float, demosaic: bool,
    seed: int, kwargs: dict, resize: tuple[int, int] | None = None,
) -> dict:
    truth = true_nlf(crf, sigma_s, sigma_c, demosaic=demosaic, n_channels=3)
    rms, mx, times, frac_valid, diffs, valids = [], [], [], [], [], []
    for k, f in enumerate(files):
        clean = read_rgb(f)
        if resize is not None:
            clean = upsample(clean, resize)
        noisy = simulate_noise(
            clean, crf=crf, sigma_s=sigma_s, sigma_c=sigma_c, demosaic=demosaic, quantize=8,
            rng=seed * 1000 + k,
        )
        img = np.round(noisy * 255).astype(np.uint8)
        t = time.perf_counter()
        est = camnoise.estimate_nlf(img, options=camnoise.EstimateOptions(**kwargs))
        times.append(time.perf_counter() - t)
        d = est.sigma - truth.sigma
        rms.append(float(np.sqrt(np.mean(d**2, axis=1)).mean()))
        mx.append(float(np.max(np.abs(d), axis=1).mean()))
        frac_valid.append(float(est.valid.mean()))
        diffs.append(d)
        valids.append(np.asarray(est.valid))
    return {
        "crf": crf, "sigma_s": sigma_s, "sigma_c": sigma_c, "demosaic": demosaic,
        "n_images": len(files),
        "rms_mean": float(np.mean(rms)), "rms_std": float(np.std(rms)),
        "max_mean": float(np.mean(mx)), "max_std": float(np.std(mx)),
        "time_median_s": float(np.median(times)), "valid_fraction": float(np.mean(frac_valid)),
        "rms": rms, "max": mx, "bands": band_errors(np.array(diffs), np.array(valids)),
    }


def upsample(clean: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Bicubic resize of a uint8 image to (long side, short side), keeping its orientation."""
    import cv2

    long_, short = max(size), min(size)
    h, w = clean.shape[:2]
    dsize = (long_, short) if w >= h else (short, long_)  # cv2 takes (width, height)
    return cv2.resize(clean, dsize, interpolation=cv2.INTER_CUBIC)


def band_errors(d: np.ndarray, valid: np.ndarray, n_bands: int = 8) -> list[dict]:
    """Where the squared error is: per intensity band of 1/n_bands, valid vs extrapolated.

    ``d`` and ``valid`` have shape (images, C, 256).  Per band and kind: the fraction of
    bins, the signed bias and RMS over those bins, and the share of the total squared
    error (summed over images, channels and bins).
    """
    total = float(np.sum(d**2))
    band = np.arange(d.shape[-1]) * n_bands // d.shape[-1]
    out = []
    for k in range(n_bands):
        inb = np.broadcast_to(band == k, d.shape)
        for kind, sel in (("valid", inb & valid), ("extrap", inb & ~valid)):
            x = d[sel]
            out.append({
                "band": k, "kind": kind, "fraction": float(sel.sum() / inb.sum()),
                "bias": float(x.mean()) if x.size else 0.0,
                "rms": float(np.sqrt(np.mean(x**2))) if x.size else 0.0,
                "share": float(np.sum(x**2) / total) if total > 0 else 0.0,
            })
    return out


def print_bands(bands: list[dict]) -> None:
    print("   band        kind   frac     bias      rms  share")
    for b in bands:
        lo = b["band"] / 8
        print(f"  [{lo:.3f},{lo + 0.125:.3f}) {b['kind']:>6}  {b['fraction']:5.2f}"
              f"  {b['bias']:+.4f}  {b['rms']:.4f}  {b['share']:5.3f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--images", default="cbsd68", help="cbsd68 | train | val | test")
    ap.add_argument("-n", type=int, default=17, help="number of images (default 17)")
    ap.add_argument("--seed", type=int, default=60, help="image choice and noise seed")
    ap.add_argument("--crf", type=int, default=59, help="0-based DoRF row (default 59)")
    ap.add_argument("--sigma-s", type=float, default=0.10)
    ap.add_argument("--sigma-c", type=float, default=0.04)
    ap.add_argument("--white", action="store_true", help="no mosaic/demosaic")
    ap.add_argument("--sweep", action="store_true", help="sweep CRFs, noise levels, white noise")
    ap.add_argument("--kw", default="", help="EstimateOptions fields, e.g. max_pixels=None")
    ap.add_argument("--bins", action="store_true",
                    help="also print the error per 1/8 intensity band, valid vs extrapolated bins")
    ap.add_argument("--resize", default=None,
                    help="upsample the clean images to WxH (bicubic), e.g. 768x512")
    ap.add_argument("--json", type=Path, help="write the results here (atomically)")
    a = ap.parse_args(argv)

    files = image_files(a.data, a.images)
    order = np.random.default_rng(a.seed).permutation(len(files))[: a.n]
    chosen = [files[i] for i in order]
    kwargs = keywords(a.kw)
    resize = None if a.resize is None else tuple(int(v) for v in a.resize.lower().split("x"))
    if a.sweep:
        cases = [(a.crf, a.sigma_s, a.sigma_c, True), (a.crf, a.sigma_s, a.sigma_c, False)]
        for row in (10, 49, 60, 100, 140, 163, 190):
            cases.append((row, a.sigma_s, a.sigma_c, True))
        for ss, sc in ((0.02, 0.01), (0.04, 0.02), (0.08, 0.03), (0.12, 0.05), (0.16, 0.06),
                       (0.02, 0.06), (0.16, 0.01)):
            cases.append((a.crf, ss, sc, True))
    else:
        cases = [(a.crf, a.sigma_s, a.sigma_c, not a.white)]
    out = []
    print(f"{'crf':>4} {'σs':>5} {'σc':>5} {'dem':>3}  {'RMS mean±std':>16}  {'max mean±std':>16}"
          f"  {'t_med':>6} {'valid':>5}")
    for crf, ss, sc, dem in cases:
        r = run_case(chosen, crf=crf, sigma_s=ss, sigma_c=sc, demosaic=dem, seed=a.seed,
                     kwargs=kwargs, resize=resize)
        out.append(r)
        print(f"{crf:4d} {ss:5.2f} {sc:5.2f} {int(dem):3d}  "
              f"{r['rms_mean']:.4f} ± {r['rms_std']:.4f}"
              f"  {r['max_mean']:.4f} ± {r['max_std']:.4f}  {r['time_median_s']:6.3f}"
              f" {r['valid_fraction']:5.2f}", flush=True)
        if a.bins:
            print_bands(r["bands"])
    write_json(a.json, {"images": [f.name for f in chosen], "kwargs": a.kw, "cases": out})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
