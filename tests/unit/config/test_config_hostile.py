"""Config that is accepted and harmful: every number finite and physical, every section consistent
with the others, and the shipped config, loaded whole, what the unit and the image promise."""

from __future__ import annotations

import configparser
import copy
import math
import tomllib
import typing
from pathlib import Path
from typing import Any

import annotated_types
import pytest
from pydantic import BaseModel

from pbvs_companion.config import PbvsConfig, parse_config
from pbvs_companion.errors import ConfigError
from pbvs_companion.sim.scenario import Scenario, parse_scenario

REPO = Path(__file__).resolve().parents[3]
BASE: dict[str, Any] = {
    "version": 1,
    "site": {
        "landmarks": [{"marker_id": 7, "lat_deg": 26.05, "lon_deg": 119.19, "alt_m": 10.0}],
        "declination": {"date": "2026-06-01"},
    },
}


def _float_leaves(model: type[BaseModel], prefix: tuple = ()) -> list[tuple[tuple, Any, list]]:
    """(path, annotation, constraints) of every float a model and its sections hold, tuple items too."""
    out: list[tuple[tuple, Any, list]] = []
    for name, field in model.model_fields.items():
        out += _leaves(field.annotation, (*prefix, name), list(field.metadata))
    return out


def _leaves(tp: Any, path: tuple, constraints: list) -> list[tuple[tuple, Any, list]]:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is typing.Annotated:
        return _leaves(args[0], path, constraints + [m for a in args[1:] for m in getattr(a, "metadata", [a])])
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return _float_leaves(tp, path)
    if origin in (typing.Union, __import__("types").UnionType):
        return [leaf for a in args if a is not type(None) for leaf in _leaves(a, path, constraints)]
    if origin in (tuple, list):
        items = [args[0]] if origin is list or (len(args) == 2 and args[1] is Ellipsis) else list(args)
        return [leaf for i, a in enumerate(items) for leaf in _leaves(a, (*path, i), [])]
    return [(path, tp, constraints)] if tp is float else []


@pytest.mark.parametrize("model", [PbvsConfig, Scenario])
def test_every_float_key_has_a_finite_range(model):
    leaves = _float_leaves(model)
    assert len(leaves) > 50
    unbounded = []
    for path, _, constraints in leaves:
        lower = any(isinstance(c, annotated_types.Ge | annotated_types.Gt) for c in constraints)
        upper = any(isinstance(c, annotated_types.Le | annotated_types.Lt) for c in constraints)
        if not (lower and upper):
            unbounded.append(".".join(map(str, path)))
    assert unbounded == []


def _set(data: dict, path: tuple, value: Any) -> dict:
    data = copy.deepcopy(data)
    node: Any = data
    for part in path[:-1]:
        node = node[part] if isinstance(part, int) else node.setdefault(part, {})
    if isinstance(path[-1], int):  # a tuple item: the whole tuple from its default
        raise AssertionError("tuple items are set through their parent")
    node[path[-1]] = value
    return data


def _tuple_default(model: type[BaseModel], path: tuple) -> Any:
    node: Any = model
    for part in path:
        node = node.model_fields[part].default if isinstance(node, type) else getattr(node, part)
        if isinstance(node, BaseModel):
            node = type(node)
    return node


def _injections() -> list[tuple[str, tuple, Any]]:
    """Every float key of the daemon config set to inf and NaN (a tuple's first item)."""
    out = []
    for path, _, _ in _float_leaves(PbvsConfig):
        if "landmarks" in path:
            continue  # below, with a landmark
        key = tuple(p for p in path if not isinstance(p, int))
        ints = [p for p in path if isinstance(p, int)]
        for bad in (math.inf, math.nan):
            if ints:
                value = copy.deepcopy(list(_tuple_default(PbvsConfig, key)))
                inner: Any = value
                for i in ints[:-1]:
                    inner[i] = list(inner[i])
                    inner = inner[i]
                inner[ints[-1]] = bad
                out.append((".".join(map(str, path)), key, value))
            else:
                out.append((".".join(key), key, bad))
    for name in ("lat_deg", "lon_deg", "alt_m", "size_m"):
        for bad in (math.inf, math.nan):
            out.append((f"site.landmarks.0.{name}", ("site", "landmarks", 0, name), bad))
    return out


@pytest.mark.parametrize(("dotted", "key", "value"), _injections(), ids=lambda v: str(v)[:50])
def test_inf_and_nan_in_any_float_key_is_refused_naming_the_key(dotted, key, value):
    if key[:3] == ("site", "landmarks", 0):
        data = copy.deepcopy(BASE)
        data["site"]["landmarks"][0][key[3]] = value
    else:
        data = _set(BASE, key, value)
    with pytest.raises(ConfigError) as info:
        parse_config(data)
    paths = [p for p, _ in info.value.problems]
    assert any(p == dotted or p.startswith(dotted + ".") or dotted.startswith(p) for p in paths), paths


def _config(**sections: dict) -> dict:
    data = copy.deepcopy(BASE)
    for dotted, value in sections.items():
        node = data
        parts = dotted.split("__")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return data


LANDMARK = BASE["site"]["landmarks"][0]
HARMFUL = [
    ("a focal length of 3 px", _config(camera__fx_px=3.0), "camera.fx_px"),
    ("a 170 deg field of view", _config(camera__fx_px=80.0, camera__fy_px=80.0), "camera"),
    ("a principal point off the image", _config(camera__cx_px=5000.0), "camera"),
    ("non-square pixels 1:5", _config(camera__fy_px=10000.0), "camera"),
    ("a distortion that folds the image", _config(camera__distortion=[-1.0, 0.0, 0.0, 0.0, 0.0]), "camera"),
    ("tangential distortion of 0.5", _config(camera__distortion=[0.0, 0.0, 0.5, 0.0, 0.0]), "camera"),
    ("a lever arm of a kilometre", _config(camera__lever_arm_body_m=[1000.0, 0.0, 0.0]), "camera.lever_arm_body_m.0"),
    ("an exposure longer than a frame", _config(camera__exposure_ms=100.0), "camera"),
    ("a 1 x 100000 chessboard", _config(vision__chessboard_pattern=[1, 100000]), "vision.chessboard_pattern"),
    (
        "a chessboard landmark with the ArUco detector",
        _config(site__landmarks=[{**LANDMARK, "kind": "chessboard", "marker_id": None}]),
        "site.landmarks.0.kind",
    ),
    (
        "an ArUco landmark without its id",
        _config(site__landmarks=[{k: v for k, v in LANDMARK.items() if k != "marker_id"}]),
        "site.landmarks.0.marker_id",
    ),
    (
        "a chessboard with a marker id",
        _config(vision__detector="chessboard", site__landmarks=[{**LANDMARK, "kind": "chessboard"}]),
        "site.landmarks.0.marker_id",
    ),
    (
        "two chessboards the detector cannot tell apart",
        _config(
            vision__detector="chessboard",
            site__landmarks=[{**LANDMARK, "kind": "chessboard", "marker_id": None}] * 2,
        ),
        "site.landmarks",
    ),
    ("a fix age beyond the EKF's 250 ms buffer", _config(fc__output={"max_fix_age_ms": 1000.0}), "fc.output"),
    (
        "a PX4 fix age beyond its 300 ms",
        _config(fc__output={"mode": "global_position_sensor", "max_fix_age_ms": 400.0}),
        "fc.output",
    ),
    ("GPS_INPUT at 1 Hz, every one delayed", _config(fc__output={"rate_hz": 1.0}), "fc.output"),
    (
        "a GPS_PRIMARY switch to itself",
        _config(fc__output={"handover": {"switch": "gps_primary"}, "gps_input": {"gps_id": 0}}),
        "fc.output",
    ),
    (
        "a source-set switch to the same set",
        _config(fc__output={"handover": {"switch": "source_set", "engaged_source_set": 1}}),
        "fc.output.handover",
    ),
    ("a baud rate of 1e11", _config(fc__endpoint="serial:/dev/ttyAMA0:99999999999"), "fc.endpoint"),
    ("a port of 0", _config(fc__endpoint="udpout:127.0.0.1:0"), "fc.endpoint"),
    (
        "gimbal backoff minimum above its maximum",
        _config(gimbal__stm32={"reconnect_backoff_min_s": 10.0, "reconnect_backoff_max_s": 1.0}),
        "gimbal.stm32",
    ),
    (
        "a take-off reference without an elevation",
        _config(estimation__height={"reference": "takeoff"}),
        "estimation.height",
    ),
    (
        "a singular soft-iron matrix",
        _config(estimation__attitude={"mag_soft_iron": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]]}),
        "estimation.attitude",
    ),
    (
        "a mirrored soft-iron matrix",
        _config(estimation__attitude={"mag_soft_iron": [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}),
        "estimation.attitude",
    ),
    (
        "hard iron of 1e6 uT",
        _config(estimation__attitude={"mag_hard_iron_ut": [1e6, 0.0, 0.0]}),
        "estimation.attitude.mag_hard_iron_ut.0",
    ),
    ("a WMM date of 2019", _config(site__declination={"date": "2019-01-01"}), "site.declination.date"),
    (
        "an emulator WMM date of 9999",
        _config(gimbal__stm32={"emulator": {"date": "9999-01-01"}}),
        "gimbal.stm32.emulator.date",
    ),
    (
        "emulator joints at 1e9 deg",
        _config(gimbal__stm32={"emulator": {"initial_joints_deg": [1e9, 0, 0]}}),
        "gimbal.stm32.emulator",
    ),
]


@pytest.mark.parametrize(("what", "data", "key"), HARMFUL, ids=[h[0] for h in HARMFUL])
def test_harmful_config_is_refused_naming_the_key(what, data, key):
    with pytest.raises(ConfigError) as info:
        parse_config(data)
    paths = [p for p, _ in info.value.problems]
    assert any(p.startswith(key) for p in paths), (what, info.value.problems)


def test_the_defaults_and_the_base_are_a_real_camera_and_site():
    config = parse_config(BASE)
    assert config.camera.fx_px > 1000.0
    assert config.fc.output.max_fix_age_ms <= 250.0


@pytest.mark.parametrize(
    ("what", "changes", "key"),
    [
        ("a 16 px wide camera at 169 deg", {"camera": {"width_px": 16, "height_px": 16, "hfov_deg": 169.0}}, "camera"),
        ("a lens that folds the image", {"camera": {"distortion": [-2.0, 0.0, 0.0, 0.0, 0.0]}}, "camera"),
        ("a lever arm of 1e300 m", {"camera": {"lever_arm_body_m": [1e300, 0.0, 0.0]}}, "camera.lever_arm_body_m.0"),
        ("an infinite band", {"imu": {"accel_vibration_band_hz": [40.0, math.inf]}}, "imu.accel_vibration_band_hz.1"),
        ("a WMM date of 2040", {"site": {"date": "2040-01-01"}}, "site.date"),
    ],
)
def test_harmful_scenarios_are_refused(what, changes, key):
    with pytest.raises(ConfigError) as info:
        parse_scenario(changes)
    assert any(p.startswith(key) for p, _ in info.value.problems), (what, info.value.problems)


def test_the_shipped_config_loads_whole_and_records_where_the_unit_and_the_image_keep_state():
    from pbvs_companion.daemon.startup import load_startup

    startup = load_startup(REPO / "config" / "pbvs.toml")
    assert startup.warnings == ()  # no deprecated key, no section nothing reads
    assert startup.config.gimbal.backend == "stm32"
    record_dir = startup.config.daemon.record_dir
    assert record_dir is not None
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.read_string((REPO / "systemd" / "pbvs-companion.service").read_text())
    state_dir = Path("/var/lib") / unit["Service"]["StateDirectory"]
    assert record_dir.is_relative_to(state_dir)
    assert state_dir in (record_dir.parent, record_dir)
    dockerfile = (REPO / "Dockerfile").read_text()
    assert f"-v pbvs-state:{state_dir}" in dockerfile
    assert str(state_dir) in dockerfile.split("VOLUME", 1)[1].splitlines()[0]
    assert startup.config.daemon.status_file.parent == Path("/run") / unit["Service"]["RuntimeDirectory"]
    text = (REPO / "config" / "pbvs.toml").read_text()
    assert tomllib.loads(text)["daemon"]["record_dir"] == str(record_dir)
