"""``[fc.landing_target]``: off by default and in the shipped file, every key checked, the pad in the map."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from pbvs_companion.cli import main
from pbvs_companion.config import parse_config
from pbvs_companion.config.fc import LandingTargetConfig
from pbvs_companion.errors import ConfigError

REPO = Path(__file__).resolve().parents[3]
LANDMARK = {"kind": "aruco", "size_m": 1.0, "lat_deg": 1.0, "lon_deg": 2.0, "alt_m": 3.0}
BASE = {"version": 1, "site": {"landmarks": [{**LANDMARK, "marker_id": 4}, {**LANDMARK, "marker_id": 7}]},
        "vision": {"detector": "aruco"}}  # fmt: skip


def test_off_by_default_and_the_shipped_file_says_the_defaults():
    assert parse_config(BASE).fc.landing_target == LandingTargetConfig()
    assert not LandingTargetConfig().enabled
    shipped = tomllib.loads((REPO / "config/pbvs.toml").read_text())["fc"]["landing_target"]
    assert LandingTargetConfig(**shipped) == LandingTargetConfig()


@pytest.mark.parametrize(
    ("key", "value"),
    [("rate_hz", 0.0), ("rate_hz", 80.0), ("max_age_ms", 0.0), ("max_age_ms", 2000.0), ("plnd_lag_ms", 10.0), ("plnd_lag_ms", 300.0), ("landmark_id", -1),
     ("enabled", "maybe")],
)  # fmt: skip
def test_a_bad_value_is_refused_naming_its_key(key, value):
    with pytest.raises(ConfigError) as info:
        parse_config({**BASE, "fc": {"landing_target": {key: value}}})
    assert [path for path, _ in info.value.problems] == [f"fc.landing_target.{key}"]


def test_the_pad_must_be_a_landmark_of_the_site():
    assert parse_config({**BASE, "fc": {"landing_target": {"landmark_id": 7}}}).fc.landing_target.landmark_id == 7
    with pytest.raises(ConfigError) as info:
        parse_config({**BASE, "fc": {"landing_target": {"enabled": True, "landmark_id": 5}}})
    assert [path for path, _ in info.value.problems] == ["fc.landing_target.landmark_id"]


def test_check_config_names_a_pad_not_in_the_map(tmp_path, capsys):
    path = tmp_path / "pbvs.toml"
    path.write_text((REPO / "config/pbvs.toml").read_text().replace("# landmark_id = 0", "landmark_id = 41", 1))
    assert main(["check-config", str(path)]) == 2
    assert "fc.landing_target.landmark_id" in capsys.readouterr().err
