"""The run record: what every tick did, streamed to a file while the loop runs.

The loop packs one fixed-size binary row per tick (the run's
:class:`~rt_ctrl.record.format.TickLayout`: the core fields and the control law's
signals) into a preallocated chunk with ``struct.pack_into`` and hands each full chunk (0.1 s of
control time) to a sink; nothing in the tick formats text, compresses or waits on a
disk. :class:`ProcessSink` pipes the chunks to a writer process (a fork of the
controller, which starts in milliseconds; ``python -m rt_ctrl.record.writer`` when
the controller runs other threads) that turns them into an MCAP file (JSON messages on
the ``/tick`` and ``/event`` channels, the run's metadata and resolved config), so
the control process never holds the GIL for encoding or compression and a killed
controller still leaves a finished file: the writer sees the pipe close and writes
the summary and footer. :class:`MemorySink` keeps the chunks in memory for the
Python API and tests.

Wire format of the pipe (one writer, one reader): frames of ``<B I`` (kind, length)
and a payload; kind LAYOUT (first), META, EVENT and END carry UTF-8 JSON, TICKS
carries whole rows. See :mod:`rt_ctrl.record.writer`.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import keyword
import math
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from rt_ctrl.analysis.metrics import MetricsAccumulator
from rt_ctrl.control.safety import SAMPLE_GOOD, SAMPLE_MISSING, SAMPLE_REJECTED
from rt_ctrl.files import create_new, replace_side_file, timestamped_new
from rt_ctrl.record.format import (
    CAN,
    CHUNK_S,
    END,
    EVENT,
    FLAG_WRITE_FAILED,
    FRAME_HEADER,
    LAYOUT,
    LOCKSTEP_CHUNK_S,
    META,
    SEED_LAYOUT,
    TICKS,
    TickLayout,
)


def _frame(kind: int, payload: bytes) -> bytes:
    return FRAME_HEADER.pack(kind, len(payload)) + payload


def _json_bytes(obj: Any) -> bytes:
    return json.dumps(_finite(obj), sort_keys=True, allow_nan=False).encode()


def _finite(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


# --------------------------------------------------------------------------- sinks


class Sink:
    """Where whole chunks go. ``put_ticks`` gets a memoryview valid only during the call.

    ``layout`` is the rows' layout, set once before the first row (:meth:`set_layout`).
    """

    lost_rows = 0  #: rows the sink could not take (a run that lost some says so)
    layout: TickLayout = SEED_LAYOUT

    def set_layout(self, layout: TickLayout) -> None:
        self.layout = layout

    @property
    def error(self) -> str | None:
        """Why the sink lost rows, where it knows (a writer that died); else None."""
        return None

    def put_meta(self, meta: Mapping[str, Any]) -> None:
        pass

    def put_ticks(self, rows: memoryview) -> None:
        pass

    def put_event(self, event: Mapping[str, Any]) -> None:
        pass

    def put_can(self, frames: memoryview) -> None:
        pass

    def close(self, summary: Mapping[str, Any] | None = None) -> None:
        pass


class MemorySink(Sink):
    """Keeps everything in memory: the record as arrays for the Python API and tests."""

    def __init__(self) -> None:
        self.meta: dict[str, Any] = {}
        self.events: list[dict[str, Any]] = []
        self.summary: dict[str, Any] | None = None
        self._chunks: list[bytes] = []

    def put_meta(self, meta: Mapping[str, Any]) -> None:
        self.meta = dict(meta)

    def put_ticks(self, rows: memoryview) -> None:
        self._chunks.append(bytes(rows))

    def put_event(self, event: Mapping[str, Any]) -> None:
        self.events.append(dict(event))

    def close(self, summary: Mapping[str, Any] | None = None) -> None:
        self.summary = dict(summary) if summary is not None else None

    @property
    def ticks(self) -> np.ndarray:
        """Every row so far as a structured array (dtype: the layout's)."""
        return np.frombuffer(b"".join(self._chunks), dtype=self.layout.dtype)


class TeeSink(Sink):
    """Everything to several sinks (a file and memory, say); lost rows are the worst of them."""

    def __init__(self, sinks: list[Sink]) -> None:
        self.sinks = sinks

    @property
    def lost_rows(self) -> int:  # type: ignore[override]
        return max(s.lost_rows for s in self.sinks)

    @property
    def error(self) -> str | None:
        return next((s.error for s in self.sinks if s.error is not None), None)

    def set_layout(self, layout: TickLayout) -> None:
        self.layout = layout
        for s in self.sinks:
            s.set_layout(layout)

    def put_meta(self, meta: Mapping[str, Any]) -> None:
        for s in self.sinks:
            s.put_meta(meta)

    def put_ticks(self, rows: memoryview) -> None:
        for s in self.sinks:
            s.put_ticks(rows)

    def put_event(self, event: Mapping[str, Any]) -> None:
        for s in self.sinks:
            s.put_event(event)

    def put_can(self, frames: memoryview) -> None:
        for s in self.sinks:
            s.put_can(frames)

    def close(self, summary: Mapping[str, Any] | None = None) -> None:
        for s in self.sinks:
            s.close(summary)


class _WriterFiles:
    """The files of a writer process, created here (no-follow, exclusive) before it starts.

    The controller makes them, so a path that cannot be written (or a planted link)
    is refused before the run; the writer only writes the descriptors it is given.
    ``overwrite``: an existing record or CAN log (a regular file) is replaced, else
    refused. The ``.writer.log`` beside it is replaced if it is a regular file."""

    def __init__(
        self,
        record: Path | None,
        can_log: Path | None,
        overwrite: bool,
        record_dir: Path | None = None,
    ) -> None:
        self.record_fd: int | None = None
        self.can_fd: int | None = None
        self.can_name = str(can_log) if can_log is not None else ""
        make = replace_side_file if overwrite else create_new
        made: list[tuple[Path, int]] = []
        try:
            if record_dir is not None:
                record, self.record_fd = timestamped_new(record_dir, "run", ".mcap", "--record-dir")
                made.append((record, self.record_fd))
            elif record is not None:
                self.record_fd = make(record, "--record")
                made.append((record, self.record_fd))
            if can_log is not None:
                self.can_fd = make(can_log, "--can-log")
                made.append((can_log, self.can_fd))
            first = record if record is not None else can_log
            assert first is not None  # ProcessSink refuses neither
            self.log = first.with_name(first.name + ".writer.log")
            self.log_fd = replace_side_file(self.log, "the record writer's log")
        except BaseException:
            for path, fd in made:  # the files made here, and only those, go again
                _remove_if_same(path, fd)
                os.close(fd)
            raise
        self.record = record

    def fds(self) -> tuple[int, ...]:
        return tuple(fd for fd in (self.record_fd, self.can_fd) if fd is not None)

    def close(self) -> None:
        """The parent's copies, once the writer holds its own."""
        for fd in (*self.fds(), self.log_fd):
            with contextlib.suppress(OSError):
                os.close(fd)


def _remove_if_same(path: Path, fd: int) -> None:
    """Remove ``path`` if it is still the file open as ``fd`` (never another one put there)."""
    with contextlib.suppress(OSError):
        st, mine = os.lstat(path), os.fstat(fd)
        if (st.st_dev, st.st_ino) == (mine.st_dev, mine.st_ino):
            os.unlink(path)


class _Child:
    """The writer process: its stdin pipe, wait(timeout) -> exit status (killed past it)."""

    stdin: IO[bytes]

    def wait(self, timeout_s: float) -> int:
        raise NotImplementedError


class _SpawnedWriter(_Child):
    """``python -m rt_ctrl.record.writer`` (when the controller has threads: no fork)."""

    def __init__(self, files: _WriterFiles) -> None:
        args: list[str] = []
        if files.record_fd is not None:
            args += ["--record-fd", str(files.record_fd)]
        if files.can_fd is not None:
            args += ["--can-log-fd", str(files.can_fd), "--can-log-name", files.can_name]
        self._p = subprocess.Popen(
            [sys.executable, "-m", "rt_ctrl.record.writer", *args],
            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=files.log_fd,
            # a session of its own: a Ctrl-C to the controller's group must not kill it
            pass_fds=files.fds(), start_new_session=True,
        )  # fmt: skip
        files.close()
        self.stdin = self._p.stdin  # type: ignore[assignment]

    def wait(self, timeout_s: float) -> int:
        try:
            return self._p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self._p.kill()
            return self._p.wait()


class _ForkedWriter(_Child):
    """The writer as a fork of this process, in a session of its own."""

    def __init__(self, files: _WriterFiles) -> None:
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:  # the writer
            code = 1
            try:
                os.setsid()  # a Ctrl-C to the controller's group must not reach it
                os.close(w)
                os.dup2(files.log_fd, 2)
                # the log, also where the parent's sys.stderr was something else (pytest)
                sys.stderr = os.fdopen(2, "w", buffering=1, closefd=False)
                null = os.open(os.devnull, os.O_RDWR)
                os.dup2(null, 0)
                os.dup2(null, 1)
                # imported here, not in the controller: mcap and zstandard load on the
                # writer's core while the first chunks wait in the pipe
                from rt_ctrl.record.writer import serve_fds

                with os.fdopen(r, "rb") as stream:
                    code = serve_fds(
                        stream, files.record_fd, files.can_fd, files.can_name, own_signals=True
                    )
            except BaseException:
                import traceback

                traceback.print_exc()
            finally:
                os._exit(code)
        os.close(r)
        files.close()
        self.pid = pid
        self.stdin = os.fdopen(w, "wb")

    def wait(self, timeout_s: float) -> int:
        end = time.monotonic() + timeout_s
        pidfd = -1
        with contextlib.suppress(OSError, AttributeError):  # Linux 5.3+: woken at its exit
            pidfd = os.pidfd_open(self.pid)
        try:
            while True:
                done, status = os.waitpid(self.pid, os.WNOHANG)
                if done:
                    return os.waitstatus_to_exitcode(status)
                left = end - time.monotonic()
                if left <= 0:
                    os.kill(self.pid, signal.SIGKILL)
                    return os.waitstatus_to_exitcode(os.waitpid(self.pid, 0)[1])
                if pidfd >= 0:
                    select.select([pidfd], [], [], left)
                else:
                    time.sleep(0.001)
        finally:
            if pidfd >= 0:
                os.close(pidfd)


class ProgressSink(Sink):
    """Calls ``progress(rows so far, total_rows)`` at every chunk hand-over.

    The progress of a long lockstep run without a line in the tick: a chunk is 1 s
    of control time there. Keeps nothing."""

    def __init__(self, progress: Callable[[int, int], None], total_rows: int) -> None:
        self.progress = progress
        self.total_rows = total_rows
        self.rows = 0

    def put_ticks(self, rows: memoryview) -> None:
        self.rows += len(rows) // self.layout.struct.size
        self.progress(self.rows, self.total_rows)


def memory_of(sink: Sink) -> MemorySink | None:
    """The MemorySink that ``sink`` is or tees to, if any (where ``result.log`` reads)."""
    if isinstance(sink, MemorySink):
        return sink
    if isinstance(sink, TeeSink):
        return next((s for s in sink.sinks if isinstance(s, MemorySink)), None)
    return None


class ProcessSink(Sink):
    """Pipes chunks to ``python -m rt_ctrl.record.writer``, which writes the files.

    ``path`` is the MCAP record (or None), ``can_log`` a CAN capture in any format
    python-can writes, chosen by its extension (.blf, .asc, .log, .csv, .mf4; or None).

    The files are created here, before the writer starts (:class:`_WriterFiles`): an
    existing record or log is refused unless ``overwrite``, a symbolic link always.

    ``blocking=False`` (wall-clock runs): a chunk the pipe cannot take at once waits in
    a bounded outbox; past ``outbox_bytes`` it is dropped and counted in
    :attr:`lost_rows`, so a stalled disk can never stall the loop. ``blocking=True``
    (lockstep): the loop waits for the writer; nothing is ever dropped.
    """

    def __init__(
        self,
        path: str | Path | None,
        *,
        can_log: str | Path | None = None,
        blocking: bool = True,
        outbox_bytes: int = 8 << 20,
        overwrite: bool = False,
        record_dir: str | Path | None = None,
    ) -> None:
        if path is None and can_log is None and record_dir is None:
            raise ValueError("ProcessSink needs a record path, a CAN log path or both")
        self.blocking = blocking
        self._outbox = bytearray()
        self._outbox_max = outbox_bytes
        self.lost_rows = 0
        self.writer_error: str | None = None
        files = _WriterFiles(
            Path(path) if path is not None else None,
            Path(can_log) if can_log is not None else None,
            overwrite,
            Path(record_dir) if record_dir is not None else None,
        )
        #: the record file (with ``record_dir``: the name it was given), or None
        self.record_path = files.record
        self._log = files.log
        if threading.active_count() == 1:
            # fork: the writer starts in a few ms, with this process's imports; only with
            # one thread, since a fork copies no other thread and none of their locks
            self._proc: _Child = _ForkedWriter(files)
        else:
            self._proc = _SpawnedWriter(files)
        self._stdin: IO[bytes] = self._proc.stdin
        self._fd = self._stdin.fileno()
        with contextlib.suppress(OSError):
            fcntl.fcntl(self._fd, fcntl.F_SETPIPE_SZ, 1 << 20)  # 1 MiB: ~9 s at 1 kHz
        if not blocking:
            os.set_blocking(self._fd, False)

    @property
    def error(self) -> str | None:
        return self.writer_error

    def _send(self, frame: bytes | memoryview, rows: int = 0) -> None:
        if self.writer_error is not None:
            self.lost_rows += rows
            return
        if self.blocking:
            try:
                self._stdin.write(frame)
                self._stdin.flush()
            except OSError as exc:
                self._failed(exc, rows)
            return
        box = self._outbox
        if len(box) + len(frame) > self._outbox_max:
            self.lost_rows += rows
            return
        box += frame
        self._drain()

    def _drain(self) -> None:
        box = self._outbox
        while box:
            try:
                n = os.write(self._fd, box)
            except BlockingIOError:
                return
            except OSError as exc:
                self._failed(exc, 0)
                return
            del box[:n]

    def _failed(self, exc: OSError, rows: int) -> None:
        self.writer_error = f"record writer gone: {exc.strerror or exc}"
        self.lost_rows += rows

    def set_layout(self, layout: TickLayout) -> None:
        self.layout = layout
        self._send(_frame(LAYOUT, _json_bytes(layout.to_json())))

    def put_meta(self, meta: Mapping[str, Any]) -> None:
        self._send(_frame(META, _json_bytes(meta)))

    def put_ticks(self, rows: memoryview) -> None:
        self._send(FRAME_HEADER.pack(TICKS, len(rows)) + rows, len(rows) // self.layout.struct.size)

    def put_event(self, event: Mapping[str, Any]) -> None:
        self._send(_frame(EVENT, _json_bytes(event)))

    def put_can(self, frames: memoryview) -> None:
        self._send(FRAME_HEADER.pack(CAN, len(frames)) + frames)

    def close(self, summary: Mapping[str, Any] | None = None) -> None:
        """Send the summary, let the writer finish the file and wait for it."""
        if self._stdin.closed:
            return
        os.set_blocking(self._fd, True)
        self.blocking = True
        if self._outbox:
            try:
                self._stdin.write(self._outbox)
            except OSError as exc:
                self._failed(exc, 0)
            self._outbox.clear()
        self._send(_frame(END, _json_bytes(summary or {})))
        with contextlib.suppress(OSError):
            self._stdin.close()
        code = self._proc.wait(timeout_s=120.0)
        log = self._log
        if code != 0:  # its own last words say more than the broken pipe it left
            tail = log.read_text(errors="replace").strip().splitlines()[-1:] if log.exists() else []
            self.writer_error = f"record writer exited with {code}" + (
                f": {tail[0]}" if tail else ""
            )
        if code == 0 and log.is_file() and not log.is_symlink() and log.stat().st_size == 0:
            log.unlink()


# --------------------------------------------------------------------------- the recorder


class Recorder:
    """The loop's side of the record: one packed row per tick, whole chunks to the sink.

    ``tick(...)`` is the hot path: one ``pack_into`` into a preallocated chunk and a
    few float comparisons for the running statistics the summary needs (about 0.5 us
    in all); every ``chunk_s`` of control time (:data:`CHUNK_S` in a wall-clock run,
    :data:`LOCKSTEP_CHUNK_S` in lockstep) the chunk goes to the sink in one call. The
    last ``tail_s`` of control time stays in a ring of chunks (:meth:`tail`), so the
    summary of an 8-hour run needs no more memory than a minute's. Events (rare) go
    straight to the sink.

    Running statistics (from the first tick on): ``peak_error_rad`` (max |q_ref - q|),
    ``t_outside_s`` (the last control time at which |q_ref - q| exceeded
    ``band_rad``; None if never), ``t_after_outside_s`` (the time of the tick after
    that one; None while the last tick was outside), ``t_first_s``, ``rows``; and
    ``metrics``, if given, the scorecard's metrics (:mod:`rt_ctrl.analysis.metrics`),
    fed a whole chunk at each hand-over (numpy on the chunk, nothing in the tick).
    """

    def __init__(
        self,
        sink: Sink,
        period_s: float,
        *,
        layout: TickLayout = SEED_LAYOUT,
        band_rad: float = 0.0,
        tail_s: float = 0.5,
        chunk_s: float = CHUNK_S,
        metrics: MetricsAccumulator | None = None,
    ) -> None:
        self.sink = sink
        self.metrics = metrics
        self.layout = layout
        sink.set_layout(layout)
        self.period_s = period_s
        self.chunk_rows = max(1, round(chunk_s / period_s))
        size = layout.struct.size
        n_tail = max(1, math.ceil(tail_s / (self.chunk_rows * period_s))) + 1
        self._ring = [bytearray(self.chunk_rows * size) for _ in range(n_tail)]
        self._ring_fill = [0] * n_tail
        self._slot = 0
        self._buf = self._ring[0]
        self._pack = layout.struct.pack_into
        self._size = size
        self._n = 0
        self.rows = 0  #: rows recorded so far
        self.band_rad = band_rad
        self.tail_s = tail_s
        self.peak_error_rad = 0.0
        self.t_outside_s: float | None = None
        self.t_after_outside_s: float | None = None
        self.t_first_s: float | None = None
        self._tick_with_signals = _TICK_WITH_SIGNALS(self, None)

    def ticker(self, source: object, attrs: Sequence[str]) -> Callable[..., None]:
        """The per-tick function of a run whose law is ``source``: :meth:`tick` without its
        ``signals`` argument, the law's signals read from ``source``'s attributes ``attrs``
        (the layout's signal order). Generated for these attributes, as namedtuple and
        dataclasses generate their methods: the row is packed in one call with no
        argument tuple built and unpacked (that cost a tenth of a resting tick)."""
        if len(attrs) != len(self.layout.signal_names):
            raise ValueError(
                f"{len(attrs)} signal attributes for the layout's {self.layout.signal_names}"
            )
        for a in attrs:
            if not a.isidentifier() or keyword.iskeyword(a):
                raise ValueError(f"a signal attribute must be a plain name, got {a!r}")
        return _tick_factory("".join(f", src.{a}" for a in attrs), "")(self, source)

    def tick(
        self,
        k: int,
        t_s: float,
        wall_s: float,
        late_s: float,
        run_s: float,
        raw_counts: int,
        counts: int,
        sample: int,
        flags: int,
        q: float,
        q_ref: float,
        u: float,
        statusword: int,
        torque_actual_nm: float,
        fault: int,
        signals: tuple[float, ...],
    ) -> None:
        """One row: the core fields in :data:`~rt_ctrl.record.format.CORE_FIELDS`' order,
        then the law's ``signals`` in the layout's order (the loop uses :meth:`ticker`)."""
        self._tick_with_signals(
            k, t_s, wall_s, late_s, run_s, raw_counts, counts, sample, flags, q, q_ref, u,
            statusword, torque_actual_nm, fault, signals,
        )  # fmt: skip

    def _hand_over(self, n: int) -> None:
        slot = self._slot
        self._ring_fill[slot] = n
        self.sink.put_ticks(memoryview(self._buf)[: n * self._size])
        if self.metrics is not None:
            self.metrics.update(np.frombuffer(self._buf, dtype=self.layout.dtype, count=n))
        slot = (slot + 1) % len(self._ring)
        self._slot = slot
        self._buf = self._ring[slot]
        self._ring_fill[slot] = 0

    def flush(self) -> None:
        """Hand the partial chunk to the sink (at the end, or before a long pause)."""
        if self._n:
            self._hand_over(self._n)
            self._n = 0

    def tail(self) -> np.ndarray:
        """The rows of (at least) the last ``tail_s`` of control time, oldest first."""
        parts = []
        k = len(self._ring)
        for i in range(1, k + 1):  # the slot after the current one is the oldest
            slot = (self._slot + i) % k
            n = self._n if slot == self._slot else self._ring_fill[slot]
            if n:
                parts.append(bytes(self._ring[slot][: n * self._size]))
        return np.frombuffer(b"".join(parts), dtype=self.layout.dtype)

    def event(self, t_s: float, kind: str, text: str, **extra: Any) -> None:
        self.sink.put_event({"t_s": t_s, "kind": kind, "text": text, **extra})

    def close(self, summary: Mapping[str, Any] | None = None) -> None:
        self.flush()
        self.sink.close(summary)


# The one body of a tick, generated for a run's signals (Recorder.ticker) and for a
# tuple of them (Recorder.tick): a factory of the tick over ``self`` and ``src``, the
# object whose attributes are the signals (closure variables: the fastest lookups).
_TICK_SOURCE = """
def factory(self, src):
    def tick(k, t_s, wall_s, late_s, run_s, raw_counts, counts, sample, flags, q, q_ref,
             u, statusword, torque_actual_nm, fault{extra_args}):
        n = self._n
        self._pack(self._buf, n * self._size, k, t_s, wall_s, late_s, run_s, raw_counts,
                   counts, sample, flags, q, q_ref, u, statusword, torque_actual_nm,
                   fault{signals})
        e = q_ref - q
        if e < 0.0:
            e = -e
        if e > self.peak_error_rad:
            self.peak_error_rad = e
        if e > self.band_rad:
            self.t_outside_s = t_s
            self.t_after_outside_s = None
        elif self.t_after_outside_s is None:
            self.t_after_outside_s = t_s
        if not self.rows:
            self.t_first_s = t_s
        n += 1
        self.rows += 1
        if n == self.chunk_rows:
            self._hand_over(n)
            n = 0
        self._n = n
    return tick
"""


def _tick_factory(signals: str, extra_args: str) -> Callable[..., Callable[..., None]]:
    ns: dict[str, Any] = {}
    exec(_TICK_SOURCE.format(signals=signals, extra_args=extra_args), ns)
    return ns["factory"]


_TICK_WITH_SIGNALS = _tick_factory(", *signals", ", signals")


__all__ = [
    "CHUNK_S",
    "FLAG_WRITE_FAILED",
    "LOCKSTEP_CHUNK_S",
    "SAMPLE_GOOD",
    "SAMPLE_MISSING",
    "SAMPLE_REJECTED",
    "SEED_LAYOUT",
    "MemorySink",
    "ProcessSink",
    "ProgressSink",
    "Recorder",
    "Sink",
    "TeeSink",
    "TickLayout",
    "memory_of",
]
