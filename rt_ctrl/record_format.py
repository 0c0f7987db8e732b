"""The run record's formats, shared by the loop's side and the writer process.

Kept apart from :mod:`rt_ctrl.record` so that the writer process imports only
this, the standard library and mcap (it starts in a fraction of the time).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Field:
    """One column of the per-tick row: name (with its unit), struct code, meaning."""

    name: str
    code: str
    doc: str


#: The per-tick row, in order. ``sample``: SAMPLE_GOOD / _MISSING / _REJECTED.
TICK_FIELDS: tuple[Field, ...] = (
    Field("k", "q", "tick index from enabling; a skipped period skips its index"),
    Field("t_s", "d", "control time k * period [s]"),
    Field("wall_s", "d", "CLOCK_MONOTONIC time at which the tick woke [s]"),
    Field("late_s", "d", "wake-up lateness against the tick's deadline [s] (0 in lockstep)"),
    Field("run_s", "d", "the tick's own run time, sample in to command out [s]"),
    Field("raw_counts", "q", "the sample as read, before unwrapping [counts]"),
    Field("counts", "q", "the unwrapped count the firmware holds [counts]"),
    Field("sample", "B", "0 good, 1 missing (no frame), 2 rejected (implausible)"),
    Field("flags", "B", "bit 0: the command could not be sent (a link error on write)"),
    Field("q_rad", "d", "position the firmware used [rad]"),
    Field("qhat_rad_s", "d", "observer velocity estimate [rad/s]"),
    Field("q_ref_rad", "d", "set-point [rad]"),
    Field("u_c_nm", "d", "PD command [Nm]"),
    Field("u_fc_nm", "d", "friction compensation [Nm]"),
    Field("u_nm", "d", "torque command sent [Nm] (0 once a fault is latched)"),
    Field("statusword", "H", "the drive's statusword (0x6041), 0 if it has none"),
    Field("torque_actual_nm", "d", "torque the drive reports (0x6077) [Nm], NaN if none"),
    Field("fault", "B", "latched fault code (rt_ctrl.firmware.Fault), 0 = none"),
)
TICK_NAMES: tuple[str, ...] = tuple(f.name for f in TICK_FIELDS)
TICK_STRUCT = struct.Struct("<" + "".join(f.code for f in TICK_FIELDS))
#: pipe frame kinds (CAN: packed frames of rt_ctrl.drivers.capture.CAN_FRAME)
META, TICKS, EVENT, END, CAN = 1, 2, 3, 4, 5
FRAME_HEADER = struct.Struct("<BI")

#: ``flags`` bits of a tick
FLAG_WRITE_FAILED = 1

#: control time per chunk handed to the sink [s]: bounds what a crash can lose
CHUNK_S = 0.1


def tick_schema() -> dict[str, Any]:
    """JSON schema of a ``/tick`` message (what Foxglove and PlotJuggler read)."""
    types = {"q": "integer", "B": "integer", "H": "integer", "d": "number"}
    return {
        "title": "rt_ctrl.tick",
        "type": "object",
        "properties": {
            f.name: {"type": types[f.code] if f.name != "torque_actual_nm" else
                     ["number", "null"], "description": f.doc}
            for f in TICK_FIELDS
        },
    }  # fmt: skip


EVENT_SCHEMA: dict[str, Any] = {
    "title": "rt_ctrl.event",
    "type": "object",
    "properties": {
        "t_s": {"type": "number", "description": "control time of the event [s]"},
        "kind": {"type": "string", "description": "bring_up, fault, emcy, link_error, ..."},
        "text": {"type": "string", "description": "what happened, in words"},
    },
    "required": ["t_s", "kind", "text"],
}
