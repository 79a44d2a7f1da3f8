"""Whole `camnoise` commands against the import floor, timed in the same run.

Every round runs each case once as a fresh process, in turn (the floor first), so
the load of a shared machine falls on all of them alike; the medians over the rounds
are reported, wall and CPU (user + system of the child), with the peak RSS; bytecode is
cached (``PYTHONDONTWRITEBYTECODE`` is dropped, the first untimed run writes it), as
after ``pip install``.  A case's
bar is the larger of the issue's figure and the floor plus its allowance (the import
floor: ``python -c "import numpy, cv2, scipy.special, scipy.linalg"``); the estimate
JSON written by the default-output cases is checked against 100 KB.

    python tools/bench_cli.py [--data DATA] [--repeats 5] [--cases help small ...]
        [--ref OTHER_CHECKOUT]

With ``--ref`` every case also runs with ``PYTHONPATH=OTHER_CHECKOUT`` (another
version of the package, e.g. ``git archive main | tar -x -C DIR``), interleaved, and
the ratio of the two is printed.

Cases: ``help``; ``small-nowrite``, ``small`` (481×321 BSDS500 test 100007,
``--no-write`` / default outputs); ``big-nowrite``, ``big`` (a 10 MP Canon S95 JPEG);
``posterior`` (481×321, default outputs); ``folder`` (9 × 10 MP with
``--uncertainty --csv``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab.protocols import DEFAULT_DATA

FLOOR = "import numpy, cv2, scipy.special, scipy.linalg"

#: case -> (bar in s from the issue, allowance over the floor in s, peak RSS bar in MB)
BARS: dict[str, tuple[float, float, float | None]] = {
    "help": (0.2, 0.0, None),
    "small-nowrite": (0.3, 0.15, None),
    "small": (0.5, 0.35, None),
    "big-nowrite": (1.0, 0.8, None),
    "big": (1.5, 1.2, None),
    "posterior": (1.0, 0.5, None),
    "folder": (12.0, 0.0, 500.0),
}


def _camnoise() -> list[str]:
    script = Path(sys.executable).with_name("camnoise")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "camnoise"]


def commands(data: Path, out: Path) -> dict[str, list[str]]:
    small = data / "images" / "BSDS500_images" / "test" / "100007.jpg"
    burst = sorted((data / "stacks" / "jpeg_burst_canon_s95_iso3200").glob("*.JPG"))
    cn = _camnoise()
    cmds = {
        "floor": [sys.executable, "-c", FLOOR],
        "help": [*cn, "--help"],
        "small-nowrite": [*cn, "estimate", "--no-write", str(small)],
        "small": [*cn, "estimate", "--out", str(out / "small"), str(small)],
        "posterior": [*cn, "posterior", "--out", str(out / "posterior"), str(small)],
    }
    if burst:
        cmds["big-nowrite"] = [*cn, "estimate", "--no-write", str(burst[0])]
        cmds["big"] = [*cn, "estimate", "--out", str(out / "big"), str(burst[0])]
        folder = out / "folder-in"
        folder.mkdir(parents=True, exist_ok=True)
        for f in burst[:9]:
            link = folder / f.name
            if not link.exists():
                link.symlink_to(f)
        cmds["folder"] = [*cn, "estimate", "--uncertainty", "--csv", "--out",
                          str(out / "folder"), str(folder)]
    return cmds


def run_once(cmd: list[str], ref: Path | None = None) -> tuple[float, float, float, int]:
    """Wall s, CPU s (user + system) and peak RSS (MB) of one run; its exit status."""
    # bytecode cached, as after `pip install` (the first, untimed run writes it)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    if ref is not None:
        env["PYTHONPATH"] = str(ref)
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    p.returncode = os.waitstatus_to_exitcode(status)
    return wall, ru.ru_utime + ru.ru_stime, ru.ru_maxrss / 1024.0, p.returncode


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--cases", nargs="+", default=["help", "small-nowrite", "small",
                                                  "big-nowrite", "big", "posterior"],
                   choices=[*BARS])
    p.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    p.add_argument("--ref", type=Path, help="another checkout, run interleaved (A/B)")
    args = p.parse_args(argv)
    env_note = f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}"
    tmp = Path(tempfile.mkdtemp(prefix="bench_cli."))
    try:
        cmds = commands(args.data, tmp)
        ref_cmds = commands(args.data, tmp / "ref")  # its own outputs (the JSON check)
        cases = ["floor", *[c for c in args.cases if c in cmds]]
        runs = [(c, None) for c in cases]
        if args.ref is not None:
            runs += [(c, args.ref.resolve()) for c in cases[1:]]
        for c, ref in runs:  # warm the file cache and the bytecode once
            run_once((cmds if ref is None else ref_cmds)[c], ref)
        res: dict[str, list[tuple[float, float, float]]] = {
            c if r is None else f"ref:{c}": [] for c, r in runs}
        loads = []
        for _ in range(args.repeats):
            loads.append(os.getloadavg()[0])
            for c, ref in runs:
                w, cpu, rss, code = run_once((cmds if ref is None else ref_cmds)[c], ref)
                if code != 0:
                    print(f"{c}: exit status {code}: {' '.join(cmds[c])}", file=sys.stderr)
                res[c if ref is None else f"ref:{c}"].append((w, cpu, rss))
        med = {c: [float(np.median([r[i] for r in v])) for i in range(3)]
               for c, v in res.items()}
        floor_w, floor_cpu = med["floor"][0], med["floor"][1]
        print(f"load average {min(loads):.1f}-{max(loads):.1f}, {env_note}, medians of "
              f"{args.repeats} interleaved rounds")
        print(f"{'case':15s} {'wall s':>7s} {'CPU s':>7s} {'RSS MB':>7s} {'bar s':>7s}  "
              f"{'wall-floor':>10s}  met")
        print(f"{'floor':15s} {floor_w:7.3f} {floor_cpu:7.3f} {med['floor'][2]:7.0f}")
        report: dict[str, object] = {"load": [min(loads), max(loads)], "floor": med["floor"]}
        for c in cases[1:]:
            w, cpu, rss = med[c]
            issue, allow, rss_bar = BARS[c]
            bar = max(issue, floor_w + allow) if allow else issue
            ok = w <= bar and (rss_bar is None or rss <= rss_bar)
            extra = f" (RSS bar {rss_bar:.0f} MB)" if rss_bar else ""
            print(f"{c:15s} {w:7.3f} {cpu:7.3f} {rss:7.0f} {bar:7.3f}  {w - floor_w:+10.3f}  "
                  f"{'yes' if ok else 'NO'}{extra}")
            report[c] = {"wall_s": w, "cpu_s": cpu, "rss_mb": rss, "bar_s": bar, "met": ok}
            if f"ref:{c}" in med:
                rw, rc, rr = med[f"ref:{c}"]
                print(f"{'  ref':15s} {rw:7.3f} {rc:7.3f} {rr:7.0f} {'':7s}  {rw - floor_w:+10.3f}"
                      f"  this/ref wall {w / rw:.2f}, CPU {cpu / rc:.2f}")
                report[f"ref:{c}"] = {"wall_s": rw, "cpu_s": rc, "rss_mb": rr}
        for c in ("small", "big", "posterior", "folder"):
            d = tmp / c
            if c in cases and d.is_dir():
                sizes = [f.stat().st_size for f in d.glob("*.nlf.json")]
                if sizes:
                    print(f"{c}: estimate JSON {max(sizes) / 1000:.1f} KB (bar 100 KB) "
                          f"{'yes' if max(sizes) <= 100_000 else 'NO'}")
                    report[f"{c}_json_kb"] = max(sizes) / 1000
        if args.json:
            args.json.write_text(json.dumps(report, indent=1) + "\n")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
