"""The estimator on grain-free clean sources (multi-frame means), against skimage.

Clean sources (:mod:`lab.clean`: multi-frame means area-downsampled ``--factor`` ×,
float) through the simulated camera (crf row 59, RGGB mosaic + bilinear demosaic,
8-bit) at the issue's levels σs / σc 0.005/0.001, 0.01/0.002, 0.02/0.005, 0.04/0.01,
0.06/0.02, 0.10/0.04, 0.16/0.06.  Truth: the noise of the delivered file, the camera's
:func:`camnoise.model.simulate.true_nlf` with the 8-bit rounding of a continuous clean
value added, √(τ² + Δ²/12), Δ = 1/255, and the source's own floor (its ``total``,
:mod:`lab.clean`: the noise its frame mean and its rounding leave, which the file
carries as noise) in quadrature (``--no-floor`` leaves it out; ``--truth camera``
leaves the rounding and the floor out; ``--truth stack`` is the std of the 8-bit output
of flat fields, rounding measured, indexed by its mean, as a stack of the files or a
real pair measures it, instead of by the clean intensity f(L): at high noise the mean
sits below f(L) toward white, E f(L + n) < f(L), so the two differ there).

Per source and level: ``mid`` = median of estimate/true over the bins of I in
[0.375, 0.625) and the three channels, ``bright`` the same over [0.75, 0.875); the
table gives the median over sources and their range (``bright, content``: over the
sources with ≥ 5 % of their pixels in the bright band); skimage ``estimate_sigma`` (one σ
per channel) in the same run, against the truth's mean over the mid bins.  ``--table1``
adds the paper's Table-1 error (σs 0.10, σc 0.04; RMS and max over all 256 bins
against ``true_nlf``, mean over sources); ``--floors`` the sources' own floors
(:mod:`lab.clean`, and the estimator's and skimage's reading of each clean source).

    python tools/eval_clean.py                         # scoring half (Nam), native 256×256
    python tools/eval_clean.py --set cc60              # fitting half (CC60's three DSLRs)
    python tools/eval_clean.py --layout tile --table1  # mirror-tiled to 768×512
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab.clean import LAYOUTS, SETS, clean_sources
from lab.files import write_json
from lab.peers import available_peers
from lab.protocols import DEFAULT_DATA, keywords

import camnoise
from camnoise.model.simulate import simulate_noise, true_nlf
from camnoise.nlf import bin_centers

LEVELS = ((0.005, 0.001), (0.01, 0.002), (0.02, 0.005), (0.04, 0.01), (0.06, 0.02),
          (0.10, 0.04), (0.16, 0.06))
"""The issue's (σs, σc) levels; true σ at I = 0.5: 1.1, 2.2, 4.6, 9.2, 15, 26, 39 DN."""
CRF = 59
MID = (0.375, 0.625)
BRIGHT = (0.75, 0.875)
BRIGHT_CONTENT = 0.05
"""``bright, content``: the sources with at least this fraction of their clean pixels in
the bright band (elsewhere the curve there is extrapolated)."""
DN = 255.0


def band(lo_hi: tuple[float, float]) -> np.ndarray:
    x = bin_centers()
    return (x >= lo_hi[0]) & (x < lo_hi[1])


def file_truth(ss: float, sc: float, how: str, floor_dn: float = 0.0) -> np.ndarray:
    """The truth of ``how`` (C, 256), with a source floor of ``floor_dn`` in quadrature."""
    if how == "stack":
        return np.sqrt(stack_truth(ss, sc, quantize=8) ** 2 + (floor_dn / DN) ** 2)
    t = true_nlf(CRF, ss, sc, demosaic=True).sigma
    return t if how == "camera" else np.sqrt(t**2 + 1.0 / (12 * DN**2) + (floor_dn / DN) ** 2)


def stack_truth(ss: float, sc: float, *, rows: int = 8, cols: int = 2048,
                quantize: int | None = None) -> np.ndarray:
    """σ of the simulated camera against the mean of its output (flat fields).

    ``quantize`` 8: the output rounded to 8 bits (the rounding measured, not modelled).

    One strip of ``rows`` × ``cols`` per bin centre (the demosaic's rows at a strip's
    edge are left out); σ and mean per strip and channel, σ interpolated at the bin
    centres over the means.
    """
    x = bin_centers()
    clean = np.repeat(x, rows)[:, None, None] * np.ones((1, cols, 3))
    out = simulate_noise(clean, crf=CRF, sigma_s=ss, sigma_c=sc, demosaic=True,
                         quantize=quantize, rng=12345).reshape(x.size, rows, cols, 3)[:, 2:-2]
    if quantize:
        out = np.rint(out * (2**quantize - 1)) / (2**quantize - 1)
    mean, sd = out.mean(axis=(1, 2)), out.std(axis=(1, 2))
    return np.stack([np.interp(x, mean[:, c], sd[:, c]) for c in range(3)])


def noisy_image(clean: np.ndarray, ss: float, sc: float, seed: int) -> np.ndarray:
    out = simulate_noise(clean, crf=CRF, sigma_s=ss, sigma_c=sc, demosaic=True, quantize=8,
                         rng=seed)
    return np.rint(out * DN).astype(np.uint8)


def run_level(sources: list, ss: float, sc: float, *, seed: int, options: object,
              peers: dict, truth_how: str, floor: bool = True) -> dict:
    base = file_truth(ss, sc, truth_how)
    mid, bright = band(MID), band(BRIGHT)
    rows, times = [], []
    for k, s in enumerate(sources):
        f_dn = s.floor["total"] if floor and truth_how != "camera" else 0.0
        truth = np.sqrt(base**2 + (f_dn / DN) ** 2)
        img = noisy_image(s.image, ss, sc, seed * 100_000 + k)
        t = time.perf_counter()
        est = camnoise.estimate_nlf(img, options=options)
        times.append(time.perf_counter() - t)
        r = est.sigma / truth
        content = float(np.mean((s.image >= BRIGHT[0]) & (s.image < BRIGHT[1])))
        row = {"name": s.name, "mid": float(np.median(r[:, mid])),
               "bright": float(np.median(r[:, bright])), "bright_content": content,
               "bright_valid": float(np.mean(np.asarray(est.valid)[:, bright])),
               "profile": np.median(r.reshape(r.shape[0], 16, 16), axis=(0, 2)).tolist()}
        for name, fn in peers.items():
            p = fn(img)
            row[name] = float(np.median(p.sigma[:, 0] / truth[:, mid].mean(axis=1)))
        rows.append(row)
    return {"sigma_s": ss, "sigma_c": sc, "truth_mid_dn": float(base[:, mid].mean() * DN),
            "time_median_s": float(np.median(times)), "sources": rows}


def summary(values: list[float]) -> str:
    v = np.asarray(values)
    return f"{np.median(v):5.3f} ({v.min():.2f}–{v.max():.2f})"


def worst(values: list[float]) -> float:
    v = np.asarray(values)
    return float(v[np.argmax(np.abs(np.log(v)))])


def table1(sources: list, *, seed: int, options: object) -> dict:
    truth = true_nlf(CRF, 0.10, 0.04, demosaic=True).sigma
    rms, mx = [], []
    for k, s in enumerate(sources):
        est = camnoise.estimate_nlf(noisy_image(s.image, 0.10, 0.04, seed * 1000 + k),
                                    options=options)
        d = est.sigma - truth
        rms.append(float(np.sqrt(np.mean(d**2, axis=1)).mean()))
        mx.append(float(np.max(np.abs(d), axis=1).mean()))
    return {"rms_mean": float(np.mean(rms)), "rms_std": float(np.std(rms)),
            "max_mean": float(np.mean(mx)), "max_std": float(np.std(mx)), "rms": rms, "max": mx}


def floors(sources: list, peers: dict) -> list[dict]:
    out = []
    for s in sources:
        img = np.clip(s.image, 0.0, 1.0)
        est = camnoise.estimate_nlf(img)
        row = {"name": s.name, **s.floor,
               "estimator_dn": float(np.median(est.sigma[:, band(MID)]) * DN)}
        for name, fn in peers.items():
            row[f"{name}_dn"] = float(np.median(fn(img).sigma[:, 0]) * DN)
        out.append(row)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--set", default="nam", choices=SETS,
                    help="nam (scoring half, default), cc60 (fitting half) or all")
    ap.add_argument("--factor", type=int, default=2, help="area downsampling (>= 2)")
    ap.add_argument("--layout", default="native", choices=LAYOUTS,
                    help="native, tile (mirror-tiled to 768x512), upsample (bicubic) or "
                         "mosaic (six sources on a 2x3 grid)")
    ap.add_argument("-n", type=int, default=0, help="at most this many sources (0: all)")
    ap.add_argument("--levels", default="all", help="'all' or indices into the levels, e.g. 2,6")
    ap.add_argument("--seed", type=int, default=26)
    ap.add_argument("--kw", default="", help="EstimateOptions fields, e.g. block_sizes=(8,16)")
    ap.add_argument("--peers", default="skimage", help="comma-separated peers, or 'none'")
    ap.add_argument("--truth", default="file", choices=("file", "camera", "stack"),
                    help="file: rounding and the source floor included (default); camera: "
                         "true_nlf alone; stack: 8-bit flat fields' std by their mean")
    ap.add_argument("--no-floor", action="store_true",
                    help="leave the source's own floor out of the truth")
    ap.add_argument("--table1", action="store_true", help="also Table 1 (σs 0.10, σc 0.04)")
    ap.add_argument("--floors", action="store_true", help="also each source's own floor")
    ap.add_argument("--profile", action="store_true",
                    help="also the median ratio per 1/16 intensity band")
    ap.add_argument("--per-source", action="store_true", help="print every source's ratios")
    ap.add_argument("--json", type=Path, help="write the results here (atomically)")
    a = ap.parse_args(argv)

    sources = clean_sources(a.data, a.set, factor=a.factor, how=a.layout)
    if a.n:
        sources = sources[: a.n]
    options = camnoise.EstimateOptions(**keywords(a.kw))
    peers = {} if a.peers == "none" else available_peers(a.peers.split(","))
    levels = LEVELS if a.levels == "all" else [LEVELS[int(i)] for i in a.levels.split(",")]
    shape = sources[0].image.shape
    print(f"{len(sources)} clean sources ({a.set}, {a.factor}x area mean, {a.layout}, "
          f"{shape[0]}x{shape[1]}), crf {CRF}, demosaic, 8-bit, truth {a.truth}"
          f"{'' if a.no_floor or a.truth == 'camera' else ' + source floor'}, "
          f"options {a.kw or 'default'}")
    doc: dict = {"set": a.set, "factor": a.factor, "layout": a.layout, "kw": a.kw,
                 "truth": a.truth, "sources": [s.name for s in sources], "levels": []}
    if a.floors:
        fl = floors(sources, peers)
        doc["floors"] = fl
        keys = [k for k in fl[0] if k != "name"]
        print("floors (DN), median (range): " + "; ".join(
            f"{k} {summary([r[k] for r in fl])}" for k in keys))
    head = (f"{'σs':>5} {'σc':>6} {'true':>5} | {'mid':^19} | {'bright':^19} | "
            f"{'bright, content':^19} | worst  ")
    head += "".join(f" | {p[:7]:>7}" for p in peers)
    print(head + " | t_med", flush=True)
    for ss, sc in levels:
        r = run_level(sources, ss, sc, seed=a.seed, options=options, peers=peers,
                      truth_how=a.truth, floor=not a.no_floor)
        doc["levels"].append(r)
        rows = r["sources"]
        mids, brights = [x["mid"] for x in rows], [x["bright"] for x in rows]
        lit = [x["bright"] for x in rows if x["bright_content"] >= BRIGHT_CONTENT]
        line = (f"{ss:5.3f} {sc:6.3f} {r['truth_mid_dn']:5.1f} | {summary(mids)} | "
                f"{summary(brights)} | {summary(lit) if lit else '':^19} | "
                f"{worst(mids + brights):5.2f}")
        line += "".join(f" | {np.median([x[p] for x in rows]):7.2f}" for p in peers)
        print(line + f" | {r['time_median_s']:.3f}", flush=True)
        if a.profile:
            prof = np.median([x["profile"] for x in rows], axis=0)
            print("   profile /16: " + " ".join(f"{v:.2f}" for v in prof))
        if a.per_source:
            for x in rows:
                print(f"     {x['name']:<40} mid {x['mid']:.3f} bright {x['bright']:.3f}"
                      f" (valid {x['bright_valid']:.2f})")
    if a.table1:
        t1 = table1(sources, seed=a.seed, options=options)
        doc["table1"] = t1
        print(f"Table 1 on the clean sources: RMS {t1['rms_mean']:.4f} ± {t1['rms_std']:.4f}, "
              f"max {t1['max_mean']:.4f} ± {t1['max_std']:.4f}")
    write_json(a.json, doc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
