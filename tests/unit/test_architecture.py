"""The package's shape (docs/architecture.md): flight code never imports the simulator.

Read from the installed package's source with ``ast`` (imports inside functions count too), so a
lazy import cannot hide; and no ``testing.py`` helper module ships outside ``sim/``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import pbvs_companion

PACKAGE_ROOT = Path(pbvs_companion.__file__).resolve().parent
FLIGHT_PACKAGES = ("model", "gimbal", "vision", "estimation", "control", "fc", "daemon")
SIM = "pbvs_companion.sim"


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported_modules(path: Path, root: Path = PACKAGE_ROOT) -> set[str]:
    """Every module ``path`` imports, relative imports resolved against its package."""
    module = _module_name(path, root)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                stem = ".".join([*base, node.module] if node.module else base)
            else:
                stem = node.module or ""
            found.add(stem)
            # ``from pbvs_companion import sim`` names the package in the alias, not the module.
            found.update(f"{stem}.{alias.name}" for alias in node.names)
    return found


def sim_imports(root: Path = PACKAGE_ROOT) -> dict[str, list[str]]:
    """For each flight module under ``root`` that imports the simulator, what it imports of it."""
    bad = {}
    for name in FLIGHT_PACKAGES:
        for path in sorted((root / name).rglob("*.py")):
            sim = sorted(m for m in imported_modules(path, root) if m == SIM or m.startswith(SIM + "."))
            if sim:
                bad[str(path.relative_to(root))] = sim
    return bad


def stray_testing_modules(root: Path = PACKAGE_ROOT) -> list[str]:
    """Every ``testing.py`` under ``root`` outside ``sim/``."""
    return sorted(
        str(path.relative_to(root)) for path in root.rglob("testing.py") if path.relative_to(root).parts[0] != "sim"
    )


def test_the_flight_packages_exist_where_the_rule_looks() -> None:
    # A renamed package would make the rule below pass by looking at nothing.
    for name in FLIGHT_PACKAGES:
        assert (PACKAGE_ROOT / name / "__init__.py").is_file(), name
        assert any((PACKAGE_ROOT / name).rglob("*.py"))


def test_no_flight_module_imports_the_simulator() -> None:
    assert sim_imports() == {}


def test_no_testing_module_ships_outside_sim() -> None:
    assert stray_testing_modules() == []


@pytest.mark.parametrize(
    ("source", "filename"),
    [
        ("from pbvs_companion.sim.render import Scene\n", "aruco.py"),
        ("import pbvs_companion.sim.noise\n", "aruco.py"),
        ("from pbvs_companion import sim\n", "aruco.py"),
        ("def f():\n    from ..sim import render\n", "aruco.py"),
        ("from .. import sim\n", "aruco.py"),
        ("from ...sim.noise import stream\n", "deep/aruco.py"),
    ],
)
def test_the_rule_sees_every_spelling_of_the_import(tmp_path: Path, source: str, filename: str) -> None:
    root = tmp_path / "pbvs_companion"
    for name in FLIGHT_PACKAGES:
        (root / name).mkdir(parents=True)
        (root / name / "__init__.py").write_text("")
    (root / "vision" / "deep").mkdir()
    target = root / "vision" / filename
    target.write_text(source)
    (root / "vision" / "clean.py").write_text("from ..model import rotation\nfrom . import camera\n")
    assert list(sim_imports(root)) == [f"vision/{filename}"]


def test_the_rule_finds_a_testing_module_outside_sim(tmp_path: Path) -> None:
    root = tmp_path / "pbvs_companion"
    (root / "estimation").mkdir(parents=True)
    (root / "sim").mkdir()
    (root / "estimation" / "testing.py").write_text("")
    (root / "sim" / "testing.py").write_text("")
    assert stray_testing_modules(root) == ["estimation/testing.py"]
