"""Build the NLF prior: camnoise/data/nlf_prior.npz and camnoise/data/registry.txt.

Usage::

    python tools/build_prior.py [--data ../shared/data] [--out camnoise/data/nlf_prior.npz]

Reads the DoRF curves from ``<data>/crf/201_CRF_data.mat``, computes the
training NLFs (190 saturated CRFs x the extended (sigma_s, sigma_c) grid of
camnoise.model.prior, 17 x 12 = 204 cameras, the paper's 9 x 6 among them; the
exact R/B and G curves of the bilinear-demosaiced camera), runs PCA, chooses
m by held-out reconstruction error (whole CRFs held out) on the paper's
cameras, and writes the prior (float32 curves, compressed) plus the 201 DoRF
curves, atomically, then its sha256 to the registry.

    python tools/build_prior.py --data ../shared/data [--curves curves.npy]

``--curves`` reads (or, if the file does not exist, writes) the training
curves as an .npy, so a rebuild with other PCA settings skips their
computation.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import platform
import sys
import time
from pathlib import Path

from lab.blas import one_blas_thread  # tools/ is sys.path[0] when run as a script

one_blas_thread()

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))  # camnoise of this checkout

from lab.files import write_bytes, write_text  # noqa: E402
from lab.prior_build import build_prior, training_set_demosaiced  # noqa: E402
from lab.protocols import DEFAULT_DATA  # noqa: E402

from camnoise import __version__  # noqa: E402
from camnoise.model.crf import load_crfs  # noqa: E402
from camnoise.model.datafile import PRIOR_NAME, REGISTRY_NAME  # noqa: E402

#: PCA weight exponent of the shipped prior (tools/results/prior-camera-grid.md).
WEIGHT_POWER = 0.0
#: Low-noise components appended after the main ones (same note).
QUIET_COMPONENTS = 8


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA,
                    help="shared data folder (default: $CAMNOISE_SHARED_DATA or ../shared/data)")
    ap.add_argument("--out", type=Path, default=REPO / "camnoise" / "data" / PRIOR_NAME)
    ap.add_argument("--m-max", type=int, default=16)
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--rel-tol", type=float, default=0.01,
                    help="held-out mean relative RMS error that picks m")
    ap.add_argument("--weight-power", type=float, default=WEIGHT_POWER,
                    help="PCA weight (mean sigma)^-p per training curve (0: plain PCA)")
    ap.add_argument("--quiet-components", type=int, default=QUIET_COMPONENTS,
                    help="components of the low-noise cameras appended after --m-max")
    ap.add_argument("--curves", type=Path, default=None,
                    help="training curves cache (.npy): read if present, else written")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    crfs = load_crfs(args.data / "crf")
    curves = None
    if args.curves is not None and args.curves.is_file():
        curves = np.load(args.curves)
    elif args.curves is not None:
        curves = training_set_demosaiced(crfs)[0]
        np.save(args.curves, curves)
    t1 = time.perf_counter()
    prior = build_prior(
        crfs, curves=curves, m_max=args.m_max, n_folds=args.folds, rel_tol=args.rel_tol,
        weight_power=args.weight_power, quiet_components=args.quiet_components,
        info={"camnoise_version": __version__, "numpy": np.__version__,
              "python": platform.python_version()},
    )
    t2 = time.perf_counter()
    arrays = prior.to_arrays()
    for k in ("components", "mean", "tau_min", "tau_max"):
        arrays[k] = arrays[k].astype(np.float32).astype(np.float64)
    arrays["components"] = arrays["components"].astype(np.float32)
    arrays["crf_B"] = np.asarray(crfs.B, dtype=np.float32)
    arrays["crf_names"] = np.array(crfs.names)
    arrays["crf_saturated"] = np.asarray(crfs.saturated)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    data = buf.getvalue()
    write_bytes(args.out, data)  # world-readable, as package data must be
    digest = hashlib.sha256(data).hexdigest()
    reg = args.out.parent / REGISTRY_NAME
    write_text(reg, f"# name sha256 (pooch registry format)\n{args.out.name} {digest}\n")
    t3 = time.perf_counter()

    info = prior.info
    held = info["heldout"]
    print(f"training NLFs: {info['n_cameras']} cameras -> {info['n_rows']} channel rows")
    print(f"time: load {t1 - t0:.2f} s, build (incl. held-out CV) {t2 - t1:.2f} s, "
          f"write {t3 - t2:.2f} s, total {t3 - t0:.2f} s")
    print(f"wrote {args.out} ({len(data) / 1e6:.3f} MB), sha256 {digest}")
    print(f"chosen m = {prior.m} ({info['m_rule']})")
    print(" m  explained  heldout_rms  heldout_rms_p95  rel_rms  rel_rms_p95  max_abs  train_rms")
    for j, m in enumerate(held["m"]):
        print(f"{m:2d}  {info['explained_fraction'][j]:.6f}  {held['rms'][j]:.6f}     "
              f"{held['rms_p95'][j]:.6f}         {held['rel_rms'][j]:.4f}   "
              f"{held['rel_rms_p95'][j]:.4f}       {held['max_abs'][j]:.5f}  "
              f"{held['train_rms'][j]:.6f}")
    subs = held.get("subsets") or {}
    if subs:
        print("held-out relative RMS error per camera subset, mean / p95 (curves):")
        heads = [f"{name} ({s['n_curves']})".ljust(22) for name, s in subs.items()]
        print(" m  " + "  ".join(heads))
        for j, m in enumerate(held["m"]):
            print(f"{m:2d}  " + "  ".join(
                f"{s['rel_rms'][j]:.4f} / {s['rel_rms_p95'][j]:.4f}".ljust(22)
                for s in subs.values()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
