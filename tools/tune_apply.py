"""Train-set checks behind the defaults of the adaptive filters (BSDS500 *train* only).

The "Round" labels name the sections of ``tools/results/adaptive-filters.md`` that
report each part.

``--part denoise``: eq. 14 alone, and eq. 14 + bilateral with range σ
``1.95·σn`` of the input (``range_noise="input"``, vst and exact) or of the
noise left after eq. 14 (``range_noise="residual"``: exact at range scale
1.95 and 1.0, and the default anchored filter), true NLF, mean PSNR / SSIM
per level. (The ``ladder`` and ``binned`` kernels of Rounds 2-4 left the
package; their figures are in ``tools/results/adaptive-filters.md``.)

``--part scale``: sensitivity of the two readings to a wrong NLF: the true NLF
scaled by 0.5, 0.75, 1, 1.5 and 2 (as an over- or underestimating estimator
would give), mean PSNR per level for ``range_noise="input"`` (vst) and
``"residual"`` (the default method: anchored since Round 4, ladder in Round 3).

``--part ladder``: the default per-pixel range kernel ``"anchored"`` against
``method="exact"`` with the same range σ map (``range_noise="residual"``, true
NLF; Round 4); mean PSNR / SSIM
against the clean image and the mean, 99.9th percentile and maximum deviation
from the exact filter (8-bit DN), and the span σmax/σmin of the range σ maps.

``--part canny``: Canny F-measure (tolerance 2 px, one-to-one matching as in
``eval_apply.py``) per level, true NLF, for threshold variants:

- ``relmax``: :func:`camnoise.apply.detect_edges` (paper formula, fraction of
  the image's maximum gradient, MATLAB convention; the default);
- ``fixed``: the paper formula as a fraction of a *fixed* gradient scale G0,
  the maximum smoothed gradient of a unit step (so noise cannot move the
  normalizer);
- ``ngK``: ``high = 0.1·G0 + K·σ_g`` with σ_g = S·σ̄ the std of one gradient
  component of white noise of std σ̄ through the same smoothing + Sobel
  (S measured on a white-noise field), i.e. a threshold K noise-gradient stds
  above the noise-free one, which keeps the false-edge rate constant;
- ``mauto``: MATLAB's automatic thresholds (high at the 70th percentile of the
  normalized gradient magnitude, low = 0.4·high);
- ``median``: :func:`lab.baselines.detect_edges_median`.

Two references: ``own`` (the same variant on the clean image with σ̄ = 0, or
its own automatic thresholds) and ``A`` (``detect_edges(clean, 0)`` for all).

Noise: the levels of ``eval_apply.py``, DoRF rows drawn with seed 99,
noise seeds 5000 + 10·i + j.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from eval_apply import LEVELS, fmeasure, pick_crfs, quality, read_rgb
from lab.baselines import detect_edges_median
from lab.protocols import DEFAULT_DATA

from camnoise import NLF
from camnoise.apply import canny_thresholds, denoise_bilateral, detect_edges
from camnoise.apply.bilateral import bilateral_anchored, bilateral_exact
from camnoise.apply.common import SIGMA_FLOOR
from camnoise.apply.edges import average_noise, canny_relative, luma
from camnoise.apply.wiener import wiener_shrink, wiener_shrink_planes
from camnoise.model.simulate import simulate_noise, true_nlf

BLUR = math.sqrt(2.0)


def _grad(gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    sm = cv2.GaussianBlur(gray, (0, 0), BLUR, borderType=cv2.BORDER_REFLECT)
    dx = cv2.Sobel(sm, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REFLECT) / 8
    dy = cv2.Sobel(sm, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REFLECT) / 8
    return dx, dy


def _scales() -> tuple[float, float]:
    step = np.zeros((64, 64), np.float32)
    step[:, 32:] = 1
    dx, dy = _grad(step)
    g0 = float(np.hypot(dx, dy).max())
    w = np.random.default_rng(0).standard_normal((512, 512)).astype(np.float32)
    dx, _ = _grad(w)
    return g0, float(np.std(dx[20:-20, 20:-20]))


def _canny_abs(gray: np.ndarray, low: float, high: float) -> np.ndarray:
    import cv2

    dx, dy = _grad(gray)
    k = 16384.0 / max(float(np.abs(dx).max()), float(np.abs(dy).max()), 1e-12)
    dx16 = np.rint(dx * k).astype(np.int16)
    dy16 = np.rint(dy * k).astype(np.int16)
    return cv2.Canny(dx16, dy16, low * k, high * k, L2gradient=True) > 0


def _variant(name: str, img: np.ndarray, sb: float, g0: float, sg: float) -> np.ndarray:
    g = luma(img)
    if name == "relmax":
        lo, hi = canny_thresholds(sb)
        return canny_relative(g, lo, hi, BLUR)
    if name == "fixed":
        lo, hi = canny_thresholds(sb)
        return _canny_abs(g, lo * g0, hi * g0)
    if name.startswith("ng"):
        hi = 0.1 * g0 + float(name[2:]) * sg * sb
        return _canny_abs(g, 0.4 * hi, hi)
    if name == "mauto":
        dx, dy = _grad(g)
        mag = np.hypot(dx, dy)
        hist, _ = np.histogram(mag / mag.max(), bins=64, range=(0, 1))
        hi = (np.searchsorted(np.cumsum(hist), 0.7 * mag.size) + 1) / 64
        return canny_relative(g, 0.4 * hi, hi, BLUR)
    if name == "median":
        return detect_edges_median(img)
    msg = f"unknown variant {name}"
    raise SystemExit(msg)


def _noisy_cases(files: list[Path], crfs: list[int]
                 ) -> Iterator[tuple[int, int, Any, Any, Any]]:
    """Yield (image i, level j, clean, noisy, true NLF) for each image and level.

    The noise of image i at level j is seeded 5000 + 10·i + j.
    """
    for i, (fn, row) in enumerate(zip(files, crfs, strict=True)):
        clean = read_rgb(fn)
        for j, (ss, sc) in enumerate(LEVELS):
            noisy = simulate_noise(clean, crf=row, sigma_s=ss, sigma_c=sc, rng=5000 + 10 * i + j)
            yield i, j, clean, noisy, true_nlf(row, ss, sc)


def _ladder(files: list[Path], crfs: list[int]) -> int:
    cases: dict[str, dict] = {
        "exact": {},
        "anchored, 2 levels (default)": {"fn": bilateral_anchored},
    }
    res: dict[tuple[str, int], list[tuple[float, ...]]] = {}
    spans: list[float] = []
    n_levels: dict[str, list[int]] = {}
    for _i, j, clean, noisy, tn in _noisy_cases(files, crfs):
        planes = np.ascontiguousarray(np.moveaxis(noisy, -1, 0), dtype=np.float32)
        rs: list[np.ndarray] = []
        s = np.clip(wiener_shrink_planes(planes, tn, 9, residual=rs), 0, 1)
        srs = [np.float32(1.95) * np.maximum(r, np.float32(SIGMA_FLOOR)) for r in rs]
        spans += [float(x.max() / x.min()) for x in srs]
        ex = None
        for name, kw in cases.items():
            kw = dict(kw)
            f = kw.pop("fn", bilateral_exact)
            o = np.clip(np.stack([f(s[c], None, 3.0, 1.95, sr=srs[c], **kw)
                                  for c in range(3)], -1), 0, 1).astype(np.float64)
            if ex is None:
                ex = o
            if "ratio" in kw:
                n_levels.setdefault(name, []).extend(
                    max(kw["order"] + 1, math.ceil(math.log(x.max() / x.min())
                                                   / math.log(kw["ratio"])) + 1)
                    for x in srs)
            d = np.abs(o - ex) * 255
            res.setdefault((name, j), []).append(
                (*quality(clean, o), float(d.mean()), float(np.percentile(d, 99.9)),
                 float(d.max())))
    print(f"range σ span σmax/σmin per band: median {np.median(spans):.0f}, "
          f"{np.min(spans):.0f}–{np.max(spans):.0f}")
    for name, v in n_levels.items():
        print(f"levels per band, {name}: {min(v)}–{max(v)}")
    print("\n| method | " + " | ".join(f"L{j + 1}: PSNR / SSIM; dev mean / p99.9 / max (DN)"
                                       for j in range(len(LEVELS))) + " |")
    print("|---" * (len(LEVELS) + 1) + "|")
    for name in cases:
        cells = []
        for j in range(len(LEVELS)):
            a = np.array(res[(name, j)])
            cells.append(f"{a[:, 0].mean():.3f} / {a[:, 1].mean():.4f}; {a[:, 2].mean():.3f} / "
                         f"{a[:, 3].max():.2f} / {a[:, 4].max():.2f}")
        print(f"| {name} | " + " | ".join(cells) + " |")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--part", choices=("denoise", "scale", "ladder", "canny"), required=True)
    ap.add_argument("--split", default="train")
    ap.add_argument("--n", type=int, default=8)
    ap.add_argument("--variants", default="relmax,fixed,ng3,ng5,ng8,mauto,median")
    args = ap.parse_args(argv)
    files = sorted((args.data / "images" / "BSDS500_images" / args.split).glob("*.jpg"))
    files = files[: args.n]
    crfs = pick_crfs(len(files), 99)
    print(f"{len(files)} BSDS500 {args.split} images, true NLF")
    if args.part == "scale":
        factors = (0.5, 0.75, 1.0, 1.5, 2.0)
        modes = ("input", "residual")
        res = {(m, k): np.zeros((len(LEVELS), len(files))) for m in modes for k in factors}
        for i, j, clean, noisy, tn in _noisy_cases(files, crfs):
            for k in factors:
                nl = NLF(tn.intensity, tn.sigma * k, tn.valid, channels=tn.channels,
                         method="scaled")
                for m in modes:
                    res[(m, k)][j, i] = quality(
                        clean, denoise_bilateral(noisy, nl, range_noise=m))[0]
        print("| range_noise | NLF × | " + " | ".join(f"L{j + 1}" for j in range(len(LEVELS)))
              + " |")
        print("|---" * (len(LEVELS) + 2) + "|")
        for m in modes:
            for k in factors:
                print(f"| {m} | {k} | "
                      + " | ".join(f"{x:.2f}" for x in res[(m, k)].mean(1)) + " |")
        return 0
    if args.part == "ladder":
        return _ladder(files, crfs)
    if args.part == "denoise":
        cases = {
            "eq. 14 only": None,
            "input σn ×1.95, vst": {"method": "vst", "range_noise": "input"},
            "input σn ×1.95, exact": {"method": "exact", "range_noise": "input"},
            "residual σ ×1.95, exact": {"method": "exact", "range_noise": "residual"},
            "residual σ ×1.95, anchored (default)": {},
            "residual σ ×1.0, exact": {"method": "exact", "range_noise": "residual",
                                        "range_scale": 1.0},
        }
        res = {k: np.zeros((len(LEVELS), len(files), 2)) for k in cases}
        for i, j, clean, noisy, tn in _noisy_cases(files, crfs):
            for k, kw in cases.items():
                out = (np.clip(wiener_shrink(noisy, tn, 9), 0, 1).astype(np.float64)
                       if kw is None else denoise_bilateral(noisy, tn, **kw))
                res[k][j, i] = quality(clean, out)
        print("| case | " + " | ".join(f"L{j + 1}" for j in range(len(LEVELS))) + " |")
        print("|---" * (len(LEVELS) + 1) + "|")
        for k, v in res.items():
            m = v.mean(1)
            print(f"| {k} | " + " | ".join(f"{p:.2f} / {q:.3f}" for p, q in m) + " |")
        return 0
    g0, sg = _scales()
    print(f"G0 (max smoothed gradient of a unit step) = {g0:.4f}; noise-gradient std per unit "
          f"σ = {sg:.4f}")
    names = args.variants.split(",")
    F = {(v, ref): np.zeros((len(LEVELS), len(files))) for v in names for ref in ("own", "A")}
    dens = {v: [] for v in names}
    for i, (fn, row) in enumerate(zip(files, crfs, strict=True)):
        clean = read_rgb(fn)
        ref_a = detect_edges(clean, 0.0)
        own = {v: _variant(v, clean, 0.0, g0, sg) for v in names}
        for v in names:
            dens[v].append(own[v].mean())
        for j, (ss, sc) in enumerate(LEVELS):
            noisy = simulate_noise(clean, crf=row, sigma_s=ss, sigma_c=sc, rng=5000 + 10 * i + j)
            sb = average_noise(noisy, true_nlf(row, ss, sc))
            for v in names:
                e = _variant(v, noisy, sb, g0, sg)
                F[(v, "own")][j, i] = fmeasure(e, own[v], 2.0)[0]
                F[(v, "A")][j, i] = fmeasure(e, ref_a, 2.0)[0]
    for ref in ("own", "A"):
        print(f"\nreference {ref}\n| variant | clean edge density | "
              + " | ".join(f"L{j + 1}" for j in range(len(LEVELS))) + " | max − min |")
        print("|---" * (len(LEVELS) + 3) + "|")
        for v in names:
            m = F[(v, ref)].mean(1)
            print(f"| {v} | {np.mean(dens[v]):.3f} | " + " | ".join(f"{x:.3f}" for x in m)
                  + f" | {np.ptp(m):.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
