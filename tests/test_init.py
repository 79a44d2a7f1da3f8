"""camnoise's public API: ``camnoise.__all__`` and docs/api.md agree, and every name imports."""

import importlib
import re
import subprocess
import sys
from pathlib import Path

import pytest

import camnoise

API_MD = Path(__file__).resolve().parent.parent / "docs" / "api.md"


def _table(section: str) -> list[str]:
    """First cells (in backticks) of the table under ``## section`` in docs/api.md."""
    text = API_MD.read_text(encoding="utf-8")
    body = text.split(f"\n## {section}\n", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"^\| `([^`]+)` \|", body, flags=re.MULTILINE)


def test_all_is_what_docs_api_lists():
    listed = _table("`camnoise`")
    assert len(listed) == len(set(listed))
    assert sorted(listed) == sorted(camnoise.__all__)


def test_every_top_level_name_is_the_object_of_its_home_module():
    for name in camnoise.__all__:
        value = getattr(camnoise, name)
        home = camnoise._LAZY.get(name)
        if home is not None:
            assert value is getattr(importlib.import_module(home), name), name
    assert set(camnoise.__all__) <= set(dir(camnoise))


@pytest.mark.parametrize("module", _table("Public modules"))
def test_every_public_module_imports_with_its_all(module):
    mod = importlib.import_module(module)
    assert mod.__all__, module
    for name in mod.__all__:
        assert hasattr(mod, name), f"{module}.{name}"


def test_import_is_light():
    # `import camnoise` must not pull in the heavy optional dependencies.
    code = (
        "import sys, camnoise; "
        "print(','.join(m for m in ('cv2', 'rawpy', 'OpenEXR', 'emcee', 'matplotlib', 'scipy')"
        " if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_unknown_attribute_raises_attribute_error():
    with pytest.raises(AttributeError, match="no_such_name"):
        camnoise.no_such_name  # noqa: B018
    # Old module paths from before the sub-packages are gone, not aliased.
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("camnoise.simulate")
