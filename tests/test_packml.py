"""The PackML state model: where each command is allowed, where state-complete goes, the
PackTags numbers, and the refusal's message."""

from __future__ import annotations

import threading

import pytest

from cell.production.packml import (
    Command,
    CommandRefused,
    PackMLMachine,
    State,
    UnitMode,
    allowed,
)

C, S = Command, State


def _walk(machine: PackMLMachine, *steps) -> None:
    for step in steps:
        if isinstance(step, Command):
            machine.command(step)
        else:
            assert machine.state_complete(step), f"state-complete of {step} refused"


def test_state_numbers_are_packtags_state_current():
    numbers = {s.value: s.number for s in State}
    assert numbers["Clearing"] == 1 and numbers["Stopped"] == 2 and numbers["Idle"] == 4
    assert numbers["Execute"] == 6 and numbers["Aborted"] == 9 and numbers["Held"] == 11
    assert numbers["Resetting"] == 15 and numbers["Complete"] == 17
    assert sorted(numbers.values()) == list(range(1, 18))


def test_the_production_path_from_stopped_to_complete():
    m = PackMLMachine()
    _walk(m, C.RESET, S.RESETTING, C.START, S.STARTING)
    assert m.current is S.EXECUTE
    _walk(m, C.HOLD, S.HOLDING)
    assert m.current is S.HELD
    _walk(m, C.UNHOLD, S.UNHOLDING, C.SUSPEND, S.SUSPENDING, C.UNSUSPEND, S.UNSUSPENDING)
    _walk(m, S.EXECUTE, S.COMPLETING)
    assert m.current is S.COMPLETE
    _walk(m, C.RESET, S.RESETTING)
    assert m.current is S.IDLE


@pytest.mark.parametrize("state", list(State))
def test_abort_is_allowed_everywhere_but_aborting_and_aborted(state):
    assert (C.ABORT in allowed(state)) == (state not in (S.ABORTING, S.ABORTED))


@pytest.mark.parametrize("state", list(State))
def test_stop_is_allowed_outside_the_stopping_and_aborting_branch(state):
    blocked = {S.STOPPED, S.STOPPING, S.ABORTING, S.ABORTED, S.CLEARING}
    assert (C.STOP in allowed(state)) == (state not in blocked)


def test_abort_then_clear_then_reset_returns_to_idle():
    m = PackMLMachine()
    _walk(m, C.RESET, S.RESETTING, C.START, S.STARTING, C.ABORT, S.ABORTING)
    assert m.current is S.ABORTED and allowed(S.ABORTED) == [C.CLEAR]
    _walk(m, C.CLEAR, S.CLEARING, C.RESET, S.RESETTING)
    assert m.current is S.IDLE


def test_a_refused_command_names_the_state_and_what_is_allowed():
    m = PackMLMachine()
    with pytest.raises(
        CommandRefused, match=r"Start is not allowed in Stopped \(allowed: Reset, Abort\)"
    ):
        m.command(C.START)
    assert m.current is S.STOPPED


def test_start_is_refused_in_manual_mode_and_the_mode_only_changes_at_rest():
    m = PackMLMachine()
    _walk(m, C.RESET, S.RESETTING)
    m.set_mode(UnitMode.MANUAL)
    with pytest.raises(CommandRefused, match="Manual"):
        m.command(C.START)
    m.set_mode(UnitMode.PRODUCTION)
    _walk(m, C.START, S.STARTING)
    with pytest.raises(CommandRefused, match="cannot change in Execute"):
        m.set_mode(UnitMode.MAINTENANCE)


def test_state_complete_of_a_state_already_left_does_nothing():
    m = PackMLMachine()
    _walk(m, C.RESET)
    m.command(C.ABORT)  # the abort overtakes the reset's work
    assert not m.state_complete(S.RESETTING)
    assert m.current is S.ABORTING


def test_listeners_and_waiters_see_every_change_in_order():
    m = PackMLMachine()
    seen: list[State] = []
    m.listeners.append(seen.append)
    generation = m.generation
    woke = []
    waiter = threading.Thread(target=lambda: woke.append(m.wait_change(generation, 30.0)))
    waiter.start()
    _walk(m, C.RESET, S.RESETTING)
    waiter.join(30.0)
    assert seen == [S.RESETTING, S.IDLE]
    assert woke and woke[0] > generation
