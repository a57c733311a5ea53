"""The CiA 402 drive state machine as data: states, their statusword bits, the controlword commands
and the transitions they cause (CiA 402-2, "Finite state automaton"), and the modes of operation.

Pure: :func:`transition` maps (state, controlword, previous controlword) to the next state. The
drive's own events (a fault, the end of a fault reaction, of a quick stop) are the emulator's.
"""

from __future__ import annotations

from enum import Enum, IntEnum

__all__ = ["FAULT_RESET", "STATUSWORD", "Mode", "State", "command_of", "state_of", "transition"]


class State(Enum):
    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"


class Mode(IntEnum):
    """Modes of operation (0x6060) this drive supports."""

    PROFILE_POSITION = 1
    PROFILE_VELOCITY = 3
    CYCLIC_SYNCHRONOUS_POSITION = 8
    CYCLIC_SYNCHRONOUS_VELOCITY = 9


#: statusword bits 0-3, 5, 6 of each state (bit 4 "voltage enabled" and bit 9 "remote" are added by the drive)
STATUSWORD: dict[State, int] = {
    State.NOT_READY_TO_SWITCH_ON: 0x0000,
    State.SWITCH_ON_DISABLED: 0x0040,
    State.READY_TO_SWITCH_ON: 0x0021,
    State.SWITCHED_ON: 0x0023,
    State.OPERATION_ENABLED: 0x0027,
    State.QUICK_STOP_ACTIVE: 0x0007,
    State.FAULT_REACTION_ACTIVE: 0x000F,
    State.FAULT: 0x0008,
}
_STATE_MASK = 0x006F
FAULT_RESET = 0x0080
#: statusword bits the drive adds
VOLTAGE_ENABLED, WARNING, REMOTE, TARGET_REACHED, INTERNAL_LIMIT = 0x0010, 0x0080, 0x0200, 0x0400, 0x0800
#: controlword: new set-point (profile position), change set immediately, halt
NEW_SET_POINT, CHANGE_SET_IMMEDIATELY, HALT = 0x0010, 0x0020, 0x0100


def state_of(statusword: int) -> State | None:
    """The state a statusword reports (None: no state has those bits)."""
    masked = statusword & _STATE_MASK
    for state, bits in STATUSWORD.items():
        mask = 0x004F if state in (State.NOT_READY_TO_SWITCH_ON, State.SWITCH_ON_DISABLED,
                                   State.FAULT_REACTION_ACTIVE, State.FAULT) else _STATE_MASK
        if masked & mask == bits & mask:
            return state
    return None


def command_of(controlword: int) -> str | None:
    """The device control command of a controlword (bits 0-3 and 7), as CiA 402 names them."""
    low = controlword & 0x0F
    if low & 0x02 == 0:
        return "disable voltage"
    if low & 0x06 == 0x02:
        return "quick stop"
    if low & 0x07 == 0x06:
        return "shutdown"
    if low == 0x07:
        return "switch on"  # also "disable operation"
    if low == 0x0F:
        return "enable operation"  # "switch on + enable operation" from ready to switch on
    return None


#: CiA 402's device control transitions by (state, command) -> state, numbered as the standard does;
#: "disable voltage" (7, 9, 10, 12), fault reset (15) and quick stop active's way back (16) are
#: in :func:`transition`
_TRANSITIONS: dict[tuple[State, str], State] = {
    (State.SWITCH_ON_DISABLED, "shutdown"): State.READY_TO_SWITCH_ON,  # 2
    (State.READY_TO_SWITCH_ON, "switch on"): State.SWITCHED_ON,  # 3
    (State.READY_TO_SWITCH_ON, "enable operation"): State.OPERATION_ENABLED,  # 3 + 4
    (State.READY_TO_SWITCH_ON, "quick stop"): State.SWITCH_ON_DISABLED,  # 7
    (State.SWITCHED_ON, "shutdown"): State.READY_TO_SWITCH_ON,  # 6
    (State.SWITCHED_ON, "enable operation"): State.OPERATION_ENABLED,  # 4
    (State.SWITCHED_ON, "quick stop"): State.SWITCH_ON_DISABLED,  # 10
    (State.OPERATION_ENABLED, "switch on"): State.SWITCHED_ON,  # 5 (disable operation)
    (State.OPERATION_ENABLED, "shutdown"): State.READY_TO_SWITCH_ON,  # 8
    (State.OPERATION_ENABLED, "quick stop"): State.QUICK_STOP_ACTIVE,  # 11
}


def transition(state: State, controlword: int, previous: int, quick_stop_to_disabled: bool = True) -> State:
    """The state after a controlword write (``previous``: the controlword before it; a fault reset is
    its bit 7 rising). ``quick_stop_to_disabled``: the quick stop option code's end state (0-4:
    switch on disabled once stopped; 5-8: stay in quick stop active)."""
    if state == State.FAULT:
        if controlword & FAULT_RESET and not previous & FAULT_RESET:
            return State.SWITCH_ON_DISABLED  # transition 15
        return state
    if state in (State.NOT_READY_TO_SWITCH_ON, State.FAULT_REACTION_ACTIVE):
        return state  # left by the drive itself
    command = command_of(controlword)
    if command == "disable voltage":
        return State.SWITCH_ON_DISABLED  # 7, 9, 10, 12
    if state == State.QUICK_STOP_ACTIVE:
        if command == "enable operation" and not quick_stop_to_disabled:
            return State.OPERATION_ENABLED  # 16
        return state
    return _TRANSITIONS.get((state, command or ""), state)
    return state

