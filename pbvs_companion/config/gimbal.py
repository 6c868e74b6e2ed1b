"""The STM32 gimbal serial link (owned by the Gimbal-link issue)."""

from __future__ import annotations

from pydantic import Field

from pbvs_companion.config._base import Section


class GimbalConfig(Section):
    serial_url: str = Field(default="/dev/ttyAMA0", min_length=1, description="device, pty path or socket://host:port")
    baud_rate: int = Field(default=921600, ge=9600, le=4_000_000)
    command_timeout_ms: float = Field(default=200.0, gt=0.0, le=5000.0)
    link_timeout_ms: float = Field(default=300.0, gt=0.0, le=10000.0)
    reconnect_backoff_max_s: float = Field(default=2.0, gt=0.0, le=60.0)
