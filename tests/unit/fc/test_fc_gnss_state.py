from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.fc.gnss_state import (
    TRANSITIONS,
    HandoverEvent,
    HandoverState,
    HandoverStateMachine,
    HandoverTransitionError,
)

S, E = HandoverState, HandoverEvent
LEGAL = [
    (S.NORMAL, E.ENGAGE, S.ENGAGED),
    (S.RELEASING, E.ENGAGE, S.ENGAGED),
    (S.ENGAGED, E.RELEASE, S.RELEASING),
    (S.RELEASING, E.BLEND_DONE, S.NORMAL),
    (S.ENGAGED, E.RELEASE_AT_ONCE, S.NORMAL),
    (S.RELEASING, E.RELEASE_AT_ONCE, S.NORMAL),
]
ILLEGAL = [(s, e) for s, e in itertools.product(S, E) if (s, e) not in {(a, b) for a, b, _ in LEGAL}]


def _machine_in(state: HandoverState) -> HandoverStateMachine:
    path = {S.NORMAL: [], S.ENGAGED: [E.ENGAGE], S.RELEASING: [E.ENGAGE, E.RELEASE]}[state]
    machine = HandoverStateMachine()
    for t_ns, event in enumerate(path):
        machine.fire(event, t_ns)
    assert machine.state is state
    return machine


def test_the_table_is_exactly_the_legal_transitions():
    assert {(s, e): new for s, e, new in LEGAL} == TRANSITIONS


@pytest.mark.parametrize(("old", "event", "new"), LEGAL)
def test_every_legal_transition(old: HandoverState, event: HandoverEvent, new: HandoverState):
    machine = _machine_in(old)
    assert machine.allows(event)
    transition = machine.fire(event, 42)
    assert (transition.old, transition.event, transition.new, transition.t_ns) == (old, event, new, 42)
    assert machine.state is new


@pytest.mark.parametrize(("state", "event"), ILLEGAL)
def test_illegal_transitions_are_refused_and_change_nothing(state: HandoverState, event: HandoverEvent):
    machine = _machine_in(state)
    assert not machine.allows(event)
    with pytest.raises(HandoverTransitionError, match=f"no transition on {event.value} from {state.value}"):
        machine.fire(event, 7)
    assert machine.state is state


def test_a_fresh_machine_is_normal():
    assert HandoverStateMachine().state is S.NORMAL


@settings(deadline=None)  # pure and quick: a deadline would only measure the shared machine's load
@given(st.lists(st.sampled_from(list(E)), max_size=60))
def test_random_event_sequences_never_reach_an_undefined_state(events: list[HandoverEvent]):
    machine = HandoverStateMachine()
    for t_ns, event in enumerate(events):
        before = machine.state
        if machine.allows(event):
            transition = machine.fire(event, t_ns)
            assert transition.new is TRANSITIONS[before, event]
        else:
            with pytest.raises(HandoverTransitionError):
                machine.fire(event, t_ns)
            assert machine.state is before
        assert machine.state in set(S)
