"""The ``camnoise`` command line: ``main(argv) -> int``.

One module per command (``estimate`` also runs ``posterior``, ``apply`` runs
``denoise`` and ``edges``); :mod:`camnoise.cli.parser` holds the table of
commands and :func:`main`, :mod:`camnoise.cli._context` the run and its output.
"""

from camnoise.cli.parser import main

__all__ = ["main"]
