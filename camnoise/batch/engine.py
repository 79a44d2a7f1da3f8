"""Run a batch on Dask (a LocalCluster, an existing cluster, or in process) into the table.

The driver keeps a bounded window of tasks in flight (paths go to the workers)
and writes rows as they arrive; an input that kills workers repeatedly becomes
an error row, and an interrupted run is finished by running it again.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import dask
import numpy as np
from distributed import Client, KilledWorker, LocalCluster, as_completed
from distributed.diagnostics.plugin import WorkerPlugin

from camnoise._atomic import atomic_write_json
from camnoise._typing import PathLike
from camnoise.batch.inputs import InputSpec, expand_inputs
from camnoise.batch.jobs import BatchOptions, new_row, run_task, run_tasks, warm_up
from camnoise.batch.table import ResultsWriter, existing_keys, new_run_id, row_key
from camnoise.errors import InvalidInputError

__all__ = ["BatchInterrupted", "BatchSummary", "WarmUp", "group_size", "make_local_cluster",
           "run"]

SYNCHRONOUS = "synchronous"
NOT_STARTED = "not started (interrupted while the cluster started)"
_THREAD_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
# Worker threads that wake many times a second take the GIL from the task thread, and
# work stealing has nothing to rebalance in a batch (tools/results/batch-scaling.md).
_QUIET_WORKER = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.scheduler.work-stealing": False,
}


@dataclass(frozen=True)
class BatchSummary:
    """What a batch run did.

    ``n_inputs`` counts inputs after expansion, split into ``n_skipped``, ``n_done``,
    ``n_failed``, ``n_duplicates`` and ``n_lost`` (in flight when ``interrupted``); times
    in seconds (``wall_s``, ``compute_s``, ``driver_busy_s``, median task time);
    ``engine`` is ``"local cluster"``, ``"client <address>"`` or ``"synchronous"``.
    """

    out: str
    run_id: str
    job: str
    options_hash: str
    engine: str
    n_workers: int
    n_inputs: int
    n_skipped: int
    n_done: int
    n_failed: int
    n_duplicates: int
    n_lost: int
    interrupted: bool
    partitions: int
    wall_s: float
    compute_s: float
    driver_busy_s: float
    task_s_median: float | None

    @property
    def throughput(self) -> float:
        """Rows written per second of ``compute_s`` (0 when nothing ran)."""
        n = self.n_done + self.n_failed
        return n / self.compute_s if self.compute_s > 0 else 0.0

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-compatible dict (with ``throughput``)."""
        return {**asdict(self), "throughput": self.throughput}

    def text(self) -> str:
        """Return a short human-readable summary."""
        lines = [
            f"batch {self.job} -> {self.out} (run {self.run_id}, {self.engine}, "
            f"{self.n_workers} worker{'s' if self.n_workers != 1 else ''})",
            f"  inputs {self.n_inputs}: {self.n_done} done, {self.n_failed} failed, "
            f"{self.n_skipped} already in the table"
            + (f", {self.n_duplicates} duplicate content" if self.n_duplicates else ""),
        ]
        if self.interrupted:
            left = self.n_inputs - self.n_skipped - self.n_done - self.n_failed \
                - self.n_duplicates
            lines.append(f"  interrupted: {self.n_lost} tasks in flight were dropped, {left} "
                         "inputs remain; run the same command again to finish")
        t = f"  {self.wall_s:.1f} s wall, {self.partitions} partitions"
        if self.n_done + self.n_failed:
            t += f", {self.throughput:.2f} inputs/s"
        if self.task_s_median is not None:
            t += f", median task {self.task_s_median:.3f} s"
        lines.append(t)
        return "\n".join(lines)


class BatchInterrupted(KeyboardInterrupt):
    """The batch stopped on SIGINT/SIGTERM; ``summary`` says what was written."""

    def __init__(self, summary: BatchSummary) -> None:
        super().__init__("batch interrupted")
        self.summary = summary


class WarmUp(WorkerPlugin):
    """Worker plugin: one native thread, prior loaded, before the first task."""

    name = "camnoise-batch-warm-up"

    def setup(self, worker: Any) -> None:
        """Run :func:`camnoise.batch.jobs.warm_up` in the worker process."""
        warm_up()


def make_local_cluster(n_workers: int, **kwargs: Any) -> LocalCluster:
    """Start the batch's LocalCluster: processes with one thread each, BLAS threads at one.

    No dashboard; the scheduler's HTTP endpoint on a free port (8787 may be another user's).
    """
    opts: dict[str, Any] = {
        "n_workers": int(n_workers), "threads_per_worker": 1, "processes": True,
        "dashboard_address": None, "scheduler_kwargs": {"dashboard_address": ":0"},
        # a worker's failures reach the driver as task errors; what workers log while the
        # cluster closes after Ctrl-C (a failed heartbeat's traceback) is noise
        "silence_logs": logging.CRITICAL, "env": dict(_THREAD_ENV),
    }
    opts.update(kwargs)
    # Dask's nanny sets MALLOC_TRIM_THRESHOLD_, which turns off glibc's adaptive mmap
    # threshold and slows the estimator (tools/results/batch-scaling.md).
    environ = {k: v for k, v in dask.config.get("distributed.nanny.pre-spawn-environ",
                                                 {}).items() if k != "MALLOC_TRIM_THRESHOLD_"}
    environ.update(_THREAD_ENV)
    with dask.config.set({"distributed.nanny.pre-spawn-environ": environ, **_QUIET_WORKER}), \
            _sigint_ignored():
        return LocalCluster(**opts)


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Ignore SIGINT while the workers start, so they inherit it ignored.

    Ctrl-C reaches the terminal's whole process group; the driver stops the run and
    closes the cluster, while workers that took it printed a traceback each (34 lines
    for two). Outside the main thread signals cannot be changed: nothing is done.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


@contextlib.contextmanager
def _engine(client: Client | None, scheduler: str | None, workers: int | None
            ) -> Iterator[tuple[Client | None, str]]:
    if client is not None:
        if scheduler is not None:
            msg = "give either client= or scheduler=, not both"
            raise InvalidInputError(msg)
        client.register_plugin(WarmUp())
        yield client, f"client {getattr(client.scheduler, 'address', '?')}"
        return
    if scheduler == SYNCHRONOUS:
        warm_up()
        yield None, SYNCHRONOUS
        return
    if scheduler is not None:
        if workers is not None:
            msg = "--workers sizes a local cluster; it cannot be used with a scheduler address"
            raise InvalidInputError(msg)
        with Client(scheduler) as c:
            c.register_plugin(WarmUp())
            yield c, f"client {scheduler}"
        return
    n = len(os.sched_getaffinity(0)) if workers is None else int(workers)
    if n < 1:
        msg = f"workers must be >= 1, got {workers!r}"
        raise InvalidInputError(msg)
    cluster = make_local_cluster(n)
    try:
        with Client(cluster) as c:
            c.register_plugin(WarmUp())
            yield c, "local cluster"
    finally:
        cluster.close()


def _lost_row(spec: InputSpec, options: BatchOptions, exc: BaseException) -> dict[str, Any]:
    """Row for a task whose worker died more often than Dask allows."""
    row = new_row(spec, options)
    why = " ".join(str(exc).split()) or type(exc).__name__
    return {**row, "worker": None, "finished_at": row["started_at"], "status": "error",
            "error_type": type(exc).__name__,
            "error": f"the worker process died while processing this input, repeatedly "
                     f"({why}); the input may need more memory than a worker has"}


def _key(row: Mapping[str, Any]) -> tuple[str, str]:
    return row_key(row.get("sha256"), row["path"], row["options_hash"])


def run(
    inputs: Iterable[PathLike],
    *,
    out: PathLike,
    options: BatchOptions | None = None,
    client: Client | None = None,
    scheduler: str | None = None,
    workers: int | None = None,
    retry_errors: bool = False,
    partition_rows: int = 256,
    window: int | None = None,
    group: int | None = None,
    progress: bool = False,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> BatchSummary:
    """Measure the NLF of many inputs on Dask and write a resumable results table.

    Parameters
    ----------
    inputs : iterable of str or Path
        Files, folders, globs, list files, calibration sessions (see
        :func:`camnoise.batch.inputs.expand_inputs`).
    out : str or Path
        The results folder (Parquet); rows held for the same options are reused.
    options : BatchOptions, optional
        What to compute; default ``BatchOptions()``: the MAP estimate.
    client : distributed.Client, optional
        Run on this client's cluster (it is left open).
    scheduler : str, optional
        ``"tcp://HOST:PORT"`` of a scheduler, or ``"synchronous"`` (debugging).
        Default: a LocalCluster of ``workers`` one-thread processes.
    workers : int, optional
        Worker processes of the LocalCluster (default: the usable CPUs).
    retry_errors : bool
        Compute inputs whose earlier row is an error again.
    partition_rows : int
        A partition is written every ``partition_rows`` rows or 10 seconds.
    window : int, optional
        Tasks kept in flight (default two per worker thread, at least 4).
    group : int, optional
        Inputs per task; default adapts to about half a second per task.
    progress : bool
        A tqdm bar over completed tasks on stderr.
    on_row : callable, optional
        Called in the driver with each row as it is taken into the table.

    Returns
    -------
    BatchSummary

    Raises
    ------
    BatchInterrupted
        On SIGINT (or SIGTERM in the command line): tasks in flight are
        cancelled, finished rows written; ``.summary`` tells what remains.
    InvalidInputError
        Bad options, or inputs that expand to nothing.

    Notes
    -----
    Workers must see the inputs at the same absolute paths and have camnoise
    installed.
    """
    t_start = time.perf_counter()
    opts = options if options is not None else BatchOptions()
    out_dir = Path(out)
    specs = expand_inputs(inputs, job=opts.job)
    protect = [Path(s.path) for s in specs if s.kind == "image"]
    writer = ResultsWriter(out_dir, new_run_id(), partition_rows=partition_rows,
                           protect=protect)
    ohash = opts.options_hash()
    have = existing_keys(out_dir, ohash, retry_errors=retry_errors)
    todo = [s for s in specs
            if not (s.size is not None and s.mtime_ns is not None
                    and (s.path, s.size, s.mtime_ns) in have.stat)
            and not (s.size is None and s.path in have.unreadable)]
    n_skipped = len(specs) - len(todo)
    seen: set[tuple[str, str]] = set()
    counts = {"done": 0, "failed": 0, "dup": 0, "skipped": n_skipped, "lost": 0}
    task_times: list[float] = []
    interrupted = False
    # Until the engine has started (an interrupt may come while the cluster starts).
    engine_name = NOT_STARTED
    n_workers = 0
    t_first = t_last = time.perf_counter()
    bar = _progress_bar(progress, len(todo))

    def take(row: dict[str, Any]) -> None:
        t = time.perf_counter()
        if row.get("status") == "skipped":
            counts["skipped"] += 1
        elif _key(row) in seen:
            counts["dup"] += 1
        else:
            seen.add(_key(row))
            writer.add(row)
            counts["failed" if row.get("status") == "error" else "done"] += 1
            if row.get("t_task_s") is not None:
                task_times.append(float(row["t_task_s"]))
            if on_row is not None:
                on_row(row)
        writer.busy_s += time.perf_counter() - t
        if bar is not None:
            bar.update(1)

    # Nothing to compute: do not start a cluster.
    engine_ctx = _engine(client, scheduler, workers) if todo else contextlib.nullcontext(
        (None, "none (nothing to compute)"))
    try:
        with engine_ctx as (c, engine_name):
            known = have.sha256 if have.sha256.size else None
            t_first = time.perf_counter()
            if c is None:
                n_workers = 1
                for spec in todo:
                    take(run_task(spec, opts, known))
            else:
                n_workers = max(sum(c.nthreads().values()), 1)
                try:
                    _drive(c, todo, opts, known, writer.run_id, window or max(2 * n_workers, 4),
                           take, counts, group)
                except KeyboardInterrupt:
                    interrupted = True
            t_last = time.perf_counter()
    except KeyboardInterrupt:
        interrupted = True
        t_last = time.perf_counter()
    finally:
        writer.flush()
        if bar is not None:
            bar.close()
    summary = BatchSummary(
        out=str(out_dir), run_id=writer.run_id, job=opts.job, options_hash=ohash,
        engine=engine_name, n_workers=n_workers, n_inputs=len(specs),
        n_skipped=counts["skipped"], n_done=counts["done"], n_failed=counts["failed"],
        n_duplicates=counts["dup"], n_lost=counts["lost"], interrupted=interrupted,
        partitions=len(writer.partitions), wall_s=time.perf_counter() - t_start,
        compute_s=max(t_last - t_first, 0.0), driver_busy_s=writer.busy_s,
        task_s_median=float(np.median(task_times)) if task_times else None,
    )
    if writer.partitions or interrupted:
        atomic_write_json(out_dir / "_runs" / f"{writer.run_id}.json",
                          {**summary.to_dict(), "options": opts.to_dict()}, protect=protect)
    if interrupted:
        raise BatchInterrupted(summary)
    return summary


# Short inputs go to the workers in groups, so that a task's fixed cost (scheduler,
# transfer, bookkeeping; tools/results/batch-scaling.md) is spread over TARGET_TASK_S
# of work; on a large cluster the target grows so that the driver keeps up.
TARGET_TASK_S = 0.5
MAX_GROUP = 16
DRIVER_S_PER_TASK = 0.01  # driver CPU per task round trip


def group_size(task_s: list[float], remaining: int, n_threads: int,
               fixed: int | None = None) -> int:
    """Choose how many inputs go into the next task (``fixed``, if given).

    1 until every thread has finished an input, then :data:`TARGET_TASK_S` of work,
    at most :data:`MAX_GROUP` and a quarter of the ``remaining`` inputs per thread.
    """
    if fixed is not None:
        return max(int(fixed), 1)
    if len(task_s) < n_threads:
        return 1
    typical = float(np.median(task_s[-64:]))
    target = max(TARGET_TASK_S, 2.0 * DRIVER_S_PER_TASK * n_threads)
    want = math.ceil(target / max(typical, 1e-3))
    tail = max(remaining // (4 * max(n_threads, 1)), 1)
    return int(max(min(want, MAX_GROUP, tail), 1))


def _drive(c: Client, todo: list[InputSpec], opts: BatchOptions, known: np.ndarray | None,
           run_id: str, window: int, take: Callable[[dict[str, Any]], None],
           counts: dict[str, int], group: int | None = None) -> None:
    """Keep ``window`` tasks in flight and hand each result row to ``take``."""
    known_f = c.scatter(known, broadcast=True) if known is not None else None
    n_threads = max(sum(c.nthreads().values()), 1)
    pending = list(reversed(todo))  # popped from the end: submission in input order
    retry: list[InputSpec] = []  # inputs of a lost group, resubmitted one by one
    task_s: list[float] = []
    inflight: dict[Any, tuple[list[InputSpec], Any]] = {}  # key -> (inputs, future)
    ac = as_completed()
    seq = 0

    def fill() -> None:
        """Submit tasks until ``window`` are in flight or nothing is left."""
        nonlocal seq
        while len(inflight) < window and (retry or pending):
            if retry:
                specs = [retry.pop()]
            else:
                k = group_size(task_s, len(pending), n_threads, group)
                specs = [pending.pop() for _ in range(min(k, len(pending)))]
            fut = c.submit(run_tasks, specs, opts, known_f,
                           key=f"camnoise-batch-{run_id}-{seq}", pure=False)
            seq += 1
            inflight[fut.key] = (specs, fut)
            ac.add(fut)

    fill()
    try:
        for fut in ac:
            specs, _ = inflight.pop(fut.key)
            try:
                rows = fut.result()
            except KilledWorker as exc:
                if len(specs) > 1:
                    # Which input of the group killed its workers is unknown: each is
                    # tried alone, so only that one becomes an error row.
                    retry.extend(reversed(specs))
                    rows = []
                else:
                    rows = [_lost_row(specs[0], opts, exc)]
            fut.release()
            for row in rows:
                if row.get("t_task_s") is not None and row.get("status") == "ok":
                    task_s.append(float(row["t_task_s"]))
                take(row)
            fill()
    except KeyboardInterrupt:
        counts["lost"] = sum(len(v) for v, _ in inflight.values())
        with contextlib.suppress(Exception):
            c.cancel([f for _, f in inflight.values()])
        raise


def _progress_bar(progress: bool, total: int) -> Any:
    if not progress:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="batch", unit="input", leave=False)
