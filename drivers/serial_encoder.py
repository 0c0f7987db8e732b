"""Client of the serial absolute encoder (protocol: docs/protocol_encoder.md).

One transaction per tick: :meth:`SerialEncoderClient.request` sends the request
byte without waiting, :meth:`SerialEncoderClient.read_reply` collects the reply
by a deadline and returns the position in counts::

    position = multi_turn * counts_per_rev + single_turn     (multi_turn two's complement)

so counts increase with the angle and are negative below the encoder's zero.

Errors, all from rt_ctrl.errors so the firmware's safety layer can count them:
no complete reply by the deadline -> DriverTimeoutError; malformed reply (CRC,
echo, range) -> DriverIOError, after which the input is flushed so that the next
tick starts on a frame boundary; an alarm bit in the status byte ->
DriverFaultError with ``code`` = the status byte; a reply that echoes a
multi-turn reset the client did not send
(a request byte corrupted on the line into one the encoder executed) ->
DriverFaultError: the position reference itself may have changed.

Latency: on a USB-serial adapter the bytes of a reply wait in the adapter until
its latency timer expires (16 ms by default on FTDI chips). Polled every tick the
timer must be 1 ms, and even then a full-speed USB round trip takes about one to
two 1 ms USB frames, so 1 kHz is not guaranteed; see docs/protocol_encoder.md.
"""

from __future__ import annotations

import contextlib
import os
import time

from rt_ctrl.drivers.encoder_codec import (
    ALARM_MASK,
    REQUEST_ALARM_CLEAR,
    REQUEST_MULTI_TURN_RESET,
    REQUEST_POSITION,
    EncoderCodecError,
    EncoderReply,
    check_geometry,
    decode_reply,
    encode_request,
    status_text,
)
from rt_ctrl.drivers.rundir import exclusive, resolve
from rt_ctrl.drivers.serial_link import SerialPort
from rt_ctrl.errors import DriverFaultError, DriverInitError, DriverIOError, DriverTimeoutError

#: Requests that move the encoder's position reference, by what they do. (An alarm
#: clear does not: an alarm whose cause persists is raised again at once.)
_STATE_CHANGING = {REQUEST_MULTI_TURN_RESET: "a multi-turn reset"}


class SerialEncoderClient:
    """The controller's end of the encoder line; ``port`` is any :class:`SerialPort`.

    Counters: ``frames_ok``, ``frames_bad`` (malformed replies), ``timeouts``,
    ``alarms`` (replies with alarm bits), ``bytes_dropped`` (stale or garbage input
    discarded). ``last_reply`` is the last well-formed reply, alarm or not.
    """

    def __init__(
        self,
        port: SerialPort,
        counts_per_rev: int = 131072,
        single_turn_bits: int = 17,
        multi_turn_bits: int = 16,
    ) -> None:
        self._layout = check_geometry(counts_per_rev, single_turn_bits, multi_turn_bits)
        self.port = port
        self.counts_per_rev = counts_per_rev
        self.single_turn_bits = single_turn_bits
        self.multi_turn_bits = multi_turn_bits
        self._length = self._layout.length
        self._mt_half = 1 << (multi_turn_bits - 1)
        self._mt_span = 1 << multi_turn_bits
        self._buf = bytearray()
        self._pending: int | None = None  # request byte sent, reply not yet read
        self._port_timeout: float | None = getattr(port, "timeout", None)
        self._requests = {
            cmd: encode_request(cmd)
            for cmd in (REQUEST_POSITION, REQUEST_ALARM_CLEAR, REQUEST_MULTI_TURN_RESET)
        }
        self.closed = False
        self.latency_timer_ms: int | None = None  #: set by open_serial_encoder on a usb adapter
        #: the device's descriptor while it is held exclusive (TIOCEXCL), for close
        self.exclusive_fd: int | None = None
        self.last_reply: EncoderReply | None = None
        self.frames_ok = 0
        self.frames_bad = 0
        self.timeouts = 0
        self.alarms = 0
        self.bytes_dropped = 0

    # ---------------------------------------------------------------- transaction

    def request(self, cmd: int = REQUEST_POSITION) -> None:
        """Send a request byte (default: read position). Returns at once.

        Input still waiting (a reply that came too late for its tick, line noise)
        is dropped first, so the reply read next belongs to this request.
        """
        self._drop_input()
        self.port.write(self._requests[cmd])
        self._pending = cmd

    def read_reply(self, timeout_s: float) -> int:
        """The position [counts] of the reply to the last request, waiting at most timeout_s [s]."""
        if self._pending is None:
            raise DriverIOError("encoder: read_reply without a request")
        buf = self._buf
        need = self._length - len(buf)
        port = self.port
        if need > 0:
            # pyserial reconfigures the tty on every timeout change: set it only when it changes.
            if self._port_timeout != timeout_s:
                port.timeout = timeout_s
                self._port_timeout = timeout_s
            deadline = time.monotonic() + timeout_s
            while True:
                buf += port.read(need)
                need = self._length - len(buf)
                if need <= 0 or time.monotonic() >= deadline:
                    break
        if need > 0:
            self.timeouts += 1
            got = len(buf)
            self._pending = None
            self._drop_input()
            raise DriverTimeoutError(
                f"encoder: no reply within {timeout_s * 1e3:.3f} ms ({got} of {self._length} bytes)"
            )
        cmd = self._pending
        self._pending = None
        try:
            reply = decode_reply(buf, self.single_turn_bits)
            if reply.command != cmd:
                if reply.command in _STATE_CHANGING:
                    # the request byte was corrupted into a command the encoder executed:
                    # its position reference (multi-turn count, latched alarms) changed
                    self.frames_bad += 1
                    self._drop_input()
                    raise DriverFaultError(
                        f"encoder executed {_STATE_CHANGING[reply.command]} (0x"
                        f"{reply.command:02X}) that was not requested (request 0x{cmd:02X} "
                        "corrupted on the line): the position reference is lost",
                        reply.command,
                    )
                raise EncoderCodecError(
                    "command", f"reply echoes 0x{reply.command:02X}, request was 0x{cmd:02X}"
                )
            if reply.single_turn >= self.counts_per_rev:
                raise EncoderCodecError(
                    "single_turn", f"{reply.single_turn} >= counts_per_rev {self.counts_per_rev}"
                )
            if reply.multi_turn >= self._mt_span:
                raise EncoderCodecError(
                    "multi_turn", f"{reply.multi_turn} does not fit {self.multi_turn_bits} bits"
                )
        except EncoderCodecError:
            self.frames_bad += 1
            self._drop_input()  # resynchronise: the next request starts on a clean line
            raise
        buf.clear()
        self.last_reply = reply
        if reply.status & ALARM_MASK:
            self.alarms += 1
            raise DriverFaultError(f"encoder alarm: {status_text(reply.status)}", reply.status)
        self.frames_ok += 1
        mt = reply.multi_turn
        if mt >= self._mt_half:
            mt -= self._mt_span
        return mt * self.counts_per_rev + reply.single_turn

    def read_position(self, timeout_s: float) -> int:
        """request() then read_reply(timeout_s): one blocking transaction [counts]."""
        self.request()
        return self.read_reply(timeout_s)

    def clear_alarm(self, timeout_s: float) -> int:
        """Ask the encoder to clear its latched alarms; the position after clearing [counts].
        Raises DriverFaultError if an alarm persists."""
        self.request(REQUEST_ALARM_CLEAR)
        return self.read_reply(timeout_s)

    def reset_multi_turn(self, timeout_s: float) -> int:
        """Zero the encoder's multi-turn count; the position afterwards [counts]."""
        self.request(REQUEST_MULTI_TURN_RESET)
        return self.read_reply(timeout_s)

    # ---------------------------------------------------------------- housekeeping

    def _drop_input(self) -> None:
        n = len(self._buf)
        self._buf.clear()
        waiting = self.port.in_waiting
        if waiting:
            n += waiting
            self.port.reset_input_buffer()
        self.bytes_dropped += n

    def counters(self) -> dict[str, int]:
        """The frame counters, for logs and reports."""
        return {
            "frames_ok": self.frames_ok,
            "frames_bad": self.frames_bad,
            "timeouts": self.timeouts,
            "alarms": self.alarms,
            "bytes_dropped": self.bytes_dropped,
        }

    def close(self) -> None:
        """Close the port; safe to call twice."""
        if self.closed:
            return
        self.closed = True
        if self.exclusive_fd is not None:
            exclusive(self.exclusive_fd, False)  # a pty outlives us: the next client opens it
            self.exclusive_fd = None
        self.port.close()

    def __enter__(self) -> SerialEncoderClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------- opening a real port


def usb_latency_timer_ms(port_name: str) -> int | None:
    """The latency timer [ms] of a Linux usb-serial adapter (FTDI and alike), None if
    the port has none (a pty, a native UART) or it cannot be read.

    Set it to 1 as root: ``echo 1 > /sys/bus/usb-serial/devices/ttyUSB0/latency_timer``
    (or with a udev rule), since the default 16 ms holds every reply for 16 ms.
    """
    dev = os.path.basename(os.path.realpath(port_name))
    try:
        with open(f"/sys/bus/usb-serial/devices/{dev}/latency_timer") as f:
            return int(f.read().strip())
    except (OSError, ValueError):
        return None


def open_serial_encoder(
    port_name: str,
    baudrate: int,
    counts_per_rev: int = 131072,
    single_turn_bits: int = 17,
    multi_turn_bits: int = 16,
    timeout_s: float = 0.0,
    low_latency: bool = True,
) -> SerialEncoderClient:
    """Open ``port_name`` at ``baudrate`` 8N1, no flow control, exclusive (flock and
    TIOCEXCL), and return a client. ``encoder`` is the virtual rig's pty (its link in
    the per-user runtime directory).

    ``timeout_s`` is the initial read timeout (read_reply sets its own). With
    ``low_latency`` the tty's ASYNC_LOW_LATENCY flag is set where the driver has
    one (Linux), which ftdi_sio maps to a 1 ms latency timer; the timer actually in
    effect is in ``client.latency_timer_ms`` (None: not a usb-serial adapter).
    Raises DriverInitError if the port cannot be opened.
    """
    import serial  # here, so importing this module needs no serial hardware support

    port_name = resolve(port_name)  # the rig's name "encoder": its pty's link
    try:
        port = serial.Serial(
            port=port_name,
            baudrate=baudrate,
            bytesize=serial.EIGHTBITS,
            parity=serial.PARITY_NONE,
            stopbits=serial.STOPBITS_ONE,
            timeout=timeout_s,
            write_timeout=0.1,
            xonxoff=False,
            rtscts=False,
            dsrdtr=False,
            exclusive=True,
        )
    except (serial.SerialException, ValueError) as exc:
        raise DriverInitError(f"encoder: cannot open {port_name} at {baudrate} Bd: {exc}") from exc
    if low_latency and hasattr(port, "set_low_latency_mode"):
        # A pty or a UART without the flag has no latency to lower.
        with contextlib.suppress(ValueError, OSError):
            port.set_low_latency_mode(True)
    try:
        client = SerialEncoderClient(port, counts_per_rev, single_turn_bits, multi_turn_bits)
    except ValueError:
        port.close()
        raise
    client.latency_timer_ms = usb_latency_timer_ms(port_name)
    if exclusive(port.fileno()):  # no second program opens the device while we use it
        client.exclusive_fd = port.fileno()
    port.reset_input_buffer()
    return client
