"""Time of ``import camnoise`` in this checkout against another one (median of runs).

Each run is a fresh interpreter, ``python -X importtime -c "import camnoise"``,
with the checkout first on ``PYTHONPATH``; the figure is the cumulative time
importtime reports for ``camnoise`` (microseconds), and the wall time of the
whole interpreter.  Runs alternate between the two checkouts so that load on a
shared machine hits both alike.  It also times discovering the plugins
(``camnoise.plugins.names`` for the three groups), which ``import camnoise``
does not do.

Usage::

    python tools/bench_import.py --ref /path/to/other/checkout [--runs 21]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def one(tree: Path, code: str) -> tuple[float, float]:
    """(camnoise cumulative import µs, wall seconds) of one fresh interpreter."""
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1")
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-X", "importtime", "-c", code], env=env,
                         capture_output=True, text=True, check=True, cwd=tree)
    wall = time.perf_counter() - t0
    cum = 0.0
    for line in out.stderr.splitlines():
        parts = [p.strip() for p in line.split("|")]
        if len(parts) == 3 and parts[2] == "camnoise":
            cum = float(parts[1])
    return cum, wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", type=Path, required=True, help="checkout to compare against")
    ap.add_argument("--runs", type=int, default=21)
    args = ap.parse_args(argv)
    code = "import camnoise"
    disc = ("import camnoise.plugins as p; "
            "[p.names(k) for k in ('estimator', 'reader', 'exporter')]")
    res: dict[str, list[tuple[float, float]]] = {"this": [], "ref": [], "discover": []}
    for _ in range(args.runs):
        res["this"].append(one(REPO, code))
        res["ref"].append(one(args.ref, code))
        res["discover"].append(one(REPO, disc))
    med = {k: (statistics.median(c for c, _ in v), statistics.median(w for _, w in v))
           for k, v in res.items()}
    print(f"median of {args.runs} runs, load average {os.getloadavg()[0]:.1f}")
    print(f"  import camnoise, this checkout: {med['this'][0] / 1e3:.1f} ms "
          f"(interpreter wall {med['this'][1] * 1e3:.0f} ms)")
    print(f"  import camnoise, --ref:         {med['ref'][0] / 1e3:.1f} ms "
          f"(interpreter wall {med['ref'][1] * 1e3:.0f} ms)")
    print(f"  ratio this/ref: import {med['this'][0] / med['ref'][0]:.3f}, "
          f"wall {med['this'][1] / med['ref'][1]:.3f}")
    print(f"  import + discover the three plugin groups: interpreter wall "
          f"{med['discover'][1] * 1e3:.0f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
