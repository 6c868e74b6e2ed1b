"""The shipped parameter files: each complete for its mode, consistent with the daemon, parseable."""

from __future__ import annotations

from pathlib import Path

import pytest

from pbvs_companion.config.fc import FcConfig, OutputConfig
from pbvs_companion.errors import ConfigError, InputError
from pbvs_companion.fc.paramfile import (
    SHIPPED_FILES,
    ParamSpec,
    check_params,
    format_check,
    load_param_file,
    parse_parm,
    parse_qgc_params,
    shipped_names,
    shipped_param_path,
    shipped_params,
)

REPO = Path(__file__).resolve().parents[3]


def _values(autopilot: str, mode: str) -> dict[str, float]:
    return {s.name: s.value for s in shipped_params(autopilot, mode)}


@pytest.mark.parametrize(("autopilot", "mode"), sorted(SHIPPED_FILES))
def test_every_shipped_file_parses_and_names_its_mode(autopilot, mode):
    path = shipped_param_path(autopilot, mode)
    assert path.is_file()
    assert f'fc.output.mode = "{mode}"' in path.read_text().splitlines()[0]
    specs = shipped_params(autopilot, mode)
    assert len(specs) >= 8
    assert {s.kind for s in specs} <= {"required", "wiring", "measured"}
    assert any(s.kind == "measured" for s in specs)  # the latency is the user's to measure


def test_gps_input_file_is_complete_for_the_gps_primary_handover():
    v = _values("ardupilot", "gps_input")
    gps_id = FcConfig().output.gps_input.gps_id
    assert v[f"GPS{gps_id + 1}_TYPE"] == 14  # the instance GPS_INPUT's gps_id names
    assert v["GPS_AUTO_SWITCH"] == 0
    assert v["GPS_PRIMARY"] == FcConfig().output.handover.primary_gnss_instance
    # the lines that blocked arming in the issue: no vision source in this mode
    assert v["VISO_TYPE"] == 0
    assert v["EK3_SRC2_POSXY"] == 0
    assert v["EK3_SRC2_VELXY"] == 0
    assert "ARMING_CHECK" not in v  # the arming checks stay at their defaults


def test_vision_position_file_is_complete_for_the_source_set_handover():
    v = _values("ardupilot", "vision_position")
    ho = FcConfig().output.handover
    assert v["VISO_TYPE"] == 1
    assert v[f"EK3_SRC{ho.engaged_source_set}_POSXY"] == 6  # ExternalNav
    assert v[f"EK3_SRC{ho.engaged_source_set}_YAW"] == 1  # compass, never the echoed VPE attitude
    assert v[f"EK3_SRC{ho.normal_source_set}_POSXY"] == 3  # GPS
    assert v["VISO_QUAL_MIN"] == 0  # VPE has no quality field: ArduPilot reads 0
    assert v["GPS2_TYPE"] == 0  # a GPS_INPUT instance nobody feeds would block arming
    assert v["GPS_PRIMARY"] == 0
    assert "ARMING_CHECK" not in v


def test_sitl_overrides_never_undo_a_shipped_line():
    """tools/sitl/sitl-overrides.parm is SITL wiring only: a name in it and a shipped file means the file is wrong."""
    overrides = {s.name for s in load_param_file(REPO / "tools/sitl/sitl-overrides.parm")}
    assert overrides
    assert overrides.isdisjoint(shipped_names())


def test_parm_parser_reads_tags_comments_and_both_separators():
    specs = parse_parm(
        "# header\nGPS2_TYPE 14   # GPS_INPUT\nSERIAL2_BAUD,921 # [wiring] your port\n\nX_DELAY 1.5 # [measured]\n"
    )
    assert specs == [
        ParamSpec("GPS2_TYPE", 14.0, "required", "GPS_INPUT", 2),
        ParamSpec("SERIAL2_BAUD", 921.0, "wiring", "your port", 3),
        ParamSpec("X_DELAY", 1.5, "measured", "", 5),
    ]


def test_qgc_parser_takes_the_tag_from_the_comment_line_before():
    text = "# a header mentioning [wiring]\n# [wiring] TELEM2\n1\t1\tMAV_1_CONFIG\t102\t6\n1\t1\tEKF2_EV_CTRL\t5\t6\n"
    specs = parse_qgc_params(text)
    assert [(s.name, s.value, s.kind) for s in specs] == [
        ("MAV_1_CONFIG", 102.0, "wiring"),
        ("EKF2_EV_CTRL", 5.0, "required"),
    ]


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("GPS2_TYPE\n", "expected NAME VALUE"),
        ("GPS2_TYPE 14 15\n", "expected NAME VALUE"),
        ("GPS2_TYPE fourteen\n", "not a number"),
        ("GPS2_TYPE nan\n", "not a finite number"),
        ("gps2_type 14\n", "not a parameter name"),
        ("A_B 1\nA_B 2\n", "already set on line 1"),
    ],
)
def test_parm_parser_rejects_bad_lines_with_file_and_line(text, fragment):
    with pytest.raises(InputError, match=fragment) as info:
        parse_parm(text, "my.parm")
    assert "my.parm:" in str(info.value)


def test_qgc_parser_rejects_wrong_field_count():
    with pytest.raises(InputError, match=r"x.params:1: expected 5 tab-separated fields"):
        parse_qgc_params("1 1 MAV_1_CONFIG 102 6\n", "x.params")


def test_unsupported_modes_say_why():
    with pytest.raises(InputError, match="PX4 does not consume GPS_INPUT"):
        shipped_param_path("px4", "gps_input")
    with pytest.raises(InputError, match="ArduPilot does not fuse GLOBAL_POSITION_SENSOR"):
        shipped_param_path("ardupilot", "global_position_sensor")


def test_check_names_each_disagreement_with_the_expected_value():
    specs = parse_parm(
        "VISO_TYPE 0\nGPS2_TYPE 14\nSERIAL2_BAUD 921 # [wiring]\nGPS2_DELAY_MS 120 # [measured]\nNEW_P 1\n"
    )
    actual = {"VISO_TYPE": 1.0, "GPS2_TYPE": 14.000000953674316, "SERIAL2_BAUD": 57.0, "GPS2_DELAY_MS": 120.0}
    checks = check_params(specs, actual)
    assert [c.status for c in checks] == ["differs", "ok", "adapt", "ok", "missing"]  # float32 14 reads as 14
    assert [c.failed for c in checks] == [True, False, False, False, True]
    assert format_check(checks[0], "gps_input") == "differs  VISO_TYPE = 1, expected 0 for gps_input"
    assert "this firmware has no such parameter" in format_check(checks[4], "gps_input")
    assert "yours to set" in format_check(checks[2], "gps_input")


def test_the_default_sensor_id_is_the_slot_the_shipped_px4_file_configures():
    """A user who loads px4-global_position_sensor.params and keeps the defaults gets a fused AGP slot."""
    agp_id = {s.name: s.value for s in shipped_params("px4", "global_position_sensor")}["EKF2_AGP0_ID"]
    assert agp_id != 0  # PX4 main: ID 0 disables the slot
    assert OutputConfig(mode="global_position_sensor").sensor_id == agp_id
    with pytest.raises((ConfigError, ValueError)):
        OutputConfig(mode="global_position_sensor", sensor_id=0)
