"""Evaluate the noise-adaptive bilateral filter and Canny detector (paper Fig. 9).

Protocol
--------
* Clean images: the first ``--n-images`` CBSD68 PNGs (sorted), from
  ``<data>/images/CBSD68``.  The fixed-setting baseline is tuned on
  ``--n-tune`` *other* images (BSDS500 test, first sorted), so it is the best
  single setting and not fitted on the test set.
* Noise: four levels of increasing (σs, σc) (:data:`LEVELS`), CCD noise through
  a DoRF response chosen per image from the 190 saturated curves (seeded),
  RGGB mosaic + bilinear demosaic, 8-bit (``camnoise.model.simulate``).
* Denoising: PSNR and SSIM (skimage.metrics, data_range 1, channel_axis 2)
  against the clean image for
  - ``fixed``: :func:`denoise_bilateral_fixed` with the one tuned range σ,
  - ``adaptive``: :func:`denoise_bilateral` with its defaults
    (``range_noise="residual"``: range σ = 1.95·σ of the noise left after
    eq. 14, ``method="anchored"`` since Round 4, ``"ladder"`` in Round 3; or
    ``--method``) and the NLF estimated from
    the noisy image (:func:`camnoise.estimate_nlf`),
  - ``oracle``: the same with the true NLF (:func:`camnoise.model.simulate.true_nlf`),
  - ``adaptive_in`` / ``oracle_in``: ``range_noise="input"`` (range σ =
    1.95·σn of the input, the paper's formula read literally; ``method="vst"``),
    the default before Round 3 of ``tools/results/adaptive-filters.md``.
* Edges: F-measure (tolerance ``--tol`` px; one-to-one matching, each
  reference pixel matched by at most one detection, see :func:`_matched`;
  one-to-many reported too) against the edges of the clean image, for
  - ``adaptive`` (estimated NLF) and ``oracle`` (true NLF) :func:`detect_edges`,
  - ``median``: :func:`detect_edges_median` (the usual auto-Canny),
  - ``fixed``: :func:`detect_edges` with σ̄ = 0 (the noise-free thresholds).
  Two references: (A) "common" — :func:`detect_edges` on the clean image with
  σ̄ = 0, one edge map per image for every detector; (B) "own" — each detector
  run on the clean image (adaptive/oracle/fixed: σ̄ = 0; median: its own
  median thresholds).

Writes ``<out>/eval_apply.md`` (tables), ``eval_apply.json``,
``fig9_denoise.png`` (crops, Fig. 9 style), ``fig_edges.png`` and
``fig_curves.png``.  ``out/`` is gitignored.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab.baselines import denoise_bilateral_fixed, detect_edges_median
from lab.protocols import DEFAULT_DATA, REPO

from camnoise import CamnoiseError, estimate_nlf
from camnoise.apply import denoise_bilateral, detect_edges
from camnoise.apply.wiener import wiener_shrink
from camnoise.model.crf import load_crfs
from camnoise.model.simulate import simulate_noise, true_nlf

LEVELS = [(0.02, 0.005), (0.05, 0.01), (0.10, 0.02), (0.16, 0.04)]
FIXED_GRID = [0.01, 0.02, 0.03, 0.045, 0.065, 0.09, 0.12, 0.16]


def read_rgb(path: Path) -> np.ndarray:
    import cv2

    a = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if a is None:
        msg = f"cannot read {path}"
        raise SystemExit(msg)
    return a[:, :, ::-1].astype(np.float64) / 255.0


def _matched(src: np.ndarray, dst: np.ndarray, tol: float, one_to_one: bool) -> int:
    """Number of ``src`` pixels matched to a ``dst`` pixel within ``tol``.

    One-to-many: every src pixel within ``tol`` of some dst pixel counts.
    One-to-one (nearest-pixel approximation of the BSDS correspondence): each
    src pixel is assigned to its nearest dst pixel and each dst pixel absorbs
    at most one src pixel, so a dense mess of noise edges near a true edge
    cannot all count as hits.
    """
    import cv2

    if one_to_one:
        dist, lab = cv2.distanceTransformWithLabels(
            (~dst).astype(np.uint8), cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
        ok = src & (dist <= tol)
        return int(np.unique(lab[ok]).size)
    dist = cv2.distanceTransform((~dst).astype(np.uint8), cv2.DIST_L2, 5)
    return int(np.count_nonzero(src & (dist <= tol)))


def fmeasure(det: np.ndarray, gt: np.ndarray, tol: float,
             one_to_one: bool = True) -> tuple[float, float, float]:
    """F, precision, recall of an edge map against a reference, distance tolerance ``tol`` px."""
    if not det.any() or not gt.any():
        return 0.0, 0.0, 0.0
    p = _matched(det, gt, tol, one_to_one) / np.count_nonzero(det)
    r = _matched(gt, det, tol, one_to_one) / np.count_nonzero(gt)
    f = 0.0 if p + r == 0 else 2 * p * r / (p + r)
    return float(f), float(p), float(r)


def quality(clean: np.ndarray, img: np.ndarray) -> tuple[float, float]:
    from skimage.metrics import peak_signal_noise_ratio, structural_similarity

    return (float(peak_signal_noise_ratio(clean, img, data_range=1.0)),
            float(structural_similarity(clean, img, data_range=1.0, channel_axis=2)))


def pick_crfs(n: int, seed: int) -> list[int]:
    rows = load_crfs().saturated_rows
    return [int(r) for r in np.random.default_rng(seed).choice(rows, size=n, replace=True)]


def tune_fixed(files: list[Path], seed: int) -> tuple[float, dict[float, float]]:
    """The one range σ with the best mean PSNR over the tuning images and all levels."""
    crfs = pick_crfs(len(files), seed + 1)
    scores: dict[float, list[float]] = {r: [] for r in FIXED_GRID}
    for i, (fn, row) in enumerate(zip(files, crfs, strict=True)):
        clean = read_rgb(fn)
        for j, (ss, sc) in enumerate(LEVELS):
            noisy = simulate_noise(clean, crf=row, sigma_s=ss, sigma_c=sc,
                                   rng=seed + 1000 * i + j + 500)
            for r in FIXED_GRID:
                scores[r].append(quality(clean, denoise_bilateral_fixed(noisy, range_sigma=r))[0])
    means = {r: float(np.mean(v)) for r, v in scores.items()}
    return max(means, key=means.__getitem__), means


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--out", type=Path, default=REPO / "out" / "apply")
    ap.add_argument("--n-images", type=int, default=12)
    ap.add_argument("--n-tune", type=int, default=4)
    ap.add_argument("--tol", type=float, default=2.0)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--method", default=None, choices=("anchored", "vst", "exact"),
                    help="denoise_bilateral method for adaptive and oracle (default: the "
                         "function's)")
    ap.add_argument("--fixed-sigma", type=float, default=None,
                    help="skip tuning and use this range σ for the fixed baseline")
    args = ap.parse_args(argv)

    img_dir = args.data / "images"
    files = sorted((img_dir / "CBSD68").glob("*.png"))[: args.n_images]
    tune = sorted((img_dir / "BSDS500_images" / "test").glob("*.jpg"))[: args.n_tune]
    if len(files) < args.n_images:
        msg = f"found {len(files)} images in {img_dir / 'CBSD68'}, need {args.n_images}"
        raise SystemExit(msg)
    args.out.mkdir(parents=True, exist_ok=True)

    if args.fixed_sigma is None:
        t0 = time.perf_counter()
        fixed_sigma, tune_scores = tune_fixed(tune, args.seed)
        print(f"tuned fixed range σ = {fixed_sigma} on {len(tune)} images "
              f"({time.perf_counter() - t0:.0f} s): "
              + ", ".join(f"{r}: {s:.2f}" for r, s in tune_scores.items()), flush=True)
    else:
        fixed_sigma, tune_scores = args.fixed_sigma, {}

    crfs = pick_crfs(len(files), args.seed)
    D = ["noisy", "fixed", "adaptive", "oracle", "oracle_step1", "adaptive_in", "oracle_in"]
    E = ["median", "fixed", "adaptive", "oracle"]
    den = {k: np.zeros((len(LEVELS), len(files), 2)) for k in D}
    REFS = ("common", "own", "common-1:n")
    edg = {(k, ref): np.zeros((len(LEVELS), len(files), 3)) for k in E for ref in REFS}
    sig = np.zeros((len(LEVELS), len(files), 2))  # true and estimated mean σ
    t_est = []
    failures: list[str] = []
    fig_rows = []
    for i, (fn, row) in enumerate(zip(files, crfs, strict=True)):
        clean = read_rgb(fn)
        gt_common = detect_edges(clean, 0.0)
        gt_median = detect_edges_median(clean)
        for j, (ss, sc) in enumerate(LEVELS):
            noisy = simulate_noise(clean, crf=row, sigma_s=ss, sigma_c=sc,
                                   rng=args.seed + 1000 * i + j)
            true = true_nlf(row, ss, sc)
            t0 = time.perf_counter()
            try:
                est = estimate_nlf(noisy, rng=args.seed)
            except CamnoiseError as exc:
                # Counted and reported; the adaptive entries of this case are NaN.
                failures.append(f"{fn.name} L{j + 1}: {exc}")
                est = None
            t_est.append(time.perf_counter() - t0)
            sig[j, i] = true.sigma.mean(), np.nan if est is None else est.sigma.mean()
            outs = {
                "noisy": noisy,
                "fixed": denoise_bilateral_fixed(noisy, range_sigma=fixed_sigma),
                "adaptive": noisy * np.nan if est is None
                else denoise_bilateral(noisy, est, method=args.method),
                "oracle": denoise_bilateral(noisy, true, method=args.method),
                # Information only: eq. 14 without the bilateral step (true NLF).
                "oracle_step1": np.clip(wiener_shrink(noisy, true, 9), 0, 1).astype(np.float64),
                "adaptive_in": noisy * np.nan if est is None
                else denoise_bilateral(noisy, est, range_noise="input"),
                "oracle_in": denoise_bilateral(noisy, true, range_noise="input"),
            }
            for k in D:
                den[k][j, i] = np.nan if est is None and k.startswith("adaptive") else quality(
                    clean, outs[k])
            edges = {
                "median": detect_edges_median(noisy),
                "fixed": detect_edges(noisy, 0.0),
                "adaptive": np.zeros(noisy.shape[:2], bool) if est is None
                else detect_edges(noisy, est),
                "oracle": detect_edges(noisy, true),
            }
            for k in E:
                edg[(k, "common")][j, i] = fmeasure(edges[k], gt_common, args.tol)
                own = gt_median if k == "median" else gt_common
                edg[(k, "own")][j, i] = fmeasure(edges[k], own, args.tol)
                edg[(k, "common-1:n")][j, i] = fmeasure(edges[k], gt_common, args.tol,
                                                        one_to_one=False)
                if est is None and k == "adaptive":
                    for ref in REFS:
                        edg[(k, ref)][j, i] = np.nan
            if i == 0:
                fig_rows.append((outs, edges))
        print(f"[{i + 1}/{len(files)}] {fn.name} crf row {row}: "
              + " ".join(f"L{j + 1} adapt {den['adaptive'][j, i, 0]:.2f}/"
                         f"fixed {den['fixed'][j, i, 0]:.2f} dB" for j in range(len(LEVELS))),
              flush=True)
        if i == 0:
            first = (clean, gt_common, gt_median)

    # ------------------------------------------------------------------ tables
    lines = [
        f"# eval_apply: {len(files)} CBSD68 images × {len(LEVELS)} levels "
        f"(seed {args.seed}, tolerance {args.tol} px, method {args.method or 'default'})",
        "",
        f"Fixed bilateral baseline: range σ = {fixed_sigma} (best mean PSNR over "
        f"{len(tune)} BSDS500-test tuning images × 4 levels, grid {FIXED_GRID}).",
        f"NLF estimate time per image: median {np.median(t_est):.2f} s. "
        f"Estimation failures (adaptive entries left out of the means): {len(failures)}"
        + "".join(f"\n- {x}" for x in failures),
        "",
        "## Denoising: mean PSNR (dB) / SSIM over images",
        "",
        "| level (σs, σc) | true σ̄ | est σ̄ | noisy | fixed | adaptive | oracle |"
        " oracle, eq. 14 only | adaptive, input σn | oracle, input σn |"
        " adaptive − fixed (dB) | oracle − adaptive (dB) | adaptive wins (PSNR, SSIM) |"
        " adaptive_in − fixed (dB) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    ok_den = ok_in = True
    for j, (ss, sc) in enumerate(LEVELS):
        m = {k: np.nanmean(den[k][j], 0) for k in D}
        wins_p = int(np.sum(den["adaptive"][j, :, 0] > den["fixed"][j, :, 0]))
        wins_s = int(np.sum(den["adaptive"][j, :, 1] > den["fixed"][j, :, 1]))
        ok_den &= bool(m["adaptive"][0] > m["fixed"][0] and m["adaptive"][1] > m["fixed"][1])
        ok_in &= bool(m["adaptive_in"][0] > m["fixed"][0]
                      and m["adaptive_in"][1] > m["fixed"][1])
        lines.append(
            f"| L{j + 1} ({ss}, {sc}) | {sig[j, :, 0].mean():.4f} | "
            f"{np.nanmean(sig[j, :, 1]):.4f} | "
            + " | ".join(f"{m[k][0]:.2f} / {m[k][1]:.3f}" for k in D)
            + f" | {m['adaptive'][0] - m['fixed'][0]:+.2f}"
            f" | {m['oracle'][0] - m['adaptive'][0]:+.2f}"
            f" | {wins_p}/{len(files)}, {wins_s}/{len(files)}"
            f" | {m['adaptive_in'][0] - m['fixed'][0]:+.2f} |"
        )
    lines += ["", f"Bar (adaptive > fixed in mean PSNR and SSIM at every level): "
              f"{'PASS' if ok_den else 'FAIL'}; with range_noise='input': "
              f"{'PASS' if ok_in else 'FAIL'}", ""]
    for ref, title in (
        ("common", "(A) common reference: detect_edges(clean, σ̄=0), one-to-one matching"),
        ("own", "(B) own reference: each detector on the clean image, one-to-one matching"),
        ("common-1:n", "(C) common reference, one-to-many matching (lenient: dense "
         "noise edges near true edges all count)"),
    ):
        lines += [f"## Edges: mean F-measure (precision / recall), {title}", "",
                  "| level | " + " | ".join(E) + " |", "|---" * (len(E) + 1) + "|"]
        for j, (ss, sc) in enumerate(LEVELS):
            cells = []
            for k in E:
                f, p, r = np.nanmean(edg[(k, ref)][j], 0)
                cells.append(f"{f:.3f} ({p:.2f} / {r:.2f})")
            lines.append(f"| L{j + 1} ({ss}, {sc}) | " + " | ".join(cells) + " |")
        Fm = {k: np.nanmean(edg[(k, ref)][:, :, 0], 1) for k in E}
        lines.append("| range over levels (max − min) | "
                     + " | ".join(f"{np.ptp(Fm[k]):.3f}" for k in E) + " |")
        for base in ("median", "fixed"):
            beats = bool(np.all(Fm["adaptive"] > Fm[base]))
            steadier = bool(np.ptp(Fm["adaptive"]) < np.ptp(Fm[base]))
            lines.append("")
            lines.append(f"Bar vs {base}, reference {ref}: adaptive F higher at every level: "
                         f"{'PASS' if beats else 'FAIL'}; varies less across levels: "
                         f"{'PASS' if steadier else 'FAIL'}")
        lines.append("")
    text = "\n".join(lines)
    print(text)
    (args.out / "eval_apply.md").write_text(text + "\n")
    (args.out / "eval_apply.json").write_text(json.dumps({
        "levels": LEVELS, "files": [f.name for f in files], "crf_rows": crfs,
        "fixed_sigma": fixed_sigma, "tune_scores": tune_scores,
        "denoise": {k: v.tolist() for k, v in den.items()},
        "edges": {f"{k}/{ref}": v.tolist() for (k, ref), v in edg.items()},
        "sigma_true_est": sig.tolist(), "estimate_seconds": t_est, "failures": failures,
    }, indent=1))
    _figures(args.out, first, fig_rows, den, edg, D, E)
    return 0



def _save_grid(fig: Any, ax: Any, path: Path) -> None:
    """Save a grid of image panels without axis ticks, and close the figure."""
    import matplotlib.pyplot as plt

    for a in ax.ravel():
        a.set_xticks([])
        a.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _figures(out: Path, first, fig_rows, den, edg, D, E) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    clean, gt_common, _ = first
    M, N = clean.shape[:2]
    r0, c0 = M // 2 - 80, N // 2 - 80
    crop = (slice(max(r0, 0), max(r0, 0) + 160), slice(max(c0, 0), max(c0, 0) + 160))
    nd, ne, nl = len(D) + 1, len(E) + 1, len(LEVELS)
    fig, ax = plt.subplots(nl, nd, figsize=(2.4 * nd, 2.4 * nl))
    for j, (outs, _) in enumerate(fig_rows):
        ax[j, 0].imshow(clean[crop])
        ax[j, 0].set_ylabel(f"L{j + 1} σs={LEVELS[j][0]}, σc={LEVELS[j][1]}", fontsize=8)
        for k, name in enumerate(D):
            ax[j, k + 1].imshow(np.clip(outs[name][crop], 0, 1))
            ax[j, k + 1].set_title(f"{name} {den[name][j, 0, 0]:.1f} dB", fontsize=8)
        ax[j, 0].set_title("clean", fontsize=8)
    _save_grid(fig, ax, out / "fig9_denoise.png")

    fig, ax = plt.subplots(nl, ne, figsize=(2.4 * ne, 2.4 * nl))
    for j, (_, edges) in enumerate(fig_rows):
        ax[j, 0].imshow(gt_common[crop], cmap="gray")
        ax[j, 0].set_title("clean edges", fontsize=8)
        ax[j, 0].set_ylabel(f"L{j + 1}", fontsize=8)
        for k, name in enumerate(E):
            ax[j, k + 1].imshow(edges[name][crop], cmap="gray")
            ax[j, k + 1].set_title(f"{name} F={edg[(name, 'common')][j, 0, 0]:.2f}", fontsize=8)
    _save_grid(fig, ax, out / "fig_edges.png")

    x = np.arange(1, len(LEVELS) + 1)
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    for name in D:
        ax[0].plot(x, np.nanmean(den[name][:, :, 0], 1), "o-", label=name)
        ax[1].plot(x, np.nanmean(den[name][:, :, 1], 1), "o-", label=name)
    for name in E:
        ax[2].plot(x, np.nanmean(edg[(name, "common")][:, :, 0], 1), "o-", label=f"{name} (A)")
        ax[2].plot(x, np.nanmean(edg[(name, "own")][:, :, 0], 1), "x--", label=f"{name} (B)")
    for a, t in zip(ax, ("PSNR (dB)", "SSIM", "Canny F-measure"), strict=True):
        a.set_xticks(x)
        a.set_xlabel("noise level")
        a.set_title(t)
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig_curves.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
