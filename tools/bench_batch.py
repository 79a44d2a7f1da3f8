"""Throughput, overhead and memory of ``camnoise batch`` against the in-process loop.

Throughput (``--throughput``, default): ``--images`` synthetic 481×321 images of
known noise (procedural scene, DoRF row 59, σs 0.10, σc 0.04, RGGB demosaic,
8-bit PNG) are measured by three peers in the same run, interleaved over
``--repeats`` rounds with a rotating order:

* ``inproc``: a plain loop in this process, ``read_image`` + ``estimate_nlf``
  (no hashing, no table: the strictest peer);
* ``w1`` / ``w2``: ``camnoise.batch.run`` on a LocalCluster of 1 / 2 worker
  processes (one thread each), into a fresh results folder: hashing, reading in
  the worker, the Parquet table.

Every peer is warmed up first (prior loaded; the cluster's start-up and the
workers' warm-up are reported apart and not counted in the throughput).  The
load average is printed with every measurement; medians and the median of the
paired ratios (w / inproc within one round) are reported.

Overhead (``--overhead``): no-op tasks through the same windowed submission the
engine uses, giving the scheduler + driver cost per task.

Memory (``--memory``): 12 MP (4000×3000) JPEG inputs; the peak RSS of a fresh
process estimating one of them, against the peak RSS of a batch worker after
one and after all of them.

    OMP_NUM_THREADS=1 python tools/bench_batch.py --images 200 --repeats 3
    OMP_NUM_THREADS=1 python tools/bench_batch.py --overhead --memory --no-throughput
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab.files import write_json

import camnoise
from camnoise.model.simulate import simulate_noise
from camnoise.outputs.demo import make_scene
from camnoise.outputs.report import encode_png

# camnoise.batch (Dask, distributed) is imported where it is used, as the package does.
CRF, SIGMA_S, SIGMA_C = 59, 0.10, 0.04


def load() -> str:
    a, b, c = os.getloadavg()
    return f"{a:.2f} {b:.2f} {c:.2f}"


def make_images(d: Path, n: int, shape: tuple[int, int], *, fmt: str = "png",
                big: bool = False) -> list[Path]:
    """``n`` distinct noisy images (different scenes and noise draws).

    ``big``: one scene made at a quarter of the size and upscaled (the procedural
    scene does not scale to 12 MP), one noise draw, and image ``i`` shifted by
    ``37 i`` columns (distinct files, same statistics).
    """
    import cv2

    d.mkdir(parents=True, exist_ok=True)
    out = []
    if big:
        small = make_scene((shape[0] // 4, shape[1] // 4), rng=0)
        clean = np.clip(cv2.resize(small, (shape[1], shape[0]),
                                   interpolation=cv2.INTER_LINEAR), 0, 1)
        base = simulate_noise(clean, crf=CRF, sigma_s=SIGMA_S, sigma_c=SIGMA_C, rng=50_000)
    for i in range(n):
        if big:
            noisy = np.roll(base, 37 * i, axis=1)
        else:
            noisy = simulate_noise(make_scene(shape, rng=i), crf=CRF, sigma_s=SIGMA_S,
                                   sigma_c=SIGMA_C, rng=50_000 + i)
        p = d / f"img{i:05d}.{fmt}"
        if fmt == "png":
            p.write_bytes(encode_png(noisy))
        else:
            u8 = np.round(np.clip(noisy, 0, 1) * 255).astype(np.uint8)[:, :, ::-1]
            ok, buf = cv2.imencode(".jpg", u8, [cv2.IMWRITE_JPEG_QUALITY, 92])
            if not ok:
                msg = "JPEG encoding failed"
                raise RuntimeError(msg)
            p.write_bytes(buf.tobytes())
        out.append(p)
    return out


def _cpu_s() -> float:
    """CPU seconds (user + system, all threads) of the calling process so far."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _pid_cpu_s() -> tuple[int, float]:
    return os.getpid(), _cpu_s()


def _session_cpu_s(c: object) -> float:
    """CPU seconds of every process of the run, each counted once.

    A LocalCluster's nannies (and its scheduler) live in this process, so the
    nannies' figures are this process's and must not be added again.
    """
    per_pid = dict([_pid_cpu_s(), *c.run(_pid_cpu_s).values(),  # type: ignore[attr-defined]
                    *c.run(_pid_cpu_s, nanny=True).values()])  # type: ignore[attr-defined]
    return float(sum(per_pid.values()))


def inproc(paths: list[Path]) -> tuple[float, float]:
    """Wall and CPU seconds of the plain loop."""
    t, c = time.perf_counter(), _cpu_s()
    for p in paths:
        camnoise.estimate_nlf(camnoise.read_image(p, raw_mode="rgb").array, rng=0)
    return time.perf_counter() - t, _cpu_s() - c


def cluster_run(paths: list[Path], workers: int, out: Path) -> dict[str, float]:
    from distributed import Client

    from camnoise import batch
    from camnoise.batch.engine import WarmUp, make_local_cluster

    t = time.perf_counter()
    with make_local_cluster(workers) as cluster, Client(cluster) as c:
        c.register_plugin(WarmUp())
        startup = time.perf_counter() - t
        # CPU of everything the run uses: this process (driver, scheduler and nannies of
        # a LocalCluster) and the workers.
        cpu0 = _session_cpu_s(c)
        s = batch.run([str(p) for p in paths], out=out, client=c)
        cpu = _session_cpu_s(c) - cpu0
    if s.n_done != len(paths):
        msg = f"batch wrote {s.n_done} of {len(paths)} rows: {s.text()}"
        raise RuntimeError(msg)
    return {"compute_s": s.compute_s, "cpu_s": cpu, "startup_s": startup,
            "task_s": s.task_s_median or 0,
            "driver_busy_s": s.driver_busy_s, "wall_s": s.wall_s}


def throughput(args: argparse.Namespace, tmp: Path) -> dict[str, object]:
    from camnoise.batch.jobs import warm_up

    t = time.perf_counter()
    paths = make_images(tmp / "imgs", args.images, (321, 481))
    print(f"made {len(paths)} images of 481x321 in {time.perf_counter() - t:.1f} s", flush=True)
    warm_up()
    peers = ["inproc", "w1", "w2"]
    times: dict[str, list[float]] = {p: [] for p in peers}
    cpus: dict[str, list[float]] = {p: [] for p in peers}
    extra: dict[str, list[dict[str, float]]] = {"w1": [], "w2": []}
    for r in range(args.repeats):
        order = peers[r % 3:] + peers[: r % 3]
        for peer in order:
            before = load()
            if peer == "inproc":
                dt, cpu = inproc(paths)
            else:
                out = tmp / f"res-{peer}-{r}"
                m = cluster_run(paths, int(peer[1]), out)
                dt, cpu = m["compute_s"], m["cpu_s"]
                extra[peer].append(m)
                shutil.rmtree(out)
            times[peer].append(dt)
            cpus[peer].append(cpu)
            print(f"round {r} {peer:6s} {dt:7.2f} s  {len(paths) / dt:6.2f} img/s  "
                  f"CPU {1000 * cpu / len(paths):6.1f} ms/img  load {before} -> {load()}",
                  flush=True)
    med = {p: statistics.median(v) for p, v in times.items()}
    ratios = {p: statistics.median(times["inproc"][r] / times[p][r]
                                   for r in range(args.repeats)) for p in ("w1", "w2")}
    res = {
        "images": len(paths), "repeats": args.repeats,
        "median_s": med, "throughput_img_s": {p: len(paths) / v for p, v in med.items()},
        "paired_speedup_vs_inproc": ratios,
        "per_image_inproc_s": med["inproc"] / len(paths),
        # CPU per image of each peer, all its processes: with n idle cores, n workers
        # would reach n * inproc_cpu / w_cpu of the loop's throughput (the scheduler
        # and driver run beside them).
        "cpu_ms_per_image": {p: 1000 * statistics.median(v) / len(paths)
                             for p, v in cpus.items()},
        "median_task_in_worker_s": {p: statistics.median(m["task_s"] for m in extra[p])
                                    for p in extra},
        "cluster_startup_s": {p: statistics.median(m["startup_s"] for m in extra[p])
                              for p in extra},
        "driver_busy_per_row_ms": {p: 1000 * statistics.median(m["driver_busy_s"]
                                                               for m in extra[p]) / len(paths)
                                   for p in extra},
        "all_s": times,
        "all_cpu_s": cpus,
    }
    print(json.dumps(res, indent=2), flush=True)
    return res


def _noop(i: int) -> int:
    return i


def overhead(args: argparse.Namespace) -> dict[str, object]:
    from distributed import Client, as_completed

    from camnoise.batch.engine import make_local_cluster

    n = args.overhead_tasks
    out: dict[str, object] = {"tasks": n}
    with make_local_cluster(2) as cluster, Client(cluster) as c:
        for window in (8, 64):
            c.submit(_noop, -1, pure=False).result()
            t = time.perf_counter()
            it = iter(range(n))
            ac = as_completed()
            for _ in range(window):
                ac.add(c.submit(_noop, next(it), pure=False))
            for f in ac:
                f.result()
                f.release()
                k = next(it, None)
                if k is not None:
                    ac.add(c.submit(_noop, k, pure=False))
            dt = time.perf_counter() - t
            out[f"window_{window}_per_task_ms"] = 1000 * dt / n
            print(f"no-op tasks, window {window}: {1000 * dt / n:.3f} ms per task "
                  f"({n / dt:.0f} tasks/s), load {load()}", flush=True)
    return out


# Peak RSS as VmHWM (per address space): getrusage's ru_maxrss survives execve, so a
# child started from a large parent would report the parent's peak.
_CHILD = """
import sys, time
from camnoise.batch.jobs import warm_up
def hwm():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
warm_up()
import camnoise
base = hwm()
t = time.perf_counter()
camnoise.estimate_nlf(camnoise.read_image(sys.argv[1], raw_mode="rgb").array, rng=0)
dt = time.perf_counter() - t
print(base, hwm(), dt)
"""


def _maxrss_kib() -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def _rss_kib() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") // 1024


def memory(args: argparse.Namespace, tmp: Path) -> dict[str, object]:
    from distributed import Client

    from camnoise import batch
    from camnoise.batch.engine import WarmUp, make_local_cluster

    t = time.perf_counter()
    paths = make_images(tmp / "big", args.big_images, (3000, 4000), fmt="jpg", big=True)
    print(f"made {len(paths)} 12 MP JPEGs in {time.perf_counter() - t:.1f} s", flush=True)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run([sys.executable, "-c", _CHILD, str(paths[0])], capture_output=True,
                       text=True, check=True, env=env)
    base, peak, dt = r.stdout.split()
    single = {"baseline_MiB": int(base) / 1024, "peak_MiB": int(peak) / 1024,
              "one_image_MiB": (int(peak) - int(base)) / 1024, "estimate_s": float(dt)}
    print(f"fresh process, one 12 MP JPEG: baseline {single['baseline_MiB']:.0f} MiB, peak "
          f"{single['peak_MiB']:.0f} MiB (+{single['one_image_MiB']:.0f}), {float(dt):.2f} s",
          flush=True)
    workers: dict[str, object] = {}
    with make_local_cluster(1) as cluster, Client(cluster) as c:
        c.register_plugin(WarmUp())
        base_w = next(iter(c.run(_maxrss_kib).values())) / 1024
        now_w = next(iter(c.run(_rss_kib).values())) / 1024
        s1 = batch.run([str(paths[0])], out=tmp / "res-big", client=c)
        p1 = next(iter(c.run(_maxrss_kib).values())) / 1024
        s_all = batch.run([str(p) for p in paths], out=tmp / "res-big", client=c)
        p_all = next(iter(c.run(_maxrss_kib).values())) / 1024
        t_tasks = batch.read_results(tmp / "res-big", columns=["t_task_s", "t_read_s",
                                                               "t_hash_s"]).to_pylist()
    workers = {"baseline_peak_MiB": base_w, "baseline_rss_MiB": now_w,
               "peak_after_1_MiB": p1, f"peak_after_{len(paths)}_MiB": p_all,
               "rows": s1.n_done + s_all.n_done,
               "task_s_median": statistics.median(r["t_task_s"] for r in t_tasks),
               "read_s_median": statistics.median(r["t_read_s"] for r in t_tasks),
               "hash_s_median": statistics.median(r["t_hash_s"] for r in t_tasks)}
    print(f"worker: baseline peak {base_w:.0f} MiB (RSS {now_w:.0f}), peak after 1 image "
          f"{p1:.0f} MiB, after {len(paths)} images {p_all:.0f} MiB; median task "
          f"{workers['task_s_median']:.2f} s (read {workers['read_s_median']:.2f} s, hash "
          f"{workers['hash_s_median']:.3f} s); load {load()}", flush=True)
    return {"single_process": single, "worker": workers}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--images", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-throughput", action="store_true")
    ap.add_argument("--overhead", action="store_true")
    ap.add_argument("--overhead-tasks", type=int, default=2000)
    ap.add_argument("--memory", action="store_true")
    ap.add_argument("--big-images", type=int, default=4)
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    args = ap.parse_args(argv)
    print(f"camnoise batch benchmark; OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, "
          f"{os.cpu_count()} CPUs, load {load()}", flush=True)
    tmp = Path(tempfile.mkdtemp(prefix="camnoise-bench-batch-"))
    figures: dict[str, object] = {"load_start": load()}
    try:
        if not args.no_throughput:
            figures["throughput"] = throughput(args, tmp)
        if args.overhead:
            figures["overhead"] = overhead(args)
        if args.memory:
            figures["memory"] = memory(args, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    figures["load_end"] = load()
    write_json(args.json, figures)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
