"""Structural checks on the camnoise package; prints each result, exits 1 on a failure.

Checks, all read from the source with ``ast`` (nothing is imported):

- ``cycles``: no import cycle between camnoise modules. Every import counts:
  module level, inside functions, and under ``if TYPE_CHECKING:``.
  ``from camnoise.a import b`` is an edge to the module ``camnoise.a.b`` when
  that is a module, else to ``camnoise.a``.
- ``private-imports``: no ``from camnoise.x import _name`` of a private name
  (not a module) defined in another sub-package (the top-level modules such as
  ``camnoise.nlf`` form one group of their own).
- ``module-size``: no module longer than ``--max-lines`` lines (600).
- ``inspect-signature``: no ``inspect.signature`` in the package.
- ``parameters``: ``estimate_nlf`` and ``measure_stack_nlf`` take at most
  ``--max-params`` parameters (8) each.

By default only ``cycles`` and ``private-imports`` fail; the other checks
are printed as ``REPORT`` (work in progress elsewhere). ``--strict`` makes
every check fail.

Usage::

    python tools/check_structure.py [--strict] [--package camnoise]
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
#: Checks that fail without --strict.
ALWAYS_FAIL = ("cycles", "private-imports")
#: Public functions whose parameter count is bounded.
BOUNDED_FUNCTIONS = ("estimate_nlf", "sample_posterior", "measure_stack_nlf")


@dataclass
class Module:
    name: str
    path: Path
    tree: ast.Module
    lines: int
    is_package: bool


@dataclass
class Result:
    check: str
    problems: list[str] = field(default_factory=list)
    summary: str = ""


def load_modules(package_dir: Path) -> dict[str, Module]:
    """Parse every ``.py`` file below ``package_dir``, keyed by dotted module name."""
    root = package_dir.parent
    out: dict[str, Module] = {}
    for path in sorted(package_dir.rglob("*.py")):
        rel = path.relative_to(root).with_suffix("")
        parts = list(rel.parts)
        is_package = parts[-1] == "__init__"
        if is_package:
            parts = parts[:-1]
        text = path.read_text(encoding="utf-8")
        name = ".".join(parts)
        out[name] = Module(name, path, ast.parse(text, str(path)), len(text.splitlines()),
                           is_package)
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


def imports(mod: Module, modules: dict[str, Module]) -> Iterator[tuple[str, str | None, int]]:
    """Yield (target module, imported name or None, line) for each package import in ``mod``.

    The imported name is given for ``from X import name`` when ``X.name`` is
    not itself a module.
    """
    top = mod.name.split(".")[0]
    for node in ast.walk(mod.tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == top:
                    yield alias.name, None, node.lineno
        elif isinstance(node, ast.ImportFrom):
            source = _resolve_from(mod, node)
            if source.split(".")[0] != top:
                continue
            for alias in node.names:
                sub = f"{source}.{alias.name}"
                if sub in modules:
                    yield sub, None, node.lineno
                else:
                    yield source, alias.name, node.lineno


def _group(name: str, modules: dict[str, Module]) -> str:
    """Sub-package of a module (``camnoise.model.crf``, ``camnoise.model`` -> ``model``).

    The top-level modules (``camnoise.nlf``, ``camnoise`` itself) give ``""``.
    """
    parts = name.split(".")
    if name in modules and modules[name].is_package:
        return parts[1] if len(parts) > 1 else ""
    return parts[1] if len(parts) > 2 else ""


def check_cycles(modules: dict[str, Module]) -> Result:
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for mod in modules.values():
        for target, _, _ in imports(mod, modules):
            if target in modules and target != mod.name:
                graph[mod.name].add(target)
    # Tarjan's strongly connected components (iterative).
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    sccs: list[list[str]] = []
    counter = 0
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, it = work[-1]
            nxt = next(it, None)
            if nxt is not None:
                if nxt not in index:
                    index[nxt] = low[nxt] = counter
                    counter += 1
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
    res = Result("cycles")
    for comp in sorted(sccs):
        members = set(comp)
        edges = sorted(f"{a} -> {b}" for a in comp for b in graph[a] if b in members)
        res.problems.append(f"cycle among {', '.join(comp)} ({'; '.join(edges)})")
    n_edges = sum(len(v) for v in graph.values())
    res.summary = f"{len(modules)} modules, {n_edges} import edges, {len(sccs)} cycle(s)"
    return res


def check_private_imports(modules: dict[str, Module]) -> Result:
    res = Result("private-imports")
    n = 0
    for mod in modules.values():
        for target, name, line in imports(mod, modules):
            if name is None or not name.startswith("_") or name.startswith("__"):
                continue
            n += 1
            if _group(target, modules) != _group(mod.name, modules):
                rel = mod.path.relative_to(REPO) if mod.path.is_relative_to(REPO) else mod.path
                res.problems.append(f"{rel}:{line}: from {target} import {name}")
    res.summary = f"{n} private-name import(s), {len(res.problems)} across sub-packages"
    return res


def check_module_size(modules: dict[str, Module], max_lines: int) -> Result:
    res = Result("module-size")
    big = sorted(modules.values(), key=lambda m: -m.lines)
    for m in big:
        if m.lines > max_lines:
            res.problems.append(f"{m.name}: {m.lines} lines (> {max_lines})")
    res.summary = f"largest {big[0].name} ({big[0].lines} lines); limit {max_lines}"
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


def run(package_dir: Path, *, max_lines: int = 600, max_params: int = 8) -> list[Result]:
    """Run every check on the package at ``package_dir``."""
    modules = load_modules(package_dir)
    return [
        check_cycles(modules),
        check_private_imports(modules),
        check_module_size(modules, max_lines),
        check_inspect_signature(modules),
        check_parameters(modules, max_params),
    ]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--package", type=Path, default=REPO / "camnoise",
                    help="package directory (default: camnoise/ of this repository)")
    ap.add_argument("--strict", action="store_true",
                    help="fail on every check (default: only cycles and private imports)")
    ap.add_argument("--max-lines", type=int, default=600)
    ap.add_argument("--max-params", type=int, default=8)
    args = ap.parse_args(argv)
    failed = 0
    for res in run(args.package, max_lines=args.max_lines, max_params=args.max_params):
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
