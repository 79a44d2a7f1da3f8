"""Batch runs on Dask: many images or sessions into one resumable results table.

``camnoise.batch.run(inputs, out=...)`` writes one Parquet row per input, on a
LocalCluster or a ``distributed.Client`` you pass; :func:`read_results` reads it back,
:func:`repeatability_by_group` flags shots that disagree with their camera/ISO group,
:func:`write_group_report` writes one page per group.  Dask and pyarrow load lazily.
"""

from __future__ import annotations

from camnoise._lazy import lazy_attributes

__all__ = [
    "BatchInterrupted",
    "BatchOptions",
    "BatchSummary",
    "GroupRepeatability",
    "InputSpec",
    "expand_inputs",
    "format_groups",
    "read_results",
    "repeatability_by_group",
    "run",
    "write_group_report",
]

_LAZY = {
    "BatchInterrupted": "camnoise.batch.engine",
    "BatchSummary": "camnoise.batch.engine",
    "run": "camnoise.batch.engine",
    "BatchOptions": "camnoise.batch.jobs",
    "InputSpec": "camnoise.batch.inputs",
    "expand_inputs": "camnoise.batch.inputs",
    "read_results": "camnoise.batch.table",
    "GroupRepeatability": "camnoise.batch.group",
    "format_groups": "camnoise.batch.group",
    "repeatability_by_group": "camnoise.batch.group",
    "write_group_report": "camnoise.batch.group",
}


__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, extra="batch")
