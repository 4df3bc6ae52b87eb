"""The house: no import circle anywhere, each part imports only the parts below it, each
process has its own folder with its settings and its ``main``, and no function or module
grows past its budget.

The import graph is built from the source (``ast``), every import statement counted: at the
top, inside a function (a lazy import) and under ``if TYPE_CHECKING:``. ``from pkg import
name`` is an edge to ``pkg.name`` when that is a module, to ``pkg`` otherwise; importing
``a.b`` does not count as importing the package ``a`` (every submodule would form a circle
with an ``__init__`` that names it).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pcsa_link", "services", "protocols")
MAX_FUNCTION_LINES = 80
MAX_MODULE_LINES = 450


def module_name(path: Path, root: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def find_modules(root: Path, packages: tuple[str, ...]) -> dict[str, Path]:
    return {
        module_name(p, root): p
        for package in packages
        for p in sorted((root / package).rglob("*.py"))
    }


def _imported(module: str, path: Path, node: ast.ImportFrom | ast.Import) -> list[str]:
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    base = node.module or ""
    if node.level:  # relative: from the module's package, one level up per extra dot
        package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
        package = package[: len(package) - (node.level - 1)]
        base = ".".join([*package, *([node.module] if node.module else [])])
    return [base, *(f"{base}.{alias.name}" for alias in node.names)]


def import_graph(modules: dict[str, Path]) -> dict[str, set[str]]:
    """Each module's imports among ``modules``."""
    graph: dict[str, set[str]] = {}
    for module, path in modules.items():
        edges: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if not isinstance(node, ast.Import | ast.ImportFrom):
                continue
            names = _imported(module, path, node)
            if isinstance(node, ast.ImportFrom):
                base, members = names[0], names[1:]
                submodules = [m for m in members if m in modules]
                edges.update(submodules)
                if len(submodules) < len(members) and base in modules:
                    edges.add(base)  # a name defined in the package or module itself
            else:
                edges.update(n for n in names if n in modules)
        edges.discard(module)
        graph[module] = edges
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


MODULES = find_modules(ROOT, PACKAGES)
GRAPH = import_graph(MODULES)


def test_the_graph_has_the_modules_and_their_imports():
    assert len(MODULES) > 100
    assert "pcsa_link.slam.proposals" in GRAPH["pcsa_link.slam.fastslam"]
    # a lazy import inside a function is an edge too
    assert "services.bench.fleet" in GRAPH["services.bench.command"]


def test_no_import_circle_in_the_project():
    assert cycles(GRAPH) == []


def test_the_cycle_check_catches_circles_lazy_relative_and_type_checking(tmp_path):
    package = tmp_path / "pkg"
    (package / "sub").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "sub" / "__init__.py").write_text("")
    (package / "a.py").write_text("from pkg import b\n")
    (package / "b.py").write_text("def f():\n    from pkg.a import thing\n")  # lazy
    (package / "c.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .sub import d\n"
    )
    (package / "sub" / "d.py").write_text("from ..c import x\n")  # relative
    (package / "e.py").write_text("import pkg.a\n")  # no circle: nothing imports e
    graph = import_graph(find_modules(tmp_path, ("pkg",)))
    assert cycles(graph) == [["pkg.a", "pkg.b"], ["pkg.c", "pkg.sub.d"]]


# Each part imports only its own modules and the parts of lower layers.
LIBRARY_LAYERS = [
    {"clock", "geometry", "guard", "seeding", "validation", "stats"},
    {"metrics", "motion", "pf", "radio"},
    {"world", "slam"},
    {"algorithms", "live", "runs"},
    {"bench"},
    {"io", "present"},  # file formats and presentation: read anything, read by no algorithm
]
SERVICE_LAYERS = [
    {"security"},
    {"common", "ros2"},  # ros2: ROS 2's messages on rmw_zenoh's wire, for the processes
    {"link", "robot", "teleop", "estimator", "front", "hub"},  # the processes
    {"recording"},  # replay drives the estimator's core
    {"bringup"},  # up builds every process's settings and starts them
    {"bench"},
]


def part(module: str) -> tuple[str, str]:
    """``("pcsa_link", "slam")`` of ``pcsa_link.slam.fastslam``; a top-level module of a
    package is a part of its own."""
    pieces = module.split(".")
    return pieces[0], pieces[1] if len(pieces) > 1 else ""


def layer_of(top: str, name: str) -> int:
    layers = LIBRARY_LAYERS if top == "pcsa_link" else SERVICE_LAYERS
    return next(i for i, names in enumerate(layers) if name in names)


@pytest.mark.parametrize("top", ["pcsa_link", "services"])
def test_every_part_has_a_layer(top):
    parts = {part(m)[1] for m in MODULES if part(m)[0] == top and part(m)[1]}
    layers = LIBRARY_LAYERS if top == "pcsa_link" else SERVICE_LAYERS
    assert parts == set().union(*layers) - {""}, "a part with no layer, or a layer of no part"


def layering_violations(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for module, edges in graph.items():
        top, name = part(module)
        if top == "protocols" or not name:
            continue
        for target in edges:
            target_top, target_name = part(target)
            if target_top != top or target_name == name or not target_name:
                continue
            if layer_of(target_top, target_name) >= layer_of(top, name):
                bad.append(f"{module} imports {target}")
    return sorted(bad)


def test_each_part_imports_only_lower_layers():
    assert layering_violations(GRAPH) == []


def test_the_layering_check_catches_a_process_importing_another():
    graph = {"services.robot.main": {"services.teleop.drivers"}, "services.teleop.drivers": set()}
    assert layering_violations(graph) == ["services.robot.main imports services.teleop.drivers"]


PROCESSES = ["link", "robot", "teleop", "estimator", "front", "hub"]


@pytest.mark.parametrize("name", PROCESSES)
def test_each_process_has_one_folder_with_its_settings_and_main(name):
    folder = ROOT / "services" / name
    assert (folder / "settings.py").is_file() and (folder / "main.py").is_file()
    tree = ast.parse((folder / "main.py").read_text())
    assert any(isinstance(n, ast.FunctionDef) and n.name == "main" for n in tree.body)


# imported inside the function that uses them: the heavy ones (so --help stays light:
# tests/test_cli.py's HEAVY), those only the dev extra installs, and the platform's own
DEV_ONLY = ("hypothesis", "schemathesis", "playwright", "websockets")
PLATFORM_ONLY = ("termios", "tty", "select", "ctypes")


def lazy_imports(path: Path) -> list[str]:
    """``module (line)`` of each import inside a function of ``path``."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            for inner in ast.walk(node):
                if isinstance(inner, ast.Import):
                    found += [f"{a.name} ({inner.lineno})" for a in inner.names]
                elif isinstance(inner, ast.ImportFrom):
                    found.append(f"{'.' * inner.level}{inner.module or ''} ({inner.lineno})")
    return sorted(set(found))


@pytest.mark.parametrize("module", sorted(MODULES), ids=str)
def test_imports_are_at_the_top_unless_heavy(module):
    from tests.test_cli import HEAVY

    allowed = (*HEAVY, *DEV_ONLY, *PLATFORM_ONLY)
    found = lazy_imports(MODULES[module])
    bad = [name for name in found if name.split(" ")[0].split(".")[0] not in allowed]
    assert bad == [], f"{module} imports inside functions: {bad}"


def test_the_lazy_import_check_sees_a_lazy_import(tmp_path):
    source = tmp_path / "lazy.py"
    source.write_text("def f():\n    import json\n    from os import path\n")
    assert lazy_imports(source) == ["json (2)", "os (3)"]


def long_functions(path: Path, limit: int = MAX_FUNCTION_LINES) -> list[str]:
    tree = ast.parse(path.read_text())
    return [
        f"{node.name} ({node.end_lineno - node.lineno + 1} lines)"
        for node in ast.walk(tree)
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and node.end_lineno is not None
        and node.end_lineno - node.lineno + 1 > limit
    ]


@pytest.mark.parametrize("module", sorted(MODULES), ids=str)
def test_no_module_or_function_over_budget(module):
    path = MODULES[module]
    lines = len(path.read_text().splitlines())
    assert lines <= MAX_MODULE_LINES, f"{module} is {lines} lines"
    assert long_functions(path) == []


def test_the_budget_check_catches_a_long_function(tmp_path):
    source = tmp_path / "long.py"
    source.write_text("def short():\n    pass\n\n\ndef long():\n" + "    x = 1\n" * 80)
    assert long_functions(source) == ["long (81 lines)"]
