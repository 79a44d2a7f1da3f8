"""Package attributes that import their module on first use (PEP 562 ``__getattr__``).

``camnoise`` and ``camnoise.batch`` name their public functions without importing
the modules that hold them, so that ``import camnoise`` stays fast and the batch
extra (Dask, pyarrow) is only needed when a batch name is used.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["lazy_attributes"]


def lazy_attributes(
    package: str, table: Mapping[str, str], *, extra: str | None = None,
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """Return the ``__getattr__`` and ``__dir__`` of a package whose ``table`` maps name -> module.

    A name is imported on first use and kept; ``extra`` names the pip extra to suggest.
    """

    def __getattr__(name: str) -> Any:
        module = table.get(name)
        if module is None:
            msg = f"module {package!r} has no attribute {name!r}"
            raise AttributeError(msg)
        try:
            value = getattr(importlib.import_module(module), name)
        except ImportError as exc:
            if extra is None:
                raise
            msg = (f"{package}.{name} needs the {extra} extra ({exc}); install it with "
                   f"pip install 'camnoise[{extra}]'")
            raise ImportError(msg) from exc
        vars(sys.modules[package])[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(table))

    return __getattr__, __dir__
