"""The ``camnoise`` command line: ``main(argv) -> int``."""

from camnoise.cli.app import main

__all__ = ["main"]
