"""The real burst end to end: each frame's single-image band over the stack's NLF.

The paper's multi-frame experiment (Liu et al. 2006, §5) on real in-camera-processed
noise: the 9 JPEG frames of ``stacks/jpeg_burst_canon_s95_iso3200`` (Canon PowerShot
S95, ISO 3200; frames drift in brightness and three are shifted by about 1 px) give the
ground truth with ``camnoise.measure_stack_nlf`` (``registration="phase"``, ``drift="correct"``);
every frame is then estimated alone (``camnoise.sample_posterior``, 90 % band) and
compared with the stack (``camnoise.compare``): relative error and the fraction of the
stack's bins inside the band, per frame.

The stack is measured through the Python API (``camnoise stack FRAMES...
--registration phase`` is the command-line equivalent; not re-run here).

    python tools/plot_burst.py [--data ../shared/data] [--out tools/results/burst-canon-s95.png]
        [--json burst.json] [--from-json burst.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab.files import atomic_path, write_json
from lab.protocols import DEFAULT_DATA, REPO, keywords

import camnoise

BURST = "stacks/jpeg_burst_canon_s95_iso3200"


def measure(data: Path, seed: int, sampler: Any = None) -> dict:
    files = sorted((data / BURST).glob("*.JPG"))
    if len(files) < 2:
        msg = f"no burst frames under {data / BURST}"
        raise SystemExit(msg)
    t0 = time.perf_counter()
    stack = camnoise.measure_stack_nlf(
        [str(f) for f in files], camnoise.StackOptions(registration="phase", drift="correct"))
    out: dict = {"stack": stack.to_dict(), "stack_seconds": time.perf_counter() - t0,
                 "frames": []}
    print(f"stack: {len(files)} frames, {out['stack_seconds']:.0f} s, shifts "
          f"{np.round(stack.corrections.get('shifts', []), 2).tolist()}", flush=True)
    for k, f in enumerate(files):
        img = camnoise.read_image(str(f)).array
        t1 = time.perf_counter()
        with warnings.catch_warnings(record=True):
            warnings.simplefilter("always")
            post = camnoise.sample_posterior(img, rng=seed + k, sampler=sampler)
        cmp_ = camnoise.compare(post, stack)
        rec = {"frame": f.name, "seconds": time.perf_counter() - t1,
               "rel_error": float(cmp_.summary["rel_error"]),
               "rel_bias": float(cmp_.summary["rel_bias"]),
               "inside": float(cmp_.summary["inside"]),
               "inside_per_channel": [float(x) for x in cmp_.inside],
               "n_bins": int(cmp_.summary["n_bins"]),
               "verdict": cmp_.verdict,
               "pairs": [list(p) for p in cmp_.pairs],
               "median": post.median.tolist(), "lower": post.lower.tolist(),
               "upper": post.upper.tolist(), "valid": post.map.valid.tolist()}
        out["frames"].append(rec)
        print(f"{f.name}: rel {rec['rel_error']:.3f} (bias {rec['rel_bias']:+.3f}) "
              f"inside {rec['inside']:.3f} over {rec['n_bins']} bins, {rec['verdict']}, "
              f"{rec['seconds']:.0f} s", flush=True)
    return out


def plot(out: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    st = camnoise.StackNLF.from_dict(out["stack"])
    x = st.intensity
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), sharey=True)
    cmap = plt.get_cmap("viridis")
    n = len(out["frames"])
    for c, ax in enumerate(axes):
        ok = st.valid[c] & np.isfinite(st.sigma[c])
        for k, rec in enumerate(out["frames"]):
            col = cmap(k / max(n - 1, 1))
            med, lo, hi = (np.asarray(rec[key])[c] for key in ("median", "lower", "upper"))
            v = np.asarray(rec["valid"])[c]
            ax.fill_between(x, 255 * lo, 255 * hi, where=v, color=col, alpha=0.07, lw=0)
            ax.plot(x, np.where(v, 255 * med, np.nan), color=col, lw=0.8,
                    label=f"frame {k}" if c == 0 else None)
        ax.fill_between(x, 255 * st.lower[c], 255 * st.upper[c], where=ok, color="k",
                        alpha=0.3, lw=0)
        ax.plot(x, np.where(ok, 255 * st.sigma[c], np.nan), "k", lw=1.5,
                label=f"stack ({st.n_frames} frames, {100 * st.confidence:.0f} % CI)"
                if c == 0 else None)
        ins = [rec["inside_per_channel"][c] for rec in out["frames"]]
        ax.set_title(f"{st.channels[c]}: stack bins inside each frame's 90 % band "
                     f"{100 * min(ins):.0f}-{100 * max(ins):.0f} %", fontsize=9)
        ax.set_xlabel("intensity")
        ax.set_xlim(0, 1)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("noise σ (8-bit DN)")
    axes[0].legend(fontsize=6, ncol=2, loc="upper left")
    fig.suptitle("Canon PowerShot S95 ISO 3200 JPEG burst: single-frame posterior "
                 "(median, 90 % band) against the registered, drift-corrected stack",
                 fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=80)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--out", type=Path, default=REPO / "tools" / "results" /
                    "burst-canon-s95.png")
    ap.add_argument("--json", type=Path, default=None, help="write the measurements here")
    ap.add_argument("--from-json", type=Path, default=None,
                    help="plot a previous --json instead of measuring")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sampler-kw", default="",
                    help="PosteriorOptions fields, e.g. discrepancy_skew=2")
    a = ap.parse_args(argv)
    if a.from_json:
        out = json.loads(a.from_json.read_text())
    else:
        print(f"# load {os.getloadavg()[0]:.2f} (1 min) at start", flush=True)
        sampler = camnoise.PosteriorOptions(**keywords(a.sampler_kw))
        out = measure(a.data, a.seed, sampler)
        print(f"# load {os.getloadavg()[0]:.2f} at end", flush=True)
        write_json(a.json, out)
    ins = [r["inside"] for r in out["frames"]]
    rel = [r["rel_error"] for r in out["frames"]]
    print(f"inside the band: median {np.median(ins):.3f} (min {min(ins):.3f}, max "
          f"{max(ins):.3f}); rel error median {np.median(rel):.3f}")
    plot(out, a.out)
    print(f"wrote {a.out} ({a.out.stat().st_size / 1024:.0f} KB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
