"""NLF from exposure stacks: accumulation, corrections, EMVA 1288, calibration sessions.

:mod:`~camnoise.stacks.measure` (the entry point, re-exported by
:mod:`~camnoise.stacks.stack`) reads frames (:mod:`~camnoise.stacks.frames`) into
per-pixel sums (:mod:`~camnoise.stacks.accumulate`) while
:mod:`~camnoise.stacks.run` applies the corrections
(:mod:`~camnoise.stacks.corrections`) and :mod:`~camnoise.stacks.binning` pools
them into a ``StackNLF`` (with :mod:`~camnoise.stacks.fpn`).  Sessions
(:mod:`~camnoise.stacks.session`), EMVA 1288 data sets
(:mod:`~camnoise.stacks.emva`) and photon-transfer series
(:mod:`~camnoise.stacks.series`, :mod:`~camnoise.stacks.ptc`) build on it.
"""
