"""The TOML config: loaded once at start-up into frozen, range-checked pydantic models.

One module per section, so that each stage owns its keys. :func:`load_config` returns a valid
:class:`PbvsConfig` or raises :class:`~pbvs_companion.errors.ConfigError` listing every problem
as ``key.path: reason``; the daemon never writes its config (config/pbvs.toml documents each key).
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal, TypeVar

from pydantic import ValidationError, model_validator

from pbvs_companion.config._base import Section
from pbvs_companion.config.camera import CameraConfig
from pbvs_companion.config.control import ServoConfig
from pbvs_companion.config.daemon import DaemonConfig
from pbvs_companion.config.estimation import EstimationConfig
from pbvs_companion.config.fc import FcConfig
from pbvs_companion.config.gimbal import DEPRECATIONS, GimbalConfig, misplaced_key_hint, unused_backend_sections
from pbvs_companion.config.site import SiteConfig
from pbvs_companion.config.ui import UiConfig
from pbvs_companion.config.vision import VisionConfig
from pbvs_companion.errors import ConfigError
from pbvs_companion.files import MAX_CONFIG_BYTES, FileError, read_text_bounded

CONFIG_VERSION = 1
# Gimbals without an IMU of their own: their camera attitude is the FC's composed with their angles.
GIMBALS_WITHOUT_IMU = ("siyi", "mavlink")
_Doc = TypeVar("_Doc", bound=Section)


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
    ui: UiConfig = UiConfig()

    @model_validator(mode="before")
    @classmethod
    def _joints_fc_by_default_without_a_gimbal_imu(cls, data: Any) -> Any:
        """``estimation.attitude.mode`` left out with a SIYI or MAVLink gimbal: ``"joints_fc"``."""
        if not isinstance(data, dict):
            return data
        gimbal = data.get("gimbal")
        backend = gimbal.get("backend") if isinstance(gimbal, dict) else getattr(gimbal, "backend", None)
        estimation = data.get("estimation", {})
        attitude = estimation.get("attitude", {}) if isinstance(estimation, dict) else None
        if backend not in GIMBALS_WITHOUT_IMU or not isinstance(attitude, dict) or "mode" in attitude:
            return data
        return {**data, "estimation": {**estimation, "attitude": {**attitude, "mode": "joints_fc"}}}


def validation_problems(exc: ValidationError) -> list[tuple[str, str]]:
    problems = []
    for err in exc.errors(include_url=False):
        path = ".".join(str(part) for part in err["loc"]) or "(top level)"
        reason = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            reason = misplaced_key_hint(err["loc"]) or "unknown key"
        elif err["type"] == "literal_error" and path == "version":
            reason = f"unsupported config version (this build reads version {CONFIG_VERSION})"
        problems.append((path, reason))
    return problems


def cross_section_problems(config: PbvsConfig) -> list[tuple[str, str]]:
    """What each section allows alone but the sections together cannot do, as ``(key.path, reason)``."""
    problems = []
    detector = config.vision.detector
    landmarks = config.site.all_landmarks
    for i, lm in enumerate(landmarks):
        key = f"site.landmarks.{i}"
        if lm.kind != detector:
            problems.append((f"{key}.kind", f'a {lm.kind} landmark is never seen by vision.detector = "{detector}"'))
        elif lm.kind == "aruco" and lm.marker_id is None:
            problems.append((f"{key}.marker_id", "an aruco landmark needs the id printed on its marker"))
        elif lm.kind != "aruco" and lm.marker_id is not None:
            problems.append((f"{key}.marker_id", f"a {lm.kind} has no marker id"))
    pad = config.fc.landing_target.landmark_id
    if pad is not None and pad not in {lm.marker_id for lm in landmarks}:
        problems.append(("fc.landing_target.landmark_id", f"no landmark of site has marker_id {pad}"))
    if detector != "aruco" and len(landmarks) > 1:
        # A board carries no id: every detection would be taken for landmark 0.
        problems.append(("site.landmarks", f"the {detector} detector tells no landmark from another: survey one"))
    return problems


def validate_document(
    model: type[_Doc],
    data: dict[str, Any],
    cross_checks: Callable[[_Doc], list[tuple[str, str]]],
    context: dict[str, Any] | None = None,
) -> _Doc:
    """``data`` as ``model``: every key, then ``cross_checks``; ConfigError with every problem of the first that fails."""
    try:
        document = model.model_validate(data, context=context)
    except ValidationError as exc:
        raise ConfigError(validation_problems(exc)) from None
    problems = cross_checks(document)
    if problems:
        raise ConfigError(problems)
    return document


def parse_config(data: dict[str, Any]) -> PbvsConfig:
    """Validate an already-parsed TOML document: every key, then the sections against each other."""
    return parse_config_warnings(data)[0]


def parse_config_warnings(data: dict[str, Any]) -> tuple[PbvsConfig, tuple[tuple[str, str], ...]]:
    """:func:`parse_config`, and what the config may say but should not, as ``(key.path, reason)``:
    deprecated keys (each with what to write instead) and sections nothing reads."""
    deprecations: list[tuple[str, str]] = []
    try:
        config = validate_document(PbvsConfig, data, cross_section_problems, context={DEPRECATIONS: deprecations})
    except ConfigError as exc:
        # A bad value under an old key is named as the user wrote it, not as it was read.
        moved = {path.removeprefix("gimbal.") for path, _ in deprecations}
        raise ConfigError([(_as_written(path, moved), reason) for path, reason in exc.problems]) from None
    return config, (*deprecations, *unused_backend_sections(config.gimbal))


def _as_written(path: str, moved: set[str]) -> str:
    parts = path.split(".")
    if parts[:2] == ["gimbal", "stm32"] and len(parts) > 2 and parts[2] in moved:
        return ".".join(["gimbal", *parts[2:]])
    return path


def read_toml_text(path: str | Path) -> tuple[dict[str, Any], str]:
    """Parse a TOML file and keep its text; ConfigError naming the file for a missing, unreadable or invalid one."""
    path = Path(path)
    try:
        text = read_text_bounded(path, MAX_CONFIG_BYTES)
    except FileError as exc:
        raise ConfigError([(exc.path, exc.reason)]) from None
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError([(str(path), f"invalid TOML: {exc}")]) from None


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file (at most 1 MiB); ConfigError naming the file for a missing, unreadable or invalid one."""
    return read_toml_text(path)[0]


def load_config(path: str | Path) -> PbvsConfig:
    """Read and validate a TOML config file; raise ConfigError with every problem."""
    return parse_config(read_toml(path))


__all__ = [
    "CONFIG_VERSION",
    "PbvsConfig",
    "cross_section_problems",
    "load_config",
    "parse_config",
    "parse_config_warnings",
    "read_toml",
    "read_toml_text",
    "validate_document",
    "validation_problems",
]
