"""Confidence of single-image estimates: clean textured photos vs simulated noise.

Per image four cases: the clean image (no added noise; the BSDS/CBSD images
are JPEG-derived and carry a little noise of their own), the image with the
Table-1 camera's noise (crf row 59, σs 0.10, σc 0.04, RGGB demosaic, 8-bit),
with a quieter camera (σs 0.05, σc 0.01), and a piecewise-smooth synthetic
scene (:func:`camnoise.outputs.demo.make_scene`) with the Table-1 noise.  For
each: the per-channel confidence measures, score and label, and the estimate's
error against the true NLF (median over valid bins of est / true - 1; for the
clean image the estimated σ in DN).  Writes one JSON line per case (``--jsonl``)
and prints the confusion tables (``--tables`` re-reads a JSON-lines file and
re-scores it, e.g. with other thresholds).

    python tools/eval_confidence.py --split train --n-images 24 --jsonl train.jsonl
    python tools/eval_confidence.py --split cbsd68 --n-images 30 --jsonl heldout.jsonl
    python tools/eval_confidence.py --tables train.jsonl heldout.jsonl
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab.protocols import DEFAULT_DATA, image_files, read_rgb

from camnoise import CamnoiseError, CamnoiseWarning, estimate_nlf
from camnoise.model.simulate import simulate_noise, true_nlf
from camnoise.outputs.demo import make_scene
from camnoise.single.confidence import HIGH, LABELS, LIMITS, LOW

CAMERAS = {"t1": (59, 0.10, 0.04), "quiet": (59, 0.05, 0.01)}
ACCURATE = 0.25
"""An estimate within this relative error of the truth (median over valid bins) is accurate."""


def _rel_error(est, truth) -> float:
    v = est.valid
    return float(np.median(est.sigma[v] / np.maximum(truth.sigma[v], 1e-9) - 1.0))


def cases(files: list[Path], seed: int):
    truths = {k: true_nlf(*v, demosaic=True) for k, v in CAMERAS.items()}
    for k, f in enumerate(files):
        clean = read_rgb(f).astype(np.float64) / 255.0
        yield f.stem, "clean", clean, None
        for cam, (row, ss, sc) in CAMERAS.items():
            noisy = simulate_noise(clean, crf=row, sigma_s=ss, sigma_c=sc, rng=seed + k)
            yield f.stem, cam, noisy, truths[cam]
        scene = make_scene(clean.shape[:2], rng=seed + 1000 + k)
        noisy = simulate_noise(scene, crf=59, sigma_s=0.10, sigma_c=0.04, rng=seed + 2000 + k)
        yield f.stem, "scene", noisy, truths["t1"]


def run(files: list[Path], seed: int, jsonl: Path | None) -> list[dict]:
    records = []
    for name, kind, image, truth in cases(files, seed):
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", CamnoiseWarning)
                est = estimate_nlf(image, rng=seed)
        except CamnoiseError as exc:
            rec = {"image": name, "kind": kind, "error": str(exc)}
        else:
            conf = est.confidence or {}
            rec = {
                "image": name, "kind": kind, "label": conf.get("label"),
                "labels": conf.get("labels"), "score": conf.get("score"),
                "measures": conf.get("measures"),
                "sigma_dn": float(np.median(est.sigma[est.valid]) * 255),
                "rel": None if truth is None else _rel_error(est, truth),
                "seconds": time.perf_counter() - t0,
            }
        records.append(rec)
        if jsonl is not None:
            with open(jsonl, "a") as fh:
                fh.write(json.dumps(rec) + "\n")
        print(f"{name:>8} {kind:<6} {rec.get('label')!s:<7} "
              f"score {min(rec.get('score') or [np.nan]):.2f} "
              f"σ {rec.get('sigma_dn', np.nan):5.2f} DN rel {rec.get('rel') or np.nan:+.3f}",
              flush=True)
    return records


def _factor(name: str, value: float) -> float:
    """A measure's factor of the score: 0 at its "bad" limit, 1 at its "good" one."""
    good, bad = LIMITS[name]
    return float(np.clip((value - bad) / (good - bad), 0.0, 1.0))


def rescore(rec: dict) -> str:
    """The overall label of a record under the current LIMITS/HIGH/LOW."""
    labels = []
    m = rec["measures"]
    for c in range(len(m["support"])):
        score = float(np.prod([_factor(k, m[k][c]) for k in m]))
        labels.append("high" if score >= HIGH else "low" if score < LOW else "medium")
    return max(labels, key=LABELS.index)


def table(records: list[dict], title: str) -> str:
    rows = {}
    for r in records:
        if "measures" not in r:
            continue
        lab = rescore(r)
        if r["kind"] == "clean":
            truth = "clean (no added noise)"
        else:
            ok = abs(r["rel"]) < ACCURATE
            truth = f"noisy, estimate {'accurate' if ok else 'off'} (|rel| {'<' if ok else '>='} "\
                    f"{ACCURATE:g})"
        rows.setdefault(truth, {"high": 0, "medium": 0, "low": 0})[lab] += 1
    lines = [f"{title}", "", "| case | high | medium | low |", "| --- | --- | --- | --- |"]
    for truth in sorted(rows):
        c = rows[truth]
        lines.append(f"| {truth} | {c['high']} | {c['medium']} | {c['low']} |")
    by_kind = {}
    for r in records:
        if "measures" in r:
            by_kind.setdefault(r["kind"], {"high": 0, "medium": 0, "low": 0})[rescore(r)] += 1
    lines += ["", "| kind | high | medium | low |", "| --- | --- | --- | --- |"]
    for k, c in by_kind.items():
        lines.append(f"| {k} | {c['high']} | {c['medium']} | {c['low']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--split", default="train", help="train, val, test or cbsd68")
    ap.add_argument("--n-images", type=int, default=24)
    ap.add_argument("--images", default=None, help="comma-separated stems (instead of a draw)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--jsonl", type=Path, default=None)
    ap.add_argument("--tables", type=Path, nargs="*", default=None,
                    help="print the tables of these JSON-lines files and stop")
    a = ap.parse_args(argv)
    if a.tables:
        for p in a.tables:
            recs = [json.loads(x) for x in p.read_text().splitlines() if x.strip()]
            print(table(recs, f"{p.name}: {len({r['image'] for r in recs})} images"), "\n")
        return 0
    files = image_files(a.data, a.split)
    if a.images:
        keep = set(a.images.split(","))
        files = [f for f in files if f.stem in keep]
    else:
        order = np.random.default_rng(a.seed).permutation(len(files))[: a.n_images]
        files = [files[i] for i in sorted(order)]
    print(f"# load {os.getloadavg()[0]:.2f}; {len(files)} {a.split} images", flush=True)
    recs = run(files, a.seed, a.jsonl)
    print(table(recs, f"{a.split}: {len(files)} images"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
