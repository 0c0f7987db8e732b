"""The record writer process: frames from its stdin in, an MCAP record and a CAN log out.

``python -m rt_ctrl.record.writer [--record PATH] [--can-log PATH]`` is started by
:class:`rt_ctrl.record.process_sink.ProcessSink`. It reads the frames of
:mod:`rt_ctrl.record.process_sink` from stdin, writes the CAN frames with python-can's
writer for the log's extension (BLF, ASC, candump .log, CSV, MF4) and the rest as MCAP:

* channel ``/tick`` (ROS 2 CDR, schema ``rt_ctrl/msg/Tick``, see
  :mod:`rt_ctrl.record.format`): one message per control tick, ``log_time`` = UTC
  start + control time, ``publish_time`` = UTC start + the wall time since the start
  (from ``wall_s``, CLOCK_MONOTONIC);
* channel ``/event`` (JSON, schema ``rt_ctrl.event``): bring-up steps, faults, link
  errors, skipped periods, operator stops;
* metadata ``rt_ctrl`` (version, Python, OS, host, start time, driver, ...), ``config``
  (the full resolved configuration as JSON, also attached as ``config.json``) and, at
  the end, ``summary`` (the run's summary; ``complete`` says whether the controller
  ended the record itself).

A chunk is closed at least every 0.1 s of wall time, so a writer killed with the
controller loses at most that much; a controller killed alone closes the pipe and
the writer finishes the file normally. SIGINT is ignored (the controller decides
when the record ends); SIGTERM finishes the file and exits.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import signal
import sys
import time
from collections.abc import Mapping
from typing import IO, Any

import numpy as np
from mcap.records import MessageIndex
from mcap.writer import CompressionType, IndexType, Writer

from rt_ctrl.errors import OutputPathError
from rt_ctrl.files import create_new
from rt_ctrl.record.format import (
    CAN,
    CDR_LE,
    END,
    EVENT,
    EVENT_SCHEMA,
    FRAME_HEADER,
    LAYOUT,
    META,
    SEED_LAYOUT,
    TICK_SCHEMA_NAME,
    TICKS,
    TickLayout,
)

PROFILE = "rt-ctrl"
FLUSH_S = 0.1  #: wall time after which the open chunk is written out [s]
#: wall-clock runs: control time after which the open chunk is written out [s]. The
#: controller hands over 0.1 s chunks, so the file then holds everything but the chunk
#: in flight (a kill loses at most 0.2 s). Lockstep runs hand chunks over far faster
#: than the wall clock: FLUSH_S alone bounds their loss, and their chunks stay big.
FLUSH_CONTROL_S = 0.1
_OPCODE_MESSAGE = 0x05
_CDR_HEADER = np.frombuffer(CDR_LE, dtype="V4")[0]


def message_dtype(layout: TickLayout) -> np.dtype:
    """Whole MCAP Message records (spec: opcode 0x05, length, channel id, sequence, log
    time, publish time, data) of /tick messages, as numpy writes them a chunk at once."""
    return np.dtype([
        ("opcode", "u1"), ("length", "<u8"), ("channel", "<u2"), ("sequence", "<u4"),
        ("log_time", "<u8"), ("publish_time", "<u8"), ("data", layout.cdr_dtype),
    ])  # fmt: skip


def tick_messages(
    rows: np.ndarray, channel_id: int, first_seq: int, t0_ns: int, mono0_s: float,
    layout: TickLayout = SEED_LAYOUT,
) -> np.ndarray:  # fmt: skip
    """Rows (dtype ``layout.dtype``) as whole /tick Message records (:func:`message_dtype`).

    ``log_time`` = ``t0_ns`` + control time, ``publish_time`` = ``t0_ns`` + the wall
    time since ``mono0_s`` (never before ``t0_ns``); both rounded half to even, as
    Python's ``round``. The sequence number wraps at 2**32, as the field does."""
    n = len(rows)
    dtype = message_dtype(layout)
    out = np.empty(n, dtype=dtype)
    out["opcode"] = _OPCODE_MESSAGE
    out["length"] = dtype.itemsize - 9  # the record's length field excludes opcode and itself
    out["channel"] = channel_id
    out["sequence"] = np.arange(first_seq, first_seq + n, dtype=np.int64) & 0xFFFFFFFF
    out["log_time"] = t0_ns + np.rint(rows["t_s"] * 1e9).astype(np.int64)
    since = np.maximum(0.0, np.rint((rows["wall_s"] - mono0_s) * 1e9))
    out["publish_time"] = t0_ns + since.astype(np.int64)
    data = out["data"]
    data["encapsulation"] = _CDR_HEADER
    for name in layout.cdr_names:
        data[name] = rows[name]
    return out


class _MessageBatch:
    """Whole Message records of one channel into mcap's open chunk at once (20k ticks/s and more).

    mcap's ``Writer.add_message`` builds a record object and writes it field by field:
    about 11 us a message here, more than the loop's own tick in lockstep. This writes
    the same records, made by numpy (:func:`tick_messages`), into the writer's chunk in
    one piece and keeps its message index and statistics as ``add_message`` would; the
    files are read back by mcap's and mcap_ros2's readers in the tests. It relies on the
    Writer's private chunk builder (mcap 1.x, pinned in pyproject.toml); without one it
    falls back to add_message.
    """

    def __init__(self, writer: Writer) -> None:
        self._w = writer
        self._cb: Any = getattr(writer, "_Writer__chunk_builder", None)
        self._stats: Any = getattr(writer, "_Writer__statistics", None)
        self._finalize: Any = getattr(writer, "_Writer__maybe_finalize_chunk", None)
        buf = getattr(getattr(self._cb, "record_writer", None), "_buffer", None)
        self.fast = None not in (self._cb, self._stats, self._finalize, buf)
        types = getattr(writer, "_Writer__index_types", IndexType.ALL)
        self.message_index = bool(types & IndexType.MESSAGE)  # as add_message keeps them

    def add(self, channel_id: int, records: np.ndarray) -> None:
        """``records``: :func:`message_dtype`, all of ``channel_id``."""
        n = len(records)
        if not n:
            return
        log_times = records["log_time"]
        if not self.fast:
            for r in records:
                self._w.add_message(channel_id, int(r["log_time"]), r["data"].tobytes(),
                                    int(r["publish_time"]), int(r["sequence"]))  # fmt: skip
            return
        cb, st = self._cb, self._stats
        buf = cb.record_writer._buffer
        offset = buf.tell()
        if self.message_index:
            index = cb.message_indices.get(channel_id)
            if index is None:
                index = cb.message_indices[channel_id] = MessageIndex(channel_id, [])
            offsets = range(offset, offset + n * records.itemsize, records.itemsize)
            index.records.extend(zip(log_times.tolist(), offsets, strict=True))
        buf.write(records.tobytes())
        lo, hi = int(log_times.min()), int(log_times.max())
        if cb.num_messages == 0:
            cb.message_start_time = lo
        else:
            cb.message_start_time = min(cb.message_start_time, lo)
        cb.message_end_time = max(cb.message_end_time, hi)
        cb.num_messages += n
        if st.message_count == 0:
            st.message_start_time = lo
        else:
            st.message_start_time = min(st.message_start_time, lo)
        st.message_end_time = max(st.message_end_time, hi)
        st.channel_message_counts[channel_id] += n
        st.message_count += n
        self._finalize()


def _strings(meta: Mapping[str, Any]) -> dict[str, str]:
    return {k: v if isinstance(v, str) else json.dumps(v, sort_keys=True) for k, v in meta.items()}


#: the key of a metadata record's own digest (every metadata record carries one)
DIGEST_KEY = "sha256"


def metadata_digest(entries: Mapping[str, str]) -> str:
    """SHA-256 (hex) of a metadata record's entries, the digest key left out.

    Metadata records sit outside the chunks, covered only by the data section's CRC at
    the very end of the file: their own digest lets a reader check each one the moment
    it reads it, so a damaged configuration is never used (rt_ctrl.record.reader)."""
    body = json.dumps(
        {k: v for k, v in entries.items() if k != DIGEST_KEY}, sort_keys=True, ensure_ascii=True
    )
    return hashlib.sha256(body.encode()).hexdigest()


def digested(entries: Mapping[str, str]) -> dict[str, str]:
    """``entries`` with their :func:`metadata_digest` under :data:`DIGEST_KEY`."""
    out = {k: v for k, v in entries.items() if k != DIGEST_KEY}
    out[DIGEST_KEY] = metadata_digest(out)
    return out


class RecordFileWriter:
    """MCAP writing of the frames; usable in process (tests) as well as in the writer process."""

    def __init__(self, out: str | IO[bytes], layout: TickLayout | None = None) -> None:
        # no message indexes: a reader finds a tick through the chunk index and its
        # chunk's time range; writing 2 index entries a tick cost 1.5 us in this process.
        # 256 KiB chunks (about 1700 ticks): compressing the last one is most of what
        # finishing a file costs (2 ms with 1 MiB chunks, 0.4 ms), and files are as small
        self._w = Writer(
            out,
            compression=CompressionType.ZSTD,
            chunk_size=1 << 18,
            index_types=IndexType.CHUNK | IndexType.ATTACHMENT | IndexType.METADATA,
            enable_data_crcs=True,  # metadata and events have no chunk CRC of their own
        )
        self._w.start(profile=PROFILE, library="rt-ctrl record writer")
        ev_id = self._w.register_schema(
            "rt_ctrl.event", "jsonschema", json.dumps(EVENT_SCHEMA).encode()
        )
        self._ev_ch = self._w.register_channel("/event", "json", ev_id)
        self._fast = _MessageBatch(self._w)
        self.layout: TickLayout | None = None
        self._tick_ch = -1
        if layout is not None:
            self.set_layout(layout)
        self._t0_ns = time.time_ns()
        self._mono0_s: float | None = None  # CLOCK_MONOTONIC at _t0_ns, from the metadata
        self._seq = 0
        self._last_flush = time.monotonic()
        self._t_flushed_ns = 0  # log time of the last tick written out
        self.wall_clock = True  # until the metadata says the run is lockstep
        self.rows = 0
        self.ended = False

    def set_layout(self, layout: TickLayout) -> None:
        """The /tick messages' layout (once, before the first tick): its schema and channel."""
        if self.layout is not None:
            if layout != self.layout:
                raise ValueError("the tick layout of a record cannot change")
            return
        self.layout = layout
        tick_id = self._w.register_schema(TICK_SCHEMA_NAME, "ros2msg", layout.ros2msg().encode())
        self._tick_ch = self._w.register_channel("/tick", "cdr", tick_id)

    def meta(self, meta: Mapping[str, Any]) -> None:
        meta = dict(meta)
        start = meta.get("start_unix_ns")
        if isinstance(start, int):
            self._t0_ns = start
        self.wall_clock = meta.get("clock", "realtime") != "lockstep"
        mono = meta.get("start_monotonic_s")
        if isinstance(mono, (int, float)):
            self._mono0_s = float(mono)
        config = meta.pop("config", None)
        self._w.add_metadata("rt_ctrl", digested(_strings(meta)))
        if config is not None:
            text = json.dumps(config, sort_keys=True, indent=1)
            self._w.add_metadata("config", digested({"json": text}))
            self._w.add_attachment(
                log_time=self._t0_ns, create_time=self._t0_ns, name="config.json",
                media_type="application/json", data=text.encode(),
            )  # fmt: skip

    def ticks(self, payload: bytes) -> None:
        """Packed rows (the layout's ``struct``) as /tick messages."""
        layout = self.layout
        if layout is None:  # a controller that sent no layout: the seed's
            layout = SEED_LAYOUT
            self.set_layout(layout)
        rows = np.frombuffer(payload, dtype=layout.dtype)
        if not len(rows):
            return
        if self._mono0_s is None:
            self._mono0_s = float(rows["wall_s"][0])  # no metadata: the first tick's wake-up
        records = tick_messages(rows, self._tick_ch, self._seq, self._t0_ns, self._mono0_s, layout)
        self._fast.add(self._tick_ch, records)
        self.rows += len(rows)
        self._seq += len(rows)
        self._maybe_flush(int(records["log_time"][-1]))

    def event(self, event: Mapping[str, Any]) -> None:
        t = event.get("t_s")
        when = self._t0_ns + (round(t * 1e9) if isinstance(t, (int, float)) and t >= 0 else 0)
        self._w.add_message(
            self._ev_ch, log_time=when, data=json.dumps(event).encode(), publish_time=when
        )
        self._maybe_flush()

    def _maybe_flush(self, log_time_ns: int | None = None) -> None:
        """Write the open chunk out after FLUSH_S of wall time or FLUSH_CONTROL_S of ticks."""
        now = time.monotonic()
        ticks_due = (
            self.wall_clock
            and log_time_ns is not None
            and log_time_ns - self._t_flushed_ns >= FLUSH_CONTROL_S * 1e9 - 1e6
        )
        if ticks_due or now - self._last_flush >= FLUSH_S:
            self._w.flush()
            self._last_flush = now
            if log_time_ns is not None:
                self._t_flushed_ns = log_time_ns

    def end(self, summary: Mapping[str, Any] | None, complete: bool) -> None:
        if self.ended:
            return
        self.ended = True
        data = _strings(dict(summary or {}))
        data["complete"] = "true" if complete else "false"
        data["ticks_recorded"] = str(self.rows)
        self._w.add_metadata("summary", digested(data))
        self._w.finish()


def _read_exact(stream: IO[bytes], n: int) -> bytes | None:
    chunks, left = [], n
    while left:
        b = stream.read(left)
        if not b:
            return None
        chunks.append(b)
        left -= len(b)
    return b"".join(chunks)


class _CanLog:
    """python-can's writer for the capture file (format by the extension of ``name``).
    At the end the file is read back with python-can's reader: every frame seen must be
    in it.

    ``fd``: the file, already created by the controller (no-follow, exclusive); the
    writers that take a file object get it as one, a writer that opens its own file
    by name opens the file made for it."""

    def __init__(self, name: str, fd: int | None = None) -> None:
        import can  # only a run with a CAN log pays for importing python-can
        from can.io.generic import BinaryIOMessageWriter, TextIOMessageWriter
        from can.io.logger import MESSAGE_WRITERS

        from rt_ctrl.drivers.capture import load_mf4

        if name.lower().endswith(".mf4"):
            load_mf4()
        self.path = name
        cls = MESSAGE_WRITERS.get(os.path.splitext(name)[1].lower())
        if fd is None:
            self._w: Any = can.Logger(name)
        elif cls is not None and cls.__name__ == "MF4Writer":
            # asammdf reads back what it writes and wants a file with a name: the file
            # made for it, opened again through its descriptor (Linux's /proc/self/fd)
            with os.fdopen(fd, "wb"):
                self._w = cls(open(f"/proc/self/fd/{fd}", "w+b"))  # type: ignore[arg-type]  # noqa: SIM115
        elif cls is not None and issubclass(cls, BinaryIOMessageWriter):
            self._w = cls(os.fdopen(fd, "wb"))
        elif cls is not None and issubclass(cls, TextIOMessageWriter):
            self._w = cls(os.fdopen(fd, "w", encoding="utf-8", newline=""))
        else:
            os.close(fd)
            self._w = can.Logger(name)
        self.frames = 0

    def frames_in(self, payload: bytes) -> None:
        from rt_ctrl.drivers.capture import CAN_FRAME, unpack_frames

        for msg in unpack_frames(payload):
            self._w.on_message_received(msg)
        self.frames += len(payload) // CAN_FRAME.size

    def close(self) -> str | None:
        """Finish the file; what went wrong (frames seen but not in the file), or None."""
        import can

        self._w.stop()
        try:
            back = sum(1 for _ in can.LogReader(self.path))
        except Exception as exc:  # python-can's readers raise what their format gives
            return f"CAN log {self.path}: cannot be read back ({type(exc).__name__}: {exc})"
        if back != self.frames:
            return f"CAN log {self.path}: {self.frames} frames captured, {back} in the file"
        return None


def serve(
    stream: IO[bytes],
    out: str | IO[bytes] | None,
    can_log: str | None = None,
    own_signals: bool = False,
    can_log_fd: int | None = None,
) -> int:
    """Write ``out`` (and ``can_log``) from the frames on ``stream`` until END or its end.

    ``own_signals``: this process is the writer alone (SIGINT ignored: the controller
    decides when the record ends; SIGTERM finishes the file and exits)."""
    w = RecordFileWriter(out) if out is not None else None
    cl = _CanLog(can_log, can_log_fd) if can_log is not None else None
    stop = {"term": False}

    def on_term(*_: object) -> None:
        stop["term"] = True
        raise KeyboardInterrupt

    failed: list[str] = []

    def finish(summary: Any, complete: bool, note: str = "") -> None:
        if cl is not None:
            problem = cl.close()
            if problem is not None:
                failed.append(problem)
                print(f"record writer: {problem}", file=sys.stderr, flush=True)
        if w is not None:
            if note:
                w.event({"t_s": -1.0, "kind": "record", "text": note})
            if failed:
                w.event({"t_s": -1.0, "kind": "record", "text": failed[0]})
            w.end(summary, complete=complete)

    if own_signals or __name__ == "__main__":
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, on_term)
    try:
        while True:
            head = _read_exact(stream, FRAME_HEADER.size)
            payload = None
            if head is not None:
                kind, length = FRAME_HEADER.unpack(head)
                payload = _read_exact(stream, length)
            if payload is None:
                finish(None, False, "the controller closed the record without ending it (killed?)")
                return 0
            if kind == TICKS:
                if w is not None:
                    w.ticks(payload)
            elif kind == CAN:
                if cl is not None:
                    cl.frames_in(payload)
            elif kind == EVENT:
                if w is not None:
                    w.event(json.loads(payload))
            elif kind == META:
                if w is not None:
                    w.meta(json.loads(payload))
            elif kind == LAYOUT:
                if w is not None:
                    w.set_layout(TickLayout.from_json(json.loads(payload)))
            elif kind == END:
                finish(json.loads(payload), True)
                return 1 if failed else 0
            else:
                print(f"record writer: unknown frame kind {kind}", file=sys.stderr)
                finish(None, False, f"unknown frame kind {kind} from the controller")
                return 1
    except KeyboardInterrupt:
        finish(None, False, "the record writer was stopped (SIGTERM)")
        return 0 if stop["term"] else 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m rt_ctrl.record.writer",
        description="write a run record (MCAP) and a CAN log from frames on stdin",
    )
    p.add_argument("--record", metavar="PATH.mcap", help="a new file (refused if it exists)")
    p.add_argument("--can-log", metavar="PATH", help="a new file (refused if it exists)")
    p.add_argument("--record-fd", type=int, metavar="FD", help="the record, opened by the caller")
    p.add_argument("--can-log-fd", type=int, metavar="FD", help="the CAN log, opened by the caller")
    p.add_argument("--can-log-name", metavar="NAME", help="with --can-log-fd: its file name")
    args = p.parse_args(argv)
    if (args.record, args.can_log, args.record_fd, args.can_log_fd) == (None,) * 4:
        p.error("give --record, --can-log or both")
    try:
        record_fd = args.record_fd
        if args.record is not None:
            record_fd = create_new(args.record, "--record")
        can_fd, can_name = args.can_log_fd, args.can_log_name or ""
        if args.can_log is not None:
            can_fd, can_name = create_new(args.can_log, "--can-log"), args.can_log
    except OutputPathError as exc:
        print(f"record writer: {exc}", file=sys.stderr)
        return 2
    return serve_fds(sys.stdin.buffer, record_fd, can_fd, can_name)


def serve_fds(
    stream: IO[bytes], record_fd: int | None, can_fd: int | None, can_name: str, **kw: Any
) -> int:
    """:func:`serve` into files the caller created (:mod:`rt_ctrl.files`): descriptors,
    the record MCAP and the CAN log in python-can's format for ``can_name``'s extension."""
    can_log = can_name if can_fd is not None else None
    if record_fd is None:
        return serve(stream, None, can_log, can_log_fd=can_fd, **kw)
    with os.fdopen(record_fd, "wb") as fh:
        return serve(stream, fh, can_log, can_log_fd=can_fd, **kw)


if __name__ == "__main__":
    sys.exit(main())
