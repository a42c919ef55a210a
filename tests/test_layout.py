"""The house's layering, read from the code's own imports (every import statement, lazy ones in
functions too): config imports no domain, the core imports neither the services nor the tools,
and no module reaches itself again through its imports."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"ttbot": ROOT / "app", "ttbot.services": ROOT / "services", "ttbot.tools": ROOT / "tools"}
INFRASTRUCTURE = {"ttbot.config", "ttbot.errors", "ttbot.schema"}  # what ttbot.config may import


def modules() -> dict[str, Path]:
    found: dict[str, Path] = {}
    for package, folder in FOLDERS.items():
        for path in folder.rglob("*.py"):
            if package == "ttbot" and path.relative_to(folder).parts[0] in ("services", "tools"):
                continue
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join([package, *parts])] = path
    return found


def imports(path: Path, known: set[str]) -> set[str]:
    """The project modules `path` imports (a `from package import name` that is a module counts as it)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name in known}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            subs = {f"{node.module}.{a.name}" for a in node.names} & known
            out |= subs or ({node.module} & known)
    return out


GRAPH = {name: imports(path, set(modules())) for name, path in modules().items()}


def test_the_config_machinery_imports_no_domain():
    wrong = {
        m: sorted(i for i in deps if not any(i == x or i.startswith(x + ".") for x in INFRASTRUCTURE))
        for m, deps in GRAPH.items()
        if m == "ttbot.config" or m.startswith("ttbot.config.")
    }
    assert {m: d for m, d in wrong.items() if d} == {}


def test_the_core_imports_neither_services_nor_tools_and_services_no_tools():
    def shell(name: str) -> bool:
        return name.startswith(("ttbot.services", "ttbot.tools"))

    core = {m: sorted(d for d in deps if shell(d)) for m, deps in GRAPH.items() if not shell(m)}
    services = {m: sorted(d for d in deps if d.startswith("ttbot.tools")) for m, deps in GRAPH.items()}
    services = {m: d for m, d in services.items() if m.startswith("ttbot.services")}
    assert {m: d for m, d in core.items() if d} == {}
    assert {m: d for m, d in services.items() if d} == {}


def test_no_module_imports_itself_through_others():
    cycles = []
    state: dict[str, int] = {}  # 1: on the path, 2: done
    path: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        path.append(m)
        for d in sorted(GRAPH.get(m, ())):
            if d == m or d.startswith(m + "."):
                continue  # a package's __init__ re-exporting its own modules
            if state.get(d) == 1:
                cycles.append([*path[path.index(d) :], d])
            elif d not in state:
                visit(d)
        path.pop()
        state[m] = 2

    for m in sorted(GRAPH):
        if m not in state:
            visit(m)
    assert cycles == []


@pytest.mark.parametrize("folder", ["app", "services", "tools"])
def test_every_folder_of_the_package_is_a_package(folder):
    missing = [str(d.relative_to(ROOT)) for d in (ROOT / folder).rglob("*") if d.is_dir() and d.name != "__pycache__"]
    assert [d for d in missing if not (ROOT / d / "__init__.py").exists()] == []
