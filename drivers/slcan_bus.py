"""python-can interface ``rtslcan``: python-can's ``slcan`` with I/O that keeps up at 1 kHz.

python-can's ``slcanBus`` reads its serial port one byte per ``read(1)`` call;
on this machine that costs about 9 us a byte, some 200 us for one TPDO line
(22 bytes), and it ``tcdrain``s after every line it writes. This subclass
changes ``_read`` (every waiting byte in one call, lines split from a buffer),
``_write`` (no drain) and ``_recv_internal``: received lines are parsed by
drivers/slcan_codec.py, the codec the adapter side (``sim-plant serve``) uses
too, so a garbled line is a typed :class:`~drivers.slcan_codec.SlcanError` (a
transient DriverIOError: one bad sample), never python-can's bare ValueError.
A BEL from the adapter (it refused a line we sent) is an SlcanError as well.
Everything else (the open and bitrate commands, the ``channel``/``bitrate``/
``tty_baudrate`` arguments) is python-can's own, so it talks to any SLCAN
adapter (CANable, USBtin, ...) as well as to ``sim-plant serve``. It is
registered as a python-can plugin in the entry point group ``can.interface``
(pyproject.toml): a config selects it with ``interface: rtslcan``.

It overrides private methods of python-can 4.x's slcanBus (``_read``,
``_write``, ``_recv_internal``); tests/test_slcan_bus.py runs it on pyserial's
``loop://`` port, so a python-can that changes them fails there first.
"""

from __future__ import annotations

import contextlib
import fcntl
import time
from typing import Any

from can import Message
from can.exceptions import CanInitializationError, CanOperationError, error_check
from can.interfaces.slcan import slcanBus

from rt_ctrl.drivers.rundir import exclusive, resolve
from rt_ctrl.drivers.slcan_codec import SlcanError, decode_line

_CR, _BEL = 0x0D, 0x07
#: A line longer than this without a terminator is garbage (the longest frame line,
#: an extended one with 8 data bytes, is 27 characters).
MAX_LINE = 64


class RtSlcanBus(slcanBus):
    """``slcanBus`` reading all waiting bytes at once, writing without ``tcdrain``,
    parsing with the project's SLCAN codec. ``lines_bad`` counts garbled lines,
    ``adapter_errors`` the BELs received."""

    lines_bad = 0
    adapter_errors = 0
    _locked = False
    _exclusive_fd: int | None = None

    def __init__(self, channel: Any, *args: Any, **kwargs: Any) -> None:
        # the rig's name "can": its pty's link in the per-user runtime directory
        super().__init__(resolve(channel) if isinstance(channel, str) else channel, *args, **kwargs)

    def _lock(self) -> None:
        """Hold an exclusive lock on the port before the first line goes out: a second
        client on one SLCAN port would close the channel and steal frames from the first.
        flock keeps out programs that ask for it; TIOCEXCL makes the device refuse
        every other open() (but root's)."""
        self._locked = True
        with contextlib.suppress(AttributeError, ValueError, OSError):
            fd = self.serialPortOrig.fileno()
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                self.serialPortOrig.close()
                raise CanInitializationError(
                    f"{self.serialPortOrig.port}: another program has this SLCAN port open "
                    "(two clients on one port steal each other's frames)"
                ) from None
            if exclusive(fd):
                self._exclusive_fd = fd

    def shutdown(self) -> None:
        fd, self._exclusive_fd = self._exclusive_fd, None
        if fd is not None:
            exclusive(fd, False)  # a pty outlives its client: let the next one open it
        super().shutdown()

    def _write(self, string: str) -> None:
        if not self._locked:
            self._lock()
        # python-can flushes (tcdrain) after every line: the caller would wait until the
        # adapter has taken the bytes. The kernel sends them in order anyway; do not wait.
        with error_check("Could not write to serial device"):
            self.serialPortOrig.write(string.encode() + self.LINE_TERMINATOR)

    def _read_line(self, timeout: float | None) -> bytes | None:
        """One line with its terminator (CR, or BEL for an error), or None by the timeout."""
        buf = self._buffer
        port = self.serialPortOrig
        deadline = None if timeout is None else time.monotonic() + timeout
        with error_check("Could not read from serial device"):
            while True:
                i = buf.find(_CR)
                j = buf.find(_BEL)
                if j >= 0 and (i < 0 or j < i):
                    i = j
                if i >= 0:
                    line = bytes(buf[: i + 1])
                    del buf[: i + 1]
                    return line
                if len(buf) > MAX_LINE:
                    break
                n = port.in_waiting
                if n:
                    buf += port.read(n)
                    continue
                if deadline is not None and time.monotonic() >= deadline:
                    return None
                # block for the next byte, at most the port's read timeout (1 ms by default)
                buf += port.read(1)
        # outside error_check, which would turn the typed error into a CanOperationError
        n = len(buf)
        buf.clear()  # resynchronise on the next terminator
        self.lines_bad += 1
        raise SlcanError("length", f"{n} bytes without a line terminator")

    def _read(self, timeout: float | None) -> str | None:
        # python-can's own commands (get_version, ...) read answers through this
        line = self._read_line(timeout)
        return None if line is None else line.decode("ascii", errors="replace")

    def recv(self, timeout: float | None = None) -> Message | None:
        # The driver drains without waiting twice a tick: answer "nothing" without
        # python-can's generic loop when no line is buffered and no byte waits.
        if timeout is not None and timeout <= 0.0 and not self._queue.qsize():
            buf = self._buffer
            if buf.find(_CR) < 0 and buf.find(_BEL) < 0:
                try:
                    waiting = self.serialPortOrig.in_waiting
                except Exception as exc:  # as python-can's error_check does, without its cost
                    raise CanOperationError("Could not read from serial device") from exc
                if not waiting:
                    return None
        return super().recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        if self._queue.qsize():  # lines python-can's get_version set aside
            raw: bytes | None = self._queue.get_nowait().encode("ascii", errors="replace")
        else:
            raw = self._read_line(timeout)
        if raw is None:
            return None, False
        if raw[-1] == _BEL:
            self.adapter_errors += 1
            raise SlcanError("adapter", "the adapter answered BEL: it refused a line sent to it")
        try:
            line = decode_line(raw.rstrip(b"\r"))
        except SlcanError:
            self.lines_bad += 1
            raise
        if line.kind != "frame":
            return None, False  # an OK (empty line) or an answer to a command
        msg = Message(
            arbitration_id=line.arbitration_id,
            is_extended_id=line.extended,
            timestamp=time.time(),
            is_remote_frame=line.remote,
            dlc=line.dlc,
            data=line.data,
        )
        return msg, False
