"""The record's file sink: chunks piped to a writer process that writes the MCAP file.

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
import math
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

from rt_ctrl.files import create_new, replace_side_file, timestamped_new
from rt_ctrl.record.format import CAN, END, EVENT, FRAME_HEADER, LAYOUT, META, TICKS, TickLayout
from rt_ctrl.record.sinks import Sink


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
