"""What the FC link sends and when: PBVS fixes, the GNSS passthrough, the handover, command retries.

:class:`FcOutput` is owned by :class:`~pbvs_companion.fc.link.FcLink` and reads the link's view of
the autopilot (GNSS, origin, attitude, clock); see docs/flight-controller.md ("Outputs", "Handover").
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from pbvs_companion.clock import NS_PER_S
from pbvs_companion.fc import encoders as enc
from pbvs_companion.fc.codec import mavlink2
from pbvs_companion.fc.gnss_state import HandoverEvent, HandoverState, HandoverStateMachine, HandoverTransition
from pbvs_companion.fc.handover import HandoverBlend
from pbvs_companion.fc.monitor import bad_reason, is_good
from pbvs_companion.messages import PositionEstimate

if TYPE_CHECKING:
    from pbvs_companion.fc.link import FcLink

log = logging.getLogger("pbvs_companion.fc")

COMMAND_RETRY_NS = NS_PER_S
COMMAND_ATTEMPTS = 3
EKF_POSITION_MAX_AGE_NS = NS_PER_S
# GNSS passthrough: the newest new GNSS sample must be this fresh to be passed on, and PBVS must
# have offered no usable fix for this long before the passthrough may resume.
PASSTHROUGH_GNSS_MAX_AGE_NS = NS_PER_S
PASSTHROUGH_RESUME_NS = 2 * NS_PER_S
UINT16_MAX = 0xFFFF
UINT32_MAX = 0xFFFFFFFF


class Budget:
    """A token bucket: at most ``per_s`` a second on average, bursts of as many."""

    def __init__(self, per_s: float) -> None:
        self._per_ns = per_s / NS_PER_S
        self._cap = per_s
        self._tokens = per_s
        self._t_ns: int | None = None

    def take(self, t_ns: int) -> bool:
        if self._t_ns is not None:
            self._tokens = min(self._cap, self._tokens + (t_ns - self._t_ns) * self._per_ns)
        self._t_ns = t_ns
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        return True


@dataclass(slots=True)
class _Pending:
    msg: object
    attempts: int
    next_ns: int


class CommandRetries:
    """Messages resent every COMMAND_RETRY_NS until acknowledged, COMMAND_ATTEMPTS times at most."""

    def __init__(self, send: Callable[[object], bool], clock_ns: Callable[[], int]) -> None:
        self._send = send
        self._clock = clock_ns
        self._pending: dict[object, _Pending] = {}

    def __len__(self) -> int:
        return len(self._pending)

    def send(self, key: object, msg: object) -> None:
        """Send ``msg`` now and again until :meth:`acknowledge` of ``key`` (a newer send replaces it)."""
        self._pending[key] = _Pending(msg, 1, self._clock() + COMMAND_RETRY_NS)
        self._send(msg)

    def acknowledge(self, key: object) -> None:
        self._pending.pop(key, None)

    def tick(self, now: int) -> None:
        for key, pending in list(self._pending.items()):
            if now < pending.next_ns:
                continue
            if pending.attempts >= COMMAND_ATTEMPTS:
                log.warning("FC did not acknowledge %s after %d attempts", key, pending.attempts)
                del self._pending[key]
                continue
            pending.attempts += 1
            pending.next_ns = now + COMMAND_RETRY_NS
            self._send(pending.msg)


class FcOutput:
    """The output scheduler's state and one :meth:`tick`; ``max_fix_age_s`` caps the fix age too."""

    def __init__(
        self,
        link: FcLink,
        *,
        on_output: Callable[[PositionEstimate, int], None] | None = None,
        max_fix_age_s: float | None = None,
    ) -> None:
        self._link = link
        self._on_output = on_output
        self.config = link.config.output
        self.max_fix_age_ms = self.config.max_fix_age_ms
        if max_fix_age_s is not None:
            self.max_fix_age_ms = min(self.max_fix_age_ms, max_fix_age_s * 1000.0)
        self.blend = HandoverBlend(self.config.handover.blend_s)
        self.handover = HandoverStateMachine()
        self.estimate: PositionEstimate | None = None
        self.passthrough = False
        self.passthrough_sent = 0
        self.outputs_sent = 0
        self.tx_suppressed_stale = 0
        # Why no PBVS fix goes out now ("" while one does): for the health and status.
        self.held = "no PBVS fix yet"
        self._last_sent_t_ns: int | None = None
        self._pbvs_usable_ns: int | None = None  # last tick with a fresh, usable PBVS fix

    def pbvs_fix_offered(self, now: int) -> bool:
        """A fresh, usable PBVS fix went out (or could have) within the passthrough's resume window."""
        est = self.estimate
        if est is not None and self.is_fresh(est, now) and enc.fix_is_usable(est):
            return True
        return self._pbvs_usable_ns is not None and now - self._pbvs_usable_ns < PASSTHROUGH_RESUME_NS

    def is_fresh(self, est: PositionEstimate, now: int) -> bool:
        """Young enough to send. The output never extrapolates: ``est.t_ns`` is its newest fix's time."""
        return enc.is_fresh(est, now, self.max_fix_age_ms)

    # ----------------------------------------------------------------- PBVS fixes
    def tick(self, now: int) -> None:
        """One output period: the passthrough or the newest PBVS fix, if new and fresh."""
        est = self.estimate
        fresh = est is not None and self.is_fresh(est, now)
        if fresh and enc.fix_is_usable(est):
            self._pbvs_usable_ns = now
        self.refresh_passthrough(now)
        if self.passthrough:
            self.held = "GNSS passthrough"
            # Never interleaved with PBVS: until a usable PBVS fix ends it, only the FC's GNSS goes out.
            self._send_passthrough_fix(self._gnss_estimate())
            return
        if est is None:
            self.held = "no PBVS fix yet"
            return
        if not fresh:
            self.held = f"newest PBVS fix older than {self.max_fix_age_ms / 1000.0:g} s"
            if est.t_ns != self._last_sent_t_ns:
                self.tx_suppressed_stale += 1
                self._last_sent_t_ns = est.t_ns
            return
        if est.t_ns == self._last_sent_t_ns:
            return
        self._update_handover(est, now)
        if (
            not self._link.monitor.engaged
            and not self.config.send_while_gnss_good
            and self.handover.state is HandoverState.NORMAL
        ):
            self.held = "GNSS good (send_while_gnss_good off)"
            return
        if self._send_fix(est, now):
            self.held = ""
            self.outputs_sent += 1
            self._last_sent_t_ns = est.t_ns
            if self._on_output is not None:
                self._on_output(est, now)

    def _send_fix(self, est: PositionEstimate, now: int) -> bool:
        link, cfg = self._link, self.config
        off = self.blend.offset(est.t_ns)
        est_out = enc.shift_estimate(est, off.north_m, off.east_m, off.v_north_m_s, off.v_east_m_s)
        if cfg.mode == "gps_input":
            return link.send(self._gps_input(est_out, satellites_healthy=cfg.gps_input.satellites_healthy))
        if cfg.mode == "vision_position":
            origin = link.ensure_origin(est)
            if origin is None:
                return False
            sent = link.send(enc.vision_position_estimate(est_out, origin, link.attitude))
            if cfg.vision_speed:
                link.send(enc.vision_speed_estimate(est_out))
            return sent
        unix_ns = link.fc_clock.to_unix_ns(now)
        return link.send(
            enc.global_position_sensor(
                est_out,
                target_system=link.target_system,
                sensor_id=cfg.sensor_id,
                time_usec=(now if unix_ns is None else unix_ns) // 1000,
                processing_time_us=(now - est.t_ns) // 1000,
                primary=link.monitor.engaged,
            )
        )

    def _gps_input(self, est: PositionEstimate, **fields: object) -> object:
        """GPS_INPUT for ``est``, stamped with its validity time in GPS time (0/0 while unknown)."""
        fc_clock = self._link.fc_clock
        week, week_ms = fc_clock.gps_week_ms(est.t_ns)
        unix_ns = fc_clock.to_unix_ns(est.t_ns)
        gi = self.config.gps_input
        return enc.gps_input(
            est,
            gps_id=gi.gps_id,
            time_week=week,
            time_week_ms=week_ms,
            time_usec=0 if unix_ns is None else unix_ns // 1000,
            uere_m=gi.uere_m,
            **fields,  # type: ignore[arg-type]
        )

    # ----------------------------------------------------------------- handover
    def _update_handover(self, est: PositionEstimate, now: int) -> None:
        engaged = self._link.monitor.engaged
        state = self.handover.state
        if self._link.switch_method() == "none":
            if engaged and state is not HandoverState.ENGAGED:
                self._fire(HandoverEvent.ENGAGE, est, now)
            elif not engaged and state is not HandoverState.NORMAL:
                self._fire(HandoverEvent.RELEASE_AT_ONCE, est, now)
            return
        if engaged and state is not HandoverState.ENGAGED:
            if enc.fix_is_usable(est):  # else the FC stays on degraded GNSS until PBVS has something to offer
                self._fire(HandoverEvent.ENGAGE, est, now)
        elif not engaged and state is HandoverState.ENGAGED:
            self._fire(HandoverEvent.RELEASE, est, now)
        elif state is HandoverState.RELEASING and self.blend.done(est.t_ns):
            self._fire(HandoverEvent.BLEND_DONE, est, now)
        elif state is HandoverState.RELEASING:
            g = self._link.gnss
            if g is not None and g.fix_type >= enc.GPS_FIX_TYPE_3D and now - g.t_ns <= PASSTHROUGH_GNSS_MAX_AGE_NS:
                # PBVS's error moves during the blend: end on where GNSS is now, not at the release.
                self.blend.retarget(self._offset_to(est, g.lat_deg, g.lon_deg))

    def _fire(self, event: HandoverEvent, est: PositionEstimate, now: int) -> None:
        """The one place the handover changes state: the table, its blend and switch, its announcement."""
        transition = self.handover.fire(event, now)
        switch, detail = self._act(transition, est, now)
        self._announce(
            f"handover {transition.old.value} -> {transition.new.value} ({event.value}): {switch}{detail}",
            f"PBVS handover: {switch}",
        )

    def _act(self, transition: HandoverTransition, est: PositionEstimate, now: int) -> tuple[str, str]:
        """Blend and switch for ``transition``: the switch's text and the blend's, for the log."""
        if self._link.switch_method() == "none":
            return f"{transition.new.value}, no switch", ""
        blend_s = self.config.handover.blend_s
        if transition.new is HandoverState.ENGAGED:
            start = self.blend.offset(est.t_ns)
            start_ne = (start.north_m, start.east_m)
            if transition.old is HandoverState.NORMAL:
                start_ne = self._engage_offset(est, now, start_ne)
            self.blend.begin(est.t_ns, start_ne, (0.0, 0.0))
            blending = "; blending {:.2f} m N {:.2f} m E onto PBVS over {:.1f} s".format(*start_ne, blend_s)
            return self._send_switch(engaged=True), blending
        if transition.new is HandoverState.RELEASING:
            start = self.blend.offset(est.t_ns)
            end = (0.0, 0.0)
            g = self._link.gnss
            if g is not None and g.fix_type >= enc.GPS_FIX_TYPE_3D:
                end = self._offset_to(est, g.lat_deg, g.lon_deg)
            self.blend.begin(est.t_ns, (start.north_m, start.east_m), end)
            return f"releasing over {blend_s:.1f} s", ""
        self.blend.clear()
        return self._send_switch(engaged=False), ""

    def ekf_position_on_pbvs(self, now: int) -> tuple[float, float] | None:
        """The FC's EKF position (lat, lon) with the handover blend taken off, while the FC navigates
        on PBVS and that position is fresh; else None.

        Between fixes (the landmark lost) this is PBVS dead-reckoned by the FC's IMU: good enough to
        point the camera back at the landmark. On its own GNSS the EKF says what that GNSS says.
        """
        ekf = self._link._ekf_pos
        if ekf is None or now - ekf.t_ns > EKF_POSITION_MAX_AGE_NS:
            return None
        if self._link.switch_method() == "none" or self.handover.state is not HandoverState.ENGAGED:
            return None
        offset = self.blend.offset(now)
        return enc.offset_position(ekf.lat_deg, ekf.lon_deg, -offset.north_m, -offset.east_m)

    def _engage_offset(self, est: PositionEstimate, now: int, default: tuple[float, float]) -> tuple[float, float]:
        """Where the FC believes it is, relative to PBVS: its EKF position, else its GNSS."""
        ekf, g = self._link._ekf_pos, self._link.gnss
        if ekf is not None and now - ekf.t_ns <= EKF_POSITION_MAX_AGE_NS:
            return self._offset_to(est, ekf.lat_deg, ekf.lon_deg)
        if g is not None and g.fix_type >= enc.GPS_FIX_TYPE_3D:
            return self._offset_to(est, g.lat_deg, g.lon_deg)
        return default

    @staticmethod
    def _offset_to(est: PositionEstimate, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        n, e, _ = enc.ned_from_origin(lat_deg, lon_deg, 0.0, enc.GeoOrigin(est.lat_deg, est.lon_deg, 0.0))
        return n, e

    def _send_switch(self, *, engaged: bool) -> str:
        """Point the FC at the PBVS input (or back at its GNSS); returns what was set."""
        link, ho = self._link, self.config.handover
        method = link.switch_method()
        if method == "gps_primary":
            value = int(self.config.gps_input.gps_id if engaged else ho.primary_gnss_instance)
            msg = mavlink2.MAVLink_param_set_message(
                link.target_system, link.target_component, b"GPS_PRIMARY", float(value), mavlink2.MAV_PARAM_TYPE_INT8
            )
            link.retries.send(("param", "GPS_PRIMARY"), msg)
            return f"GPS_PRIMARY={value}"
        source_set = ho.engaged_source_set if engaged else ho.normal_source_set
        link.send_command_long(mavlink2.MAV_CMD_SET_EKF_SOURCE_SET, float(source_set))
        return f"EKF source set {source_set}"

    def resend_switch(self) -> None:
        """After a reconnect (the FC may have rebooted onto its GNSS): switch it to PBVS again if engaged."""
        if self.handover.state is HandoverState.ENGAGED and self._link.switch_method() != "none":
            switch = self._send_switch(engaged=True)
            self._announce(f"handover: FC link back while engaged, sent again: {switch}", f"PBVS handover: {switch}")

    def _announce(self, log_text: str, statustext: str) -> None:
        log.info("%s", log_text)
        self._link.announce_event("handover", statustext, mavlink2.MAV_SEVERITY_NOTICE)

    # ----------------------------------------------------------------- GNSS passthrough
    def passthrough_applies(self) -> bool:
        """True where the passthrough is configured and meaningful: ArduPilot, with a switch.

        It exists for ArduPilot's arming checks, which want every configured GPS instance (and a
        VISO_TYPE source) healthy on the ground, before the camera can see the landmark. With no
        handover switch the PBVS input would *be* the FC's position source: never pass GNSS there.
        """
        out = self.config
        method = self._link.switch_method()
        return out.gnss_passthrough and (
            (out.mode == "gps_input" and method == "gps_primary")
            or (out.mode == "vision_position" and method == "source_set")
        )

    def _passthrough_block(self, now: int) -> str | None:
        """Why the FC's GNSS must not be passed on now (None: it may be)."""
        link = self._link
        if not self.passthrough_applies():
            return "not applicable"
        if link.monitor.engaged or self.handover.state is not HandoverState.NORMAL:
            return "PBVS engaged"
        if self._pbvs_usable_ns is not None and now - self._pbvs_usable_ns < PASSTHROUGH_RESUME_NS:
            return "PBVS fix"
        g = link.gnss
        if g is None or now - g.t_ns > PASSTHROUGH_GNSS_MAX_AGE_NS:
            return "GNSS stale"
        reason = bad_reason(g, link.config.gnss)
        if reason is not None:
            return f"GNSS {reason}"
        if link.fc_armed:
            # It is for the arming checks only: an armed FC has passed them, and a lock lost in
            # flight must not flip the input back and forth.
            return "armed"
        # Hysteresis: switching on takes GNSS the monitor would release on, staying on only GNSS
        # it would not engage on.
        if not self.passthrough and not is_good(g, link.config.gnss):
            return "GNSS not good"
        return None

    def refresh_passthrough(self, now: int) -> None:
        """Switch the passthrough on or off as :meth:`_passthrough_block` says, announcing it."""
        block = self._passthrough_block(now)
        wanted = block is None
        if wanted == self.passthrough:
            return
        self.passthrough = wanted
        target = f"GPS{self.config.gps_input.gps_id + 1}" if self.config.mode == "gps_input" else "VPE"
        if wanted:
            text = f"PBVS: GNSS passthrough on {target} (no PBVS fix)"
            log.warning("%s: the FC's own GNSS, flagged as such, until PBVS has a usable fix", text)
        else:
            text = f"PBVS: GNSS passthrough off: {block}"
            log.warning("%s", text)
            if self.config.mode == "gps_input" and block != "PBVS fix" and self._link.gnss is not None:
                # Drop the instance's fix at once: ArduPilot would keep the last one for 4 s.
                self._send_passthrough_fix(replace(self._gnss_estimate(), healthy=False))
        self._link.send_statustext(text[:50], mavlink2.MAV_SEVERITY_NOTICE)

    def _gnss_estimate(self) -> PositionEstimate:
        """The newest GNSS sample as an estimate, with GPS_RAW_INT's ground speed, course and v_acc."""
        gnss, raw = self._link.gnss, self._link.gps_raw
        assert gnss is not None
        vel_ne = (math.nan, math.nan)
        v_acc = math.nan
        if raw is not None:
            if UINT16_MAX not in (raw.vel, raw.cog):
                speed, course = raw.vel / 100.0, math.radians(raw.cog / 100.0)
                vel_ne = (speed * math.cos(course), speed * math.sin(course))
            v_acc_mm = getattr(raw, "v_acc", 0)
            if v_acc_mm not in (0, UINT32_MAX):
                v_acc = v_acc_mm / 1000.0
        return enc.gnss_estimate(gnss, vel_ne_m_s=vel_ne, v_acc_m=v_acc, uere_m=self.config.gps_input.uere_m)

    def _send_passthrough_fix(self, est: PositionEstimate) -> bool:
        """The FC's GNSS to the PBVS input: GPS_INPUT with the receiver's own quality, or a VPE."""
        link = self._link
        if self.config.mode == "gps_input":
            msg = self._gps_input(est, receiver=link.gnss)
        elif link.origin is None:
            return False  # the FC sets its origin from its own GNSS; never set it from here
        else:
            msg = enc.vision_position_estimate(est, link.origin, link.attitude)
        sent = link.send(msg)
        if sent:
            self.passthrough_sent += 1
        return sent
