"""CiA 402 (drives and motion control) as data: states, controlword, statusword, scaling.

Pure: no I/O. Both the controller's driver and the virtual drive use it, so
the two ends of the wire cannot disagree about a bit.

Sign convention: positive torque accelerates the position actual value 0x6064
positively. Torques on the wire (0x6071, 0x6072, 0x6077) are INT16/UINT16 in
thousandths (per mille) of the motor rated torque 0x6076 (UINT32, mNm).
"""

from __future__ import annotations

import enum
import math
from typing import Final

from rt_ctrl.errors import DriverIOError

# ----------------------------------------------------------------- object dictionary
PROFILE_402: Final = 0x0192  #: low 16 bits of 0x1000 (device type) of a CiA 402 device

OD_DEVICE_TYPE: Final = 0x1000
OD_ERROR_REGISTER: Final = 0x1001
OD_COB_ID_SYNC: Final = 0x1005
OD_COMM_CYCLE_PERIOD: Final = 0x1006  #: UINT32, SYNC period [us]
OD_DEVICE_NAME: Final = 0x1008
OD_COB_ID_EMCY: Final = 0x1014
OD_CONSUMER_HEARTBEAT: Final = 0x1016  #: ARRAY of UINT32: node id in bits 23-16, time [ms] in 15-0
OD_PRODUCER_HEARTBEAT: Final = 0x1017  #: UINT16, [ms], 0 = off
OD_IDENTITY: Final = 0x1018
#: UINT8: 0 = SYNC without a counter, 2..240 its top value
OD_SYNC_COUNTER_OVERFLOW: Final = 0x1019
#: sub1 COB-ID, sub2 transmission type, sub5 deadline (event timer) [ms]
OD_RPDO1_COMM: Final = 0x1400
OD_RPDO1_MAP: Final = 0x1600
OD_TPDO1_COMM: Final = 0x1800  #: sub1 COB-ID, sub2 transmission type
OD_TPDO1_MAP: Final = 0x1A00
OD_TPDO2_COMM: Final = 0x1801  #: the supervision TPDO: 0x6061 and 0x6072 on every SYNC
OD_TPDO2_MAP: Final = 0x1A01
OD_ABORT_CONNECTION: Final = 0x6007  #: INT16: action on lost communication
OD_ERROR_CODE: Final = 0x603F
OD_CONTROLWORD: Final = 0x6040
OD_STATUSWORD: Final = 0x6041
OD_QUICK_STOP_OPTION: Final = 0x605A
OD_MODES_OF_OPERATION: Final = 0x6060
OD_MODES_DISPLAY: Final = 0x6061
OD_POSITION_ACTUAL: Final = 0x6064  #: INT32 [counts]
OD_TARGET_TORQUE: Final = 0x6071  #: INT16 [per mille of rated torque]
OD_MAX_TORQUE: Final = 0x6072  #: UINT16 [per mille of rated torque]
OD_RATED_TORQUE: Final = 0x6076  #: UINT32 [mNm]
OD_TORQUE_ACTUAL: Final = 0x6077  #: INT16 [per mille of rated torque]
TORQUE_PM_MAX: Final = 0x7FFF  #: the largest INT16 torque on the wire [per mille]
OD_SUPPORTED_MODES: Final = 0x6502
#: UINT8, read-only, rt-ctrl's virtual drive only (manufacturer-specific): what moves its
#: arm. A real drive has no such object (an SDO read is aborted, 0x06020000).
OD_TIME_BASE: Final = 0x2011
#: the arm advances one 0x1006 period per SYNC (sim-plant serve --mode sync)
TIME_BASE_SYNC: Final = 1
TIME_BASE_WALL: Final = 2  #: the arm moves by the drive's own clock (--mode wall, a real arm)

#: Names of the objects the controller writes and supervises, for error messages.
OBJECT_NAMES: dict[int, str] = {
    OD_DEVICE_TYPE: "device type",
    OD_TIME_BASE: "time base of the virtual arm",
    OD_COB_ID_SYNC: "COB-ID SYNC",
    OD_COMM_CYCLE_PERIOD: "communication cycle period",
    OD_CONSUMER_HEARTBEAT: "consumer heartbeat time",
    OD_PRODUCER_HEARTBEAT: "producer heartbeat time",
    OD_SYNC_COUNTER_OVERFLOW: "synchronous counter overflow value",
    OD_RPDO1_COMM: "RPDO1 communication parameter",
    OD_RPDO1_MAP: "RPDO1 mapping",
    OD_TPDO1_COMM: "TPDO1 communication parameter",
    OD_TPDO1_MAP: "TPDO1 mapping",
    OD_TPDO2_COMM: "TPDO2 communication parameter",
    OD_TPDO2_MAP: "TPDO2 mapping",
    OD_ABORT_CONNECTION: "abort connection option code",
    OD_CONTROLWORD: "controlword",
    OD_MODES_OF_OPERATION: "modes of operation",
    OD_MODES_DISPLAY: "modes of operation display",
    OD_TARGET_TORQUE: "target torque",
    OD_MAX_TORQUE: "max torque",
    OD_RATED_TORQUE: "motor rated torque",
    OD_SUPPORTED_MODES: "supported drive modes",
}


def object_name(index: int, sub: int = 0) -> str:
    """``0x6072 (max torque)``, or ``0x1400 sub 5 (RPDO1 ...)`` for a subindex."""
    where = f"0x{index:04X}" if sub == 0 else f"0x{index:04X} sub {sub}"
    name = OBJECT_NAMES.get(index)
    return f"{where} ({name})" if name else where


MODE_CST: Final = 10  #: cyclic synchronous torque
SUPPORTED_MODE_CST_BIT: Final = 0x0200  #: bit of 0x6502 that advertises CST

# ----------------------------------------------------------------- controlword
CW_DISABLE_VOLTAGE: Final = 0x0000
CW_QUICK_STOP: Final = 0x0002
CW_SHUTDOWN: Final = 0x0006
CW_SWITCH_ON: Final = 0x0007
CW_ENABLE_OPERATION: Final = 0x000F
CW_FAULT_RESET: Final = 0x0080  #: acts on the rising edge of bit 7

# ----------------------------------------------------------------- statusword bits
SW_READY_TO_SWITCH_ON: Final = 0x0001
SW_SWITCHED_ON: Final = 0x0002
SW_OPERATION_ENABLED: Final = 0x0004
SW_FAULT: Final = 0x0008
SW_VOLTAGE_ENABLED: Final = 0x0010
SW_QUICK_STOP: Final = 0x0020  #: 1 = quick stop NOT active
SW_SWITCH_ON_DISABLED: Final = 0x0040
SW_WARNING: Final = 0x0080
SW_REMOTE: Final = 0x0200
SW_INTERNAL_LIMIT: Final = 0x0800  #: the torque limit is clamping the target


class State(enum.IntEnum):
    """The states of the CiA 402 power drive state machine."""

    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


# (mask, value) per state, in the order tested (the table).
_SW_PATTERNS: tuple[tuple[int, int, State], ...] = (
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
)

#: The statusword a drive reports in each state (low byte per the table, plus
#: voltage-enabled where power is on and "remote" always).
STATUSWORD_OF: dict[State, int] = {
    State.NOT_READY_TO_SWITCH_ON: SW_REMOTE | 0x00,
    State.SWITCH_ON_DISABLED: SW_REMOTE | 0x40,
    State.READY_TO_SWITCH_ON: SW_REMOTE | SW_QUICK_STOP | 0x01,
    State.SWITCHED_ON: SW_REMOTE | SW_QUICK_STOP | SW_VOLTAGE_ENABLED | 0x03,
    State.OPERATION_ENABLED: SW_REMOTE | SW_QUICK_STOP | SW_VOLTAGE_ENABLED | 0x07,
    State.QUICK_STOP_ACTIVE: SW_REMOTE | SW_VOLTAGE_ENABLED | 0x07,
    State.FAULT_REACTION_ACTIVE: SW_REMOTE | SW_VOLTAGE_ENABLED | 0x0F,
    State.FAULT: SW_REMOTE | 0x08,
}


def decode_statusword(sw: int) -> State:
    """The 402 state that statusword ``sw`` (UINT16) reports.

    Raises :class:`DriverIOError` for a value outside UINT16 or a bit pattern
    that matches no state (e.g. 0x0001 alone).
    """
    if not 0 <= sw <= 0xFFFF:
        raise DriverIOError(f"statusword {sw!r} outside UINT16")
    for mask, value, state in _SW_PATTERNS:
        if sw & mask == value:
            return state
    raise DriverIOError(f"statusword 0x{sw:04X} matches no CiA 402 state", code=sw)


#: Controller side: the controlword that moves a drive from each state one step
#: toward OPERATION_ENABLED. FAULT needs a fault reset edge (see
#: :func:`controlword_toward_enabled`); the transient states need nothing.
TOWARD_ENABLED: dict[State, int | None] = {
    State.NOT_READY_TO_SWITCH_ON: None,  # transition 1 is automatic
    State.SWITCH_ON_DISABLED: CW_SHUTDOWN,  # transition 2
    State.READY_TO_SWITCH_ON: CW_SWITCH_ON,  # transition 3
    State.SWITCHED_ON: CW_ENABLE_OPERATION,  # transition 4
    State.OPERATION_ENABLED: CW_ENABLE_OPERATION,  # hold
    State.QUICK_STOP_ACTIVE: CW_DISABLE_VOLTAGE,  # transition 12, then 2-3-4
    State.FAULT_REACTION_ACTIVE: None,  # transition 14 is automatic
    State.FAULT: CW_FAULT_RESET,  # transition 15 (rising edge of bit 7)
}


def controlword_toward_enabled(state: State, last_controlword: int) -> int:
    """The next controlword to send in ``state`` on the way to OPERATION_ENABLED.

    A fault reset needs a rising edge: if bit 7 was already set in the last
    controlword, send 0x0000 first (the reset then comes on the following tick).
    """
    cw = TOWARD_ENABLED[state]
    if cw is None:
        return last_controlword & ~CW_FAULT_RESET & 0xFFFF
    if cw == CW_FAULT_RESET and last_controlword & CW_FAULT_RESET:
        return CW_DISABLE_VOLTAGE
    return cw


# ----------------------------------------------------------------- drive side


class Command(enum.IntEnum):
    """A device-control command decoded from the controlword (CiA 402 table 'device control')."""

    NONE = 0
    SHUTDOWN = 1
    SWITCH_ON = 2
    ENABLE_OPERATION = 3
    DISABLE_VOLTAGE = 4
    QUICK_STOP = 5
    FAULT_RESET = 6


def decode_command(cw: int, last_cw: int) -> Command:
    """The command in controlword ``cw`` given the previous one (for the bit-7 edge).

    Patterns (x = don't care): fault reset = 0->1 on bit 7; disable voltage =
    0xxx xx0x; quick stop = 0xxx x01x; shutdown = 0xxx x110; switch on /
    disable operation = 0xxx 0111; enable operation = 0xxx 1111.
    """
    if not 0 <= cw <= 0xFFFF:
        raise DriverIOError(f"controlword {cw!r} outside UINT16")
    if cw & 0x80:
        return Command.FAULT_RESET if not last_cw & 0x80 else Command.NONE
    if cw & 0x02 == 0x00:
        return Command.DISABLE_VOLTAGE
    if cw & 0x06 == 0x02:
        return Command.QUICK_STOP
    if cw & 0x07 == 0x06:
        return Command.SHUTDOWN
    if cw & 0x0F == 0x07:
        return Command.SWITCH_ON
    return Command.ENABLE_OPERATION  # cw & 0x0F == 0x0F


_S = State
_C = Command

#: Drive side: (state, command) -> (next state, CiA 402 transition number).
#: Pairs not listed leave the state unchanged.
TRANSITIONS: dict[tuple[State, Command], tuple[State, int]] = {
    (_S.SWITCH_ON_DISABLED, _C.SHUTDOWN): (_S.READY_TO_SWITCH_ON, 2),
    (_S.READY_TO_SWITCH_ON, _C.SWITCH_ON): (_S.SWITCHED_ON, 3),
    (_S.READY_TO_SWITCH_ON, _C.ENABLE_OPERATION): (_S.SWITCHED_ON, 3),
    (_S.SWITCHED_ON, _C.ENABLE_OPERATION): (_S.OPERATION_ENABLED, 4),
    (_S.OPERATION_ENABLED, _C.SWITCH_ON): (_S.SWITCHED_ON, 5),
    (_S.SWITCHED_ON, _C.SHUTDOWN): (_S.READY_TO_SWITCH_ON, 6),
    (_S.READY_TO_SWITCH_ON, _C.DISABLE_VOLTAGE): (_S.SWITCH_ON_DISABLED, 7),
    (_S.READY_TO_SWITCH_ON, _C.QUICK_STOP): (_S.SWITCH_ON_DISABLED, 7),
    (_S.OPERATION_ENABLED, _C.SHUTDOWN): (_S.READY_TO_SWITCH_ON, 8),
    (_S.OPERATION_ENABLED, _C.DISABLE_VOLTAGE): (_S.SWITCH_ON_DISABLED, 9),
    (_S.SWITCHED_ON, _C.DISABLE_VOLTAGE): (_S.SWITCH_ON_DISABLED, 10),
    (_S.SWITCHED_ON, _C.QUICK_STOP): (_S.SWITCH_ON_DISABLED, 10),
    (_S.OPERATION_ENABLED, _C.QUICK_STOP): (_S.QUICK_STOP_ACTIVE, 11),
    (_S.QUICK_STOP_ACTIVE, _C.DISABLE_VOLTAGE): (_S.SWITCH_ON_DISABLED, 12),
    (_S.FAULT, _C.FAULT_RESET): (_S.SWITCH_ON_DISABLED, 15),
    (_S.QUICK_STOP_ACTIVE, _C.ENABLE_OPERATION): (_S.OPERATION_ENABLED, 16),
}

#: States in which the drive applies torque to the motor.
TORQUE_STATES = frozenset({State.OPERATION_ENABLED})


def next_state(state: State, command: Command) -> tuple[State, int]:
    """Apply a commanded transition: (new state, transition number, 0 = none)."""
    return TRANSITIONS.get((state, command), (state, 0))


# ----------------------------------------------------------------- scaling


def torque_to_wire(torque_nm: float, rated_torque_mnm: int) -> int:
    """Torque [Nm] -> INT16 per mille of the rated torque, rounded half away from zero
    and saturated to the INT16 range (NaN raises)."""
    if math.isnan(torque_nm):
        raise DriverIOError("torque is NaN")
    x = torque_nm * (1.0e6 / rated_torque_mnm)  # Nm -> mNm -> per mille
    if x >= 32767.0:
        return 32767
    if x <= -32768.0:
        return -32768
    return int(x + 0.5) if x >= 0.0 else -int(0.5 - x)


def max_torque_to_wire(limit_nm: float, rated_torque_mnm: int) -> int:
    """The per-mille value of a torque limit [Nm], rounded toward zero so that the
    limit on the wire never exceeds ``limit_nm`` (for 0x6072 and the command clamp)."""
    # + 1e-9: a product that lands a rounding error below an integer still gives it
    return int(limit_nm * (1.0e6 / rated_torque_mnm) + 1e-9)


def torque_from_wire(per_mille: int, rated_torque_mnm: int) -> float:
    """INT16 per mille of the rated torque -> torque [Nm]."""
    return per_mille * rated_torque_mnm * 1.0e-6


def quantize_torque(torque_nm: float, rated_torque_mnm: int) -> float:
    """The torque [Nm] a drive applies for a command after the wire's quantisation."""
    return torque_from_wire(torque_to_wire(torque_nm, rated_torque_mnm), rated_torque_mnm)


class LostCommAction(enum.IntEnum):
    """0x6007 abort connection option code."""

    NONE = 0
    FAULT = 1
    DISABLE_VOLTAGE = 2
    QUICK_STOP = 3


LOST_COMM_ACTION_NAMES: dict[str, LostCommAction] = {
    "none": LostCommAction.NONE,
    "fault": LostCommAction.FAULT,
    "disable_voltage": LostCommAction.DISABLE_VOLTAGE,
    "quick_stop": LostCommAction.QUICK_STOP,
}
