"""Dependency direction (DESIGN.md), both ways.

- Nothing under companion/ imports sitl or tools: the companion flies on a vehicle with no
  simulator; an import of ``sitl`` or ``tools`` from it would either fail there or, worse, make
  it use simulator knowledge.
- sitl/ imports of companion only its shared homes (:data:`SHARED`): the model (vehicle,
  profiles, mixer, frames, config, the laws), the MAVLink dialect and the telemetry plane; never
  the companion's flight stack (link, observers, decisions, adapters).
- The shared homes themselves import nothing of the companion outside the shared homes, so that
  sharing them never drags the flight stack into the simulator.

Imports are read with ast, so a lazy import inside a function is caught too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
COMPANION = REPO / "companion"
SITL = REPO / "sitl"
FORBIDDEN = ("sitl", "tools")
#: the parts of companion that sitl may import (and that import nothing else of companion)
SHARED = ("companion.model", "companion.mavlink", "companion.telemetry")


def imported_modules(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the package
                pkg = path.relative_to(REPO).with_suffix("").parts[: -node.level]
                base = ".".join(pkg + ((node.module,) if node.module else ()))
            else:
                base = node.module or ""
            out.append((node.lineno, base))
        elif isinstance(node, ast.Call) and getattr(node.func, "id", None) == "__import__" and node.args:
            arg = node.args[0]
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                out.append((node.lineno, arg.value))
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
              and node.func.attr == "import_module" and node.args):
            arg = node.args[0]
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                out.append((node.lineno, arg.value))
    return out


def py_files(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*.py") if "__pycache__" not in p.parts)


def companion_files() -> list[Path]:
    return py_files(COMPANION)


def is_shared(module: str) -> bool:
    return any(module == s or module.startswith(s + ".") for s in SHARED)


def companion_imports_outside_shared(path: Path) -> list[str]:
    """``file:line: imports X`` for each import of a companion module outside :data:`SHARED`."""
    return [f"{path.relative_to(REPO)}:{line}: imports {mod}" for line, mod in imported_modules(path)
            if mod.split(".")[0] == "companion" and mod != "companion" and not is_shared(mod)]


def test_there_is_something_to_check() -> None:
    assert len(companion_files()) >= 5


@pytest.mark.parametrize("path", companion_files(), ids=lambda p: str(p.relative_to(REPO)))
def test_companion_never_imports_sitl_or_tools(path: Path) -> None:
    bad = [f"{path.relative_to(REPO)}:{line}: imports {mod}" for line, mod in imported_modules(path)
           if mod.split(".")[0] in FORBIDDEN]
    assert not bad, "\n".join(bad)


def test_checker_catches_a_lazy_import(tmp_path: Path) -> None:
    f = tmp_path / "x.py"
    f.write_text("def f():\n    from sitl import sim\n    import tools.bench\n")
    assert [m for _, m in imported_modules(f)] == ["sitl", "tools.bench"]


def imports_pymavlink_allowed(path: Path) -> bool:
    """The transport boundary: the link (a module or a package) and the shared MAVLink home
    (the dialect is pymavlink's generated code; the connection binding wraps ``mavutil``)."""
    parts = path.relative_to(COMPANION).with_suffix("").parts
    return parts[0] in ("link", "mavlink")


def test_only_the_link_and_the_mavlink_home_import_pymavlink() -> None:
    bad = [f"{p.relative_to(REPO)}:{line}" for p in companion_files() if not imports_pymavlink_allowed(p)
           for line, mod in imported_modules(p) if mod.split(".")[0] == "pymavlink"]
    assert not bad, "pymavlink imported outside companion/link and companion/mavlink: " + ", ".join(bad)


def test_the_pymavlink_rule_names_what_it_allows() -> None:
    assert imports_pymavlink_allowed(COMPANION / "link.py")
    assert imports_pymavlink_allowed(COMPANION / "link" / "transport.py")
    assert imports_pymavlink_allowed(COMPANION / "mavlink" / "connection.py")
    assert not imports_pymavlink_allowed(COMPANION / "app.py")
    assert not imports_pymavlink_allowed(COMPANION / "adapters" / "px4.py")


@pytest.mark.parametrize("path", py_files(SITL), ids=lambda p: str(p.relative_to(REPO)))
def test_sitl_imports_only_the_shared_part_of_companion(path: Path) -> None:
    bad = companion_imports_outside_shared(path)
    assert not bad, "\n".join(bad)


def shared_files() -> list[Path]:
    return [p for p in companion_files()
            if is_shared(".".join(p.relative_to(REPO).with_suffix("").parts))]


def test_the_shared_homes_exist() -> None:
    assert {p.relative_to(COMPANION).parts[0] for p in shared_files()} == {"model", "mavlink", "telemetry"}


@pytest.mark.parametrize("path", shared_files(), ids=lambda p: str(p.relative_to(REPO)))
def test_the_shared_part_imports_nothing_else_of_companion(path: Path) -> None:
    bad = companion_imports_outside_shared(path)
    assert not bad, "\n".join(bad)


def test_checker_catches_sitl_importing_the_flight_stack(tmp_path: Path) -> None:
    f = tmp_path / "x.py"
    f.write_text("from companion.model.mixer import Mixer\nfrom companion.observers import ObserverBank\n"
                 "import companion.link\nfrom companion.telemetry.schema import key\n")
    flagged = [mod for _, mod in imported_modules(f)
               if mod.split(".")[0] == "companion" and not is_shared(mod)]
    assert flagged == ["companion.observers", "companion.link"]


def module_graph() -> dict[str, set[str]]:
    """Every project module (companion, sitl, tools) → the project modules it imports, lazy and
    TYPE_CHECKING imports included; a package's import of its own submodules does not count."""
    mods: dict[str, Path] = {}
    for root in ("companion", "sitl", "tools"):
        for p in py_files(REPO / root):
            if p.name == "mavftc.py":  # the generated dialect imports nothing of the project
                continue
            parts = p.relative_to(REPO).with_suffix("").parts
            mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p

    def owner(module: str) -> str:
        while module and module not in mods:
            module = module.rpartition(".")[0]
        return module

    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, p in mods.items():
        for _, imp in imported_modules(p):
            target = owner(imp)
            if target and target != m and not target.startswith(m + "."):
                graph[m].add(target)
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iteratively)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            w = next(children, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    x = stack.pop()
                    on_stack.discard(x)
                    comp.append(x)
                    if x == v:
                        break
                if len(comp) > 1:
                    cycles.append(sorted(comp))
    return cycles


def test_no_import_circles() -> None:
    graph = module_graph()
    assert len(graph) > 50
    assert import_cycles(graph) == []


def test_cycle_finder_finds_a_circle() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert import_cycles(graph) == [["a", "b", "c"]]
