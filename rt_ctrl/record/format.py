"""The run record's formats, shared by the loop's side, the writer process and the reader.

Kept apart from :mod:`rt_ctrl.record.recorder` so that the writer process imports only
this, the standard library, numpy and mcap.

A tick travels as one packed row (a :class:`TickLayout`'s ``struct``, viewed by
numpy as its ``dtype``) from the loop to the writer, and is stored on the ``/tick``
channel as a ROS 2 message (schema ``rt_ctrl/msg/Tick``, encoding ``ros2msg``;
message encoding ``cdr``), which Foxglove, PlotJuggler and ``mcap_ros2`` decode
without ROS installed. The row is the loop's and the safety shell's fields
(:data:`CORE_FIELDS`, the same for every run) followed by the control law's own
signals (float64 each, named with their unit by the law), so the layout is the
run's: its message definition travels in the file and the reader builds the layout
back from it (:meth:`TickLayout.from_ros2msg`). The message's fields are the row's,
ordered by size (8, 2, 1 bytes) so that no CDR field needs padding: numpy writes a
whole chunk of messages at once and reads them back the same way, and every float
is stored bit for bit.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Field:
    """One column of the per-tick row: name (with its unit), struct code, meaning."""

    name: str
    code: str
    doc: str


#: The loop's and the shell's part of every row, in order. ``sample``: SAMPLE_GOOD /
#: _MISSING / _REJECTED. The control law's signals follow (:class:`TickLayout`).
CORE_FIELDS: tuple[Field, ...] = (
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
    Field("q_ref_rad", "d", "set-point [rad]"),
    Field("u_nm", "d", "torque command sent [Nm] (0 once a fault is latched)"),
    Field("statusword", "H", "the drive's statusword (0x6041), 0 if it has none"),
    Field("torque_actual_nm", "d", "torque the drive reports (0x6077) [Nm], NaN if none"),
    Field("fault", "B", "latched fault code (rt_ctrl.control.safety.Fault), 0 = none"),
)
CORE_NAMES: tuple[str, ...] = tuple(f.name for f in CORE_FIELDS)
#: the signals of the seed's law (pd_fc): the layout of records that name no other
SEED_SIGNALS: tuple[Field, ...] = (
    Field("qhat_rad_s", "d", "observer velocity estimate [rad/s]"),
    Field("u_c_nm", "d", "PD command kp (q_ref - q) - kd qhat [Nm]"),
    Field("u_fc_nm", "d", "friction compensation r Ff(qhat) [Nm]"),
)


def unit_of(f: Field) -> str:
    """The unit in ``f.doc``'s brackets (``"rad"``, ``"Nm"``), or ``""`` for none."""
    start = f.doc.find("[")
    end = f.doc.find("]", start)
    return f.doc[start + 1 : end] if 0 <= start < end else ""


#: pipe frame kinds (CAN: packed frames of rt_ctrl.drivers.capture.CAN_FRAME)
META, TICKS, EVENT, END, CAN, LAYOUT = 1, 2, 3, 4, 5, 6
FRAME_HEADER = struct.Struct("<BI")

#: ``flags`` bits of a tick
FLAG_WRITE_FAILED = 1

#: control time per chunk handed to the sink in a wall-clock run [s]: bounds what a
#: crash can lose
CHUNK_S = 0.1
#: the same in lockstep [s]. An in-process lockstep run covers 1 s of control time in
#: 4 to 30 ms of wall time, and its writer flushes by wall time (every 0.1 s), so a
#: crash still loses well under 0.2 s of wall time; ten times fewer hand-overs (pipe
#: writes and wake-ups of the writer) made up most of the cost of recording.
LOCKSTEP_CHUNK_S = 1.0


_NUMPY = {"q": "<i8", "d": "<f8", "B": "u1", "H": "<u2"}
_ROS2_TYPES = {"q": "int64", "d": "float64", "H": "uint16", "B": "uint8"}
_CODE_OF_ROS2 = {v: k for k, v in _ROS2_TYPES.items()}
#: CDR encapsulation header: plain CDR, little-endian (what ROS 2 writes)
CDR_LE = b"\x00\x01\x00\x00"
TICK_SCHEMA_NAME = "rt_ctrl/msg/Tick"
#: most fields a /tick message may have (the core and up to ~50 signals)
MAX_FIELDS = 64


class TickLayout:
    """The per-tick row of a run: :data:`CORE_FIELDS` and the control law's signals.

    ``struct`` packs a row in ``fields``' order, ``dtype`` views packed rows, ``cdr_fields``
    are the /tick message's fields (the row's, widest first: no padding), ``cdr_dtype``
    one message's data (the encapsulation header, then the fields).
    """

    def __init__(self, fields: tuple[Field, ...], cdr_order: tuple[str, ...] | None = None) -> None:
        names = [f.name for f in fields]
        if len(set(names)) != len(names):
            raise ValueError(f"a /tick field is named twice: {names}")
        if len(fields) > MAX_FIELDS:
            raise ValueError(f"{len(fields)} /tick fields, at most {MAX_FIELDS}")
        self.fields = fields
        self.names: tuple[str, ...] = tuple(names)
        self.signal_fields = tuple(f for f in fields if f.name not in CORE_NAMES)
        self.signal_names: tuple[str, ...] = tuple(f.name for f in self.signal_fields)
        self.struct = struct.Struct("<" + "".join(f.code for f in fields))
        self.dtype = np.dtype([(f.name, _NUMPY[f.code]) for f in fields])
        by_name = {f.name: f for f in fields}
        if cdr_order is None:
            self.cdr_fields = tuple(sorted(fields, key=lambda f: -struct.calcsize(f.code)))
        else:
            self.cdr_fields = tuple(by_name[n] for n in cdr_order)
        self.cdr_names: tuple[str, ...] = tuple(f.name for f in self.cdr_fields)
        self.cdr_dtype = np.dtype(
            [("encapsulation", "V4"), *((n, self.dtype[n]) for n in self.cdr_names)]
        )

    @classmethod
    def of_signals(cls, signals: Any) -> TickLayout:
        """The core fields and signals given as (name, doc) pairs (float64 each)."""
        return cls((*CORE_FIELDS, *(Field(name, "d", doc) for name, doc in signals)))

    @classmethod
    def from_ros2msg(cls, text: str) -> TickLayout:
        """The layout of a /tick message definition (as :meth:`ros2msg` writes it).

        Raises ValueError for a definition this reader cannot decode bit for bit: an
        unknown type, a bad name, a field order that CDR would pad, a core field missing.
        """
        fields: list[Field] = []
        doc = ""
        for line in text.splitlines():
            line = line.strip()
            if not line:
                continue
            if line.startswith("#"):
                doc = line[1:].strip()
                continue
            parts = line.split()
            if len(parts) != 2 or parts[0] not in _CODE_OF_ROS2 or not parts[1].isidentifier():
                raise ValueError(f"a /tick field this reader does not know: {line[:60]!r}")
            fields.append(Field(parts[1], _CODE_OF_ROS2[parts[0]], doc))
            doc = ""
        sizes = [struct.calcsize(f.code) for f in fields]
        if sizes != sorted(sizes, reverse=True):
            raise ValueError("/tick fields not widest first: CDR would pad them")
        by_name = {f.name: f for f in fields}
        for core in CORE_FIELDS:
            got = by_name.get(core.name)
            if got is None or got.code != core.code:
                raise ValueError(f"/tick field {core.name} missing or of another type")
        # the row: the core in its order, then the signals in the message's
        row = (
            *(by_name[c.name] for c in CORE_FIELDS),
            *(f for f in fields if f.name not in CORE_NAMES),
        )
        if len(by_name) != len(fields):
            raise ValueError("a /tick field is named twice")
        return cls(row, tuple(f.name for f in fields))

    def ros2msg(self) -> str:
        """The ``rt_ctrl/msg/Tick`` definition (ROS 2 .msg text), each field with its meaning."""
        return "".join(f"# {f.doc}\n{_ROS2_TYPES[f.code]} {f.name}\n" for f in self.cdr_fields)

    def to_json(self) -> list[list[str]]:
        """The fields as [name, code, doc] lists (the writer's pipe carries this)."""
        return [[f.name, f.code, f.doc] for f in self.fields]

    @classmethod
    def from_json(cls, data: Any) -> TickLayout:
        if not isinstance(data, list) or not all(
            isinstance(x, list) and len(x) == 3 and all(isinstance(s, str) for s in x)
            and x[1] in _NUMPY for x in data
        ):  # fmt: skip
            raise ValueError("a tick layout must be a list of [name, code, doc]")
        return cls(tuple(Field(n, c, d) for n, c, d in data))

    def encode_cdr(self, rows: np.ndarray) -> np.ndarray:
        """Rows (this ``dtype``) as /tick messages' data (``cdr_dtype``), all at once."""
        out = np.empty(len(rows), dtype=self.cdr_dtype)
        out["encapsulation"] = np.frombuffer(CDR_LE, dtype="V4")[0]
        for name in self.cdr_names:
            out[name] = rows[name]
        return out

    def decode_cdr(self, data: bytes, n: int) -> np.ndarray:
        """``n`` /tick messages' data, concatenated, as rows (this ``dtype``).

        Raises ValueError if the data is not ``n`` messages of this layout."""
        size = self.cdr_dtype.itemsize
        if len(data) != n * size:
            raise ValueError(
                f"/tick messages of {len(data) / max(n, 1):.1f} bytes on average, "
                f"expected {size} (schema {TICK_SCHEMA_NAME})"
            )
        msgs = np.frombuffer(data, dtype=self.cdr_dtype)
        if n and not np.all(msgs["encapsulation"] == np.frombuffer(CDR_LE, dtype="V4")[0]):
            raise ValueError("a /tick message is not little-endian plain CDR")
        out = np.empty(n, dtype=self.dtype)
        for name in self.cdr_names:
            out[name] = msgs[name]
        return out

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, TickLayout)
            and other.fields == self.fields
            and other.cdr_names == self.cdr_names
        )

    def __hash__(self) -> int:
        return hash((self.fields, self.cdr_names))


#: The layout of the seed's law, pd_fc (and of every record made before laws had signals).
SEED_LAYOUT = TickLayout((*CORE_FIELDS, *SEED_SIGNALS))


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
