"""The architecture as a test: the core (model, design, sim, sensing) imports no file format, no
plotting and no CLI library, directly or through any other module of the package; each edge
library has exactly one home.

The import graph is read from the source with ``ast`` (every ``import`` statement, also those
inside functions, except the ones under ``if TYPE_CHECKING:`` which never run).
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest
from conftest import ROOT

PACKAGE = ROOT / "dea_ic_cli"
CORE = ("dea_ic_cli.model", "dea_ic_cli.design", "dea_ic_cli.sim", "dea_ic_cli.sensing")
FORBIDDEN_IN_CORE = {"h5py", "matplotlib", "typer", "yaml", "distributed", "dask", "pyarrow", "rich"}
EDGES = ("dea_ic_cli.io", "dea_ic_cli.cli", "dea_ic_cli.pipeline", "dea_ic_cli.batch", "dea_ic_cli.workspace",
         "dea_ic_cli.identity", "dea_ic_cli.export", "dea_ic_cli.studies", "dea_ic_cli.output")
SCHEMA = "dea_ic_cli.spec"
"""The spec schema: the core reads its frozen dataclasses (ForceSpec, SimulationSpec, ...), and it
is the one module that parses YAML.  Its own ``import yaml`` is therefore not followed; every
other path from the core to yaml is."""

HOMES = {"h5py": {"dea_ic_cli.io.hdf5", "dea_ic_cli.io.mapper"}, "matplotlib": {"dea_ic_cli.io.figures"},
         "typer": {"dea_ic_cli.cli"}, "yaml": {"dea_ic_cli.spec"},
         "clarabel": {"dea_ic_cli.design.lmi"}, "scs": {"dea_ic_cli.design.lmi"},
         "cvxpy": set(),  # the conic data go to the solvers directly; only benchmarks/ uses cvxpy
         "control": {"dea_ic_cli.export.control_models"},
         "distributed": {"dea_ic_cli.studies.executor"}, "pyarrow": {"dea_ic_cli.studies.summary"},
         "rich": {"dea_ic_cli.output"}}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


@cache
def _imports(typing: bool = False) -> dict[str, set[str]]:
    """module -> every module name it imports (absolute; relative imports resolved); those under
    ``if TYPE_CHECKING:`` too when ``typing``."""
    graph = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        mod = _module_name(path)
        pkg = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
        found: set[str] = set()

        def visit(node, found=found, pkg=pkg):
            for child in ast.iter_child_nodes(node):
                if isinstance(child, ast.If) and _is_type_checking(child) and not typing:
                    for sub in child.orelse:
                        visit(sub)
                    continue
                if isinstance(child, ast.Import):
                    found.update(a.name for a in child.names)
                elif isinstance(child, ast.ImportFrom):
                    base = child.module or ""
                    if child.level:
                        up = pkg.split(".")[: len(pkg.split(".")) - child.level + 1]
                        base = ".".join(up + ([base] if base else []))
                    found.add(base)
                    found.update(f"{base}.{a.name}" for a in child.names)
                visit(child)

        visit(ast.parse(path.read_text(), str(path)))
        graph[mod] = found
    return graph


def _internal(name: str, graph: dict[str, set[str]]) -> str | None:
    return name if name in graph else None


def _reach(start: str) -> dict[str, list[str]]:
    """Every module reachable from ``start`` with one import path to it (not through SCHEMA)."""
    graph = _imports()
    paths = {start: [start]}
    todo = [start]
    while todo:
        mod = todo.pop()
        if mod == SCHEMA and mod != start:
            continue
        for name in sorted(graph[mod]):
            target = _internal(name, graph) or name
            if target not in paths:
                paths[target] = paths[mod] + [target]
                if target in graph:
                    todo.append(target)
    return paths


def _core_modules() -> list[str]:
    return [m for m in _imports() if m.startswith(CORE)]


def test_the_import_graph_is_read():
    graph = _imports()
    assert "dea_ic_cli.io.hdf5" in graph["dea_ic_cli.pipeline"]  # a lazy import inside a function
    assert "h5py" in graph["dea_ic_cli.io.mapper"]
    assert "dea_ic_cli.spec" in graph["dea_ic_cli.model.build"]  # a relative import, resolved
    assert "dea_ic_cli.sim.trace" not in graph["dea_ic_cli.batch"]  # only under TYPE_CHECKING there
    assert len(_core_modules()) >= 15


def test_no_import_circle():
    """No module reaches itself through its imports: at module level, inside functions (lazy) or
    for the type checker alone."""
    graph = {m: {n for n in names if n in _imports(True) and n != m} for m, names in _imports(True).items()}
    circles = []
    for start in sorted(graph):
        seen, todo = set(), [(n, [start, n]) for n in sorted(graph[start])]
        while todo:
            mod, path = todo.pop()
            if mod == start:
                circles.append(" -> ".join(path))
                break
            if mod in seen:
                continue
            seen.add(mod)
            todo.extend((n, path + [n]) for n in sorted(graph[mod]))
    assert circles == []


@pytest.mark.parametrize("mod", sorted(m for m in _imports() if m.startswith(CORE)))
def test_core_module_reaches_no_edge(mod):
    paths = _reach(mod)
    bad = {name: " -> ".join(p) for name, p in paths.items()
           if name.split(".")[0] in FORBIDDEN_IN_CORE or name.startswith(EDGES)}
    assert bad == {}, f"{mod} imports the edge: {bad}"


@pytest.mark.parametrize("lib", sorted(HOMES))
def test_each_edge_library_has_one_home(lib):
    importers = {m for m, names in _imports().items() if any(n == lib or n.startswith(lib + ".") for n in names)}
    assert importers == HOMES[lib]
