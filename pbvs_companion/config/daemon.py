"""Daemon-level settings: status file, flight recorder, allocator (docs/deploy.md)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field

from pbvs_companion.config._base import Section, positive


class DaemonConfig(Section):
    status_file: Path = Path("/run/pbvs-companion/status.json")
    record_dir: Path | None = None
    record_max_mb: float = positive(512.0, le=100000.0)
    record_frame_every_n: int = Field(default=0, ge=0, le=100000, description="0: no frames in the record")
    record_jpeg_quality: int = Field(default=70, ge=10, le=100)
    status_interval_s: float = positive(1.0, le=60.0)
    log_level: str = Field(default="INFO", pattern="^(DEBUG|INFO|WARNING|ERROR)$")
    malloc_mmap_threshold_bytes: int = Field(
        default=131072, ge=0, le=32 * 1024 * 1024, description="fixed glibc mmap threshold; 0: glibc's sliding default"
    )
    malloc_arena_max: int = Field(default=2, ge=0, le=64, description="glibc arenas; 0: glibc's default (8 per core)")
    worker_nice: int = Field(
        default=0,
        ge=0,
        le=19,
        description="niceness the camera and vision threads (and the decoder's) add to the event loop's",
    )
