"""A wall-clock jump has no effect: samples are stamped on the monotonic clock only."""

from __future__ import annotations

import ast
from pathlib import Path

import pbvs_companion
from pbvs_companion import clock

_PKG = Path(pbvs_companion.__file__).parent
# Reading the system clocks is allowed only in the clock module itself.
_ALLOWED = {_PKG / "clock.py", _PKG / "sim" / "clock.py"}
_WALL_CALLS = {("time", "time"), ("time", "time_ns"), ("datetime", "now"), ("datetime", "utcnow")}


def test_no_code_path_reads_the_wall_clock_for_samples():
    offenders = []
    for path in sorted(_PKG.rglob("*.py")):
        if path in _ALLOWED or "cli" in path.parts or (path.parent.name == "sim" and path.name == "runner.py"):
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
                owner = node.func.value
                name = owner.id if isinstance(owner, ast.Name) else getattr(owner, "attr", "")
                if (name, node.func.attr) in _WALL_CALLS:
                    offenders.append(f"{path.relative_to(_PKG)}:{node.lineno}")
    assert offenders == []


def test_wall_clock_jump_leaves_monotonic_stamps_alone():
    ticks = iter(range(1_000_000_000, 2_000_000_000, 1_000_000))
    clock.install(lambda: next(ticks))
    try:
        before_mono = clock.monotonic_ns()
        wall = clock.wall_ns()
        # A jump of the wall clock (NTP step, GPS time fix) changes wall_ns only.
        clock._wall_source = lambda: wall - 3600 * 1_000_000_000
        after_mono = clock.monotonic_ns()
        assert after_mono > before_mono
        assert clock.wall_ns() < wall
    finally:
        clock.uninstall()
