"""The ``camnoise`` command line: ``main(argv) -> int``.

One module per command; :mod:`camnoise.cli.parser` holds the table of commands.
"""

from camnoise.cli.parser import main

__all__ = ["main"]
