"""The autopilot parameter files shipped for each output mode, and checking an FC against one (pure).

The files live in ``pbvs_companion/fc/params/`` (package data, so ``fc-check`` finds them in an
installed wheel): ``ardupilot-<mode>.parm`` (MAVProxy/Mission Planner ``NAME VALUE  # comment``)
and ``px4-<mode>.params`` (QGroundControl's tab-separated ``vehicle component NAME VALUE type``).
A line tagged ``[wiring]`` (the port, the receiver) or ``[measured]`` (the latency) is the user's
to adapt: a check shows its value but does not fail on it. In a ``.parm`` the tag is in the line's
comment; a ``.params`` line cannot carry a comment, so there the tag is on a comment line of its
own (``# [wiring] NAME ...``) before it. Every other line must read back as written.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Literal

from pbvs_companion.errors import InputError

ParamKind = Literal["required", "wiring", "measured"]
CheckStatus = Literal["ok", "differs", "missing", "adapt"]

_NAME_RE = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")
_TAG_RE = re.compile(r"\[(wiring|measured)\]")

# (autopilot, fc.output.mode) -> the file shipped for it.
SHIPPED_FILES: dict[tuple[str, str], str] = {
    ("ardupilot", "gps_input"): "ardupilot-gps_input.parm",
    ("ardupilot", "vision_position"): "ardupilot-vision_position.parm",
    ("px4", "vision_position"): "px4-vision_position.params",
    ("px4", "global_position_sensor"): "px4-global_position_sensor.params",
}
_UNSUPPORTED = {
    ("px4", "gps_input"): "PX4 does not consume GPS_INPUT: use vision_position or global_position_sensor",
    ("ardupilot", "global_position_sensor"): "ArduPilot does not fuse GLOBAL_POSITION_SENSOR: use gps_input or "
    "vision_position",
}


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One line of a parameter file: the value it sets, and whether it is the user's to adapt."""

    name: str
    value: float
    kind: ParamKind
    note: str
    line: int


@dataclass(frozen=True, slots=True)
class ParamCheck:
    """A parameter file's line against the value read from the FC (None: the FC has no such name)."""

    spec: ParamSpec
    actual: float | None

    @property
    def status(self) -> CheckStatus:
        if self.actual is None:
            return "missing"
        if values_equal(self.actual, self.spec.value):
            return "ok"
        return "differs" if self.spec.kind == "required" else "adapt"

    @property
    def failed(self) -> bool:
        return self.status in ("differs", "missing")


def values_equal(actual: float, expected: float) -> bool:
    """Equal as a float32 parameter can carry it (PARAM_VALUE is float32 on the wire)."""
    return math.isclose(actual, expected, rel_tol=1e-6, abs_tol=1e-6)


def _number(text: str, where: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise InputError(f"{where}: not a number: {text!r}") from None
    if not math.isfinite(value):
        raise InputError(f"{where}: not a finite number: {text!r}")
    return value


def _spec(name: str, value_text: str, comment: str, lineno: int, where: str) -> ParamSpec:
    if not _NAME_RE.match(name):
        raise InputError(f"{where}: not a parameter name: {name!r}")
    tag = _TAG_RE.search(comment)
    kind: ParamKind = "required" if tag is None else tag.group(1)  # type: ignore[assignment]
    note = _TAG_RE.sub("", comment).strip()
    return ParamSpec(name, _number(value_text, where), kind, note, lineno)


def parse_parm(text: str, source: str = "<parm>") -> list[ParamSpec]:
    """A MAVProxy/Mission Planner parameter file: ``NAME VALUE`` or ``NAME,VALUE``, ``#`` comments."""
    specs: list[ParamSpec] = []
    for lineno, raw in enumerate(text.splitlines(), 1):
        body, _, comment = raw.partition("#")
        fields = body.replace(",", " ").split()
        if not fields:
            continue
        where = f"{source}:{lineno}"
        if len(fields) != 2:
            raise InputError(f"{where}: expected NAME VALUE, got {body.strip()!r}")
        specs.append(_spec(fields[0], fields[1], comment, lineno, where))
    return _unique(specs, source)


def parse_qgc_params(text: str, source: str = "<params>") -> list[ParamSpec]:
    """A QGroundControl parameter file: ``vehicle<TAB>component<TAB>NAME<TAB>VALUE<TAB>type``.

    A comment line that starts with a tag (``# [wiring] ...``) applies it to the next parameter line.
    """
    specs: list[ParamSpec] = []
    pending_comment = ""
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            if _TAG_RE.match(line[1:].strip()):
                pending_comment = line[1:].strip()
            continue
        where = f"{source}:{lineno}"
        fields = line.split("\t")
        if len(fields) != 5:
            raise InputError(f"{where}: expected 5 tab-separated fields, got {len(fields)}")
        specs.append(_spec(fields[2], fields[3], pending_comment, lineno, where))
        pending_comment = ""
    return _unique(specs, source)


def _unique(specs: list[ParamSpec], source: str) -> list[ParamSpec]:
    seen: dict[str, int] = {}
    for spec in specs:
        if spec.name in seen:
            raise InputError(f"{source}:{spec.line}: {spec.name} already set on line {seen[spec.name]}")
        seen[spec.name] = spec.line
    return specs


MAX_PARAM_FILE_BYTES = 1 << 20


def load_param_file(path: str | Path) -> list[ParamSpec]:
    """Read a ``.parm`` (MAVProxy) or ``.params`` (QGroundControl) file; InputError on any problem."""
    from pbvs_companion.files import read_text_bounded

    path = Path(path)
    # A full parameter dump of an autopilot is tens of kB; /dev/zero or a FIFO is refused, not read.
    text = read_text_bounded(path, MAX_PARAM_FILE_BYTES)
    if path.suffix == ".params":
        return parse_qgc_params(text, str(path))
    return parse_parm(text, str(path))


def shipped_param_path(autopilot: str, mode: str) -> Path:
    """The file shipped for this autopilot and ``fc.output.mode``; InputError if it has none."""
    key = (autopilot, mode)
    if key in _UNSUPPORTED:
        raise InputError(_UNSUPPORTED[key])
    if key not in SHIPPED_FILES:
        raise InputError(f"no parameter file for autopilot {autopilot!r} and mode {mode!r}")
    return _package_file(SHIPPED_FILES[key])


def _package_file(file_name: str) -> Path:
    return Path(str(resources.files("pbvs_companion.fc") / "params" / file_name))


# ArduCopter's precision landing ([fc.landing_target]): an add-on to the mode's file, not part of it.
PRECLAND_FILE = "ardupilot-precland.parm"


def precland_param_path() -> Path:
    """The add-on for ArduCopter's precision landing on a landmark (PLND_TYPE = 1)."""
    return _package_file(PRECLAND_FILE)


def shipped_params(autopilot: str, mode: str) -> list[ParamSpec]:
    return load_param_file(shipped_param_path(autopilot, mode))


def shipped_names() -> list[str]:
    """Every parameter name any shipped file sets (what to read before the autopilot is known)."""
    files = (*SHIPPED_FILES.values(), PRECLAND_FILE)
    return sorted({s.name for f in files for s in load_param_file(_package_file(f))})


def check_params(specs: Iterable[ParamSpec], actual: Mapping[str, float]) -> list[ParamCheck]:
    """Each line of a parameter file against the FC's values (a name absent from ``actual`` is missing)."""
    return [ParamCheck(spec, actual.get(spec.name)) for spec in specs]


def format_check(check: ParamCheck, mode: str) -> str:
    """One line of the report, e.g. ``differs  VISO_TYPE = 1, expected 0 for gps_input (...)``."""
    spec, status = check.spec, check.status
    expected = f"{spec.value:g}"
    note = f" ({spec.note})" if spec.note else ""
    if status == "missing":
        return f"missing  {spec.name}: this firmware has no such parameter (expected {expected}){note}"
    actual = f"{check.actual:g}"
    if status == "ok":
        return f"ok       {spec.name} = {actual}"
    if status == "differs":
        return f"differs  {spec.name} = {actual}, expected {expected} for {mode}{note}"
    return f"adapt    {spec.name} = {actual} (the file has {expected}: [{spec.kind}], yours to set){note}"


__all__ = [
    "PRECLAND_FILE",
    "SHIPPED_FILES",
    "ParamCheck",
    "ParamSpec",
    "check_params",
    "format_check",
    "load_param_file",
    "parse_parm",
    "parse_qgc_params",
    "precland_param_path",
    "shipped_names",
    "shipped_param_path",
    "shipped_params",
    "values_equal",
]
