"""The stack measurement in one import: :func:`measure_stack_nlf` and its options.

The implementation is split by job: :mod:`~camnoise.stacks.options` (the
validated settings), :mod:`~camnoise.stacks.frames` (reading, prefetch),
:mod:`~camnoise.stacks.accumulate` (per-pixel sums), :mod:`~camnoise.stacks.corrections`
(registration, drift, correlation, outliers), :mod:`~camnoise.stacks.run` (one
measurement in progress), :mod:`~camnoise.stacks.checkpoint`,
:mod:`~camnoise.stacks.binning`, :mod:`~camnoise.stacks.fpn` and
:mod:`~camnoise.stacks.measure` (the entry point).
"""

from __future__ import annotations

from camnoise.stacks.accumulate import M2_DTYPE
from camnoise.stacks.measure import StackInterrupted, measure_stack_nlf
from camnoise.stacks.options import StackOptions

__all__ = ["M2_DTYPE", "StackInterrupted", "StackOptions", "measure_stack_nlf"]
