"""The PackML state model (ISA-TR88.00.02-2022, OPC 30050) as a thread-safe state machine.

Seventeen states: *wait* states where the machine rests until commanded (Stopped, Idle,
Complete, Held, Suspended, Aborted), *acting* states whose work ends with a state-complete
(``sc``: Resetting, Starting, Completing, Holding, Unholding, Suspending, Unsuspending,
Stopping, Aborting, Clearing) and Execute, which produces. The nine commands are allowed
only where the model draws them; Stop from every state but the stopping and aborting
branch, Abort from every state but Aborting and Aborted. A refused command raises
:class:`CommandRefused` naming the command and the state.

Numbers are PackTags' ``StateCurrent``, ``CntrlCmd`` and ``UnitMode`` values, so a PLC that
speaks PackTags reads the same integers. The machine only sequences; what an acting state
does (connect devices, finish a part, retract) is the :mod:`cell.production.service`'s.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from enum import IntEnum, StrEnum

from transitions import Machine

from cell.errors import CellError


class State(StrEnum):
    """PackML states; :attr:`number` is PackTags' ``StateCurrent``."""

    CLEARING = "Clearing"
    STOPPED = "Stopped"
    STARTING = "Starting"
    IDLE = "Idle"
    SUSPENDED = "Suspended"
    EXECUTE = "Execute"
    STOPPING = "Stopping"
    ABORTING = "Aborting"
    ABORTED = "Aborted"
    HOLDING = "Holding"
    HELD = "Held"
    UNHOLDING = "Unholding"
    SUSPENDING = "Suspending"
    UNSUSPENDING = "Unsuspending"
    RESETTING = "Resetting"
    COMPLETING = "Completing"
    COMPLETE = "Complete"

    @property
    def number(self) -> int:
        return list(State).index(self) + 1

    @property
    def acting(self) -> bool:
        """An acting state: its work ends with a state-complete."""
        return self in ACTING


class Command(IntEnum):
    """PackML commands; the value is PackTags' ``CntrlCmd``."""

    RESET = 1
    START = 2
    STOP = 3
    HOLD = 4
    UNHOLD = 5
    SUSPEND = 6
    UNSUSPEND = 7
    ABORT = 8
    CLEAR = 9

    @property
    def trigger(self) -> str:
        return self.name.lower()


class UnitMode(IntEnum):
    """PackML unit modes; the value is PackTags' ``UnitMode``. Production counts parts;
    Maintenance runs cycles whose results are kept apart from the counters; Manual runs
    none (the cell is jogged by hand)."""

    PRODUCTION = 1
    MAINTENANCE = 2
    MANUAL = 3


S = State
ACTING = frozenset(
    {S.RESETTING, S.STARTING, S.COMPLETING, S.HOLDING, S.UNHOLDING, S.SUSPENDING,
     S.UNSUSPENDING, S.STOPPING, S.ABORTING, S.CLEARING}
)  # fmt: skip
#: where each acting state goes on state-complete
STATE_COMPLETE = {
    S.RESETTING: S.IDLE, S.STARTING: S.EXECUTE, S.COMPLETING: S.COMPLETE, S.HOLDING: S.HELD,
    S.UNHOLDING: S.EXECUTE, S.SUSPENDING: S.SUSPENDED, S.UNSUSPENDING: S.EXECUTE,
    S.STOPPING: S.STOPPED, S.ABORTING: S.ABORTED, S.CLEARING: S.STOPPED,
    S.EXECUTE: S.COMPLETING,  # the job's quantity is done
}  # fmt: skip
#: the commands a state takes besides Stop and Abort
COMMANDED = {
    (S.STOPPED, Command.RESET): S.RESETTING,
    (S.COMPLETE, Command.RESET): S.RESETTING,
    (S.IDLE, Command.START): S.STARTING,
    (S.EXECUTE, Command.HOLD): S.HOLDING,
    (S.EXECUTE, Command.SUSPEND): S.SUSPENDING,
    (S.HELD, Command.UNHOLD): S.UNHOLDING,
    (S.SUSPENDED, Command.UNSUSPEND): S.UNSUSPENDING,
    (S.ABORTED, Command.CLEAR): S.CLEARING,
}
NOT_STOPPABLE = frozenset({S.STOPPED, S.STOPPING, S.ABORTING, S.ABORTED, S.CLEARING})
NOT_ABORTABLE = frozenset({S.ABORTING, S.ABORTED})
#: where the unit mode may change: at rest, never while producing
MODE_CHANGE_STATES = frozenset({S.STOPPED, S.IDLE, S.ABORTED, S.COMPLETE})


class CommandRefused(CellError):
    """A command the PackML model does not allow in the current state (or mode)."""


def allowed(state: State) -> list[Command]:
    """The commands ``state`` takes, in PackTags order."""
    out = {cmd for (st, cmd) in COMMANDED if st == state}
    if state not in NOT_STOPPABLE:
        out.add(Command.STOP)
    if state not in NOT_ABORTABLE:
        out.add(Command.ABORT)
    return sorted(out)


def _transitions() -> list[dict]:
    table = [
        {"trigger": cmd.trigger, "source": st.value, "dest": dest.value}
        for (st, cmd), dest in COMMANDED.items()
    ]
    table += [
        {"trigger": "stop", "source": st.value, "dest": S.STOPPING.value}
        for st in State
        if st not in NOT_STOPPABLE
    ]
    table += [
        {"trigger": "abort", "source": st.value, "dest": S.ABORTING.value}
        for st in State
        if st not in NOT_ABORTABLE
    ]
    table += [
        {"trigger": "sc", "source": st.value, "dest": dest.value}
        for st, dest in STATE_COMPLETE.items()
    ]
    return table


class PackMLMachine:
    """The state and unit mode of one cell; safe to command from any thread.

    Listeners (``on_change(state)``) are told of every state entered, on the thread that
    caused it, after the change; :meth:`wait_change` lets a worker sleep until one happens.
    """

    def __init__(self, initial: State = S.STOPPED, mode: UnitMode = UnitMode.PRODUCTION):
        self.state = initial.value
        self.mode = mode
        self.listeners: list[Callable[[State], None]] = []
        self._lock = threading.RLock()  # a command and its listeners are one step
        self._changed = threading.Condition()
        self._generation = 0
        self._machine = Machine(
            model=self,
            states=[s.value for s in State],
            transitions=_transitions(),
            initial=initial.value,
            auto_transitions=False,
            after_state_change="_announce",
        )

    @property
    def current(self) -> State:
        return State(self.state)

    def command(self, cmd: Command) -> State:
        """Apply ``cmd``; the state entered. Raises :class:`CommandRefused` where the model
        does not allow it, or Start in Manual mode."""
        with self._lock:
            state = self.current
            if cmd not in allowed(state):
                names = ", ".join(c.name.title() for c in allowed(state)) or "none"
                raise CommandRefused(
                    f"{cmd.name.title()} is not allowed in {state.value} (allowed: {names})"
                )
            if cmd is Command.START and self.mode is UnitMode.MANUAL:
                raise CommandRefused("Start is not allowed in Manual mode: set Production first")
            getattr(self, cmd.trigger)()
            return self.current

    def state_complete(self, expected: State) -> bool:
        """End the acting state ``expected`` (or Execute, its job done); False when the state
        changed meanwhile (an Abort or Stop overtook the work), which is not an error."""
        with self._lock:  # the check and the transition are one step
            if self.current is not expected:
                return False
            self.sc()
            return True

    def set_mode(self, mode: UnitMode) -> None:
        """Change the unit mode; only at rest (Stopped, Idle, Aborted, Complete)."""
        with self._lock:
            if self.current not in MODE_CHANGE_STATES:
                raise CommandRefused(
                    f"the unit mode cannot change in {self.current.value}: only in "
                    + ", ".join(sorted(s.value for s in MODE_CHANGE_STATES))
                )
            self.mode = mode
            self._announce()

    def wait_change(self, generation: int, timeout_s: float) -> int:
        """Block until the state changed since ``generation`` (or the timeout); the current
        generation, which a caller passes back next time."""
        with self._changed:
            self._changed.wait_for(lambda: self._generation != generation, timeout_s)
            return self._generation

    @property
    def generation(self) -> int:
        return self._generation

    def _announce(self) -> None:
        with self._changed:
            self._generation += 1
            self._changed.notify_all()
        for listener in list(self.listeners):
            listener(self.current)
