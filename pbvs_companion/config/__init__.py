"""The TOML config: loaded once at start-up into frozen, range-checked pydantic models.

Every section lives in its own module so that each stage owns its keys. ``load_config`` is the
only entry point; it either returns a valid :class:`PbvsConfig` or raises
:class:`~pbvs_companion.errors.ConfigError` listing *every* problem as ``key.path: reason``.
The daemon never writes its config.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import ValidationError

from pbvs_companion.config._base import Section
from pbvs_companion.config.camera import CameraConfig
from pbvs_companion.config.control import ServoConfig
from pbvs_companion.config.daemon import DaemonConfig
from pbvs_companion.config.estimation import EstimationConfig
from pbvs_companion.config.fc import FcConfig
from pbvs_companion.config.gimbal import GimbalConfig
from pbvs_companion.config.site import SiteConfig
from pbvs_companion.config.vision import VisionConfig
from pbvs_companion.errors import ConfigError

CONFIG_VERSION = 1


class PbvsConfig(Section):
    """The whole config file."""

    version: Literal[1]
    site: SiteConfig
    camera: CameraConfig = CameraConfig()
    gimbal: GimbalConfig = GimbalConfig()
    vision: VisionConfig = VisionConfig()
    estimation: EstimationConfig = EstimationConfig()
    servo: ServoConfig = ServoConfig()
    fc: FcConfig = FcConfig()
    daemon: DaemonConfig = DaemonConfig()


def validation_problems(exc: ValidationError) -> list[tuple[str, str]]:
    problems = []
    for err in exc.errors(include_url=False):
        path = ".".join(str(part) for part in err["loc"]) or "(top level)"
        reason = err["msg"]
        if err["type"] == "extra_forbidden":
            reason = "unknown key"
        elif err["type"] == "literal_error" and path == "version":
            reason = f"unsupported config version (this build reads version {CONFIG_VERSION})"
        problems.append((path, reason))
    return problems


def parse_config(data: dict[str, Any]) -> PbvsConfig:
    """Validate an already-parsed TOML document."""
    try:
        return PbvsConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(validation_problems(exc)) from None


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; raise ConfigError naming the file for a missing, unreadable or invalid one."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError([(str(path), "no such file")]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError([(str(path), f"cannot read: {exc}")]) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError([(str(path), f"invalid TOML: {exc}")]) from None


def load_config(path: str | Path) -> PbvsConfig:
    """Read and validate a TOML config file; raise ConfigError with every problem."""
    return parse_config(read_toml(path))


__all__ = ["CONFIG_VERSION", "PbvsConfig", "load_config", "parse_config", "read_toml", "validation_problems"]
