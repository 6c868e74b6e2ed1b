"""Daemon-level settings: status file and flight recorder (owned by the Closed-loop issue)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field

from pbvs_companion.config._base import Section


class DaemonConfig(Section):
    status_file: Path = Path("/run/pbvs-companion/status.json")
    record_dir: Path | None = None
    record_max_mb: float = Field(default=512.0, gt=0.0, le=100000.0)
