"""The layering rule: each package imports only the packages below it.

orchestrator -> workers -> {sim, policies} -> core, with analysis beside them on core: the
orchestrator reads analysis for reports and plans, workers for closed-form theory only. core
imports no other project package. Function-level imports count as much as module-level ones.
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
