"""A classic data frame as a python-can :class:`can.Message`, built without its constructor.

The protocol stack's tick builds a few frames (the RPDO of the command, the drive's
TPDOs): ``can.Message(arbitration_id=..., data=..., is_extended_id=False)`` parses its
keyword arguments and defaults and took about a tenth of the in-process stack's tick.
:func:`frame` sets the same attributes on a new Message directly: the same object, field
for field (tests/test_can_stack.py compares every slot with the constructor's and fails
if python-can's Message gains a slot this does not set).

Compiled (:mod:`rt_ctrl.native`), the twelve attribute stores were still a fifth of the
stack's tick (each is a type lookup and a descriptor call), so the native build also
compiles ``_can_message.c``, which fills the same slots in C, and :func:`frame` calls it.
It checks the class's slots when it loads and refuses a Message it does not know; then,
as in a pure run, the Python body below builds the frame.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Final

import can

_Message: Final = can.Message
_new: Final = can.Message.__new__

#: the Message slots :func:`frame` sets (python-can 4.x)
SLOTS = (
    "arbitration_id", "bitrate_switch", "channel", "data", "dlc", "error_state_indicator",
    "is_error_frame", "is_extended_id", "is_fd", "is_remote_frame", "is_rx", "timestamp",
)  # fmt: skip


def _c_builder() -> Callable[[int, bytes | bytearray], can.Message] | None:
    # The native build's C twin (drivers/_can_message.c), served with the compiled
    # modules only: a pure run, or a python-can whose Message it does not know, has none.
    try:
        from rt_ctrl.drivers._can_message import frame as c_frame
    except ImportError:
        return None
    return c_frame


_C_FRAME: Final = _c_builder()


def frame(arbitration_id: int, data: bytes | bytearray) -> can.Message:
    """``can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)``."""
    c_frame = _C_FRAME
    if c_frame is not None:
        return c_frame(arbitration_id, data)
    m = _new(_Message)
    m.timestamp = 0.0
    m.arbitration_id = arbitration_id
    m.is_extended_id = False
    m.is_remote_frame = False
    m.is_error_frame = False
    m.channel = None
    m.is_fd = False
    m.is_rx = True
    m.bitrate_switch = False
    m.error_state_indicator = False
    m.data = data if isinstance(data, bytearray) else bytearray(data)
    m.dlc = len(m.data)
    return m
