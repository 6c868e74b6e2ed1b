"""The GNSS handover as a state machine: states, events and the one table of transitions (pure).

See docs/flight-controller.md ("Handover"). The table is the whole contract: any (state, event)
pair not in it is refused with :class:`HandoverTransitionError`, never guessed.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class HandoverState(enum.Enum):
    NORMAL = "normal"  # the FC on its own GNSS
    ENGAGED = "engaged"  # PBVS is the FC's position source (blending onto it after the switch)
    RELEASING = "releasing"  # GNSS good again: blending back onto it before the FC is switched back


class HandoverEvent(enum.Enum):
    ENGAGE = "engage"  # the monitor engaged (with a switch: and PBVS has a usable fix)
    RELEASE = "release"  # the monitor released: blend back onto GNSS, then switch back
    BLEND_DONE = "blend_done"  # the release blend has reached GNSS: switch the FC back
    RELEASE_AT_ONCE = "release_at_once"  # the monitor released and there is no switch to move back


_S, _E = HandoverState, HandoverEvent
TRANSITIONS: dict[tuple[HandoverState, HandoverEvent], HandoverState] = {
    (_S.NORMAL, _E.ENGAGE): _S.ENGAGED,
    (_S.RELEASING, _E.ENGAGE): _S.ENGAGED,
    (_S.ENGAGED, _E.RELEASE): _S.RELEASING,
    (_S.RELEASING, _E.BLEND_DONE): _S.NORMAL,
    (_S.ENGAGED, _E.RELEASE_AT_ONCE): _S.NORMAL,
    (_S.RELEASING, _E.RELEASE_AT_ONCE): _S.NORMAL,
}


class HandoverTransitionError(RuntimeError):
    """An event that the table does not allow in the current state (a bug in the caller)."""


@dataclass(frozen=True, slots=True)
class HandoverTransition:
    t_ns: int
    event: HandoverEvent
    old: HandoverState
    new: HandoverState


class HandoverStateMachine:
    """The current handover state; :meth:`fire` moves it by :data:`TRANSITIONS` only."""

    def __init__(self) -> None:
        self.state = HandoverState.NORMAL

    def allows(self, event: HandoverEvent) -> bool:
        return (self.state, event) in TRANSITIONS

    def fire(self, event: HandoverEvent, t_ns: int) -> HandoverTransition:
        """Apply ``event``; HandoverTransitionError (state unchanged) if the table has no such transition."""
        try:
            new = TRANSITIONS[self.state, event]
        except KeyError:
            raise HandoverTransitionError(f"handover: no transition on {event.value} from {self.state.value}") from None
        transition = HandoverTransition(t_ns, event, self.state, new)
        self.state = new
        return transition
