"""The package boundaries of the brief: the coefficient file is the only runtime/design seam,
the command line (click, rich, argparse) lives in fieldloop_cli only, and no project module
takes part in an import cycle."""

import ast
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("protocol", "runtime", "design", "simplant", "fieldloop", "fieldloop_cli", "bench")
CLI_LIBRARIES = {"click", "rich", "argparse"}


def _import_nodes(path: Path) -> Iterator[ast.Import | ast.ImportFrom]:
    """Every import statement of the file, at any depth (function-level ones included)."""
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node


def _imports(package: str) -> dict[str, set[str]]:
    """Top-level name of every absolutely imported module -> the files that import it."""
    names: dict[str, set[str]] = {}
    for path in (REPO / package).rglob("*.py"):
        for node in _import_nodes(path):
            if isinstance(node, ast.Import):
                found = [alias.name for alias in node.names]
            else:
                found = [node.module] if node.module and node.level == 0 else []
            for name in found:
                names.setdefault(name.split(".")[0], set()).add(str(path.relative_to(REPO)))
    return names


@pytest.mark.parametrize(
    "package, forbidden",
    [
        ("runtime", {"design", "cvxpy", "simplant", "fieldloop", "fieldloop_cli"} | CLI_LIBRARIES),
        ("design", {"runtime", "fieldloop", "fieldloop_cli"} | CLI_LIBRARIES),
        ("simplant", {"runtime", "design", "fieldloop", "fieldloop_cli"} | CLI_LIBRARIES),
        ("protocol", {"runtime", "design", "simplant", "fieldloop", "fieldloop_cli", "can", "zenoh"}
         | CLI_LIBRARIES),
        ("fieldloop", {"fieldloop_cli"} | CLI_LIBRARIES),
    ],
)
def test_package_does_not_import_across_its_layer(package, forbidden):
    imported = _imports(package)
    assert not {name: sorted(imported[name]) for name in forbidden & imported.keys()}


# --- import cycles -------------------------------------------------------------------------

def _project_modules() -> dict[str, Path]:
    """Dotted module name -> file, for every .py file of the project's packages."""
    modules = {}
    for package in PACKAGES:
        for path in (REPO / package).rglob("*.py"):
            parts = path.relative_to(REPO).with_suffix("").parts
            modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return modules


def _ancestors(name: str) -> list[str]:
    """``a.b.c`` -> ``["a", "a.b"]``: the packages whose ``__init__`` runs before it."""
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def _known(name: str, modules: dict[str, Path]) -> str | None:
    """The longest prefix of ``name`` that is a project module (a C extension or a missing
    submodule resolves to its package), or None outside the project."""
    for candidate in [name, *reversed(_ancestors(name))]:
        if candidate in modules:
            return candidate
    return None


def _targets(module: str, is_package: bool, node: ast.Import | ast.ImportFrom,
             modules: dict[str, Path]) -> set[str]:
    """The project modules one import statement of ``module`` executes."""
    if isinstance(node, ast.Import):
        named = [alias.name for alias in node.names]
    else:
        base = node.module or ""
        if node.level:
            package = module if is_package else module.rpartition(".")[0]
            anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
            base = ".".join(anchor + ([base] if base else []))
        # ``from X import Y`` needs X.Y when Y is a submodule (X then only as its package),
        # X itself when Y is a name defined in X.
        submodules = [f"{base}.{alias.name}" for alias in node.names if f"{base}.{alias.name}" in modules]
        named = submodules if len(submodules) == len(node.names) else [base, *submodules]
    own = set(_ancestors(module))  # initializing already while ``module`` runs: implicitly no edge
    targets = set()
    for name in named:
        target = _known(name, modules)
        if target is None:
            continue
        targets.add(target)
        targets.update(p for p in _ancestors(target) if p not in own)
    targets.discard(module)
    return targets


def _import_graph() -> tuple[dict[str, set[str]], dict[tuple[str, str], int]]:
    """Edges between project modules, and the first line of each edge's import."""
    modules = _project_modules()
    graph: dict[str, set[str]] = {name: set() for name in modules}
    lines: dict[tuple[str, str], int] = {}
    for name, path in modules.items():
        for node in _import_nodes(path):
            for target in _targets(name, path.name == "__init__.py", node, modules):
                graph[name].add(target)
                lines[(name, target)] = min(lines.get((name, target), node.lineno), node.lineno)
    return graph, lines


def _strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components (iterative), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, successors = work[-1]
            for successor in successors:
                if successor not in index:
                    index[successor] = low[successor] = len(index)
                    stack.append(successor)
                    on_stack.add(successor)
                    work.append((successor, iter(sorted(graph[successor]))))
                    break
                if successor in on_stack:
                    low[node] = min(low[node], index[successor])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    components.append(sorted(component))
    return components


def _cycle_through(start: str, members: set[str], graph: dict[str, set[str]]) -> list[str]:
    """A shortest cycle from ``start`` back to it inside one component (breadth first)."""
    parent: dict[str, str] = {}
    frontier = [start]
    while frontier:
        following = []
        for node in frontier:
            for successor in sorted(graph[node] & members):
                if successor == start:
                    path = [node]
                    while path[-1] != start:
                        path.append(parent[path[-1]])
                    return [*reversed(path), start]
                if successor not in parent:
                    parent[successor] = node
                    following.append(successor)
        frontier = following
    raise AssertionError(f"{start} is on no cycle")


def test_the_import_graph_is_acyclic():
    graph, lines = _import_graph()
    cycles = [component for component in _strongly_connected(graph) if len(component) > 1]
    reports = []
    for component in cycles:
        path = _cycle_through(component[0], set(component), graph)
        steps = " -> ".join(f"{a}:{lines[(a, b)]}" for a, b in zip(path, path[1:]))
        reports.append(f"{', '.join(component)} ({steps} -> {path[-1]})")
    assert not cycles, "import cycles (module:line of its import of the next):\n" + "\n".join(reports)


def test_the_cycle_finder_sees_a_function_level_import(tmp_path, monkeypatch):
    """A cycle closed by an import inside a function body is still found."""
    package = tmp_path / "design"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "a.py").write_text("from design.b import g\n")
    (package / "b.py").write_text("def g():\n    from design import a\n    return a\n")
    monkeypatch.setattr(sys.modules[__name__], "REPO", tmp_path)
    graph, _ = _import_graph()
    assert graph["design.b"] == {"design.a"} and graph["design.a"] == {"design.b"}
    assert ["design.a", "design.b"] in _strongly_connected(graph)


def test_importing_the_runtime_loads_neither_cvxpy_nor_design():
    code = (
        "import sys, runtime.executor, runtime.can_io, runtime.supervisor, runtime.slot;"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('cvxpy', 'design')];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert result.returncode == 0, result.stdout + result.stderr
