"""Import budget of `camnoise` commands: what each imports, and how long that takes.

Runs each command as ``python -X importtime -m camnoise ...`` (bytecode cached, as
after ``pip install``) and checks two things against the import floor of the
estimator, ``python -c "import numpy, cv2, scipy.special, scipy.linalg"``:

* **forbidden modules**: a command never imports what it does not use (scipy.signal,
  scipy.stats, scipy.optimize, matplotlib without outputs, emcee without a posterior,
  dask, pyarrow, tqdm without a terminal...);
* **time**: the median over ``--runs`` of the summed self time of the modules the
  command imports beyond the floor's stays within the command's budget (ms).

Exit status 1 when a command breaks either.  ``--verbose`` lists the heaviest modules.

    python tools/check_imports.py [--data DATA] [--runs 5] [--verbose]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab.protocols import DEFAULT_DATA

FLOOR = "import numpy, cv2, scipy.special, scipy.linalg"

#: Never imported by an estimate or posterior command (on a non-terminal stderr).
_NEVER = ("scipy.signal", "scipy.stats", "scipy.interpolate", "scipy.ndimage",
          "scipy.optimize", "scipy.spatial", "scipy.sparse", "dask", "distributed",
          "pyarrow", "tqdm", "asyncio", "astropy", "rawpy", "OpenEXR", "skimage", "numba")

#: name -> (arguments after ``camnoise``, forbidden module prefixes, budget in ms)
SCENARIOS: dict[str, tuple[list[str], tuple[str, ...], float]] = {
    "help": (["--help"], ("scipy", "cv2", "matplotlib", "emcee", "PIL", *_NEVER), 40.0),
    "estimate --no-write": (["estimate", "--no-write", "{small}"],
                            ("matplotlib", "emcee", *_NEVER), 70.0),
    "estimate": (["estimate", "--out", "{out}", "{small}"], ("emcee", *_NEVER), 330.0),
    # emcee imports tqdm itself (15 ms); its KDEMove's scipy.stats is refused
    "posterior --no-write": (["posterior", "--no-write", "{small}"],
                             ("matplotlib", *(m for m in _NEVER if m != "tqdm")), 90.0),
}


#: Below this cumulative time (µs) an entry is an import refused by ``sys.modules[name] =
#: None`` (how the sampler keeps emcee's KDEMove from importing scipy.stats), not a module.
_REFUSED_US = 20


def import_times(cmd: list[str]) -> dict[str, int]:
    """Self time (µs) of every module ``cmd`` (a Python argument list) imports."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    r = subprocess.run([sys.executable, "-X", "importtime", *cmd], capture_output=True,
                       text=True, env=env, check=False)
    if r.returncode not in (0, 1):  # 1: an estimate may fail on data; imports still count
        msg = f"{' '.join(cmd)} exited with {r.returncode}:\n{r.stderr[-2000:]}"
        raise RuntimeError(msg)
    out: dict[str, int] = {}
    for line in r.stderr.splitlines():
        if not line.startswith("import time:") or "self [us]" in line:
            continue
        self_us, cum, name = line[len("import time:"):].split("|")
        if int(cum) < _REFUSED_US:  # an import refused by a None in sys.modules
            continue
        out[name.strip()] = out.get(name.strip(), 0) + int(self_us)
    return out


def forbidden_found(modules: set[str], prefixes: tuple[str, ...]) -> list[str]:
    """The forbidden top modules among ``modules`` (``scipy.signal`` matches its children)."""
    hits = {p for p in prefixes for m in modules if m == p or m.startswith(p + ".")}
    return sorted(hits)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--verbose", action="store_true")
    args = p.parse_args(argv)
    small = args.data / "images" / "BSDS500_images" / "test" / "100007.jpg"
    failed = False
    with tempfile.TemporaryDirectory() as tmp:
        subs = {"small": str(small), "out": tmp}
        cmds = {name: ["-m", "camnoise", *(a.format(**subs) for a in argv_)]
                for name, (argv_, _, _) in SCENARIOS.items()}
        cmds["floor"] = ["-c", FLOOR]
        for c in cmds.values():  # warm: bytecode and file cache
            import_times(c)
        runs: dict[str, list[dict[str, int]]] = {k: [] for k in cmds}
        for _ in range(args.runs):
            for k, c in cmds.items():
                runs[k].append(import_times(c))
    floor_mods = set().union(*runs["floor"])
    load = os.getloadavg()[0]
    print(f"import budget, median of {args.runs} runs, load average {load:.1f}; floor: "
          f"{len(floor_mods)} modules, "
          f"{statistics.median(sum(r.values()) for r in runs['floor']) / 1000:.0f} ms")
    for name, (_, forbidden, budget) in SCENARIOS.items():
        mods = set().union(*runs[name])
        extra = sorted(mods - floor_mods)
        ms = statistics.median(sum(r.get(m, 0) for m in extra) for r in runs[name]) / 1000
        bad = forbidden_found(mods, forbidden)
        ok = not bad and ms <= budget
        failed |= not ok
        print(f"{name:22s} {len(extra):4d} modules beyond the floor, {ms:6.1f} ms "
              f"(budget {budget:.0f} ms){'' if ok else '  FAIL'}")
        if bad:
            print(f"{'':22s} imports what it should not: {', '.join(bad)}")
        if args.verbose:
            med = {m: statistics.median(r.get(m, 0) for r in runs[name]) for m in extra}
            top = sorted(med.items(), key=lambda kv: -kv[1])[:12]
            print(f"{'':22s} heaviest: " + ", ".join(f"{m} {v / 1000:.1f}" for m, v in top))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
