"""Today's estimator on processed noise: the simulator grid and the real pairs by camera.

Two modes, one protocol (DESIGN.md "How the bars are measured", real pairs):
truth = σ per intensity bin of (noisy − mean), 32 bins, bins with ≥ 300 pixels;
the 256-bin estimate is rebinned to 32 by averaging; relative error = the
pixel-count-weighted mean of |est − gt| / gt over the truth bins; median over
images.  Band figures: the fraction of truth bins inside the 90 % posterior
band (``camnoise.sample_posterior``, rebinned the same way) and the band's
median relative width (upper − lower) / gt over those bins.

  --sim   clean BSDS500 images (``--split train`` for tuning, ``--split val``
          = CBSD68 for validation) rendered through the processing simulator
          (``tools/lab/processing.py``) over a grid of settings (demosaic ×
          colour matrix × denoise × sharpen × JPEG quality); the truth is
          measured from ``--n-frames`` renders of the same scene.  Each image
          gets one random camera (saturated DoRF curve, σs, σc of real sensors
          at high ISO: 2-8 DN at mid grey), the same for every setting.
  --real  ``real_pairs/nam_cbdnet`` (25 pairs, camera unknown) and
          ``real_pairs/cc60_xu2018`` (54 pairs, camera and ISO in the names),
          figures split by camera.

Scored: the posterior median / MAP and band of ``camnoise.sample_posterior``
(the "blockmed" prototype once scored beside it was rejected:
tools/results/processing-simulator.md).

    python tools/eval_processing.py --sim --split train --n-images 8 --out sim.json
    python tools/eval_processing.py --real --out real.json

The fit of the processed-noise correction (camnoise.single.processed): dump per-case
features of ``estimate_nlf`` with the correction off (``--features FILE``, with --real,
--sim or --syn), then fit log(truth / envelope curve) per bin, cross-validated by
camera with the synthetic images as a fold (``--fit-correction FILE...``):

    python tools/eval_processing.py --real --features real.jsonl
    python tools/eval_processing.py --syn --features syn.jsonl     # coverage's 24 train cases
    python tools/eval_processing.py --sim --half-grid --features sim.jsonl
    python tools/eval_processing.py --fit-correction real.jsonl syn.jsonl --check sim.jsonl
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab.files import plain, write_json
from lab.processing import (
    TYPICAL_COLOR_MATRIX,
    ProcessingPipeline,
    measure_processed_truth,
    noise_field_stats,
    render_with_mean,
)
from lab.protocols import (
    DEFAULT_DATA,
    burst_cases,
    burst_mean,
    camera_of,
    class_of,
    coverage_cases,
    image_files,
    keywords,
    read_rgb,
    real_cases,
    real_pair_images,
)
from lab.signals import dispersion_excess, fine_gain_contrast, texture_noise_ratio

import camnoise
from camnoise.model.crf import load_crfs
from camnoise.single.processed import AREA_START, AREA_WIDTH, RHO_MAX, RHO_MIN

N_BINS = 32
MIN_COUNT = 300
LEVEL = 0.9


def _grid():
    """The simulator settings: a dozen cameras' worth of processing."""
    M = TYPICAL_COLOR_MATRIX
    wb = (2.0, 1.0, 1.6)
    rows = [
        {"demosaic": "bilinear"},
        {"demosaic": "ea"},
        {"demosaic": "vng"},
        {"demosaic": "ea", "color_matrix": M, "white_balance": wb},
        {"demosaic": "ea", "color_matrix": M, "white_balance": wb, "denoise": 0.3},
        {"demosaic": "ea", "color_matrix": M, "white_balance": wb, "denoise": 0.7},
        {"demosaic": "ea", "color_matrix": M, "white_balance": wb, "sharpen": 0.8},
        {"demosaic": "ea", "color_matrix": M, "white_balance": wb, "denoise": 0.5,
         "sharpen": 0.6},
        {"demosaic": "bilinear", "jpeg_quality": 95},
        {"demosaic": "ea", "color_matrix": M, "white_balance": wb, "jpeg_quality": 85},
        {"demosaic": "ea", "color_matrix": M, "white_balance": wb, "jpeg_quality": 70},
        {"demosaic": "ea", "color_matrix": M, "white_balance": wb, "denoise": 0.5,
         "sharpen": 0.6, "jpeg_quality": 90},
        {"demosaic": "vng", "color_matrix": M, "white_balance": wb, "denoise": 0.6,
         "sharpen": 0.8, "jpeg_quality": 80},
        {"demosaic": "ea", "color_matrix": M, "white_balance": wb, "denoise": 0.8,
         "jpeg_quality": 75},
    ]
    return rows


def _adaptive_grid():
    """Phone- and compact-like settings: edge-preserving denoisers, chroma denoising, local
    tone mapping, sharpening, JPEG at camera qualities (the spread of the real sets'
    measured flat/textured ratios 0.80-0.99 / 1.01-1.21: tools/results/real-cameras.md)."""
    M = TYPICAL_COLOR_MATRIX
    wb = (2.0, 1.0, 1.6)
    base = {"demosaic": "ea", "color_matrix": M, "white_balance": wb}
    return [
        {**base, "denoise": 0.8, "denoiser": "nlm", "jpeg_quality": 95},
        {**base, "denoise": 1.0, "denoiser": "nlm", "sharpen": 0.6, "jpeg_quality": 92},
        {**base, "denoise": 0.5, "chroma_denoise": 1.0, "denoiser": "nlm", "tone_mapping": 0.3,
         "sharpen": 0.5, "jpeg_quality": 90},
        {**base, "denoise": 0.8, "denoiser": "bilateral", "jpeg_quality": 92},
        {**base, "denoise": 0.8, "chroma_denoise": 1.0, "denoiser": "wavelet",
         "jpeg_quality": 90},
        {**base, "denoise": 0.6, "denoiser": "nlm", "tone_mapping": 0.5, "jpeg_quality": 85},
        {**base, "denoise": 0.8, "jpeg_quality": 90},
        {**base, "jpeg_quality": 92},
    ]


GRIDS = {"jpeg": _grid, "adaptive": _adaptive_grid}


# --------------------------------------------------------------------------- scoring
def _reb(a: np.ndarray) -> np.ndarray:
    return a.reshape(a.shape[0], N_BINS, -1).mean(axis=2)


def _figures(est: np.ndarray, lo: np.ndarray | None, hi: np.ndarray | None,
             gt: np.ndarray, cnt: np.ndarray) -> dict:
    ok = np.isfinite(gt) & (gt > 0)
    w = cnt[ok].astype(float)
    e = _reb(est)
    out = {"rel": float(np.sum(w * np.abs(e[ok] - gt[ok]) / gt[ok]) / np.sum(w)),
           "bias": float(np.sum(w * (e[ok] - gt[ok]) / gt[ok]) / np.sum(w)),
           "n_bins": int(ok.sum())}
    if lo is not None and hi is not None:
        L, H = _reb(lo), _reb(hi)
        out["inside"] = float(((gt[ok] >= L[ok]) & (gt[ok] <= H[ok])).mean())
        out["above"] = float((gt[ok] > H[ok]).mean())
        out["width"] = float(np.median((H[ok] - L[ok]) / gt[ok]))
    return out


GRID = ["jpeg"]
"""The simulator grid of ``--sim`` (``--grid``)."""

SAMPLER_KW: dict = {}
"""PosteriorOptions fields of every posterior (``--sampler-kw``)."""


def score(img8: np.ndarray, gt: np.ndarray, cnt: np.ndarray, seed: int) -> dict:
    """The posterior's figures on one image against its truth bins."""
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        post = camnoise.sample_posterior(img8, rng=seed, credibility=LEVEL,
                                         sampler=camnoise.PosteriorOptions(**SAMPLER_KW))
    rec: dict = {"seconds": time.perf_counter() - t0,
                 "warnings": sorted({type(w.message).__name__ for w in caught})}
    valid = _reb(post.map.valid.astype(float)) > 0.5
    ok = np.isfinite(gt) & (gt > 0)
    rec["valid_frac"] = float(valid[ok].mean())
    rec["today_map"] = _figures(post.map.sigma, None, None, gt, cnt)
    rec["today"] = _figures(post.median, post.lower, post.upper, gt, cnt)
    return rec


# --------------------------------------------------------------------------- correction fit
def features(img: np.ndarray, gt: np.ndarray, cnt: np.ndarray, seed: int) -> dict:
    """What the correction is fitted on: the uncorrected MAP at 32 bins and its areas."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        nlf = camnoise.estimate_nlf(img, rng=seed,
                                    options=camnoise.EstimateOptions(processed_noise=False))
    C = nlf.sigma.shape[0]
    return {"map": _reb(nlf.sigma).tolist(), "gt": np.asarray(gt).reshape(C, -1).tolist(),
            "cnt": np.asarray(cnt).reshape(C, -1).tolist(),
            "area": list(nlf.diagnostics["correlation_area"]),
            "dispersion": dispersion_excess(nlf),
            "texture_ratio": texture_noise_ratio(img) if np.ndim(img) == 3 else float("nan"),
            "gain_contrast": fine_gain_contrast(img),
            "shared": float(np.mean((nlf.confidence or {}).get("measures", {}).get(
                "shared", [np.nan])))}


def _design(rec: dict, start: float, width: float) -> np.ndarray:
    """Per (channel, bin) regressors of log(truth / envelope): w, w I, w I², w Δln A_c."""
    la = np.log(np.maximum(np.asarray(rec["area"], dtype=float), 1e-12))
    w = float(np.clip((np.log(np.mean(np.asarray(rec["area"], dtype=float))) - start)
                      / width, 0.0, 1.0))
    x = (np.arange(N_BINS) + 0.5) / N_BINS
    return np.array([np.stack([np.full(N_BINS, w), w * x, w * x * x,
                               np.full(N_BINS, w * (la[c] - la.mean()))], -1)
                     for c in range(la.size)])


def _l1_fit(X: np.ndarray, y: np.ndarray, wt: np.ndarray) -> np.ndarray:
    """Weighted least-absolute fit (iteratively reweighted least squares)."""
    b = np.zeros(X.shape[1])
    for _ in range(30):
        w = wt / np.maximum(np.abs(y - X @ b), 0.02)
        A = X * np.sqrt(w)[:, None]
        b = np.linalg.solve(A.T @ A, A.T @ (y * np.sqrt(w)))
    return b


def _corrected_error(rec: dict, b: np.ndarray, start: float, width: float) -> float:
    X = _design(rec, start, width)
    w = X[0, 0, 0]
    lr = np.clip(X @ b / max(w, 1e-12), RHO_MIN, RHO_MAX) * w if w > 0 else np.zeros(X.shape[:2])
    est = np.asarray(rec["map"]) * np.exp(lr)
    gt, cnt = np.asarray(rec["gt"], dtype=float), np.asarray(rec["cnt"], dtype=float)
    return _figures(np.repeat(est, 256 // N_BINS, axis=1), None, None, gt, cnt)["rel"]


def load_features(paths: list[Path]) -> list[dict]:
    """The records of ``--features`` files."""
    out = []
    for p in paths:
        out += [json.loads(x) for x in p.read_text().splitlines() if x.strip()]
    return out


def fit_correction(paths: list[Path], check: list[Path], start: float, width: float) -> dict:
    """Fit the correction on ``paths`` (folds: camera, or "synthetic"), score it out of fold."""
    return fit_correction_records(load_features(paths), load_features(check), start, width)


def fit_correction_records(recs: list[dict], chk: list[dict], start: float,
                           width: float) -> dict:
    """Fit the correction on feature records ``recs`` (folds: camera, or "synthetic"; a
    record with ``"fit": False`` is scored by class, never fitted on), score it out of
    fold and out of class, and score ``chk`` under the fit on every record."""
    scored = [r for r in recs if r.get("fit", True) is False]
    recs = [r for r in recs if r.get("fit", True) is not False]
    rows = []
    for r in recs:
        r["fold"] = camera_of(r) if r.get("set") else "synthetic"
        X = _design(r, start, width)
        gt, m = np.asarray(r["gt"], dtype=float), np.asarray(r["map"], dtype=float)
        cnt = np.asarray(r["cnt"], dtype=float)
        ok = np.isfinite(gt) & (gt > 0) & (m > 0)
        wt = np.where(ok, cnt, 0.0)
        wt = wt / max(wt.sum(), 1.0)  # each image counts once
        rows.append((X[ok], np.log(gt[ok] / m[ok]), wt[ok], r["fold"], class_of(r)))
    folds = sorted({r["fold"] for r in recs})

    def fit_without(drop) -> np.ndarray | None:
        sel = [x for x in rows if not drop(x)]
        X = np.concatenate([x[0] for x in sel])
        if np.linalg.matrix_rank(X * np.concatenate([x[2] for x in sel])[:, None]) < X.shape[1]:
            return None  # no processed case left to fit on
        return _l1_fit(X, np.concatenate([x[1] for x in sel]),
                       np.concatenate([x[2] for x in sel]))

    def fit(skip: str | None) -> np.ndarray:
        b = fit_without(lambda x: x[3] == skip)
        assert b is not None
        return b

    out: dict = {"coefficients": fit(None).tolist(), "area_start": start, "area_width": width}
    for f in folds:
        b = fit(f)
        held = [r for r in recs if r["fold"] == f]
        out[f] = {"n": len(held), "coefficients": b.tolist(),
                  "rel_uncorrected": float(np.median([_corrected_error(r, 0 * b, start, width)
                                                      for r in held])),
                  "rel_out_of_fold": float(np.median([_corrected_error(r, b, start, width)
                                                      for r in held]))}
    # leave one class out: fitted on the other classes, scored on this one, per camera
    for cls in sorted({class_of(r) for r in recs + scored}):
        b = fit_without(lambda x, cls=cls: x[4] == cls)
        held = [r for r in recs + scored if class_of(r) == cls]
        if b is None:
            out[f"class {cls}"] = {"n": len(held), "fitted": False}
            continue
        per_cam: dict[str, list[float]] = {}
        for r in held:
            per_cam.setdefault(camera_of(r) if r.get("set") else "synthetic", []).append(
                _corrected_error(r, b, start, width))
        out[f"class {cls}"] = {
            "n": len(held), "coefficients": b.tolist(),
            "rel_uncorrected": float(np.median([_corrected_error(r, 0 * b, start, width)
                                                for r in held])),
            "rel_out_of_class": float(np.median([e for v in per_cam.values() for e in v])),
            "cameras": {k: float(np.median(v)) for k, v in per_cam.items()}}
    if chk:
        b = np.asarray(out["coefficients"])
        out["check"] = {"n": len(chk),
                        "rel_uncorrected": float(np.median(
                            [_corrected_error(r, 0 * b, start, width) for r in chk])),
                        "rel_corrected": float(np.median(
                            [_corrected_error(r, b, start, width) for r in chk]))}
    return out


# --------------------------------------------------------------------------- cases
def sim_cases(data: Path, split: str, n_images: int, n_frames: int, seed: int,
              configs: list[int] | None, part: tuple[int, int] | None = None,
              half: bool = False):
    # this tool's "val" split is CBSD68 (held out from the BSDS500 train/test images)
    files = image_files(data, "cbsd68" if split == "val" else split)
    g = np.random.default_rng(seed)
    order = g.permutation(len(files))[:n_images]
    rows = load_crfs().saturated_rows
    grid = GRIDS[GRID[0]]()
    picks = range(len(grid)) if configs is None else configs
    for k, i in enumerate(order):
        cam = {"crf": int(g.choice(rows)), "sigma_s": float(g.uniform(0.01, 0.05)),
               "sigma_c": float(g.uniform(0.001, 0.006))}
        if part is not None and k % part[1] != part[0]:
            continue
        clean = read_rgb(files[i])
        for j in picks:
            if half and j % 2 != k % 2:
                continue
            p = ProcessingPipeline(**cam, **grid[j])
            t0 = time.perf_counter()
            frame, truth = measure_processed_truth(
                clean, pipeline=p, n_frames=n_frames, n_bins=N_BINS, min_count=MIN_COUNT,
                rng=seed * 100003 + k * 101 + j)
            yield ({"image": files[i].stem, "config": j, "label": p.label(), **cam,
                    "truth_seconds": time.perf_counter() - t0,
                    "gt_median_dn": float(255 * np.nanmedian(truth.sigma))},
                   frame, truth.sigma, truth.count)


# --------------------------------------------------------------------------- tables
def _summary(recs: list[dict]) -> dict:
    out: dict = {"n": len(recs),
                 "valid_frac": float(np.median([r["valid_frac"] for r in recs]))}
    for key in ("today", "today_map"):
        if key in recs[0]:
            rs = [r[key] for r in recs]
            d = {"rel": float(np.median([x["rel"] for x in rs])),
                 "bias": float(np.median([x["bias"] for x in rs]))}
            if "inside" in rs[0]:
                n = np.array([x["n_bins"] for x in rs], dtype=float)
                d["inside_pooled"] = float(np.sum(n * [x["inside"] for x in rs]) / n.sum())
                d["inside_median"] = float(np.median([x["inside"] for x in rs]))
                d["above_pooled"] = float(np.sum(n * [x["above"] for x in rs]) / n.sum())
                d["width"] = float(np.median([x["width"] for x in rs]))
            out[key] = d
    return out


def _print_table(groups: dict[str, list[dict]], title: str) -> str:
    lines = [f"### {title}", "",
             "| group | n | valid | MAP rel | median rel | bias | in 90 % band | above | width |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, recs in groups.items():
        s = _summary(recs)
        t, tm = s.get("today", {}), s.get("today_map", {})
        row = (f"| {name} | {s['n']} | {s['valid_frac']:.2f} | {tm.get('rel', np.nan):.3f} | "
               f"{t.get('rel', np.nan):.3f} | {t.get('bias', np.nan):+.3f} | "
               f"{t.get('inside_pooled', np.nan):.2f} | {t.get('above_pooled', np.nan):.2f} | "
               f"{t.get('width', np.nan):.2f} |")
        lines.append(row)
    lines.append("")
    txt = "\n".join(lines)
    print(txt, flush=True)
    return txt


def _keep(records: list[dict], jsonl: Path | None, meta: dict, scores: dict) -> dict:
    """One case's record (its meta and scores), kept in ``records`` and appended to ``jsonl``."""
    rec = {**meta, **scores}
    records.append(rec)
    _append(jsonl, rec)
    return rec


def _scores_text(rec: dict) -> str:
    t = rec.get("today", {})
    return f"rel {t.get('rel', np.nan):.3f} in {t.get('inside', np.nan):.2f}"


def _append(path: Path | None, rec: dict) -> None:
    if path is None:
        return
    with open(path, "a") as fh:
        fh.write(json.dumps(plain(rec)) + "\n")


def tables_from_jsonl(path: Path) -> None:
    """Print the tables of a (possibly partial) --jsonl run."""
    records, seen = [], set()
    for line in path.read_text().splitlines():
        r = json.loads(line) if line.strip() else None
        key = None if r is None else (r.get("image"), r.get("config"), r.get("name"))
        if r is not None and key not in seen:  # concatenated slices may overlap
            seen.add(key)
            records.append(r)
    if "config" in records[0]:
        _print_sim_tables(records, f"simulator, {len({r['image'] for r in records})} images")
    else:
        _print_real_tables(records)


def _print_sim_tables(records: list[dict], title: str) -> None:
    """Simulator records: one row per processing setting, then all of them."""
    groups: dict[str, list[dict]] = {}
    for r in records:
        groups.setdefault(f"{r['config']:02d} {r['label']}", []).append(r)
    groups = dict(sorted(groups.items()))
    groups["all settings"] = records
    _print_table(groups, title)


def _print_real_tables(records: list[dict]) -> None:
    """Real-pair records: one row per camera, then the cc60 cameras, then all."""
    groups: dict[str, list[dict]] = {}
    for r in sorted(records, key=lambda r: (class_of(r), r["camera"])):
        groups.setdefault(f"{class_of(r)}: {r['camera']}", []).append(r)
    for body in sorted({camera_of(r) for r in records}):
        groups[f"body {body}"] = [r for r in records if camera_of(r) == body]
    for name in ("nam", "cc60", "sidd"):
        groups[f"set {name}"] = [r for r in records if r["set"] == name]
    for cls in sorted({class_of(r) for r in records}):
        groups[f"class {cls}"] = [r for r in records if class_of(r) == cls]
    groups["all"] = records
    _print_table({k: v for k, v in groups.items() if v}, "real pairs by camera and class")


# --------------------------------------------------------------------------- noise fields
def noise_fields(a: argparse.Namespace) -> list[dict]:
    """``--noise-fields``: what processing did to the noise of each real set and setting."""
    recs = []
    for meta, noisy, mean in real_pair_images(a.data, tuple(a.sets.split(","))):
        recs.append({**meta, **noise_field_stats(noisy / 255.0, mean / 255.0)})
    frames, mean = burst_mean(a.data)
    for k, fr in enumerate(frames):
        recs.append({"set": "s95", "class": "compact", "camera": "Canon PowerShot S95 ISO3200",
                     "name": f"frame{k}", **noise_field_stats(fr, mean)})
    if a.n_images:
        files = image_files(a.data, "cbsd68" if a.split == "val" else a.split)
        g = np.random.default_rng(a.seed)
        for k, i in enumerate(g.permutation(len(files))[:a.n_images]):
            clean = read_rgb(files[i])
            for j, row in enumerate(_grid()):
                p = ProcessingPipeline(crf=59, sigma_s=0.03, sigma_c=0.004, **row)
                frame, m = render_with_mean(clean, pipeline=p, n_frames=a.n_frames,
                                            rng=a.seed + 100 * k + j)
                recs.append({"set": "sim", "class": "simulator", "camera": f"{j:02d} "
                             f"{p.label()}", "name": files[i].stem,
                             **noise_field_stats(frame / 255.0, m)})
    groups: dict[str, list[dict]] = {}
    for r in recs:
        groups.setdefault(f"{r['set']}: {r['camera'] if r['set'] == 'sim' else class_of(r)}",
                          []).append(r)
    print("| group | n | flat | textured | area (R, G, B) | high-frequency power |")
    print("|---|---|---|---|---|---|")
    for name, rs in groups.items():
        def med(key: str, c: int | None = None, rs: list[dict] = rs) -> float:
            v = [np.mean(r[key]) if c is None else r[key][c] for r in rs]
            return float(np.nanmedian(v))
        print(f"| {name} | {len(rs)} | {med('flat'):.2f} | {med('textured'):.2f} | "
              f"{med('area', 0):.1f}, {med('area', 1):.1f}, {med('area', 2):.1f} | "
              f"{med('high'):.2f} |", flush=True)
    return recs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--sim", action="store_true")
    mode.add_argument("--real", action="store_true")
    mode.add_argument("--syn", action="store_true",
                      help="the coverage calibration's synthetic cases (with --features)")
    mode.add_argument("--tables", type=Path, default=None,
                      help="print the tables of a previous --jsonl file and exit")
    mode.add_argument("--noise-fields", action="store_true",
                      help="flat/textured noise ratios, correlation areas and spectra of the "
                      "real sets, the burst and (--n-images > 0) the simulator grid")
    mode.add_argument("--fit-correction", type=Path, nargs="+", default=None,
                      help="fit the processed-noise correction on --features files")
    ap.add_argument("--features", type=Path, default=None,
                    help="append the correction's features of every case to this file")
    ap.add_argument("--check", type=Path, nargs="*", default=[],
                    help="with --fit-correction: feature files scored, not fitted")
    ap.add_argument("--grid", default="jpeg", choices=sorted(GRIDS),
                    help="--sim settings: the JPEG/Lee grid or the adaptive (phone, compact) one")
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--split", default="train", choices=("train", "val", "test"))
    ap.add_argument("--n-images", type=int, default=8)
    ap.add_argument("--n-frames", type=int, default=16)
    ap.add_argument("--seed", type=int, default=15)
    ap.add_argument("--configs", default=None, help="comma-separated grid rows (default all)")
    ap.add_argument("--images", default=None,
                    help="'k/n' scores only the k-th of n slices of the images (or pairs); "
                    "with --real, 'K+' the pairs from index K on")
    ap.add_argument("--sets", default="nam,cc60,sidd")
    ap.add_argument("--sampler-kw", default="",
                    help="PosteriorOptions fields, e.g. discrepancy_skew=2")
    ap.add_argument("--out", type=Path, default=None, help="JSON of the per-image records")
    ap.add_argument("--jsonl", type=Path, default=None,
                    help="also append each record to this JSON-lines file as it is made")
    ap.add_argument("--half-grid", action="store_true",
                    help="with --sim: image k gets only the grid rows j with j %% 2 == k %% 2")
    a = ap.parse_args(argv)
    SAMPLER_KW.update(keywords(a.sampler_kw))
    GRID[0] = a.grid
    if a.tables:
        tables_from_jsonl(a.tables)
        return 0
    if a.fit_correction:
        print(json.dumps(fit_correction(a.fit_correction, a.check, AREA_START, AREA_WIDTH),
                         indent=1))
        return 0
    if a.noise_fields:
        write_json(a.out, {"records": noise_fields(a)})
        return 0
    if a.features is not None:
        return _dump_features(a)
    t_all = time.perf_counter()
    print(f"# load {os.getloadavg()[0]:.2f} "
          f"(1 min) at start; cpus {os.cpu_count()}", flush=True)
    records = []
    if a.sim:
        configs = None if a.configs is None else [int(x) for x in a.configs.split(",")]
        sl = None if a.images is None else tuple(int(x) for x in a.images.split("/"))
        part = None if sl is None else (sl[0], sl[1])
        cases = sim_cases(a.data, a.split, a.n_images, a.n_frames, a.seed, configs, part,
                          a.half_grid)
        for k, (meta, frame, gt, cnt) in enumerate(cases):
            rec = _keep(records, a.jsonl, meta, score(frame, gt, cnt, a.seed + k))
            print(f"{meta['image']:>8} {meta['label']:<28} gt {meta['gt_median_dn']:.2f} DN "
                  f"{_scores_text(rec)} "
                  f"{rec['seconds']:.0f}+{meta['truth_seconds']:.0f}s", flush=True)
        _print_sim_tables(records, f"simulator, {a.split} split, "
                          f"{len({r['image'] for r in records})} images, N = {a.n_frames}")
    else:
        sl = None if a.images is None else (
            (int(a.images[:-1]),) if a.images.endswith("+")
            else tuple(int(x) for x in a.images.split("/")))
        for meta, noisy, gt, cnt in real_cases(a.data, tuple(a.sets.split(",")), part=sl):
            rec = _keep(records, a.jsonl, meta, score(noisy, gt, cnt, a.seed))
            print(f"{meta['set']:>4} {meta['name']:<40} {_scores_text(rec)} "
                  f"{rec['seconds']:.0f}s", flush=True)
        _print_real_tables(records)
    print(f"# {time.perf_counter() - t_all:.0f} s; load {os.getloadavg()[0]:.2f} at end",
          flush=True)
    write_json(a.out, {"args": {k: str(v) for k, v in vars(a).items()}, "records": records})
    return 0


def _dump_features(a: argparse.Namespace) -> int:
    """``--features``: the correction's features of every case, one JSON line each."""
    if a.real:
        sets = tuple(a.sets.split(","))
        cases = ((meta, img, gt, cnt, a.seed) for meta, img, gt, cnt
                 in real_cases(a.data, sets))
        if "s95" in sets:
            cases = itertools.chain(cases, ((meta, img, gt, cnt, a.seed) for meta, img, gt, cnt
                                            in burst_cases(a.data)))
    elif a.sim:
        cases = ((meta, img, gt, cnt, a.seed + k) for k, (meta, img, gt, cnt) in enumerate(
            sim_cases(a.data, a.split, a.n_images, a.n_frames, a.seed, None, None,
                      a.half_grid)))
    else:
        def syn():
            for k, (name, img, truth, params) in enumerate(
                    coverage_cases(a.data, "train", 24, 101)):
                gt = _reb(truth.sigma)
                yield {"name": name, **params}, img, gt, np.full(gt.shape, 1000), 101 + k

        cases = syn()
    for meta, img, gt, cnt, seed in cases:
        _append(a.features, {**meta, **features(img, gt, cnt, seed)})
        print(meta.get("name", meta.get("image")), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
