"""The single-image estimator at everyday low noise, against the two peers.

Clean images through the simulated camera (:func:`camnoise.model.simulate.simulate_noise`,
crf row 59 by default) at σs ∈ {0.005, 0.01, 0.02, 0.04} × σc ∈ {0.001, 0.002,
0.005, 0.01}, 8-bit and 16-bit output, RGGB mosaic + bilinear demosaic ("dem") and
white noise ("white").  Truth: the noise of the delivered file.
:func:`camnoise.model.simulate.true_nlf` is the camera's noise before its output is
rounded; at 8 bits the rounding is added exactly (:func:`rounded_sigma`: the
simulator's clean values lie on the 8-bit grid, so the delivered value is the clean
one plus the noise rounded to whole DN; ≈ √(σ² + Δ²/12) for σ ≳ Δ/2), at 16 bits
it is negligible.  This is the NLF the estimator reports by default
(``EstimateOptions.remove_quantization=False``) and what the real-pair ground
truth measures (``docs/single-image-estimator.md``, "Quantized data").

Per cell and method: ``ratio`` = median over images of the image's median
estimate/true over its valid bins, ``relRMS`` = root mean square over images
of the image's relative RMS over valid bins, ``worst`` = the image ratio
farthest from 1 (as a factor).  Peers run on the same noisy images in the same
run: skimage ``estimate_sigma`` (one σ per channel: compared with the truth's
mean over the peer's valid intensities) and the Colom–Buades ``ponomarenko``
curve (compared bin by bin over its valid bins); a missing peer is skipped
with a message.

    python tools/eval_low_noise.py --images train -n 8 --quick      # tuning
    python tools/eval_low_noise.py --images cbsd68+mcmaster -n 24   # the bar figures

``--downsample 2`` is a diagnostic, not the bar's protocol: the clean images are first
averaged over 2×2 pixels, which halves the σ of their own noise and texture, to tell
the estimator's error from the images' floor.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab.files import write_json
from lab.peers import available_peers
from lab.protocols import DEFAULT_DATA, keywords, read_rgb

import camnoise
from camnoise.model.simulate import simulate_noise, true_nlf

SIGMA_S = (0.005, 0.01, 0.02, 0.04)
SIGMA_C = (0.001, 0.002, 0.005, 0.01)
QUICK = ((0.005, 0.001), (0.01, 0.002), (0.02, 0.005), (0.04, 0.01))
"""``--quick``: the diagonal of the grid."""


def image_files(data: Path, which: str, n: int, seed: int) -> list[Path]:
    """``n`` images: BSDS500 ``train`` (seeded choice), or CBSD68 and McMaster alternating."""
    root = data / "images"
    rng = np.random.default_rng(seed)
    if which == "train":
        files = sorted((root / "BSDS500_images" / "train").glob("*.jpg"))
        if not files:
            msg = f"no BSDS500 train images under {root}"
            raise SystemExit(msg)
        return [files[i] for i in rng.permutation(len(files))[:n]]
    if which != "cbsd68+mcmaster":
        msg = f"--images must be train or cbsd68+mcmaster, got {which!r}"
        raise SystemExit(msg)
    a = sorted((root / "CBSD68").glob("*.png"))
    b = sorted((root / "McMaster").glob("*.tif"))
    a = [a[i] for i in rng.permutation(len(a))]
    b = [b[i] for i in rng.permutation(len(b))]
    out: list[Path] = []
    while len(out) < n and (a or b):
        for lst in (a, b):
            if lst and len(out) < n:
                out.append(lst.pop(0))
    if not out:
        msg = f"no images for {which!r} under {root}"
        raise SystemExit(msg)
    return out


def area_downsample(im: np.ndarray, f: int) -> np.ndarray:
    """Mean over f×f pixel cells of a uint8 image (its own noise variance falls by about f²).

    The result is rounded back to uint8 like the clean images it replaces.
    """
    h, w = (im.shape[0] // f) * f, (im.shape[1] // f) * f
    m = im[:h, :w].reshape(h // f, f, w // f, f, -1).mean(axis=(1, 3))
    return np.rint(m).astype(np.uint8)


def rounded_sigma(sigma: np.ndarray, step: float) -> np.ndarray:
    """Std of ``step · round(n / step)`` for ``n ~ N(0, σ²)``: noise rounded on a grid.

    Exact sum over the grid cells (|k| ≤ 60 cells, beyond which the mass is nil
    for σ ≤ 10 steps; larger σ use σ² + step²/12).
    """
    from scipy.special import ndtr

    s = np.maximum(np.asarray(sigma, dtype=np.float64), 1e-12) / step
    k = np.arange(-60, 61, dtype=np.float64)
    z = s[..., None]
    p = ndtr((k + 0.5) / z) - ndtr((k - 0.5) / z)
    var = np.sum(p * k**2, axis=-1)
    var = np.where(s > 10, s**2 + 1 / 12, var)
    return np.sqrt(var) * step


def _curve_errors(sigma: np.ndarray, valid: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """(median ratio, relative RMS) of a curve over its valid bins."""
    v = valid & (truth > 0)
    if not v.any():
        return float("nan"), float("nan")
    r = sigma[v] / truth[v]
    return float(np.median(r)), float(np.sqrt(np.mean((r - 1.0) ** 2)))


def _flat_errors(sigma: np.ndarray, valid: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """(median ratio, relative RMS) of one σ per channel against the truth's mean σ."""
    rs = []
    for c in range(sigma.shape[0]):
        v = valid[c] if valid[c].any() else np.ones_like(valid[c])
        rs.append(float(sigma[c, 0]) / float(truth[c][v].mean()))
    r = np.asarray(rs)
    return float(np.median(r)), float(np.sqrt(np.mean((r - 1.0) ** 2)))


def run_cell(
    clean: list[np.ndarray], names: list[str], *, crf: int, sigma_s: float, sigma_c: float,
    demosaic: bool, bits: int, seed: int, options: object, peers: dict,
) -> dict:
    truth = true_nlf(crf, sigma_s, sigma_c, demosaic=demosaic, n_channels=3).sigma
    scored = np.ones(truth.shape, dtype=bool)
    if bits == 8:
        # below half a step the rounding of on-grid clean values removes the noise
        # (the file's σ falls towards 0 there): those bins are not scored
        scored = truth >= 0.5 / 255
        truth = rounded_sigma(truth, 1 / 255)
    scale = 255 if bits == 8 else 65535
    dtype = np.uint8 if bits == 8 else np.uint16
    res: dict[str, dict[str, list[float]]] = {
        m: {"ratio": [], "rel": []} for m in ("camnoise", *peers)
    }
    times = []
    for k, im in enumerate(clean):
        noisy = simulate_noise(im, crf=crf, sigma_s=sigma_s, sigma_c=sigma_c,
                               demosaic=demosaic, quantize=bits, rng=seed * 100_000 + k)
        img = np.rint(noisy * scale).astype(dtype)
        t = time.perf_counter()
        est = camnoise.estimate_nlf(img, options=options)
        times.append(time.perf_counter() - t)
        r, e = _curve_errors(est.sigma, np.asarray(est.valid) & scored, truth)
        res["camnoise"]["ratio"].append(r)
        res["camnoise"]["rel"].append(e)
        for name, fn in peers.items():
            p = fn(img)
            if name == "skimage":
                r, e = _flat_errors(p.sigma, np.asarray(p.valid) & scored, truth)
            else:
                r, e = _curve_errors(p.sigma, np.asarray(p.valid) & scored, truth)
            res[name]["ratio"].append(r)
            res[name]["rel"].append(e)
    out = {"sigma_s": sigma_s, "sigma_c": sigma_c, "demosaic": demosaic, "bits": bits,
           "scored_fraction": float(scored.mean()),
           "truth_mean": float(truth.mean()), "time_median_s": float(np.median(times))}
    for m, d in res.items():
        ratio = np.asarray(d["ratio"])
        rel = np.asarray(d["rel"])
        ok = np.isfinite(ratio) & np.isfinite(rel)
        if not ok.any():
            out[m] = {"ratio": float("nan"), "rel_rms": float("nan"), "worst": float("nan"),
                      "worst_image": "", "failed": int((~ok).sum())}
            continue
        lr = np.abs(np.log(ratio[ok]))
        iw = int(np.argmax(lr))
        out[m] = {
            "ratio": float(np.median(ratio[ok])),
            "rel_rms": float(np.sqrt(np.mean(rel[ok] ** 2))),
            "worst": float(ratio[ok][iw]),
            "worst_image": [n for n, g in zip(names, ok, strict=True) if g][iw],
            "failed": int((~ok).sum()),
            "per_image_ratio": [float(v) for v in ratio],
        }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--images", default="train", help="train | cbsd68+mcmaster")
    ap.add_argument("-n", type=int, default=20, help="number of images (default 20)")
    ap.add_argument("--seed", type=int, default=5, help="image choice and noise seed")
    ap.add_argument("--crf", type=int, default=59, help="0-based DoRF row (default 59)")
    ap.add_argument("--quick", action="store_true", help="only the diagonal of the grid")
    ap.add_argument("--bits", default="8,16", help="output bit depths, e.g. 8 or 8,16")
    ap.add_argument("--modes", default="dem,white", help="dem, white or both")
    ap.add_argument("--peers", default="skimage,ponomarenko",
                    help="comma-separated peers, or 'none'")
    ap.add_argument("--kw", default="", help="EstimateOptions fields, e.g. fit_order=1")
    ap.add_argument("--json", type=Path, help="write the results here (atomically)")
    ap.add_argument("--downsample", type=int, default=1,
                    help="diagonal only: average the clean images over f×f pixels first "
                         "(halves their own noise at f=2); not the bar's protocol")
    a = ap.parse_args(argv)

    files = image_files(a.data, a.images, a.n, a.seed)
    clean = [read_rgb(f) for f in files]
    if a.downsample > 1:
        clean = [area_downsample(im, a.downsample) for im in clean]
    names = [f.name for f in files]
    options = camnoise.EstimateOptions(**keywords(a.kw))
    peers = {} if a.peers == "none" else available_peers(a.peers.split(","))
    cells = QUICK if a.quick else tuple((s, c) for s in SIGMA_S for c in SIGMA_C)
    bits = [int(b) for b in a.bits.split(",")]
    modes = [m == "dem" for m in a.modes.split(",")]
    print(f"{len(files)} images ({a.images}), crf {a.crf}, options {a.kw or 'default'}"
          + (f", DIAGNOSTIC: clean images averaged over {a.downsample}×{a.downsample} px"
             if a.downsample > 1 else ""))
    head = (f"{'σs':>6} {'σc':>6} {'mode':>5} {'bit':>3} {'σ̄ true':>7}"
            " | camnoise ratio relRMS worst")
    for p in peers:
        head += f" | {p[:5]} ratio relRMS"
    print(head, flush=True)
    out = []
    for bit in bits:
        for dem in modes:
            for ss, sc in cells:
                r = run_cell(clean, names, crf=a.crf, sigma_s=ss, sigma_c=sc, demosaic=dem,
                             bits=bit, seed=a.seed, options=options, peers=peers)
                out.append(r)
                c = r["camnoise"]
                line = (f"{ss:6.3f} {sc:6.3f} {'dem' if dem else 'white':>5} {bit:3d} "
                        f"{r['truth_mean']:7.4f} |       {c['ratio']:5.2f} {c['rel_rms']:6.1%}"
                        f" {c['worst']:5.2f}")
                for p in peers:
                    line += f" |       {r[p]['ratio']:5.2f} {r[p]['rel_rms']:6.1%}"
                print(line, flush=True)
    cam = [r["camnoise"] for r in out]
    ratios = np.array([c["ratio"] for c in cam])
    rels = np.array([c["rel_rms"] for c in cam])
    print(f"cells {len(cam)}: ratio in [0.90, 1.10] {int(np.sum(np.abs(ratios - 1) <= 0.10))}"
          f", relRMS <= 15 % {int(np.sum(rels <= 0.15))}; median ratio {np.median(ratios):.3f}"
          f", median relRMS {np.median(rels):.1%}, worst cell ratio "
          f"{ratios[np.argmax(np.abs(np.log(ratios)))]:.2f}, max relRMS {rels.max():.1%}")
    for p in peers:
        beat = [r["camnoise"]["rel_rms"] < r[p]["rel_rms"] for r in out if not r["demosaic"]]
        if beat:
            print(f"white cells where camnoise beats {p}: {sum(beat)} of {len(beat)}")
    write_json(a.json, {"images": names, "kw": a.kw, "crf": a.crf, "cells": out})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
