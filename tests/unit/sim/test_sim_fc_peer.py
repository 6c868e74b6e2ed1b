"""The autopilot test peer's GNSS profile and its ``fc-peer`` command."""

from __future__ import annotations

import subprocess
import sys

import pytest

from pbvs_companion.errors import InputError
from pbvs_companion.sim.fc_peer import GnssPoint, profile_from_dict


def test_profile_from_dict_sorts_and_rejects_garbage():
    p = profile_from_dict({"points": [{"t_s": 5, "hdop": 12}, {"t_s": 0}], "hdop_noise": 0.5})
    assert p.points[0] == GnssPoint(0)
    assert p.at(6.0).hdop == 12
    with pytest.raises(InputError):
        profile_from_dict({"points": [{"t_s": 0, "bogus": 1}]})


def test_fc_peer_cli_bad_input_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "p.json"
    bad.write_text("{not json")
    proc = subprocess.run(
        [sys.executable, "-m", "pbvs_companion.cli.fc_peer", "--listen", "udp:127.0.0.1:0", "--profile", str(bad)],
        capture_output=True, text=True, timeout=30, check=False,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1
    assert "cannot read GNSS profile" in proc.stderr
