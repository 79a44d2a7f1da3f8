"""tools/check_structure.py: the package's structure, and the checker finding what it checks."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import textwrap
from pathlib import Path
from types import ModuleType

import pytest

REPO = Path(__file__).resolve().parent.parent
SCRIPT = REPO / "tools" / "check_structure.py"


def _checker() -> ModuleType:
    spec = importlib.util.spec_from_file_location("check_structure", SCRIPT)
    assert spec is not None
    assert spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["check_structure"] = mod  # dataclasses look the module up by name
    spec.loader.exec_module(mod)
    return mod


def _package(tmp_path: Path, files: dict[str, str]) -> Path:
    root = tmp_path / "pkg"
    for rel, text in {"__init__.py": "", **files}.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(textwrap.dedent(text))
    return root


def test_repository_passes_every_check_strictly():
    # No cycle, no private name across sub-packages, no module over 600 lines, no
    # inspect.signature, and the bounded public functions within their parameter limit.
    out = subprocess.run([sys.executable, str(SCRIPT), "--strict"], capture_output=True,
                         text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    for check in ("cycles", "private-imports", "module-size", "inspect-signature",
                  "parameters"):
        assert f"ok     {check}:" in out.stdout, out.stdout


def test_function_level_import_cycle_is_found(tmp_path):
    # The pattern the model sub-package had: a -> b at module level, b -> c
    # inside a function, c -> a under TYPE_CHECKING.
    root = _package(tmp_path, {
        "model/__init__.py": "",
        "model/a.py": "from pkg.model import b\n",
        "model/b.py": "def f():\n    from pkg.model.c import thing\n",
        "model/c.py": ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                       "    from pkg.model.a import X\nthing = 1\n"),
        "model/d.py": "from pkg.model import a\n",  # imports into the cycle, not part of it
    })
    res = _checker().check_cycles(_checker().load_modules(root))
    assert len(res.problems) == 1
    assert "pkg.model.a, pkg.model.b, pkg.model.c" in res.problems[0]
    assert "pkg.model.d" not in res.problems[0]
    out = subprocess.run([sys.executable, str(SCRIPT), "--package", str(root)],
                         capture_output=True, text=True)
    assert out.returncode == 1
    assert "FAIL   cycles" in out.stdout


def test_cross_subpackage_private_imports_are_found(tmp_path):
    root = _package(tmp_path, {
        "base.py": "_helper = 1\n",
        "x/__init__.py": "",
        "x/one.py": "_own = 1\n",
        "x/two.py": "from pkg.x.one import _own\nfrom pkg import _private_module\n",
        "_private_module.py": "",
        "y/__init__.py": "",
        "y/three.py": "from pkg.base import _helper\nfrom pkg.x.one import _own as own\n",
    })
    res = _checker().check_private_imports(_checker().load_modules(root))
    # Within x/ a private name is fine, and so is a private module; across
    # sub-packages (the top-level modules are a group of their own) it is not.
    assert sorted(p.split(": ", 1)[1] for p in res.problems) == [
        "from pkg.base import _helper", "from pkg.x.one import _own"]


def test_size_signature_and_parameter_checks_report_and_fail_when_strict(tmp_path):
    params = ", ".join(f"p{i}" for i in range(9))
    root = _package(tmp_path, {
        "big.py": "x = 1\n" * 601,
        "est.py": (f"import inspect\ndef estimate_nlf({params}):\n"
                   "    return inspect.signature(estimate_nlf)\n"
                   "def measure_stack_nlf(a, *, b=1, **kw):\n    pass\n"
                   "def sample_posterior(fit, *, rng=None):\n    pass\n"),
    })
    chk = _checker()
    results = {r.check: r for r in chk.run(root)}
    assert results["module-size"].problems == ["pkg.big: 601 lines (> 600)"]
    assert [p.split(":")[0] for p in results["inspect-signature"].problems] == ["pkg.est"]
    assert results["parameters"].problems == ["pkg.est.estimate_nlf has 9 parameters (> 8)"]
    assert "pkg.est.measure_stack_nlf: 3" in results["parameters"].summary
    assert not results["cycles"].problems
    assert chk.main(["--package", str(root)]) == 0  # reported, not failed
    assert chk.main(["--package", str(root), "--strict"]) == 1


@pytest.mark.parametrize("missing", ["estimate_nlf", "measure_stack_nlf"])
def test_a_bounded_function_that_is_missing_is_a_problem(tmp_path, missing):
    chk = _checker()
    present = [name for name in chk.BOUNDED_FUNCTIONS if name != missing]
    root = _package(tmp_path, {"m.py": "".join(f"def {n}(a):\n    pass\n" for n in present)})
    res = chk.check_parameters(chk.load_modules(root), 8)
    assert res.problems == [f"{missing} not found in the package"]


def test_every_third_party_import_of_the_package_is_declared():
    # Pillow (imported by camnoise.io) was once used without being declared.
    import ast
    import tomllib

    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    # Optional extras count as declared (their imports sit inside the functions that
    # need them), except the test and dev extras, which the package never imports.
    deps = list(project["dependencies"])
    optional_reqs: list[str] = []
    for extra, reqs in project.get("optional-dependencies", {}).items():
        if extra not in ("test", "dev"):
            optional_reqs += reqs
    import_name = {"opencv-contrib-python-headless": "cv2", "pillow": "PIL",
                   "openexr": "OpenEXR", "scikit-image": "skimage", "pywavelets": "pywt"}

    def imported(reqs):
        names = {d.split(">")[0].split("=")[0].split("[")[0].strip().lower() for d in reqs}
        return {import_name.get(n, n) for n in names}

    # The GPL 'ponomarenko' (the colom-buades estimator plugin) is never declared.
    optional = imported(optional_reqs) | {"ponomarenko"}
    declared = imported(deps) | optional
    used: set[str] = set()
    for path in (REPO / "camnoise").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                used.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                used.add(node.module.split(".")[0])
    third_party = used - set(sys.stdlib_module_names) - {"camnoise"}
    assert third_party, "no third-party import found: the scan is broken"
    assert third_party <= declared, sorted(third_party - declared)
    # The peer plugins' optional packages may only be imported inside the functions
    # that need them (camnoise.plugins.peers is imported by every --method listing).
    peers = imported(project["optional-dependencies"]["peers"]) | {"ponomarenko"}
    for path in (REPO / "camnoise").rglob("*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        top = {a.name.split(".")[0] for n in tree.body if isinstance(n, ast.Import)
               for a in n.names}
        top |= {n.module.split(".")[0] for n in tree.body
                if isinstance(n, ast.ImportFrom) and n.module and not n.level}
        assert not top & peers, (path, sorted(top & peers))
