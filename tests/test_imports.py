"""The import graph of jaxsync has no cycles, and the codes module is free of jax.

Every module of the package is parsed with ``ast`` (imports inside functions included, since
a function-local import is still an edge that a later refactor can turn into a real cycle);
``from X import a`` counts as an edge to ``X.a`` when that is a module of the package, else to
``X``. Implicit parent-package imports are not edges.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PKG = "jaxsync"
ROOT = Path(__file__).resolve().parents[1] / PKG


def module_files(root: Path = ROOT) -> dict:
    """Dotted module name -> path, for every .py file of the package."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _resolve(module: str, is_package: bool, level: int, name: str | None) -> str:
    """Absolute name of ``from <level dots><name> import ...`` written in ``module``."""
    if level == 0:
        return name or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def imports_of(module: str, path: Path, modules: dict) -> set:
    """Modules of the package that ``module`` imports anywhere in its source."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    is_package = path.name == "__init__.py"
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(module, is_package, node.level, node.module)
            targets = []
            for a in node.names:
                sub = f"{target}.{a.name}"
                targets.append(sub if sub in modules else target)
        else:
            continue
        for t in targets:
            # ``import a.b.c`` binds and runs a, a.b and a.b.c; the deepest one in the package
            # is the edge (its parents hold no code that matters for cycles of this package).
            while t and t not in modules:
                t = t.rpartition(".")[0]
            if t and t != module:
                found.add(t)
    return found


def import_graph(root: Path = ROOT) -> dict:
    modules = module_files(root)
    return {m: imports_of(m, p, modules) for m, p in modules.items()}


def find_cycles(graph: dict) -> list:
    """Every strongly connected component with more than one module (Tarjan), each as a
    sorted list, plus one concrete cycle path through it for the message."""
    index, low, on_stack, stack, comps = {}, {}, set(), [], []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return [(comp, _one_cycle(graph, comp)) for comp in comps]


def _one_cycle(graph: dict, comp: list) -> list:
    """A shortest cycle through the first module of a strongly connected component."""
    start, members = comp[0], set(comp)
    frontier, seen = [[start]], {start}
    while frontier:
        nxt = []
        for path in frontier:
            for w in sorted(graph[path[-1]] & members):
                if w == start:
                    return path + [start]
                if w not in seen:
                    seen.add(w)
                    nxt.append(path + [w])
        frontier = nxt
    return comp


def test_graph_sees_function_local_and_relative_imports(tmp_path):
    """The parser itself: a cycle made only of a function-local relative import is found."""
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .sub import b\n")
    (pkg / "sub" / "b.py").write_text("def f():\n    from ..a import x\n")
    (pkg / "c.py").write_text("import pkg.a\n")
    graph = import_graph(pkg)
    assert graph["pkg.a"] == {"pkg.sub.b"} and graph["pkg.sub.b"] == {"pkg.a"}
    assert graph["pkg.c"] == {"pkg.a"}
    assert [comp for comp, _ in find_cycles(graph)] == [["pkg.a", "pkg.sub.b"]]


def test_no_import_cycles():
    cycles = find_cycles(import_graph())
    assert not cycles, "import cycles in jaxsync: " + "; ".join(
        " -> ".join(path) + (f" (component: {', '.join(comp)})" if len(comp) > len(path) - 1
                             else "") for comp, path in cycles)


def _imported_names(tree, top_level_only=False) -> set:
    nodes = tree.body if top_level_only else ast.walk(tree)
    names = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            names.add("." * node.level + (node.module or ""))
    return names


@pytest.mark.parametrize("module, top_level_only", [("jaxsync.codes", False),
                                                    ("jaxsync.runtime", True)])
def test_base_modules_import_no_jax(module, top_level_only):
    """codes and runtime sit below everything and import no other jaxsync module. codes never
    imports jax (the plots and the config loader use it without jax); runtime only inside
    setup_jax (it must run before jax is imported, to set the host device count)."""
    tree = ast.parse(module_files()[module].read_text(encoding="utf-8"))
    names = _imported_names(tree, top_level_only)
    assert not {n for n in names if n.split(".")[0] in ("jax", "jaxlib")}, (module, names)
    assert not {n for n in _imported_names(tree) if n.startswith(".") or n.startswith(PKG)}, (
        module, names)
    code = f"import sys, {module}; sys.exit(1 if 'jax' in sys.modules else 0)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0, module
