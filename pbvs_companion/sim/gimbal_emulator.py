"""The emulated STM32 gimbal: plant, sensors, MCU clock and wire protocol (docs/simulator.md, "Emulators").

:class:`EmulatorCore` is the device with time passed in (no I/O); :class:`GimbalEmulator` serves it
over a pty or a 127.0.0.1 TCP port in real time.
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import logging
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from pbvs_companion import clock
from pbvs_companion.clocksync import ClockEstimate
from pbvs_companion.config.gimbal import GimbalEmulatorConfig, Stm32Config
from pbvs_companion.errors import InputError
from pbvs_companion.gimbal.dynamics import GimbalDynamics
from pbvs_companion.gimbal.protocol import (
    BadFrame,
    Decoder,
    Encoder,
    ErrorFlag,
    GimbalMode,
    SetMode,
    WireBaro,
    WireImu,
    WireJoints,
    WireStatus,
)
from pbvs_companion.messages import AngleCommand, RateCommand
from pbvs_companion.model.atmosphere import altitude_pressure_pa
from pbvs_companion.model.rotation import wrap_pi
from pbvs_companion.reconnect import cancel_and_await
from pbvs_companion.sim.gimbal_sensors import (
    BodyTruth,
    SensorErrors,
    SensorModel,
    StaticMount,
    camera_kinematics,
    gyro_bias_rad_s,
)
from pbvs_companion.sim.plant_track import PlantLog
from pbvs_companion.sim.pty import DevicePty

_LOG = logging.getLogger(__name__)

# The paper's landmark, used when no site is given.
DEFAULT_LAT_DEG = 26.054807
DEFAULT_LON_DEG = 119.198058
DEFAULT_LANDMARK_ALT_M = 10.0

JitterModel = Callable[[float], tuple[float, float, float]]
"""Joint-angle offsets (yaw, pitch, roll) in rad at ``t_s``: stabilisation jitter the encoders see too."""


class SensorDisturbance(Protocol):
    """Time-correlated sensor errors the simulator adds on top of the white noise of SensorErrors."""

    def accel_m_s2(self, t_s: float) -> NDArray[np.float64]:
        """Extra specific force in the camera frame (vibration), shape (3,)."""
        ...

    def baro_height_m(self, t_s: float) -> float:
        """Extra barometric height error (drift)."""
        ...


# Real time: catch up on missed samples after a host stall up to this long; beyond it, skip.
REALTIME_MAX_CATCH_UP_S = 0.25
# The plant is integrated in steps no longer than this (ANGLE mode is a feedback loop).
_MAX_PLANT_STEP_NS = 5_000_000
_JITTER_DIFF_S = 1e-3


@dataclass(frozen=True, slots=True)
class EmulatorCounters:
    imu_frames: int
    baro_frames: int
    joint_frames: int
    status_frames: int
    commands: int
    rx_bad_frames: int
    overruns: int
    tx_dropped_bytes: int


class EmulatorCore:
    """The emulated gimbal with time passed in: ``receive(bytes, now_ns)``, ``advance(now_ns)``, ``take_output()``."""

    def __init__(
        self,
        config: GimbalEmulatorConfig,
        *,
        command_timeout_ms: float,
        truth: BodyTruth,
        start_ns: int,
        date: dt.date | None = None,
        jitter: JitterModel | None = None,
        jitter_rate: JitterModel | None = None,
        max_catch_up_s: float | None = None,
        disturbance: SensorDisturbance | None = None,
    ) -> None:
        self.config = config
        self.disturbance = disturbance
        self._max_catch_up_ns = None if max_catch_up_s is None else int(max_catch_up_s * 1e9)
        self.truth = truth
        self.jitter = jitter
        # The jitter's exact rate when the model knows it; otherwise a central difference.
        self.jitter_rate = jitter_rate
        self._command_timeout_ns = int(command_timeout_ms * 1e6)
        self._start_ns = start_ns
        self._drift = config.mcu_clock_drift_ppm * 1e-6
        self.dynamics = GimbalDynamics.at_rest_deg(
            tau_s=config.tau_s, max_rate_deg_s=config.max_rate_deg_s, angles_deg=config.initial_joints_deg
        )
        rng = np.random.default_rng(config.seed)
        errors = SensorErrors(
            accel_noise_m_s2=config.accel_noise_m_s2,
            gyro_noise_rad_s=math.radians(config.gyro_noise_deg_s),
            gyro_bias_rad_s=gyro_bias_rad_s(config.gyro_bias_deg_s),
            mag_noise_ut=config.mag_noise_ut,
            hard_iron_ut=config.hard_iron_ut,
            baro_noise_pa=config.baro_noise_pa,
            temperature_c=config.temperature_c,
        )
        self.sensors = SensorModel(errors, date or config.date or dt.date.today(), rng)
        self.mode = GimbalMode.HOLD
        self.error_flags = ErrorFlag.CLOCK_RESET
        self._rate_cmd = np.zeros(3)
        self._angle_target = self.dynamics.angles_rad.copy()
        self._last_rate_cmd_ns: int | None = None
        self._decoder = Decoder()
        self._encoder = Encoder()
        self._out = bytearray()
        self._t_dyn_ns = start_ns
        self._plant_log = PlantLog()
        self._log_plant()
        self._at_limit = False
        self._periods_ns = {
            "imu": round(1e9 / config.imu_rate_hz),
            "baro": round(1e9 / config.baro_rate_hz),
            "joints": round(1e9 / config.joint_rate_hz),
            "status": round(1e9 / config.status_rate_hz),
        }
        self._next_ns = dict.fromkeys(self._periods_ns, start_ns)
        self._counts = dict.fromkeys(self._periods_ns, 0)
        self._commands = 0
        self._overruns = 0
        self._last_rx_bad = 0
        self.tx_dropped_bytes = 0
        # Fault injection (clock_fault): from host time _fault_ns the clock reads
        # mcu(_fault_ns) + _fault_step_us + _fault_rate * (elapsed MCU time).
        self._fault_ns: int | None = None
        self._fault_step_us = 0
        self._fault_rate = 1.0

    # --- clock -----------------------------------------------------------------------------
    def _nominal_mcu_us(self, host_ns: int) -> int:
        return self.config.mcu_clock_start_us + int((host_ns - self._start_ns) * (1.0 + self._drift)) // 1000

    def mcu_us(self, host_ns: int) -> int:
        """The MCU clock (unwrapped µs) at host time ``host_ns``; the wire carries it mod 2**32."""
        nominal = self._nominal_mcu_us(host_ns)
        if self._fault_ns is None or host_ns < self._fault_ns:
            return nominal
        at_fault = self._nominal_mcu_us(self._fault_ns)
        return at_fault + self._fault_step_us + round(self._fault_rate * (nominal - at_fault))

    def clock_fault(self, at_ns: int, *, step_us: int = 0, rate: float = 1.0) -> None:
        """Fault injection: from host time ``at_ns`` the MCU clock steps by ``step_us`` and runs at
        ``rate`` times its speed (negative: backwards). ``host_ns_of_mcu`` ignores the fault."""
        self._fault_ns, self._fault_step_us, self._fault_rate = at_ns, step_us, rate

    def host_ns_of_mcu(self, mcu_us_unwrapped: int) -> int:
        """Inverse of :meth:`mcu_us` without a clock fault (truth for clock-sync tests)."""
        return self._start_ns + round((mcu_us_unwrapped - self.config.mcu_clock_start_us) * 1000 / (1.0 + self._drift))

    def stamp_lag_ms(self, estimate: ClockEstimate) -> float | None:
        """How much later than the truth a host's clock estimate (:mod:`pbvs_companion.clocksync`)
        puts this MCU's samples: the link's least delay, which no clock sync can see. None unsynced."""
        if not estimate.synced:
            return None
        return (estimate.offset_ns - self.host_ns_of_mcu(estimate.mcu_ref_us)) / 1e6

    # --- inputs ----------------------------------------------------------------------------
    def receive(self, data: bytes, now_ns: int) -> None:
        """Bytes from the host: run the plant up to ``now_ns`` on the old command, then apply."""
        self.advance(now_ns)
        for event in self._decoder.feed(data):
            if isinstance(event, BadFrame):
                continue
            if isinstance(event, RateCommand):
                self._commands += 1
                self._last_rate_cmd_ns = now_ns
                self._rate_cmd = np.array([event.yaw_rate_rad_s, event.pitch_rate_rad_s, event.roll_rate_rad_s])
                if self.mode != GimbalMode.OFF:
                    self.mode = GimbalMode.RATE
                    self.error_flags &= ~ErrorFlag.COMMAND_TIMEOUT
            elif isinstance(event, AngleCommand):
                self._commands += 1
                self._angle_target = np.array([event.yaw_rad, event.pitch_rad, event.roll_rad])
                if self.mode != GimbalMode.OFF:
                    self.mode = GimbalMode.ANGLE
            elif isinstance(event, SetMode):
                self._commands += 1
                if event.mode in GimbalMode._value2member_map_:
                    self.mode = GimbalMode(event.mode)
                    if self.mode == GimbalMode.ANGLE:
                        self._angle_target = self.dynamics.angles_rad.copy()
            # Telemetry sent *to* the gimbal is ignored, as firmware would.

    # --- plant -----------------------------------------------------------------------------
    def _rate_target(self, t_ns: int) -> np.ndarray:
        if self.mode == GimbalMode.RATE:
            if self._last_rate_cmd_ns is None or t_ns - self._last_rate_cmd_ns > self._command_timeout_ns:
                self.mode = GimbalMode.HOLD
                self.error_flags |= ErrorFlag.COMMAND_TIMEOUT
                return np.zeros(3)
            return self._rate_cmd
        if self.mode == GimbalMode.ANGLE:
            err = self._angle_target - self.dynamics.angles_rad
            err[0] = wrap_pi(float(err[0]))
            return self.config.angle_gain_1_s * err
        return np.zeros(3)

    def _step_to(self, t_ns: int) -> None:
        while self._t_dyn_ns < t_ns:
            t_next = min(t_ns, self._t_dyn_ns + _MAX_PLANT_STEP_NS)
            if self.mode == GimbalMode.OFF:
                self.dynamics.rates_rad_s = np.zeros(3)
            else:
                self.dynamics.step(self._rate_target(t_next), (t_next - self._t_dyn_ns) * 1e-9)
            self._t_dyn_ns = t_next
            self._log_plant()
        dyn = self.dynamics
        at_limit = any(
            a <= lo or a >= hi
            for a, lo, hi in zip(dyn.angles_rad.tolist(), dyn.angle_min_rad, dyn.angle_max_rad, strict=True)
        )
        if at_limit != self._at_limit:
            self._at_limit = at_limit
            if at_limit:
                self.error_flags |= ErrorFlag.AXIS_LIMIT
            else:
                self.error_flags &= ~ErrorFlag.AXIS_LIMIT

    def _log_plant(self) -> None:
        self._plant_log.note(self._t_dyn_ns, self.dynamics.angles_rad.tolist(), self.dynamics.rates_rad_s.tolist())

    def _plant_at(self, t_ns: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The plant's joint angles and rates at ``t_ns`` (interpolated in its log; at most the current)."""
        if t_ns >= self._t_dyn_ns:
            return self.dynamics.angles_rad.copy(), self.dynamics.rates_rad_s.copy()
        angles, rates = self._plant_log.at(t_ns)
        return np.array(angles), np.array(rates)

    def joints_rad(self, t_s: float, *, at_ns: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Actual joint angles and rates (jitter included) at the current plant state, or at host
        time ``at_ns`` if the plant has already run past it (a camera sampling its pose late)."""
        if at_ns is None:
            angles = self.dynamics.angles_rad.copy()
            rates = self.dynamics.rates_rad_s.copy()
        else:
            angles, rates = self._plant_at(at_ns)
        if self.jitter is not None:
            angles = angles + np.asarray(self.jitter(t_s))
            if self.jitter_rate is not None:
                rates = rates + np.asarray(self.jitter_rate(t_s))
            else:
                h = _JITTER_DIFF_S
                rates = rates + (np.asarray(self.jitter(t_s + h)) - np.asarray(self.jitter(t_s - h))) / (2 * h)
        return angles, rates

    # --- outputs ---------------------------------------------------------------------------
    def next_due_ns(self) -> int:
        return min(self._next_ns.values())

    def advance(self, now_ns: int) -> None:
        """Run the plant and emit every sample due up to ``now_ns`` in time order."""
        limit = self._max_catch_up_ns
        if limit is not None and now_ns - self._t_dyn_ns > limit:
            self._overruns += 1
            self._step_to(now_ns - limit)
            for name, period in self._periods_ns.items():
                behind = max(0, (self._t_dyn_ns - self._next_ns[name]) // period + 1)
                self._next_ns[name] += behind * period
        while True:
            t_ns = self.next_due_ns()
            if t_ns > now_ns:
                break
            self._step_to(t_ns)
            due = [name for name, t in self._next_ns.items() if t == t_ns]
            self._emit(t_ns, due)
            for name in due:
                self._next_ns[name] += self._periods_ns[name]
                self._counts[name] += 1
        self._step_to(now_ns)

    def _emit(self, t_ns: int, due: list[str]) -> None:
        t_s = (t_ns - self._start_ns) * 1e-9
        mcu = self.mcu_us(t_ns)
        body = self.truth.body_state(t_s)
        angles, rates = self.joints_rad(t_s)
        enc = self._encoder.encode
        if "imu" in due:
            R_nc, omega_c = camera_kinematics(body, angles, rates)
            accel, gyro, mag = self.sensors.imu(body, R_nc, omega_c)
            if self.disturbance is not None:
                accel = accel + self.disturbance.accel_m_s2(t_s)
                # The simulator's field errors (motors, soft iron), where it models them.
                mag_error = getattr(self.disturbance, "mag_error_ut", None)
                extra = mag_error(body, R_nc) if mag_error is not None else None
                if extra is not None:
                    mag = mag + extra
            self._out += enc(
                WireImu(
                    mcu,
                    (float(accel[0]), float(accel[1]), float(accel[2])),
                    (float(gyro[0]), float(gyro[1]), float(gyro[2])),
                    (float(mag[0]), float(mag[1]), float(mag[2])),
                    self.sensors.temperature_c(),
                )
            )
        if "joints" in due:
            self._out += enc(WireJoints(mcu, float(angles[0]), float(angles[1]), float(angles[2])))
        if "baro" in due:
            pressure_pa = self.sensors.baro_pa(body)
            if self.disturbance is not None:
                # Near the ground 1 m of height is about 12 Pa; the local slope keeps it exact.
                drift_m = self.disturbance.baro_height_m(t_s)
                pressure_pa += altitude_pressure_pa(body.alt_m + drift_m) - altitude_pressure_pa(body.alt_m)
            self._out += enc(WireBaro(mcu, pressure_pa, self.sensors.temperature_c()))
        if "status" in due:
            bad = self._decoder.counters.bad_frames
            flags = self.error_flags | (ErrorFlag.RX_ERRORS if bad > self._last_rx_bad else 0)
            self._last_rx_bad = bad
            age_ms = math.inf if self._last_rate_cmd_ns is None else (t_ns - self._last_rate_cmd_ns) * 1e-6
            self._out += enc(WireStatus(mcu, int(self.mode), int(flags), age_ms, bad))
            self.error_flags &= ~ErrorFlag.CLOCK_RESET

    def take_output(self) -> bytes:
        data = bytes(self._out)
        self._out.clear()
        return data

    @property
    def counters(self) -> EmulatorCounters:
        return EmulatorCounters(
            imu_frames=self._counts["imu"],
            baro_frames=self._counts["baro"],
            joint_frames=self._counts["joints"],
            status_frames=self._counts["status"],
            commands=self._commands,
            rx_bad_frames=self._decoder.counters.bad_frames,
            overruns=self._overruns,
            tx_dropped_bytes=self.tx_dropped_bytes,
        )


def default_truth(config: GimbalEmulatorConfig, landmark: tuple[float, float, float] | None = None) -> StaticMount:
    """A static mount at the configured place, else ``mount_height_m`` above ``landmark`` (lat, lon, alt)."""
    lat0, lon0, alt0 = landmark or (DEFAULT_LAT_DEG, DEFAULT_LON_DEG, DEFAULT_LANDMARK_ALT_M)
    return StaticMount(
        lat_deg=config.lat_deg if config.lat_deg is not None else lat0,
        lon_deg=config.lon_deg if config.lon_deg is not None else lon0,
        alt_m=config.alt_m if config.alt_m is not None else alt0 + config.mount_height_m,
        heading_rad=math.radians(config.mount_heading_deg),
    )


_MAX_PENDING_TX = 16_384  # bytes queued for a slow reader before whole frames are dropped
# A stalled USB link holds at most this much before it drops the rest (a CDC-ACM endpoint's
# buffers are far smaller; this is generous, so that a stall delivers many seconds of stale bytes).
_MAX_STALLED_TX = 1_000_000

FreezeMode = Literal["stop", "stall", "mute"]
"""Fault injection (:meth:`GimbalEmulator.freeze`): how the gimbal stream freezes.

* ``stop``: the device stops (as under SIGSTOP, or an MCU hang): no plant, no reads, no writes;
  on resume it catches up at most ``REALTIME_MAX_CATCH_UP_S`` of samples and skips the rest.
* ``stall``: the MCU runs but its output is held (a stalled USB link) and delivered all at once
  on resume: seconds of stale samples in one burst.
* ``mute``: the MCU runs and its output is lost (a cable glitch): nothing stale, just a gap.
"""


class GimbalEmulator:
    """Serve an :class:`EmulatorCore` in real time over a pty or ``socket://127.0.0.1:PORT``."""

    def __init__(
        self,
        config: Stm32Config | None = None,
        *,
        tcp_port: int | None = None,
        pty_link: str | Path | None = None,
        truth: BodyTruth | None = None,
        landmark: tuple[float, float, float] | None = None,
        jitter: JitterModel | None = None,
        jitter_rate: JitterModel | None = None,
        disturbance: SensorDisturbance | None = None,
        clock_ns: Callable[[], int] = clock.monotonic_ns,
        work_guard: Callable[[], contextlib.AbstractContextManager[None]] = contextlib.nullcontext,
    ) -> None:
        # The simulator passes its clock freeze: the device's own computing is not the host's time.
        self._work_guard = work_guard
        self._disturbance = disturbance
        self.config = config or Stm32Config()
        self._tcp_port = tcp_port
        self._pty_link = Path(pty_link) if pty_link is not None else None
        self._truth = truth or default_truth(self.config.emulator, landmark)
        self._jitter = jitter
        self._jitter_rate = jitter_rate
        self._clock_ns = clock_ns
        self.core: EmulatorCore | None = None
        self.endpoint: str | None = None
        self._task: asyncio.Task[None] | None = None
        self._device = DevicePty(self._read_pty)
        self._pending = bytearray()
        self._server: asyncio.Server | None = None
        self._clients: dict[asyncio.StreamWriter, asyncio.Task[None] | None] = {}
        self._freeze: FreezeMode | None = None
        self._stalled = bytearray()
        self._resume: asyncio.TimerHandle | None = None
        self._woken = asyncio.Event()

    async def start(self) -> str:
        """Open the endpoint, start the device loop and return the endpoint (path or URL)."""
        if self._task is not None:
            raise RuntimeError("emulator already started")
        self.core = EmulatorCore(
            self.config.emulator,
            command_timeout_ms=self.config.command_timeout_ms,
            truth=self._truth,
            start_ns=self._clock_ns(),
            jitter=self._jitter,
            jitter_rate=self._jitter_rate,
            max_catch_up_s=REALTIME_MAX_CATCH_UP_S,
            disturbance=self._disturbance,
        )
        if self._tcp_port is not None:
            try:
                self._server = await asyncio.start_server(self._serve_client, "127.0.0.1", self._tcp_port)
            except OSError as exc:
                raise InputError(f"cannot listen on 127.0.0.1:{self._tcp_port}: {exc.strerror}") from None
            port = self._server.sockets[0].getsockname()[1]
            self.endpoint = f"socket://127.0.0.1:{port}"
        else:
            path = self._device.open()
            if self._pty_link is not None:
                with contextlib.suppress(FileNotFoundError):
                    self._pty_link.unlink()
                self._pty_link.symlink_to(path)
                path = str(self._pty_link)
            self.endpoint = path
        self._task = asyncio.create_task(self._run(), name="gimbal-emulator")
        _LOG.info("gimbal emulator serving on %s", self.endpoint)
        return self.endpoint

    async def stop(self) -> None:
        """Stop the device loop and close the endpoint (the host sees a hang-up)."""
        if self._resume is not None:
            self._resume.cancel()
            self._resume = None
        self._freeze = None
        self._stalled.clear()
        task, self._task = self._task, None
        await cancel_and_await(task)
        self._device.close()
        if self._pty_link is not None:
            with contextlib.suppress(FileNotFoundError):
                if self._pty_link.is_symlink():
                    self._pty_link.unlink()
        if self._server is not None:
            self._server.close()
            for writer in list(self._clients):
                writer.close()
            tasks = [t for t in self._clients.values() if t is not None]
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            await self._server.wait_closed()
            self._server = None
            self._clients.clear()

    # --- fault injection -------------------------------------------------------------------
    def freeze(self, duration_s: float, mode: FreezeMode = "stop") -> None:
        """Freeze the gimbal stream for ``duration_s`` from now (see :data:`FreezeMode`)."""
        if self._task is None:
            raise RuntimeError("emulator not started")
        loop = asyncio.get_running_loop()
        if self._resume is not None:
            self._resume.cancel()
        self._freeze = mode
        if mode == "stop":
            self._device.pause()
        self._resume = loop.call_later(duration_s, self._unfreeze)

    @property
    def frozen(self) -> bool:
        return self._freeze is not None

    def _unfreeze(self) -> None:
        mode, self._freeze, self._resume = self._freeze, None, None
        if mode == "stop":
            self._device.resume()
        if mode == "stall" and self._stalled:
            held, self._stalled = bytes(self._stalled), bytearray()
            self._send(held)
        self._woken.set()

    async def _run(self) -> None:
        core = self.core
        assert core is not None
        while True:
            if self._freeze == "stop":
                self._woken.clear()
                await self._woken.wait()
                continue
            with self._work_guard():
                core.advance(self._clock_ns())
                self._send(core.take_output())
            delay_ns = core.next_due_ns() - self._clock_ns()
            await asyncio.sleep(max(0.0, delay_ns * 1e-9))

    def _read_pty(self) -> None:
        assert self._device.master_fd is not None
        assert self.core is not None
        try:
            data = os.read(self._device.master_fd, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return
        if data:
            with self._work_guard():
                self.core.receive(data, self._clock_ns())
                self._send(self.core.take_output())

    def _send(self, data: bytes) -> None:
        if not data or self.core is None:
            return
        if self._freeze == "mute":
            self.core.tx_dropped_bytes += len(data)
            return
        if self._freeze == "stall":
            room = _MAX_STALLED_TX - len(self._stalled)
            self._stalled += data[: max(0, room)]
            self.core.tx_dropped_bytes += max(0, len(data) - room)
            return
        if self._device.master_fd is not None:
            if len(self._pending) + len(data) > _MAX_PENDING_TX:
                # Nobody is reading: drop the backlog rather than feed stale samples later.
                self.core.tx_dropped_bytes += len(self._pending)
                self._pending.clear()
            self._pending += data
            try:
                written = os.write(self._device.master_fd, self._pending)
                clock.note_pty_write()
            except (BlockingIOError, InterruptedError):
                written = 0
            except OSError:
                self.core.tx_dropped_bytes += len(self._pending)
                self._pending.clear()
                return
            del self._pending[:written]
        for writer in list(self._clients):
            if writer.transport.is_closing():
                continue
            if writer.transport.get_write_buffer_size() > _MAX_PENDING_TX:
                self.core.tx_dropped_bytes += len(data)
                continue
            writer.write(data)

    async def _serve_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._clients[writer] = asyncio.current_task()
        try:
            while data := await reader.read(4096):
                if self.core is not None and self._freeze != "stop":
                    self.core.receive(data, self._clock_ns())
                    self._send(self.core.take_output())
        except (ConnectionError, OSError):
            pass
        finally:
            self._clients.pop(writer, None)
            writer.close()
