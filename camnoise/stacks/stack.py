"""The stack measurement in one import: :func:`measure_stack_nlf` and its options."""

from __future__ import annotations

from camnoise.stacks.accumulate import M2_DTYPE
from camnoise.stacks.measure import StackInterrupted, measure_stack_nlf
from camnoise.stacks.options import StackOptions

__all__ = ["M2_DTYPE", "StackInterrupted", "StackOptions", "measure_stack_nlf"]
