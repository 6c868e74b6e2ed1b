"""Invalid config: ``pbvs-companion run`` exits 2 naming every bad key, and starts nothing."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration


def _run_with(config: Path) -> subprocess.CompletedProcess[str]:
    """``pbvs-companion run --config CONFIG`` as a user starts it."""
    return subprocess.run(
        [sys.executable, "-m", "pbvs_companion", "run", "--config", str(config)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def test_run_with_invalid_config_exits_2_with_every_key_path_and_starts_nothing(tmp_path):
    status = tmp_path / "status.json"
    records = tmp_path / "records"
    bad = tmp_path / "bad.toml"
    bad.write_text(
        textwrap.dedent(
            f"""
            version = 1
            [[site.landmarks]]
            lat_deg = 126.0
            lon_deg = 119.198058
            alt_m = 10.0
            kind = "aruco"
            size_m = 1.0
            [camera]
            width_px = -5
            [gimbal.stm32]
            serial_url = "{tmp_path / "no-such-tty"}"
            baud_ratee = 9600
            [fc]
            endpoint = "carrier-pigeon"
            [fc.output]
            max_fix_age_ms = 0
            [daemon]
            status_file = "{status}"
            record_dir = "{records}"
            """
        ),
        encoding="utf-8",
    )
    proc = _run_with(bad)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    # Every problem, one `key.path: reason` line each, not just the first.
    for key in (
        "site.landmarks.0.lat_deg",
        "camera.width_px",
        "gimbal.stm32.baud_ratee",
        "fc.endpoint",
        "fc.output.max_fix_age_ms",
    ):
        assert any(line.startswith(f"{key}: ") and len(line) > len(key) + 2 for line in lines), (key, lines)
    assert len(lines) >= 5
    # Nothing was started: no status file, no recording, nothing on stdout.
    assert not status.exists()
    assert not records.exists()
    assert proc.stdout == ""


def test_run_with_missing_or_unparsable_config_exits_2(tmp_path):
    broken = tmp_path / "broken.toml"
    broken.write_text("version = 1\n[camera\n", encoding="utf-8")
    for path in (tmp_path / "absent.toml", broken):
        proc = _run_with(path)
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.startswith(f"{path}: "), proc.stderr
        assert "Traceback" not in proc.stderr
