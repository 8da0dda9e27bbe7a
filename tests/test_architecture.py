"""The house's rules, read from the source: balero's modules import each other without a cycle (late imports
included), no module imports a private name from another balero package, and the learner runs without Drake."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "balero"


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imports(path: Path, name: str, modules: dict[str, Path]):
    """(imported balero module, names taken from it, line) for every import in ``path``, at any depth."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "balero":
                    yield alias.name, [], node.lineno
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the package, up level - 1
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            if base.split(".")[0] != "balero":
                continue
            names = [a.name for a in node.names]
            submodules = [f"{base}.{n}" for n in names if f"{base}.{n}" in modules]
            if submodules:  # from balero.learn import engine: an edge to balero.learn.engine
                yield from ((m, [], node.lineno) for m in submodules)
                names = [n for n in names if f"{base}.{n}" not in modules]
            if names or not submodules:
                yield base, names, node.lineno


def _graph():
    modules = _modules()
    graph = {m: set() for m in modules}
    for name, path in modules.items():
        for target, _, _ in _imports(path, name, modules):
            # importing balero.a.b runs balero/__init__ and balero/a/__init__ too, but those are the
            # packages' own business: the edge that matters is to the module named
            if target in modules and target != name:
                graph[name].add(target)
    return graph


def _cycles(graph):
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10_000)
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _package_of(module: str, modules) -> str:
    return module if (PACKAGE.parent / Path(*module.split(".")) / "__init__.py").exists() else module.rpartition(".")[0]


def test_the_graph_sees_module_and_function_level_imports():
    graph = _graph()
    assert "balero.learn.engine" in graph["balero.learn.mixture"]  # module level, "from balero.learn import engine"
    assert "balero.learn.persistence" in graph["balero.learn.mixture"]  # inside a method
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_cycle_among_balero_modules():
    assert _cycles(_graph()) == []


def test_no_private_name_is_imported_from_another_package():
    modules = _modules()
    bad = []
    for name, path in modules.items():
        for target, names, line in _imports(path, name, modules):
            if _package_of(target, modules) == _package_of(name, modules):
                continue
            bad += [f"{path.relative_to(ROOT)}:{line} imports {target}.{n}" for n in names if n.startswith("_")]
    assert bad == []


def test_import_balero_learn_leaves_pydrake_out():
    code = "import sys, balero.learn; assert 'pydrake' not in sys.modules, 'pydrake imported'"
    subprocess.run([sys.executable, "-c", code], check=True)
