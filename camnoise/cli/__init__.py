"""The ``camnoise`` command line: ``main(argv) -> int``.

One module per command group (``estimate``, ``stack``, ``repeat``,
``simulate``, ``apply``, ``report``); :mod:`camnoise.cli.parser` holds the
top-level parser, the registry of command modules and :func:`main`.
"""

from camnoise.cli.parser import main

__all__ = ["main"]
