"""The batch results table: ``RESULTS/part-<run id>-<sequence>.parquet``, one row per input.

Partitions are written whole (atomically), so a killed run leaves only whole ones.
A row's key is (``sha256``, ``options_hash``).  Intensities and σ in normalized units.
"""

from __future__ import annotations

import secrets
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from camnoise._atomic import atomic_path
from camnoise._typing import PathLike
from camnoise.errors import InvalidInputError, ReadError

if TYPE_CHECKING:
    import pyarrow as pa

__all__ = ["SIGMA_AT", "ResultsWriter", "existing_keys", "new_run_id", "read_results", "row_key",
           "schema", "sigma_column"]

PART_PREFIX = "part-"
FLUSH_SECONDS = 10.0  # a partition is written at least this often (what a hard kill can lose)
TABLE_SCHEMA_VERSION = 1
SIGMA_AT = (0.1, 0.25, 0.5, 0.75, 0.9)
"""Intensities (normalized units) of the table's flat σ columns."""
FLAT_CHANNELS = ("R", "G", "B", "Y")
"""Channels that get flat σ columns (other channel names are in the full curves only)."""


def sigma_column(channel: str, intensity: float) -> str:
    """Return the name of the flat σ column of ``channel`` at ``intensity`` (``sigma_G_050``)."""
    return f"sigma_{channel}_{round(100 * intensity):03d}"


def _pa() -> Any:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq  # noqa: F401 - loaded for callers of _pa
    except ImportError:
        msg = ("the batch results table needs pyarrow; install it with "
               "pip install 'camnoise[batch]'")
        raise InvalidInputError(msg) from None
    return pa


def schema() -> pa.Schema:
    """Return the pyarrow schema of the results table (one row per input).

    Columns: input (``path``, ``kind``, ``size``, ``mtime_ns``, ``sha256``); run
    (``job``, ``options_hash``, ``options``, ``camnoise_version``, ``run_id``, ``worker``,
    times); outcome (``status``, ``error``, ``error_type``); metadata (``maker``,
    ``model``, ``iso``, ``exposure``, ``height``, ``width``); the result (``channels``,
    ``sigma``, ``valid``, ``lower``/``upper``, flat ``sigma_<channel>_<intensity × 100>``
    columns, ``valid_fraction``, ``confidence``, ``uncertainty``, ``method`` ...).
    """
    pa = _pa()
    curves = pa.list_(pa.list_(pa.float64()))
    fields = [
        ("path", pa.string()), ("kind", pa.string()), ("size", pa.int64()),
        ("mtime_ns", pa.int64()), ("sha256", pa.string()),
        ("job", pa.string()), ("options_hash", pa.string()), ("options", pa.string()),
        ("camnoise_version", pa.string()), ("run_id", pa.string()), ("worker", pa.string()),
        ("status", pa.string()), ("error", pa.string()), ("error_type", pa.string()),
        ("maker", pa.string()), ("model", pa.string()), ("iso", pa.float64()),
        ("exposure", pa.float64()), ("height", pa.int32()), ("width", pa.int32()),
        ("n_channels", pa.int32()), ("channels", pa.list_(pa.string())),
    ]
    fields += [(sigma_column(c, x), pa.float64()) for c in FLAT_CHANNELS for x in SIGMA_AT]
    fields += [
        ("sigma", curves), ("valid", pa.list_(pa.list_(pa.bool_()))), ("lower", curves),
        ("upper", curves), ("valid_fraction", pa.float64()), ("confidence", pa.string()),
        ("uncertainty", pa.float64()), ("uncertainty_source", pa.string()),
        ("split_half", pa.list_(pa.float64())), ("method", pa.string()),
        ("solver_success", pa.bool_()), ("n_samples", pa.int64()),
        ("t_hash_s", pa.float64()), ("t_read_s", pa.float64()),
        ("t_compute_s", pa.float64()), ("t_task_s", pa.float64()),
        ("started_at", pa.timestamp("us", tz="UTC")),
        ("finished_at", pa.timestamp("us", tz="UTC")),
    ]
    return pa.schema(fields, metadata={"camnoise.table_schema_version":
                                       str(TABLE_SCHEMA_VERSION)})


def new_run_id() -> str:
    """Return a run identifier that sorts by start time: ``YYYYmmddTHHMMSS-<8 hex>``."""
    return time.strftime("%Y%m%dT%H%M%S", time.gmtime()) + "-" + secrets.token_hex(4)


def _check_dir(out: Path) -> None:
    if out.exists() and not out.is_dir():
        msg = f"results {out} exists and is not a directory (a results table is a folder)"
        raise InvalidInputError(msg)


def partition_files(out: PathLike) -> list[Path]:
    """Return the whole partitions of a results folder, sorted (temporary files excluded)."""
    d = Path(out)
    if not d.is_dir():
        return []
    return sorted(p for p in d.glob(f"{PART_PREFIX}*.parquet") if p.is_file())


class ResultsWriter:
    """Buffer rows and write them as whole Parquet partitions into ``out``.

    Written at ``partition_rows`` rows or when the oldest is :data:`FLUSH_SECONDS` old.
    """

    def __init__(self, out: PathLike, run_id: str, *, partition_rows: int = 256,
                 protect: Iterable[PathLike] = ()) -> None:
        self.out = Path(out)
        _check_dir(self.out)
        if int(partition_rows) < 1:
            msg = f"partition_rows must be >= 1, got {partition_rows!r}"
            raise InvalidInputError(msg)
        self.run_id = run_id
        self.partition_rows = int(partition_rows)
        self.protect = tuple(protect)
        self._rows: list[dict[str, Any]] = []
        self._since: float | None = None
        self._seq = 0
        self.partitions: list[Path] = []
        self.busy_s = 0.0  # time spent buffering and writing

    def add(self, row: dict[str, Any]) -> None:
        """Buffer one row; write a partition when the buffer is full or old."""
        t = time.perf_counter()
        self._rows.append(dict(row, run_id=self.run_id))
        if self._since is None:
            self._since = time.monotonic()
        self.busy_s += time.perf_counter() - t
        if (len(self._rows) >= self.partition_rows
                or time.monotonic() - self._since >= FLUSH_SECONDS):
            self.flush()

    def flush(self) -> None:
        """Write the buffered rows as one partition (atomically), if any."""
        if not self._rows:
            return
        t = time.perf_counter()
        pa = _pa()
        import pyarrow.parquet as pq

        table = pa.Table.from_pylist(self._rows, schema=schema())
        path = self.out / f"{PART_PREFIX}{self.run_id}-{self._seq:06d}.parquet"
        with atomic_path(path, protect=self.protect) as tmp:
            pq.write_table(table, tmp, compression="zstd")
        self._seq += 1
        self.partitions.append(path)
        self._rows = []
        self._since = None
        self.busy_s += time.perf_counter() - t


def _read_table(out: PathLike, columns: Sequence[str] | None = None) -> pa.Table:
    pa = _pa()
    import pyarrow.parquet as pq

    d = Path(out)
    if not d.exists():
        msg = f"results {d} do not exist (run camnoise batch ... --out {d} first)"
        raise ReadError(msg)
    _check_dir(d)
    files = partition_files(d)
    sch = schema()
    if not files:
        return sch.empty_table() if columns is None else pa.schema(
            [sch.field(c) for c in columns]).empty_table()
    tables = []
    for f in files:
        try:
            t = pq.read_table(f, columns=list(columns) if columns is not None else None)
        except (OSError, ValueError) as exc:
            msg = f"{f}: unreadable results partition ({exc})"
            raise ReadError(msg) from None
        tables.append(t)
    return pa.concat_tables(tables, promote_options="default")


def row_key(sha: Any, path: Any, options_hash: Any) -> tuple[str, str]:
    """Key of a row: its content hash (its path when unreadable) and options hash."""
    return (str(sha) if sha is not None else f"path:{path}", str(options_hash))


def read_results(out: PathLike, *, columns: Sequence[str] | None = None,
                 dedupe: bool = True) -> pa.Table:
    """Read a results folder into one pyarrow Table.

    Parameters
    ----------
    out : str or Path
        The results folder written by :func:`camnoise.batch.run`.
    columns : sequence of str, optional
        Only these columns (the key columns are read as well when deduping).
    dedupe : bool
        One row per (sha256, options_hash), else path: ``ok`` before ``error``,
        then the most recently finished.

    Returns
    -------
    pyarrow.Table

    Raises
    ------
    ReadError
        Missing folder or unreadable partition.
    """
    cols = None if columns is None else list(dict.fromkeys(
        [*columns, *(("sha256", "path", "options_hash", "status", "finished_at")
                     if dedupe else ())]))
    table = _read_table(out, cols)
    if not dedupe or table.num_rows == 0:
        return table if columns is None else table.select(list(columns))
    sha = table.column("sha256").to_pylist()
    path = table.column("path").to_pylist()
    opts = table.column("options_hash").to_pylist()
    ok = [s == "ok" for s in table.column("status").to_pylist()]
    fin = table.column("finished_at").cast("int64").to_pylist()
    best: dict[tuple[str, str], int] = {}
    for i in range(table.num_rows):
        k = row_key(sha[i], path[i], opts[i])
        j = best.get(k)
        if j is None or (ok[i], fin[i] or 0) > (ok[j], fin[j] or 0):
            best[k] = i
    # A row without a hash (the input was unreadable then) gives way to a row of the
    # same path that has one (the input was readable later).
    hashed = {(path[i], opts[i]) for i in best.values() if sha[i] is not None}
    keep = np.array(sorted(i for i in best.values()
                           if sha[i] is not None or (path[i], opts[i]) not in hashed),
                    dtype=np.int64)
    table = table.take(keep)
    return table if columns is None else table.select(list(columns))


@dataclass(frozen=True)
class ExistingKeys:
    """What a results folder already holds for one options hash (error rows unless retried)."""

    sha256: np.ndarray  # S64, sorted
    stat: frozenset[tuple[str, int, int]]  # (path, size, mtime_ns): skipped without hashing
    unreadable: frozenset[str]  # paths of rows without a hash


def existing_keys(out: PathLike, options_hash: str, *, retry_errors: bool = False
                  ) -> ExistingKeys:
    """Keys already in ``out`` for ``options_hash`` (empty when ``out`` does not exist)."""
    if not Path(out).exists():
        return ExistingKeys(np.array([], dtype="S64"), frozenset(), frozenset())
    t = _read_table(out, ["sha256", "path", "size", "mtime_ns", "options_hash", "status"])
    shas: set[bytes] = set()
    stat: set[tuple[str, int, int]] = set()
    unreadable: set[str] = set()
    cols = [t.column(c).to_pylist() for c in
            ("sha256", "path", "size", "mtime_ns", "options_hash", "status")]
    for sha, path, size, mtime, opts, status in zip(*cols, strict=True):
        if opts != options_hash or (retry_errors and status != "ok"):
            continue
        if sha is not None:
            shas.add(str(sha).encode("ascii"))
        elif path is not None:
            unreadable.add(str(path))
        if path is not None and size is not None and mtime is not None:
            stat.add((str(path), int(size), int(mtime)))
    arr = np.array(sorted(shas), dtype="S64")
    return ExistingKeys(arr, frozenset(stat), frozenset(unreadable))
