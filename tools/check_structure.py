"""Structural checks of the package: import cycles, module size, reflection, private names.

Prints one line per check and exits 1 if any fails:

* no import cycle between camnoise modules (imports at module level, as Python runs them;
  ``if TYPE_CHECKING:`` blocks left out);
* no module longer than ``--max-lines`` (600);
* no ``inspect.signature`` in the package;
* no ``from camnoise.<sub> import _name`` across sub-packages (``_validate``,
  ``_atomic``... at the top level are shared helpers and may be imported);
* ``estimate_nlf``, ``sample_posterior`` and ``measure_stack_nlf`` take at most 8
  parameters.

    python tools/check_structure.py
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PKG = REPO / "camnoise"
PUBLIC = {"estimate_nlf": "single/estimate.py", "sample_posterior": "single/posterior.py",
          "measure_stack_nlf": "stacks/stack.py"}


def module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def top_level_imports(tree: ast.Module, name: str, is_pkg: bool) -> set[str]:
    out: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            continue
        for sub in ast.walk(node) if isinstance(node, ast.If | ast.Try) else [node]:
            if isinstance(sub, ast.Import):
                out |= {a.name for a in sub.names}
            elif isinstance(sub, ast.ImportFrom):
                base = sub.module or ""
                if sub.level:
                    pkg = name.split(".") if is_pkg else name.split(".")[:-1]
                    pkg = pkg[: len(pkg) - sub.level + 1]
                    base = ".".join([*pkg, base] if base else pkg)
                out.add(base)
                out |= {f"{base}.{a.name}" for a in sub.names}
    return {m for m in out if m == "camnoise" or m.startswith("camnoise.")}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return [*stack[stack.index(m):], m]
            if m not in state and (cyc := visit(m)):
                return cyc
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (cyc := visit(n)):
            return cyc
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-lines", type=int, default=600)
    a = ap.parse_args(argv)
    files = sorted(PKG.rglob("*.py"))
    mods = {module_name(f): f for f in files}
    graph: dict[str, set[str]] = {}
    failures = 0
    private: list[str] = []
    reflection: list[str] = []
    for name, f in mods.items():
        text = f.read_text(encoding="utf-8")
        tree = ast.parse(text)
        deps = top_level_imports(tree, name, f.name == "__init__.py")
        # "from camnoise.single import examine" names a module: keep the deepest known
        graph[name] = {d for d in deps if d in mods and d != name} - {"camnoise"}
        if "inspect.signature" in text or ("signature(" in text and "import inspect" in text):
            reflection.append(name)
        sub = name.split(".")[1] if name.count(".") >= 1 else ""
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("camnoise."):
                parts = node.module.split(".")
                other = parts[1]
                for alias in node.names:
                    if alias.name.startswith("_") and not other.startswith("_") and other != sub:
                        private.append(f"{name}: from {node.module} import {alias.name}")
    # a package's __init__ importing its own modules is not a cycle through the package
    cyc = find_cycle(graph)
    print(f"import cycle: {'none' if cyc is None else ' -> '.join(cyc)}")
    failures += cyc is not None
    sizes = sorted(((len(f.read_text(encoding='utf-8').splitlines()), n)
                    for n, f in mods.items()), reverse=True)
    big = [f"{n} ({k})" for k, n in sizes if k > a.max_lines]
    print(f"largest module: {sizes[0][1]} ({sizes[0][0]} lines); over {a.max_lines}: "
          f"{', '.join(big) or 'none'}")
    failures += bool(big)
    print(f"inspect.signature: {', '.join(reflection) or 'none'}")
    failures += bool(reflection)
    print(f"private names across sub-packages: {len(private)}")
    for p in private:
        print(f"  {p}")
    failures += bool(private)
    for fn, rel in PUBLIC.items():
        path = PKG / rel
        if not path.exists():
            print(f"{fn}: {rel} not found")
            failures += 1
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef) and node.name == fn:
                n = (len(node.args.posonlyargs) + len(node.args.args)
                     + len(node.args.kwonlyargs) + (node.args.vararg is not None)
                     + (node.args.kwarg is not None))
                print(f"{fn}: {n} parameters")
                failures += n > 8
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
