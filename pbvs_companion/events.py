"""What the daemon tells its observers and its recorder: one frozen dataclass per event kind.

An observer gets these and the data messages of :mod:`pbvs_companion.messages` (GNSS reports,
detections, estimates). ``KIND`` and :meth:`RecordedEvent.record_fields` are an event's record in
the flight recording (docs/replay.md); their names and keys are the recording format.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, TypeAlias

from pbvs_companion.messages import Detection, Fix, GnssReport, PositionEstimate

if TYPE_CHECKING:
    from pbvs_companion.estimation.position_filter import Outcome
    from pbvs_companion.vision.pose import LandmarkRange


class RecordedEvent:
    """An event with a record of its own: ``KIND`` and the fields the record holds."""

    __slots__ = ()
    KIND: ClassVar[str]

    def record_fields(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class DaemonState(RecordedEvent):
    """The daemon is ``starting`` or has ``stopped``."""

    KIND: ClassVar[str] = "daemon"
    t_ns: int
    state: str


@dataclass(frozen=True, slots=True)
class Transition(RecordedEvent):
    """PBVS engaged (GNSS judged bad) or released, and why."""

    KIND: ClassVar[str] = "transition"
    t_ns: int
    engaged: bool
    reason: str


@dataclass(frozen=True, slots=True)
class LearningTrust(RecordedEvent):
    """What the estimation may take from the FC changed: its GNSS to learn from (integrity), its
    EKF velocity to fuse (docs/integrity.md); replay does the same from here on."""

    KIND: ClassVar[str] = "trust"
    t_ns: int
    gnss_trusted: bool
    fc_velocity_trusted: bool


@dataclass(frozen=True, slots=True)
class ModeSwitch(RecordedEvent):
    """The gimbal mode changed from ``previous`` to ``mode`` (names of control.modes.Mode)."""

    KIND: ClassVar[str] = "mode"
    t_ns: int
    previous: str
    mode: str


@dataclass(frozen=True, slots=True)
class StatusChange(RecordedEvent):
    """The status fields an operator acts on that changed, with their new values."""

    KIND: ClassVar[str] = "status"
    t_ns: int
    changed: Mapping[str, Any]

    def record_fields(self) -> dict[str, Any]:
        return {"t_ns": self.t_ns, **self.changed}


@dataclass(frozen=True, slots=True)
class LandmarkChosen(RecordedEvent):
    """The landmark the gimbal looks at changed (a handover along the map): ids, None for one without."""

    KIND: ClassVar[str] = "landmark"
    t_ns: int
    previous: int | None
    landmark_id: int | None


@dataclass(frozen=True, slots=True)
class FrameProcessed(RecordedEvent):
    """One frame through the detector: ``detections`` found, ``usable`` of a surveyed landmark."""

    KIND: ClassVar[str] = "frame_result"
    t_ns: int
    seq: int
    detections: int
    usable: int

    def record_fields(self) -> dict[str, Any]:
        return {"t_ns": self.t_ns, "seq": self.seq, "detections": self.detections}


@dataclass(frozen=True, slots=True)
class FixFiltered(RecordedEvent):
    """One per-frame fix and the position filter's verdict on it."""

    KIND: ClassVar[str] = "filter"
    fix: Fix
    outcome: Outcome

    def record_fields(self) -> dict[str, Any]:
        return {"t_ns": self.fix.t_ns, "outcome": self.outcome.name}


@dataclass(frozen=True, slots=True)
class FcSent(RecordedEvent):
    """An estimate sent to the FC at ``t_ns``, in output mode ``mode``."""

    KIND: ClassVar[str] = "fc_tx"
    t_ns: int
    estimate: PositionEstimate
    mode: str

    def record_fields(self) -> dict[str, Any]:
        return {"t_ns": self.t_ns, "estimate_t_ns": self.estimate.t_ns, "mode": self.mode}


@dataclass(frozen=True, slots=True)
class TruthSample(RecordedEvent):
    """The simulator's vehicle truth: the body from landmark 0 (m, NED) and its horizontal velocity."""

    KIND: ClassVar[str] = "truth"
    t_ns: int
    north_m: float
    east_m: float
    down_m: float
    vel_north_m_s: float
    vel_east_m_s: float


Event: TypeAlias = (
    "DaemonState | Transition | LearningTrust | ModeSwitch | StatusChange | FrameProcessed | FixFiltered"
    " | FcSent | GnssReport | Detection | PositionEstimate | LandmarkRange"
)
Observer: TypeAlias = Callable[["Event"], None]


__all__ = [
    "DaemonState",
    "Event",
    "FcSent",
    "FixFiltered",
    "FrameProcessed",
    "LearningTrust",
    "ModeSwitch",
    "Observer",
    "RecordedEvent",
    "StatusChange",
    "Transition",
    "TruthSample",
]
