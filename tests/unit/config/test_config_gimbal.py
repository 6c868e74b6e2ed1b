"""``[gimbal]``: the backend choice, each backend's section, and the migration of the old flat STM32 keys."""

from __future__ import annotations

import copy
import re
import tomllib
import warnings
from pathlib import Path

import pytest

from pbvs_companion.config import parse_config, parse_config_warnings
from pbvs_companion.config.gimbal import GimbalConfig, Stm32Config
from pbvs_companion.errors import ConfigError

REPO = Path(__file__).resolve().parents[3]
BASE = {"version": 1, "site": {"landmarks": [{"marker_id": 0, "lat_deg": 1.0, "lon_deg": 2.0, "alt_m": 3.0}]}}
OLD_FLAT = {
    "serial_url": "/dev/ttyUSB0",
    "baud_rate": 115200,
    "link_timeout_ms": 250.0,
    "reconnect_backoff_min_s": 0.1,
    "emulator": {"tau_s": 0.05},
}


def _with_gimbal(gimbal: dict) -> dict:
    data = copy.deepcopy(BASE)
    data["gimbal"] = copy.deepcopy(gimbal)
    return data


def _problems(data: dict) -> list[tuple[str, str]]:
    with pytest.raises(ConfigError) as info:
        parse_config(data)
    return info.value.problems


def test_the_old_flat_keys_load_as_the_stm32_section_with_one_warning_each():
    old, old_warnings = parse_config_warnings(_with_gimbal(OLD_FLAT))
    new, new_warnings = parse_config_warnings(_with_gimbal({"stm32": OLD_FLAT}))
    assert old == new
    assert new_warnings == ()
    assert old.gimbal.backend == "stm32"
    assert old.gimbal.stm32.serial_url == "/dev/ttyUSB0"
    assert old.gimbal.stm32.emulator.tau_s == 0.05
    assert dict(old_warnings) == {
        "gimbal.serial_url": 'deprecated: write serial_url = "/dev/ttyUSB0" under [gimbal.stm32] instead',
        "gimbal.baud_rate": "deprecated: write baud_rate = 115200 under [gimbal.stm32] instead",
        "gimbal.link_timeout_ms": "deprecated: write link_timeout_ms = 250.0 under [gimbal.stm32] instead",
        "gimbal.reconnect_backoff_min_s": "deprecated: write reconnect_backoff_min_s = 0.1 under [gimbal.stm32] instead",
        "gimbal.emulator": "deprecated: rename the table [gimbal.emulator] to [gimbal.stm32.emulator] (same keys)",
    }


def test_what_the_warning_says_to_write_loads_to_the_same_config_without_a_warning():
    flat = {k: v for k, v in OLD_FLAT.items() if k != "emulator"} | {"queue_size": 64}
    old, old_warnings = parse_config_warnings(_with_gimbal(flat))
    lines = [
        re.fullmatch(r"deprecated: write (.*) under \[gimbal\.stm32\] instead", r).group(1) for _, r in old_warnings
    ]
    text = "version = 1\n[[site.landmarks]]\nmarker_id = 0\nlat_deg = 1.0\nlon_deg = 2.0\nalt_m = 3.0\n"
    text += "[gimbal.stm32]\n" + "\n".join(lines) + "\n"
    new, new_warnings = parse_config_warnings(tomllib.loads(text))
    assert new == old
    assert new_warnings == ()


def test_old_and_new_forms_of_one_key_are_an_error_naming_both():
    problems = _problems(_with_gimbal({"serial_url": "/dev/a", "stm32": {"serial_url": "/dev/b"}}))
    assert len(problems) == 1
    path, reason = problems[0]
    assert path == "gimbal"
    assert "gimbal.serial_url (the old form)" in reason
    assert "and gimbal.stm32.serial_url" in reason
    assert "keep only gimbal.stm32.serial_url" in reason


def test_old_and_new_forms_of_different_keys_merge():
    config, found = parse_config_warnings(_with_gimbal({"serial_url": "/dev/a", "stm32": {"baud_rate": 115200}}))
    assert (config.gimbal.stm32.serial_url, config.gimbal.stm32.baud_rate) == ("/dev/a", 115200)
    assert [path for path, _ in found] == ["gimbal.serial_url"]


def test_a_bad_value_under_an_old_key_is_named_as_written():
    problems = _problems(_with_gimbal({"baud_rate": "fast", "emulator": {"tau_s": -1.0}, "stm32": {"queue_size": 1}}))
    assert sorted(path for path, _ in problems) == [
        "gimbal.baud_rate",
        "gimbal.emulator.tau_s",
        "gimbal.stm32.queue_size",
    ]


def test_an_emulator_table_in_both_places_is_an_error():
    problems = _problems(_with_gimbal({"emulator": {"tau_s": 0.1}, "stm32": {"emulator": {"tau_s": 0.2}}}))
    assert "gimbal.stm32.emulator" in problems[0][1]


def test_an_unknown_backend_is_refused_naming_the_choices():
    ((path, reason),) = _problems(_with_gimbal({"backend": "gremsy"}))
    assert path == "gimbal.backend"
    assert all(name in reason for name in ("stm32", "siyi", "mavlink"))


@pytest.mark.parametrize(
    ("gimbal", "path", "home"),
    [
        ({"siyi": {"serial_url": "/dev/x"}}, "gimbal.siyi.serial_url", "[gimbal.stm32]"),
        ({"stm32": {"url": "udp://1.2.3.4:5"}}, "gimbal.stm32.url", "[gimbal.siyi]"),
        ({"url": "udp://1.2.3.4:5"}, "gimbal.url", "[gimbal.siyi]"),
        ({"gimbal_device_id": 1}, "gimbal.gimbal_device_id", "[gimbal.mavlink]"),
        ({"stm32": {"link_timeout_s": 1.0}}, "gimbal.stm32.link_timeout_s", "[gimbal.siyi] or [gimbal.mavlink]"),
    ],
)
def test_a_key_in_the_wrong_section_names_where_it_belongs(gimbal, path, home):
    assert _problems(_with_gimbal(gimbal)) == [(path, f"unknown key (it belongs under {home})")]


def test_a_key_no_section_has_is_just_unknown():
    assert _problems(_with_gimbal({"stm32": {"baud_ratee": 9600}})) == [("gimbal.stm32.baud_ratee", "unknown key")]


def test_every_wrong_key_is_named_at_once():
    problems = _problems(_with_gimbal({"stm32": {"url": "x", "baud_rate": 1}, "siyi": {"serial_url": "y"}}))
    assert {p for p, _ in problems} == {"gimbal.stm32.url", "gimbal.stm32.baud_rate", "gimbal.siyi.serial_url"}


def test_a_section_of_a_backend_not_selected_is_allowed_and_warned():
    config, found = parse_config_warnings(_with_gimbal({"siyi": {"url": "udp://10.0.0.2:37260"}}))
    assert config.gimbal.siyi.url == "udp://10.0.0.2:37260"
    assert found == (("gimbal.siyi", 'not used while gimbal.backend = "stm32"'),)
    _, found = parse_config_warnings(_with_gimbal({"backend": "siyi", "siyi": {}, "stm32": {}, "mavlink": {}}))
    assert [path for path, _ in found] == ["gimbal.stm32", "gimbal.mavlink"]


def test_the_selected_section_alone_warns_nothing():
    for name in ("stm32", "siyi", "mavlink"):
        _, found = parse_config_warnings(_with_gimbal({"backend": name, name: {}}))
        assert found == (), name


def test_building_the_old_form_in_code_warns_a_deprecation():
    with pytest.warns(DeprecationWarning, match=r"gimbal\.serial_url"):
        config = GimbalConfig(serial_url="/dev/a")  # type: ignore[call-arg]
    assert config.stm32 == Stm32Config(serial_url="/dev/a")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        GimbalConfig(stm32=Stm32Config(serial_url="/dev/a"))


@pytest.mark.parametrize("name", ["pbvs.toml", "sim.toml"])
def test_each_shipped_config_loads_whole_without_a_warning(name):
    with open(REPO / "config" / name, "rb") as f:
        config, found = parse_config_warnings(tomllib.load(f))
    assert found == ()
    assert config.gimbal.backend == "stm32"
    assert "stm32" in config.gimbal.model_fields_set


def _doc_snippets() -> list[str]:
    text = (REPO / "docs" / "gimbals.md").read_text(encoding="utf-8")
    return [s for s in re.findall(r"```toml\n(.*?)```", text, re.S) if "[gimbal" in s]


def test_the_docs_snippets_are_valid_and_warn_nothing():
    snippets = _doc_snippets()
    assert len(snippets) >= 3
    for snippet in snippets:
        data = BASE | tomllib.loads(snippet)
        _, found = parse_config_warnings(data)
        assert found == (), snippet
