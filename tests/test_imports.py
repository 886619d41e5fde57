"""The layering rule: each package imports only the packages below it.

orchestrator -> workers -> {sim, policies} -> core, with analysis beside them on core: the
orchestrator reads analysis for reports and plans, workers for closed-form theory only. core
imports no other project package. Function-level imports count as much as module-level ones.

Inside orchestrator, the room rule: its top holds only the front door (cli, __main__), over
three rooms. engine imports no other room; study and search import engine, never each other;
no room imports the front door, which imports them all.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

ALLOWED = {
    "core": set(),
    "sim": {"core"},
    "policies": {"core"},
    "analysis": {"core"},
    "workers": {"sim", "policies", "analysis", "core"},
    "orchestrator": {"workers", "analysis", "core"},
}
"""Package -> the other project packages it may import (a package may always import itself)."""

PROJECT = set(ALLOWED) | {"bench", "tests"}


def imported_packages(path: Path) -> list[tuple[int, str]]:
    """(line, top-level package) of every absolute import of a project module in `path`.

    Relative imports stay inside their own package, so they never cross a layer.
    """
    out = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        out += [(node.lineno, top) for top in {n.split(".")[0] for n in names} if top in PROJECT]
    return out


def forbidden_imports(root: Path = ROOT) -> list[str]:
    """'file:line: package -> package' for every import the rule forbids."""
    bad = []
    for package, allowed in ALLOWED.items():
        for path in sorted((root / package).rglob("*.py")):
            for line, target in imported_packages(path):
                if target != package and target not in allowed:
                    bad.append(f"{path.relative_to(root)}:{line}: {package} -> {target}")
    return bad


def test_every_package_exists():
    assert [p for p in ALLOWED if not (ROOT / p / "__init__.py").is_file()] == []


def test_imports_follow_the_layering_rule():
    bad = forbidden_imports()
    assert not bad, "forbidden imports (see ALLOWED in tests/test_imports.py):\n" + "\n".join(bad)


def test_rule_catches_a_forbidden_import(tmp_path):
    (tmp_path / "policies").mkdir()
    (tmp_path / "policies" / "model.py").write_text(
        "import numpy\n\n\ndef f():\n    from sim.env import OBS_DIM\n    return OBS_DIM\n"
    )
    assert forbidden_imports(tmp_path) == ["policies/model.py:5: policies -> sim"]


def test_the_driver_imports_no_torch():
    """Every orchestrator module imported, as a driver imports them: torch loads only in workers
    (workers.spec reads the recipe's defaults from policies.config, which must stay torch-free)."""
    code = (
        "import importlib, pkgutil, sys, orchestrator\n"
        "for m in pkgutil.walk_packages(orchestrator.__path__, 'orchestrator.'):\n"
        "    if m.name != 'orchestrator.__main__':\n"
        "        importlib.import_module(m.name)\n"
        "print('torch' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def _module_name(root: Path, path: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(root: Path) -> dict[str, list[tuple[int, str, list[str]]]]:
    """Module -> (line, imported project module, names taken) for every absolute import in the
    library packages, function-level ones included. `from pkg import mod` names the module."""
    found: dict[str, list[tuple[int, str, list[str]]]] = {}
    for package in ALLOWED:
        for path in sorted((root / package).rglob("*.py")):
            edges = found.setdefault(_module_name(root, path), [])
            for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
                if isinstance(node, ast.Import):
                    edges += [
                        (node.lineno, a.name, [])
                        for a in node.names
                        if a.name.split(".")[0] in ALLOWED
                    ]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    if node.module.split(".")[0] not in ALLOWED:
                        continue
                    for a in node.names:
                        sub = f"{node.module}.{a.name}"
                        is_module = (root / Path(*sub.split("."))).with_suffix(".py").is_file()
                        edges.append(
                            (
                                node.lineno,
                                sub if is_module else node.module,
                                [] if is_module else [a.name],
                            )
                        )
    return found


def import_cycles(root: Path = ROOT) -> list[str]:
    """'a -> b -> a' for every cycle of imports among the library's modules (package __init__
    files, which re-export their modules, left out)."""
    graph = {
        m: sorted({t for _, t, _ in edges if t != m and t in _imports_cache(root)})
        for m, edges in _imports_cache(root).items()
        if not (root / Path(*m.split("."), "__init__.py")).is_file()
    }
    cycles, state = [], {}

    def visit(m: str, stack: list[str]) -> None:
        state[m] = "open"
        for t in graph.get(m, []):
            if t not in graph:
                continue
            if state.get(t) == "open":
                cycles.append(" -> ".join([*stack[stack.index(t) :], t]))
            elif t not in state:
                visit(t, [*stack, t])
        state[m] = "done"

    for m in graph:
        if m not in state:
            visit(m, [m])
    return cycles


_CACHE: dict[Path, dict] = {}


def _imports_cache(root: Path) -> dict:
    if root not in _CACHE:
        _CACHE[root] = _imports(root)
    return _CACHE[root]


def private_imports(root: Path = ROOT) -> list[str]:
    """'module:line: _name from other' for every private name one library module takes from
    another: what two modules share belongs in a public home."""
    return [
        f"{m}:{line}: {name} from {target}"
        for m, edges in _imports_cache(root).items()
        for line, target, names in edges
        for name in names
        if name.startswith("_") and not name.startswith("__") and target != m
    ]


def test_no_module_imports_itself_through_others():
    assert import_cycles() == []


def test_no_private_name_crosses_a_module():
    assert private_imports() == []


def test_the_checks_catch_a_cycle_and_a_private_import(tmp_path):
    (tmp_path / "workers").mkdir()
    (tmp_path / "workers" / "a.py").write_text("from workers.b import _helper\n")
    (tmp_path / "workers" / "b.py").write_text("def f():\n    from workers import a\n")
    assert import_cycles(tmp_path) == ["workers.a -> workers.b -> workers.a"]
    assert private_imports(tmp_path) == ["workers.a:1: _helper from workers.b"]


ROOMS = {"engine": set(), "study": {"engine"}, "search": {"engine"}}
"""orchestrator's rooms -> the other rooms each may import (a room may always import itself)."""
FRONT_DOOR = ("__init__", "__main__", "cli")
"""The modules at orchestrator's top: they may import every room, and no room imports them."""


def _room(module: str) -> str | None:
    """The room of an orchestrator module ('front door' for its top), None outside it."""
    parts = module.split(".")
    if parts[0] != "orchestrator":
        return None
    return parts[1] if len(parts) > 1 and parts[1] in ROOMS else "front door"


def imported_modules(root: Path, path: Path) -> list[tuple[int, str]]:
    """(line, module or module.name) of every import in `path`, relative ones resolved
    against the file's own package."""
    package = _module_name(root, path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join([*base, *([node.module] if node.module else [])])
            out += [(node.lineno, f"{module}.{a.name}") for a in node.names]
    return out


def room_violations(root: Path = ROOT) -> list[str]:
    """'file:line: room -> room' for every import across orchestrator's rooms that the room
    rule forbids."""
    bad = []
    for path in sorted((root / "orchestrator").rglob("*.py")):
        source = _room(_module_name(root, path))
        if source == "front door":
            continue
        for line, target in imported_modules(root, path):
            to = _room(target)
            if to is not None and to != source and to not in ROOMS[source]:
                bad.append(f"{path.relative_to(root)}:{line}: {source} -> {to}")
    return bad


def test_orchestrator_is_the_front_door_over_its_rooms():
    top = ROOT / "orchestrator"
    assert sorted(p.stem for p in top.glob("*.py")) == sorted(FRONT_DOOR)
    packages = {p.parent.name for p in top.glob("*/__init__.py")}
    assert packages == set(ROOMS)


def test_orchestrator_imports_follow_the_room_rule():
    bad = room_violations()
    assert not bad, "forbidden imports (see ROOMS in tests/test_imports.py):\n" + "\n".join(bad)


def test_room_rule_catches_forbidden_imports(tmp_path):
    files = {
        "cli.py": "from orchestrator.search import cli\nfrom orchestrator.study.run import f\n",
        "engine/sweep.py": "import os\n\n\ndef f():\n    from orchestrator.study.run import g\n",
        "engine/plan.py": "from ..search import space\nfrom . import sweep\n",
        "engine/tracking.py": "from orchestrator.cli import main\n",
        "study/report.py": "import orchestrator.search.space\nfrom orchestrator.engine import a\n",
        "search/loop.py": "from orchestrator import study\nfrom orchestrator.search import x\n",
    }
    for name, text in files.items():
        (tmp_path / "orchestrator" / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / "orchestrator" / name).write_text(text)
    assert room_violations(tmp_path) == [
        "orchestrator/engine/plan.py:1: engine -> search",
        "orchestrator/engine/sweep.py:5: engine -> study",
        "orchestrator/engine/tracking.py:1: engine -> front door",
        "orchestrator/search/loop.py:1: search -> study",
        "orchestrator/study/report.py:1: study -> search",
    ]
