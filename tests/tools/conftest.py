"""Load a script of tools/ as a module (the lab, tools/lab, is importable as ``lab``:
pyproject's pytest ``pythonpath`` puts tools/ on sys.path)."""

import importlib.util
import sys
from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parents[2] / "tools"


@pytest.fixture
def load_tool(monkeypatch):
    def load(name: str):
        spec = importlib.util.spec_from_file_location(f"{name}_under_test", TOOLS / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        monkeypatch.setitem(sys.modules, spec.name, mod)  # dataclasses look their module up
        spec.loader.exec_module(mod)
        return mod

    return load
