"""tools/check_structure.py: the package's structure, and the checker finding what it checks."""

from __future__ import annotations

import ast
import importlib.util
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path
from types import ModuleType

import pytest

REPO = Path(__file__).resolve().parent.parent
SCRIPT = REPO / "tools" / "check_structure.py"
#: Checks that fail today in areas still being reworked, and where.
#: xfail is strict: a check that starts passing fails here until it is taken off this list.
PENDING: dict[str, str] = {}
CHECKS = ("layers", "cycles", "function-imports", "private-imports", "doc-paths", "module-size",
          "orphans", "inspect-signature", "parameters", "tools-assign", "tools-private",
          "tools-eval", "tools-cycles")


def _checker() -> ModuleType:
    spec = importlib.util.spec_from_file_location("check_structure", SCRIPT)
    assert spec is not None
    assert spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["check_structure"] = mod  # dataclasses look the module up by name
    spec.loader.exec_module(mod)
    return mod


def _repo(tmp_path: Path, files: dict[str, str]) -> Path:
    """A repository with ``pkg/`` (and whatever else ``files`` holds); returns ``pkg/``."""
    for rel, text in {"pkg/__init__.py": "", **files}.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(textwrap.dedent(text))
    return tmp_path / "pkg"


def _problems(root: Path, check: str) -> list[str]:
    chk = _checker()
    return next(r for r in chk.run(root) if r.check == check).problems


@pytest.fixture(scope="module")
def strict_run() -> str:
    out = subprocess.run([sys.executable, str(SCRIPT), "--strict"], capture_output=True,
                         text=True, check=False)
    assert out.stderr == ""
    return out.stdout


@pytest.mark.parametrize("check", [
    pytest.param(c, marks=pytest.mark.xfail(reason=PENDING[c], strict=True)) if c in PENDING
    else c for c in CHECKS])
def test_repository_passes_check_strictly(strict_run, check):
    assert f"ok     {check}:" in strict_run, strict_run


def test_layers_point_down(tmp_path):
    root = _repo(tmp_path, {
        "pkg/errors.py": "",
        "pkg/_util.py": "from pkg import errors\n",
        "pkg/nlf.py": "from pkg import _util\n",
        "pkg/model/__init__.py": "",
        "pkg/model/a.py": "from pkg.single import b\n",  # up: 2 -> 3
        "pkg/single/__init__.py": "",
        "pkg/single/b.py": "from pkg.nlf import x\nimport pkg.model.a\n",
        "pkg/stacks/__init__.py": "",
        "pkg/stacks/c.py": "import pkg\n",  # the package itself is the top
        "pkg/newthing.py": "",
    })
    problems = _problems(root, "layers")
    assert [p.split(": ", 1)[1] for p in problems] == [
        "pkg.model.a (layer 2) imports pkg.single.b (layer 3)",
        "in no layer (add it to LAYERS and ARCHITECTURE.md)",
        "pkg.stacks.c (layer 3) imports pkg (layer 7)",
    ]


def test_function_level_import_cycle_is_found(tmp_path):
    # The pattern the model sub-package had: a -> b at module level, b -> c
    # inside a function, c -> a under TYPE_CHECKING.
    root = _repo(tmp_path, {
        "pkg/model/__init__.py": "",
        "pkg/model/a.py": "from pkg.model import b\n",
        "pkg/model/b.py": "def f():\n    from pkg.model.c import thing\n",
        "pkg/model/c.py": ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                           "    from pkg.model.a import X\nthing = 1\n"),
        "pkg/model/d.py": "from pkg.model import a\n",  # imports into the cycle, not part of it
    })
    chk = _checker()
    res = chk.check_cycles(chk.load_modules(root))
    assert len(res.problems) == 1
    assert "pkg.model.a, pkg.model.b, pkg.model.c" in res.problems[0]
    assert "pkg.model.d" not in res.problems[0]
    out = subprocess.run([sys.executable, str(SCRIPT), "--package", str(root)],
                         capture_output=True, text=True, check=False)
    assert out.returncode == 1
    assert "FAIL   cycles" in out.stdout


def test_function_level_imports_only_of_heavy_optional_dependencies(tmp_path):
    root = _repo(tmp_path, {
        "pkg/nlf.py": "",
        "pkg/io/__init__.py": "",
        "pkg/io/r.py": """
            import json

            def read(p):
                import cv2
                from scipy import optimize
                from scipy.optimize import minimize
                import matplotlib.pyplot as plt
                from pkg import nlf
                import scipy
                from collections import OrderedDict
                return lambda: __import__("x")

            class C:
                def m(self):
                    import rawpy
                    from scipy.fft import rfft
        """,
    })
    problems = [p.split(": ", 1)[1] for p in _problems(root, "function-imports")]
    assert problems == [
        "from pkg import nlf (a camnoise module: import it at the top of the module)",
        "import scipy (not a heavy optional dependency: import it at the top of the module)",
        "from collections import OrderedDict (not a heavy optional dependency: import it at the "
        "top of the module)",
        "from scipy.fft import rfft (not a heavy optional dependency: import it at the top "
        "of the module)",
    ]


def test_cross_subpackage_private_imports_are_found(tmp_path):
    root = _repo(tmp_path, {
        "pkg/base.py": "_helper = 1\n",
        "pkg/x/__init__.py": "",
        "pkg/x/one.py": "_own = 1\n",
        "pkg/x/two.py": "from pkg.x.one import _own\nfrom pkg import _private_module\n",
        "pkg/_private_module.py": "",
        "pkg/y/__init__.py": "",
        "pkg/y/three.py": "from pkg.base import _helper\nfrom pkg.x.one import _own as own\n",
    })
    chk = _checker()
    res = chk.check_private_imports(chk.load_modules(root))
    # Within x/ a private name is fine, and so is a private module; across
    # sub-packages (the top-level modules are a group of their own) it is not.
    assert sorted(p.split(": ", 1)[1] for p in res.problems) == [
        "from pkg.base import _helper", "from pkg.x.one import _own"]


def test_cited_docs_must_exist(tmp_path):
    root = _repo(tmp_path, {
        "docs/here.md": "",
        "tools/results/run.md": "",
        "pkg/nlf.py": '''
            """See docs/here.md and docs/gone.md."""
            # measured in tools/results/run.md, tools/results/missing.md.
            X = "docs/here.md#a-section"
            url = "https://example.org/docs/elsewhere.md"
        ''',
    })
    problems = [p.split(": ", 1)[1] for p in _problems(root, "doc-paths")]
    assert problems == ["docs/gone.md does not exist", "tools/results/missing.md does not exist"]


def test_a_module_over_800_lines_says_why_in_its_first_docstring_line(tmp_path):
    body = "x = 1\n" * 800
    root = _repo(tmp_path, {
        "pkg/nlf.py": '"""The types."""\n' + body,
        "pkg/errors.py": '"""The errors; long because each needs its story."""\n' + body,
        "pkg/_small.py": '"""Small."""\n' + "x = 1\n" * 798,
    })
    assert [p.split(":")[0] for p in _problems(root, "module-size")] == ["pkg.nlf"]


def test_every_module_is_imported_by_the_package_or_is_an_entry(tmp_path):
    root = _repo(tmp_path, {
        "pyproject.toml": """
            [project.scripts]
            pkg = "pkg.cli:main"
            [project.entry-points."pkg.things"]
            one = "pkg.plug:thing"
        """,
        "pkg/__init__.py": ('_LAZY = {"f": "pkg.lazy"}\nimport importlib\n'
                            'def __getattr__(name):\n'
                            '    return importlib.import_module(f"pkg.{name}")\n'),
        "pkg/__main__.py": "from pkg.cli import main\n",
        "pkg/cli.py": ("import importlib\nfrom pkg.single.used import f\n"
                       'def run(name):\n    importlib.import_module(f"pkg.stacks.{name}")\n'),
        "pkg/plug.py": "",
        "pkg/lazy.py": "",
        "pkg/single/__init__.py": "",
        "pkg/single/used.py": "",
        "pkg/single/lab_only.py": "from pkg.single import used\n",
        "pkg/stacks/__init__.py": "",
        "pkg/stacks/command.py": "",  # imported by name, f"pkg.stacks.{name}"
    })
    assert _problems(root, "orphans") == [
        "pkg.single.lab_only: imported by no module of the package and not an entry"]


def test_tools_assign_no_package_attribute_call_no_eval_and_import_no_circle(tmp_path):
    root = _repo(tmp_path, {
        "pkg/single/__init__.py": "",
        "pkg/single/ex.py": "FACTOR = 1\n_PRIVATE = 2\n",
        "tools/a.py": """
            import pkg.single.ex
            from pkg.single import ex as e
            from pkg.single.ex import FACTOR
            import b

            e.FACTOR = 2
            pkg.single.ex.FACTOR += 1
            setattr(e, "FACTOR", 3)
            FACTOR = 4  # a local name: fine
            local = object()
            local.FACTOR = 5  # not a package object: fine
            eval("1 + 1")
        """,
        "tools/b.py": "from lab import c\n",
        "tools/lab/__init__.py": "",
        "tools/lab/c.py": "from pkg.single.ex import _PRIVATE\nimport a\nfrom . import d\n",
        "tools/lab/d.py": "from pkg import _util\nfrom pkg.single import ex\nex._PRIVATE\n",
    })
    assert [p.split(": ", 1)[1] for p in _problems(root, "tools-assign")] == [
        "assigns e.FACTOR of pkg.single.ex",
        "assigns pkg.single.ex.FACTOR of pkg",
        "assigns e.? of pkg.single.ex",
    ]
    assert [p.split(": ", 1)[1] for p in _problems(root, "tools-eval")] == ["eval("]
    assert [p.split(": ", 1)[1] for p in _problems(root, "tools-private")] == [
        "pkg.single.ex._PRIVATE", "pkg._util", "pkg.single.ex._PRIVATE"]
    (cycle,) = _problems(root, "tools-cycles")
    assert cycle.startswith("cycle among a, b, lab.c (")


def test_size_signature_and_parameter_checks_report_and_fail_when_strict(tmp_path):
    params = ", ".join(f"p{i}" for i in range(9))
    root = _repo(tmp_path, {
        "pkg/nlf.py": (f"import inspect\ndef estimate_nlf({params}):\n"
                       "    return inspect.signature(estimate_nlf)\n"
                       "def measure_stack_nlf(a, *, b=1, **kw):\n    pass\n"
                       "def sample_posterior(fit, *, rng=None):\n    pass\n"),
    })
    chk = _checker()
    results = {r.check: r for r in chk.run(root)}
    assert [p.split(":")[0] for p in results["inspect-signature"].problems] == ["pkg.nlf"]
    assert results["parameters"].problems == ["pkg.nlf.estimate_nlf has 9 parameters (> 8)"]
    assert "pkg.nlf.measure_stack_nlf: 3" in results["parameters"].summary
    assert not results["cycles"].problems
    assert chk.main(["--package", str(root)]) == 0  # reported, not failed
    assert chk.main(["--package", str(root), "--strict"]) == 1


@pytest.mark.parametrize("missing", ["estimate_nlf", "measure_stack_nlf"])
def test_a_bounded_function_that_is_missing_is_a_problem(tmp_path, missing):
    chk = _checker()
    present = [name for name in chk.BOUNDED_FUNCTIONS if name != missing]
    root = _repo(tmp_path, {"pkg/m.py": "".join(f"def {n}(a):\n    pass\n" for n in present)})
    res = chk.check_parameters(chk.load_modules(root), 8)
    assert res.problems == [f"{missing} not found in the package"]


def test_every_third_party_import_of_the_package_is_declared():
    # Pillow (imported by camnoise.io) was once used without being declared.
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

    # The GPL 'ponomarenko' (the colom-buades peer) is never declared.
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
