"""The library stays pure: no transport, web framework, clock or global RNG in pcsa_link/."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = sorted((ROOT / "pcsa_link").rglob("*.py"))
PROTOCOLS = sorted((ROOT / "protocols").rglob("*.py"))

FORBIDDEN_IN_LIBRARY = {
    "zenoh",
    "fastapi",
    "uvicorn",
    "starlette",
    "services",
    "protocols",
    "time",
    "datetime",
    "prometheus_client",
}
# file formats (pcsa_link.io) and presentation (pcsa_link.present: tables, pages, figures)
# live in these modules; the algorithms and the benchmark harness never import them
PRESENTATION_MODULES = {"pcsa_link.io", "pcsa_link.present"}
PRESENTATION_ONLY = {"mcap", "matplotlib"}


def is_presentation(name: str) -> bool:
    return any(name == m or name.startswith(m + ".") for m in PRESENTATION_MODULES)


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def module_name(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts)


def top(name: str) -> str:
    return name.split(".")[0]


def test_the_library_has_modules_to_check():
    assert len(LIBRARY) >= 8


@pytest.mark.parametrize("path", LIBRARY, ids=lambda p: p.name)
def test_library_never_imports_transport_web_clock_or_services(path):
    bad = {m for m in imported_modules(path) if top(m) in FORBIDDEN_IN_LIBRARY}
    assert not bad, f"{path.name} imports {sorted(bad)}"


@pytest.mark.parametrize("path", LIBRARY, ids=lambda p: p.name)
def test_algorithms_never_import_file_formats_or_plotting(path):
    if is_presentation(module_name(path)):
        return
    imports = imported_modules(path)
    bad = {m for m in imports if top(m) in PRESENTATION_ONLY or is_presentation(m)}
    assert not bad, f"{path.name} imports {sorted(bad)}"


SERVICES = sorted((ROOT / "services").rglob("*.py"))
TABLE_MARKERS = ("|---", ".ljust(", ".rjust(")  # Markdown tables and text-table columns


@pytest.mark.parametrize("path", LIBRARY + SERVICES, ids=lambda p: p.name)
def test_tables_and_pages_are_rendered_only_in_the_presentation_package(path):
    """One place renders results: pcsa_link/present. No Markdown table or padded text-table
    column is built anywhere else in the library or the services."""
    if is_presentation(module_name(path)):
        return
    found = [m for m in TABLE_MARKERS if m in path.read_text()]
    assert not found, f"{path.relative_to(ROOT)} renders a table ({found}): use pcsa_link.present"


@pytest.mark.parametrize("path", LIBRARY, ids=lambda p: p.name)
def test_library_never_uses_the_global_numpy_random_state(path):
    allowed = {"Generator", "default_rng", "SeedSequence", "PCG64", "BitGenerator"}
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Attribute)
            and node.value.attr == "random"
            and isinstance(node.value.value, ast.Name)
            and node.value.value.id in {"np", "numpy"}
        ):
            assert node.attr in allowed, f"{path.name} uses np.random.{node.attr}"
        if isinstance(node, ast.ImportFrom) and node.module == "numpy.random":
            assert {a.name for a in node.names} <= allowed, f"{path.name} imports numpy.random.*"
        if isinstance(node, ast.Import):
            assert all(a.name != "random" for a in node.names), f"{path.name} imports random"


@pytest.mark.parametrize("path", PROTOCOLS, ids=lambda p: p.name)
def test_protocols_import_only_pydantic_and_the_standard_library(path):
    import sys

    allowed = {"pydantic", "pydantic_core", "typing_extensions", "protocols"}
    for name in imported_modules(path):
        assert top(name) in allowed or top(name) in sys.stdlib_module_names, (path.name, name)


def test_the_layering_check_catches_a_forbidden_import(tmp_path):
    sneaky = tmp_path / "sneaky.py"
    sneaky.write_text("import zenoh\nfrom time import perf_counter\n")
    assert {top(m) for m in imported_modules(sneaky)} & FORBIDDEN_IN_LIBRARY == {"zenoh", "time"}


LIVE_SERVICES = (
    "estimator",
    "bringup",
    "recording",
    "robot",
    "teleop",
    "link",
    "hub",
    "front",
)


@pytest.mark.parametrize("name", LIVE_SERVICES)
def test_the_live_services_take_their_algorithms_from_the_registry_not_a_benchmark(name):
    """The filters the live stack runs come from pcsa_link.algorithms; no live service
    imports a benchmark harness (pcsa_link.bench)."""
    paths = sorted((ROOT / "services" / name).rglob("*.py"))
    assert paths, f"services/{name}/ has no modules"
    imports = set().union(*(imported_modules(p) for p in paths))
    bad = {m for m in imports if m.startswith("pcsa_link.bench")}
    assert not bad, f"services/{name}/ imports {sorted(bad)}"
