"""Old module paths from before the sub-packages, kept working with a DeprecationWarning.

``import camnoise.simulate`` (or ``from camnoise.simulate import true_nlf``) still
works: a finder on ``sys.meta_path`` answers for each old name, warns, and puts
the module from its new place under the old name. ``camnoise.compare`` is not
aliased: it is the comparison function, and a module of the same name shadowed
it once imported.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings
from types import ModuleType

__all__ = ["MOVED", "install"]

#: Old module path → new module path.
MOVED: dict[str, str] = {
    "camnoise.crf": "camnoise.model.crf",
    "camnoise.simulate": "camnoise.model.simulate",
    "camnoise.prior": "camnoise.model.prior",
    "camnoise.segment": "camnoise.single.segment",
    "camnoise.estimate": "camnoise.single.estimate",
    "camnoise.posterior": "camnoise.single.posterior",
    "camnoise.stack": "camnoise.stacks.stack",
    "camnoise.emva": "camnoise.stacks.emva",
    "camnoise.session": "camnoise.stacks.session",
    "camnoise.report": "camnoise.outputs.report",
    "camnoise.export": "camnoise.outputs.export",
    "camnoise.repeat": "camnoise.outputs.repeat",
}


def _caller_stacklevel() -> int:
    """``stacklevel`` that points at the importing code.

    ``warnings.warn`` does not count the frozen importlib frames, so only the
    frames of this module and of ``importlib/__init__.py`` are counted here.
    """
    frame = sys._getframe(1)
    level = 1
    while frame is not None:
        name = frame.f_code.co_filename
        if name.startswith("<frozen importlib"):
            pass
        elif name in (__file__, importlib.__file__):
            level += 1
        else:
            break
        frame = frame.f_back  # type: ignore[assignment]
    return level


class _AliasLoader(importlib.abc.Loader):
    def __init__(self, old: str, new: str) -> None:
        self.old, self.new = old, new

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> None:
        return None

    def exec_module(self, module: ModuleType) -> None:
        msg = f"{self.old} moved to {self.new}; import it from there"
        warnings.warn(msg, DeprecationWarning, stacklevel=_caller_stacklevel())
        # The import system returns what sys.modules holds under the old name.
        sys.modules[self.old] = importlib.import_module(self.new)


class _MovedFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname: str, path: object, target: object = None
                  ) -> importlib.machinery.ModuleSpec | None:
        new = MOVED.get(fullname)
        if new is None:
            return None
        return importlib.machinery.ModuleSpec(fullname, _AliasLoader(fullname, new))


def install() -> None:
    """Put the finder on ``sys.meta_path`` once."""
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.append(_MovedFinder())
