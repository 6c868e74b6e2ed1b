"""The daemon drives whatever backend gimbal/backends.py builds, through the GimbalBackend interface only."""

from __future__ import annotations

import math

import pytest

from pbvs_companion.config import parse_config
from pbvs_companion.daemon.app import Daemon
from pbvs_companion.daemon.recorder import NullRecorder
from pbvs_companion.gimbal import backends
from pbvs_companion.gimbal.backend import GimbalBackend, GimbalBackendHealth
from pbvs_companion.messages import GimbalAttitude, ImuSample
from pbvs_companion.reconnect import LinkState

_NS = 1_000_000_000


class _FakeBackend:
    """A backend with nothing behind it: what the daemon may use of one is the protocol."""

    def __init__(self, on_message) -> None:
        self.on_message = on_message
        self.sent: list[object] = []
        self.started = False

    async def start(self) -> None:
        self.started = True

    async def stop(self) -> None:
        self.started = False

    @property
    def state(self) -> LinkState:
        return LinkState.UP

    def send(self, command) -> bool:
        self.sent.append(command)
        return True

    def health(self) -> GimbalBackendHealth:
        return GimbalBackendHealth(
            LinkState.UP, 1, 0, None, url="fake://gimbal", crc_errors=3, bad_frames=5, refused=(("too_fast", 2),)
        )


class _Recorder(NullRecorder):
    def __init__(self) -> None:
        self.records: list[object] = []

    def record(self, message) -> None:
        self.records.append(message)


@pytest.fixture
def daemon(tmp_path, monkeypatch):
    built = []

    def build(config, on_message, clock_ns, fc):
        built.append((config, fc))
        return _FakeBackend(on_message)

    monkeypatch.setitem(backends._BUILDERS, "stm32", build)
    config = parse_config(
        {
            "version": 1,
            "site": {
                "landmarks": [{"marker_id": 0, "lat_deg": 26.05, "lon_deg": 119.19, "alt_m": 10.0}],
                "declination": {"date": "2026-06-01"},
            },
            "daemon": {"status_file": str(tmp_path / "status.json")},
        }
    )
    d = Daemon(config, recorder=_Recorder())
    assert built == [(config.gimbal, d.fc)]  # the FC link is there for the MAVLink backend to share
    return d


def test_the_daemon_uses_the_backend_the_factory_builds(daemon):
    assert isinstance(daemon.gimbal, _FakeBackend)
    assert isinstance(daemon.gimbal, GimbalBackend)


def test_the_status_file_reads_the_backend_health(daemon):
    status = daemon.status()
    assert status["gimbal_link"] == "up"
    assert status["errors"]["gimbal_crc"] == 3
    assert status["errors"]["gimbal_bad_frames"] == 5
    assert status["errors"]["gimbal_refused"] == 2
    assert status["gimbal_refused"] == {"too_fast": 2}


def test_gimbal_attitude_samples_are_kept_for_their_exposure_time_and_recorded(daemon):
    on_message = daemon.gimbal.on_message
    samples = [GimbalAttitude(i * _NS // 10, 0.0, math.radians(-30.0), math.radians(5.0)) for i in range(40)]
    for sample in samples:
        on_message(sample)
    # 2 s of history at 10 Hz, the newest last; every sample in the recording.
    assert list(daemon._gimbal_attitudes) == samples[-21:]
    assert daemon._recorder.records == samples
    # The servo and the pointing get them as joint-like angles about the vehicle (yaw in its frame).
    assert [(j.t_ns, j.yaw_rad, j.pitch_rad, j.roll_rad) for j in daemon._joints] == [
        (s.t_ns, s.yaw_rad, s.pitch_rad, s.roll_rad) for s in samples[-21:]
    ]
    assert daemon.counters.frames == 0


def test_stm32_samples_still_go_to_the_estimation_chain(daemon, monkeypatch):
    seen = []
    monkeypatch.setattr(daemon.pipeline, "on_imu", seen.append)
    imu = ImuSample(1, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0), (20.0, 0.0, 40.0), 30.0)
    daemon.gimbal.on_message(imu)
    assert seen == [imu]
