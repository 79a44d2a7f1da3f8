"""Structural rules of the camnoise package and its tools; prints each check, exits 1 on a failure.

Everything is read from the source with ``ast`` and ``tokenize`` (nothing is
imported).  The layers are those of docs/ARCHITECTURE.md, bottom up::

    0  errors, every top-level private module (_typing, _validate, _atomic, ...)
    1  nlf
    2  model, io
    3  single, stacks
    4  outputs, apply
    5  batch, plugins
    6  cli
    7  the package itself (camnoise/__init__.py) and __main__

Checks on the package (an import is any ``import``/``from`` statement, at
module level, in a function or under ``if TYPE_CHECKING:``, and each string
value of a module-level ``_LAZY`` dict, the names a package imports on first
use):

- ``layers``: no module imports a module of a higher layer; every module has
  a layer.
- ``cycles``: no import cycle between modules.
- ``function-imports``: an import inside a function is of a heavy optional
  dependency only (:data:`HEAVY`), never of a camnoise module.
- ``private-imports``: no ``from camnoise.x import _name`` of a private name
  defined in another sub-package (the top-level modules form one group).
- ``doc-paths``: every ``docs/...`` or ``tools/results/...`` path cited in a
  comment or string of the package exists.
- ``module-size``: no module over :data:`MAX_LINES` lines unless the first
  line of its docstring says why, with the words "long because".
- ``orphans``: every module is imported by another module of the package (an
  ``importlib.import_module`` of a literal name, or of an f-string starting
  with a sub-package's name ``"pkg.sub."``, imports those modules) or is an
  entry: the package itself, ``__main__``, ``cli``, or a module named by
  ``[project.scripts]`` or ``[project.entry-points.*]`` in pyproject.toml (a
  module only tools/ or tests use belongs in tools/).
- ``inspect-signature``: no ``inspect.signature`` in the package.
- ``parameters``: :data:`BOUNDED_FUNCTIONS` take at most ``--max-params``
  parameters (8) each.

Checks on tools/ (every ``.py`` file below it):

- ``tools-assign``: no assignment to an attribute of a name bound by a
  camnoise import (``extrapolate.X = ...``, ``camnoise.a.b.X = ...``,
  ``setattr(module, ...)``).
- ``tools-private``: no camnoise module or name starting with ``_`` is
  imported or used (tools use the public API only).
- ``tools-eval``: no call of ``eval`` or ``exec``.
- ``tools-cycles``: no import cycle among the tools' own modules.

Without ``--strict`` only ``cycles`` and ``private-imports`` fail; the other
checks print ``REPORT``.  ``--strict`` makes every check fail.

Usage::

    python tools/check_structure.py [--strict] [--package camnoise]
"""

from __future__ import annotations

import argparse
import ast
import io
import re
import sys
import tokenize
import tomllib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
#: Checks that fail without --strict.
ALWAYS_FAIL = ("cycles", "private-imports")
#: Layer of each top-level name of the package (private top-level modules: 0).
LAYERS = {"errors": 0, "nlf": 1, "model": 2, "io": 2, "single": 3, "stacks": 3, "outputs": 4,
          "apply": 4, "batch": 5, "plugins": 5, "cli": 6, "__main__": 7}
TOP_LAYER = 7
#: Third-party modules a function may import, so that importing the modules that use them
#: stays fast (``scipy.io`` alone takes 0.4 s: it loads ``scipy.sparse``).
#: Dependencies a function may import where it needs them: each costs start-up time or memory
#: that most commands never use (scipy.special: 0.26 s of CPU at start-up of ``stack``,
#: ``report`` and ``simulate``, and 16 MB of every stack's peak memory, for a few quantiles).
HEAVY = ("cv2", "rawpy", "OpenEXR", "emcee", "matplotlib", "scipy.signal", "scipy.optimize",
         "scipy.ndimage", "scipy.io", "scipy.special", "dask", "distributed", "pyarrow",
         "scipy.stats", "astropy", "tqdm", "PIL")
MAX_LINES = 800
#: Public functions whose parameter count is bounded.
BOUNDED_FUNCTIONS = ("estimate_nlf", "sample_posterior", "measure_stack_nlf")
_CITED = re.compile(r"(?<![\w/.])((?:docs|tools/results)/[\w./-]*[\w/])")


@dataclass
class Module:
    name: str
    path: Path
    tree: ast.Module
    text: str
    is_package: bool

    @property
    def lines(self) -> int:
        return len(self.text.splitlines())


@dataclass
class Import:
    target: str  # the module imported
    name: str | None  # the name imported from it, when that is not a module
    line: int
    in_function: bool
    dotted: str  # ``X.name`` of ``from X import name``, ``X`` of ``import X``
    text: str  # the statement, for messages


@dataclass
class Result:
    check: str
    problems: list[str] = field(default_factory=list)
    summary: str = ""


# --------------------------------------------------------------------------- reading
def load_modules(root_dir: Path, prefix: str | None = None) -> dict[str, Module]:
    """Parse every ``.py`` file below ``root_dir``, keyed by dotted module name.

    Names start with the directory's name (a package), or with ``prefix``
    when given (``""``: relative to ``root_dir``, as for tools/).
    """
    out: dict[str, Module] = {}
    for path in sorted(root_dir.rglob("*.py")):
        parts = list(path.relative_to(root_dir).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        if is_package:
            parts = parts[:-1]
        head = [root_dir.name] if prefix is None else ([prefix] if prefix else [])
        name = ".".join(head + parts)
        if not name:
            continue
        text = path.read_text(encoding="utf-8")
        out[name] = Module(name, path, ast.parse(text, str(path)), text, is_package)
    return out


def _resolve_from(mod: Module, node: ast.ImportFrom) -> str:
    """Absolute module named by ``from X import ...`` in ``mod`` (relative imports resolved)."""
    if not node.level:
        return node.module or ""
    base = mod.name.split(".")
    if not mod.is_package:
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, node.module] if node.module else base)


def _walk(node: ast.AST, in_function: bool = False) -> Iterator[tuple[ast.AST, bool]]:
    """Every node below ``node`` with whether it sits inside a function."""
    for child in ast.iter_child_nodes(node):
        inner = in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef
                                          | ast.Lambda)
        yield child, inner
        yield from _walk(child, inner)


def all_imports(mod: Module, known: Iterable[str]) -> Iterator[Import]:
    """Every import statement of ``mod`` (any module), with ``from X import m`` as ``X.m``
    when that is one of the ``known`` modules."""
    known = set(known)
    for node, in_function in _walk(mod.tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield Import(alias.name, None, node.lineno, in_function, alias.name,
                             f"import {alias.name}")
        elif isinstance(node, ast.ImportFrom):
            source = _resolve_from(mod, node)
            for alias in node.names:
                sub = f"{source}.{alias.name}"
                text = f"from {source} import {alias.name}"
                if sub in known:
                    yield Import(sub, None, node.lineno, in_function, sub, text)
                else:
                    yield Import(source, alias.name, node.lineno, in_function, sub, text)


def _lazy_targets(mod: Module) -> Iterator[tuple[str, int]]:
    """The module names of a module-level ``_LAZY = {name: "module", ...}`` dict."""
    for node in mod.tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else (
            [node.target] if isinstance(node, ast.AnnAssign) else [])
        if any(isinstance(t, ast.Name) and t.id == "_LAZY" for t in targets) and isinstance(
                node.value, ast.Dict):
            for v in node.value.values:
                if isinstance(v, ast.Constant) and isinstance(v.value, str):
                    yield v.value, v.lineno


def package_imports(mod: Module, modules: dict[str, Module]) -> Iterator[Import]:
    """The imports of ``mod`` that name a module of its own package (and its lazy names)."""
    top = mod.name.split(".")[0]
    for imp in all_imports(mod, modules):
        if imp.target.split(".")[0] == top:
            yield imp
    for target, line in _lazy_targets(mod):
        yield Import(target, None, line, False, target, f"_LAZY: {target!r}")


def _owner(target: str, modules: dict[str, Module]) -> str | None:
    """The module that ``target`` names, or its nearest enclosing package in ``modules``."""
    parts = target.split(".")
    while parts:
        name = ".".join(parts)
        if name in modules:
            return name
        parts.pop()
    return None


def _rel(path: Path, repo: Path) -> str:
    return str(path.relative_to(repo)) if path.is_relative_to(repo) else str(path)


def _graph(modules: dict[str, Module], edges: Iterable[tuple[str, str]]) -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for a, b in edges:
        if a != b:
            graph[a].add(b)
    return graph


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """The cycles of ``graph``: its strongly connected components of two or more nodes."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    sccs: list[list[str]] = []
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, it = work[-1]
            nxt = next(it, None)
            if nxt is not None:
                if nxt not in index:
                    index[nxt] = low[nxt] = len(index)
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(sorted(graph[nxt]))))
                elif nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == node:
                        break
                if len(comp) > 1:
                    sccs.append(sorted(comp))
    return sorted(sccs)


def _cycle_result(check: str, graph: dict[str, set[str]], what: str) -> Result:
    res = Result(check)
    for comp in strongly_connected(graph):
        members = set(comp)
        edges = sorted(f"{a} -> {b}" for a in comp for b in graph[a] if b in members)
        res.problems.append(f"cycle among {', '.join(comp)} ({'; '.join(edges)})")
    n_edges = sum(len(v) for v in graph.values())
    res.summary = f"{len(graph)} {what}, {n_edges} import edges, {len(res.problems)} cycle(s)"
    return res


# --------------------------------------------------------------------------- package checks
def layer(name: str) -> int | None:
    """Layer of package module ``name`` (see the module docstring), None if it has none."""
    parts = name.split(".")
    if len(parts) == 1:
        return TOP_LAYER
    if parts[1].startswith("_") and parts[1] != "__main__":
        return 0
    return LAYERS.get(parts[1])


def check_layers(modules: dict[str, Module]) -> Result:
    res = Result("layers")
    n = 0
    for mod in modules.values():
        here = layer(mod.name)
        if here is None:
            res.problems.append(f"{mod.name}: in no layer (add it to LAYERS and ARCHITECTURE.md)")
            continue
        seen: set[tuple[int, str]] = set()
        for imp in package_imports(mod, modules):
            target = _owner(imp.target, modules)
            if target is None or target == mod.name or (imp.line, target) in seen:
                continue
            seen.add((imp.line, target))
            n += 1
            there = layer(target)
            if there is not None and there > here:
                res.problems.append(f"{_rel(mod.path, REPO)}:{imp.line}: {mod.name} (layer "
                                    f"{here}) imports {target} (layer {there})")
    res.summary = f"{n} import(s) between modules, {len(res.problems)} upward or unplaced"
    return res


def check_cycles(modules: dict[str, Module]) -> Result:
    edges = []
    for mod in modules.values():
        for imp in package_imports(mod, modules):
            target = _owner(imp.target, modules)
            if target is not None:
                edges.append((mod.name, target))
    return _cycle_result("cycles", _graph(modules, edges), "modules")


def _heavy(dotted: str) -> bool:
    return any(dotted == h or dotted.startswith(f"{h}.") for h in HEAVY)


def check_function_imports(modules: dict[str, Module]) -> Result:
    res = Result("function-imports")
    n = 0
    for mod in modules.values():
        top = mod.name.split(".")[0]
        for imp in all_imports(mod, modules):
            if not imp.in_function:
                continue
            n += 1
            if imp.target.split(".")[0] == top:
                why = "a camnoise module: import it at the top of the module"
            elif _heavy(imp.dotted) or _heavy(imp.target):
                continue
            else:
                why = "not a heavy optional dependency: import it at the top of the module"
            res.problems.append(f"{_rel(mod.path, REPO)}:{imp.line}: {imp.text} ({why})")
    res.summary = f"{n} function-level import(s), {len(res.problems)} not allowed"
    return res


def _group(name: str, modules: dict[str, Module]) -> str:
    """Sub-package of a module (``camnoise.model.crf``, ``camnoise.model`` -> ``model``).

    The top-level modules (``camnoise.nlf``, ``camnoise`` itself) give ``""``.
    """
    parts = name.split(".")
    if name in modules and modules[name].is_package:
        return parts[1] if len(parts) > 1 else ""
    return parts[1] if len(parts) > 2 else ""


def check_private_imports(modules: dict[str, Module]) -> Result:
    res = Result("private-imports")
    n = 0
    for mod in modules.values():
        for imp in package_imports(mod, modules):
            name = imp.name
            if name is None or not name.startswith("_") or name.startswith("__"):
                continue
            n += 1
            if _group(imp.target, modules) != _group(mod.name, modules):
                res.problems.append(f"{_rel(mod.path, REPO)}:{imp.line}: from {imp.target} "
                                    f"import {name}")
    res.summary = f"{n} private-name import(s), {len(res.problems)} across sub-packages"
    return res


def cited_paths(text: str) -> Iterator[tuple[str, int]]:
    """``docs/...`` and ``tools/results/...`` paths in the comments and strings of ``text``."""
    for tok in tokenize.generate_tokens(io.StringIO(text).readline):
        if tok.type in (tokenize.COMMENT, tokenize.STRING):
            for m in _CITED.finditer(tok.string):
                yield m.group(1).rstrip("."), tok.start[0]


def check_doc_paths(modules: dict[str, Module], repo: Path) -> Result:
    res = Result("doc-paths")
    n = 0
    for mod in modules.values():
        for path, line in cited_paths(mod.text):
            n += 1
            if not (repo / path).exists():
                res.problems.append(f"{_rel(mod.path, REPO)}:{line}: {path} does not exist")
    res.summary = f"{n} cited path(s), {len(res.problems)} missing"
    return res


def check_module_size(modules: dict[str, Module], max_lines: int = MAX_LINES) -> Result:
    res = Result("module-size")
    big = sorted(modules.values(), key=lambda m: -m.lines)
    for m in big:
        doc = (ast.get_docstring(m.tree) or "").strip().splitlines()
        if m.lines > max_lines and not (doc and "long because" in doc[0].lower()):
            res.problems.append(f"{m.name}: {m.lines} lines (> {max_lines}) and the first "
                                "docstring line does not say why ('long because ...')")
    res.summary = (f"largest {big[0].name} ({big[0].lines} lines); limit {max_lines}"
                   if big else "no modules")
    return res


def dynamic_prefixes(mod: Module) -> Iterator[str]:
    """Module names ``importlib.import_module`` is called with in ``mod``: a literal name, or
    the literal start of an f-string naming a sub-package (``f"camnoise.cli.{name}"`` gives
    ``camnoise.cli.``)."""
    for node in ast.walk(mod.tree):
        if not isinstance(node, ast.Call) or not node.args:
            continue
        func = node.func
        name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
        arg = node.args[0]
        if name != "import_module":
            continue
        if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
            yield arg.value
        elif isinstance(arg, ast.JoinedStr) and arg.values:
            head = arg.values[0]
            # Only a sub-package's modules (``pkg.sub.``): a bare ``pkg.`` would be all of them.
            if isinstance(head, ast.Constant) and re.fullmatch(r"\w+(\.\w+)+\.", head.value):
                yield str(head.value)


def entry_modules(pyproject: Path, package: str) -> set[str]:
    """The package itself, ``__main__``, ``cli`` and the modules pyproject's scripts and plugins
    name."""
    out = {package, f"{package}.__main__", f"{package}.cli"}
    if pyproject.is_file():
        project = tomllib.loads(pyproject.read_text(encoding="utf-8")).get("project", {})
        values = list(project.get("scripts", {}).values())
        for group in project.get("entry-points", {}).values():
            values += list(group.values())
        out |= {v.split(":")[0].strip() for v in values}
    return out


def check_orphans(modules: dict[str, Module], pyproject: Path) -> Result:
    res = Result("orphans")
    package = min(modules, key=len) if modules else ""
    imported: set[str] = set()
    for mod in modules.values():
        targets = {_owner(imp.target, modules) for imp in package_imports(mod, modules)}
        for prefix in dynamic_prefixes(mod):
            targets |= {n for n in modules if n == prefix or (prefix.endswith(".")
                                                              and n.startswith(prefix))}
        for target in targets - {None, mod.name}:
            parts = str(target).split(".")
            # Importing a.b.c imports the packages a and a.b too.
            imported |= {".".join(parts[:k]) for k in range(1, len(parts) + 1)} - {mod.name}
    entries = entry_modules(pyproject, package)
    for name in sorted(set(modules) - imported - entries):
        res.problems.append(f"{name}: imported by no module of the package and not an entry")
    res.summary = f"{len(modules)} modules, {len(entries & set(modules))} entries"
    return res


def check_inspect_signature(modules: dict[str, Module]) -> Result:
    res = Result("inspect-signature")
    for mod in modules.values():
        for node in ast.walk(mod.tree):
            hit = (isinstance(node, ast.Attribute) and node.attr == "signature"
                   and isinstance(node.value, ast.Name) and node.value.id == "inspect")
            hit = hit or (isinstance(node, ast.ImportFrom) and node.module == "inspect"
                          and any(a.name == "signature" for a in node.names))
            if hit:
                res.problems.append(f"{mod.name}:{node.lineno}: inspect.signature")
    res.summary = f"{len(res.problems)} use(s)"
    return res


def _n_params(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    a = fn.args
    return (len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs)
            + (a.vararg is not None) + (a.kwarg is not None))


def check_parameters(modules: dict[str, Module], max_params: int) -> Result:
    res = Result("parameters")
    found: dict[str, list[str]] = {name: [] for name in BOUNDED_FUNCTIONS}
    for mod in modules.values():
        for node in mod.tree.body:
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.name in found:
                n = _n_params(node)
                found[node.name].append(f"{mod.name}.{node.name}: {n}")
                if n > max_params:
                    res.problems.append(f"{mod.name}.{node.name} has {n} parameters "
                                        f"(> {max_params})")
    for name, where in found.items():
        if not where:
            res.problems.append(f"{name} not found in the package")
    res.summary = "; ".join(w for ws in found.values() for w in ws) + f" (limit {max_params})"
    return res


# --------------------------------------------------------------------------- tools checks
def _bound_names(mod: Module, package: str) -> dict[str, str]:
    """Local name -> what it stands for, for every name a camnoise import binds in ``mod``."""
    out: dict[str, str] = {}
    for node in ast.walk(mod.tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == package:
                    out[a.asname or a.name.split(".")[0]] = a.name if a.asname else package
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module and (
                node.module.split(".")[0] == package):
            for a in node.names:
                out[a.asname or a.name] = f"{node.module}.{a.name}"
    return out


def _base_name(node: ast.expr) -> str | None:
    while isinstance(node, ast.Attribute):
        node = node.value
    return node.id if isinstance(node, ast.Name) else None


def check_tools_assign(tools: dict[str, Module], package: str) -> Result:
    res = Result("tools-assign")
    for mod in tools.values():
        bound = _bound_names(mod, package)
        for node in ast.walk(mod.tree):
            targets: list[ast.expr] = []
            if isinstance(node, ast.Assign):
                targets = list(node.targets)
            elif isinstance(node, ast.AugAssign | ast.AnnAssign):
                targets = [node.target]
            elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                  and node.func.id in ("setattr", "delattr") and node.args):
                targets = [ast.Attribute(value=node.args[0], attr="?", ctx=ast.Store())]
            elif isinstance(node, ast.Delete):
                targets = list(node.targets)
            for t in targets:
                flat = t.elts if isinstance(t, ast.Tuple | ast.List) else [t]
                for e in flat:
                    if isinstance(e, ast.Attribute) and _base_name(e) in bound:
                        res.problems.append(f"{_rel(mod.path, REPO)}:{node.lineno}: assigns "
                                            f"{ast.unparse(e)} of {bound[_base_name(e)]}")
    res.summary = f"{len(tools)} tool module(s), {len(res.problems)} assignment(s)"
    return res


def check_tools_private(tools: dict[str, Module], package: str) -> Result:
    res = Result("tools-private")
    for mod in tools.values():
        bound = _bound_names(mod, package)
        seen: set[tuple[int, str]] = set()
        for node in ast.walk(mod.tree):
            names: list[str] = []
            if isinstance(node, ast.Import | ast.ImportFrom):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif not node.level and node.module:
                    names = [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Attribute) and _base_name(node) in bound:
                names = [f"{bound[_base_name(node)]}.{ast.unparse(node).split('.', 1)[1]}"]
            for dotted in names:
                parts = dotted.split(".")
                if parts[0] != package:
                    continue
                private = [p for p in parts[1:] if p.startswith("_") and not p.startswith("__")]
                if private and (node.lineno, dotted) not in seen:
                    seen.add((node.lineno, dotted))
                    res.problems.append(f"{_rel(mod.path, REPO)}:{node.lineno}: {dotted}")
    res.summary = f"{len(res.problems)} use(s) of private camnoise names"
    return res


def check_tools_eval(tools: dict[str, Module]) -> Result:
    res = Result("tools-eval")
    for mod in tools.values():
        for node in ast.walk(mod.tree):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                    and node.func.id in ("eval", "exec")):
                res.problems.append(f"{_rel(mod.path, REPO)}:{node.lineno}: {node.func.id}(")
    res.summary = f"{len(res.problems)} call(s)"
    return res


def check_tools_cycles(tools: dict[str, Module], tools_dir: Path) -> Result:
    edges = []
    prefix = f"{tools_dir.name}."
    for mod in tools.values():
        for imp in all_imports(mod, tools):
            target = imp.target.removeprefix(prefix)
            if imp.name is not None and f"{target}.{imp.name}" in tools:
                target = f"{target}.{imp.name}"
            if target in tools:
                edges.append((mod.name, target))
    return _cycle_result("tools-cycles", _graph(tools, edges), "tool modules")


# --------------------------------------------------------------------------- main
def run(package_dir: Path, *, max_params: int = 8, tools_dir: Path | None = None,
        repo: Path | None = None) -> list[Result]:
    """Run every check on the package at ``package_dir`` and the tools beside it."""
    repo = package_dir.parent if repo is None else repo
    tools_dir = repo / "tools" if tools_dir is None else tools_dir
    modules = load_modules(package_dir)
    tools = load_modules(tools_dir, prefix="") if tools_dir.is_dir() else {}
    package = package_dir.name
    return [
        check_layers(modules),
        check_cycles(modules),
        check_function_imports(modules),
        check_private_imports(modules),
        check_doc_paths(modules, repo),
        check_module_size(modules),
        check_orphans(modules, repo / "pyproject.toml"),
        check_inspect_signature(modules),
        check_parameters(modules, max_params),
        check_tools_assign(tools, package),
        check_tools_private(tools, package),
        check_tools_eval(tools),
        check_tools_cycles(tools, tools_dir),
    ]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--package", type=Path, default=REPO / "camnoise",
                    help="package directory (default: camnoise/ of this repository); its "
                         "parent holds tools/, docs/ and pyproject.toml")
    ap.add_argument("--strict", action="store_true",
                    help="fail on every check (default: only cycles and private imports)")
    ap.add_argument("--max-params", type=int, default=8)
    args = ap.parse_args(argv)
    failed = 0
    for res in run(args.package.resolve(), max_params=args.max_params):
        fails = args.strict or res.check in ALWAYS_FAIL
        status = "ok" if not res.problems else ("FAIL" if fails else "REPORT")
        print(f"{status:6} {res.check}: {res.summary}")
        for p in res.problems:
            print(f"         {p}")
        failed += bool(res.problems) and fails
    print(f"{failed} check(s) failed" + ("" if args.strict else " (without --strict)"))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
