import importlib
import subprocess
import sys

import pytest

import camnoise
from camnoise import _moved


def test_every_public_name_resolves():
    # Each lazy name is the object its home module defines, not a stand-in.
    for name, home in camnoise._LAZY.items():
        assert getattr(camnoise, name) is getattr(importlib.import_module(home), name), name
    assert set(camnoise.__all__) <= set(dir(camnoise))


def test_compare_is_the_function_after_importing_its_module():
    # `from camnoise.outputs.compare import Comparison` must not shadow camnoise.compare.
    from camnoise.outputs.compare import Comparison  # noqa: F401

    assert callable(camnoise.compare)
    assert camnoise.compare is importlib.import_module("camnoise.outputs.compare").compare


@pytest.mark.parametrize(("old", "new"), sorted(_moved.MOVED.items()))
def test_old_module_paths_warn_and_alias_the_new_module(old, new):
    code = (
        "import warnings, importlib, sys\n"
        "warnings.simplefilter('always')\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        f"    old = importlib.import_module({old!r})\n"
        f"new = importlib.import_module({new!r})\n"
        "assert old is new, (old, new)\n"
        "assert any(issubclass(x.category, DeprecationWarning) and 'moved to' in str(x.message)"
        " for x in w), [str(x.message) for x in w]\n"
        f"assert getattr(sys.modules['camnoise'], {old.rsplit('.', 1)[1]!r}) is new\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_moved_module_warning_points_at_the_importer(tmp_path):
    script = tmp_path / "user_script.py"
    script.write_text(
        "import warnings\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        "    from camnoise.simulate import true_nlf\n"
        "print(w[0].filename)\n"
    )
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == str(script)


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
