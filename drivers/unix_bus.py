"""A shared virtual CAN bus across processes, on a Unix socket: python-can interface ``rtbus``.

``sim-plant serve`` hosts the bus (:class:`BusServer`): a SOCK_SEQPACKET socket in
the per-user runtime directory (drivers/rundir.py, mode 0700), so the bus stays on
this host and with this user: no network interface, no multicast group, no kernel
module, and the server refuses a peer of another uid (SO_PEERCRED). Every frame a
participant sends reaches every other participant, in the order the server took
them, as on a real bus: the virtual drive, the SLCAN pty's client and each python-can
client (``rt-ctrl run``, ``python -m can.viewer``, ``python -m can.logger``, a canopen
master) all at once::

    python -m can.viewer -i rtbus -c bus          # "bus": <runtime dir>/bus

Why a Unix socket and not the pty: a write on a pty reaches its reader through the
kernel's tty flip buffer, pushed by a kworker thread at normal priority, so a
SCHED_FIFO controller and rig still wait for that thread behind every CPU hog; a
datagram on a Unix socket wakes its reader directly from the writer's system call
(docs/lab.md, "Latency of the virtual rig's links", has the figures).

Frames are one datagram each (drivers/bus_codec.py). A participant that falls behind
gets its frames late, in order, from a backlog the server keeps for it (up to
:data:`BACKLOG_FRAMES`); one further behind loses frames (counted on the server,
``dropped``), and never stalls the bus; a malformed datagram is counted and dropped.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import socket
import struct
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from rt_ctrl.drivers import bus_codec as bc
from rt_ctrl.drivers.can_hub import CanHub, HubBus
from rt_ctrl.drivers.rundir import default_dir
from rt_ctrl.errors import DriverInitError

_encode, _decode = bc.encode, bc.decode
_CRED = struct.Struct("3i")  # struct ucred: pid, uid, gid


def bus_path(channel: str) -> str:
    """The socket of ``channel``: a path as it is, a bare name in the per-user runtime
    directory (``bus`` -> ``$XDG_RUNTIME_DIR/rt-ctrl/bus``)."""
    return channel if "/" in channel else str(default_dir() / channel)


def _flags(msg: can.Message) -> int:
    return (
        (bc.EXTENDED if msg.is_extended_id else 0)
        | (bc.REMOTE if msg.is_remote_frame else 0)
        | (bc.ERROR if msg.is_error_frame else 0)
        | (bc.FD if msg.is_fd else 0)
        | (bc.BRS if msg.bitrate_switch else 0)
        | (bc.ESI if msg.error_state_indicator else 0)
    )


def to_datagram(msg: can.Message) -> bytes:
    ts = msg.timestamp or time.time()
    return _encode(ts, msg.arbitration_id, msg.dlc, _flags(msg), bytes(msg.data))


def from_datagram(datagram: bytes, channel: str | None = None) -> can.Message:
    ts, arb, dlc, flags, data = _decode(datagram)
    return can.Message(
        timestamp=ts,
        arbitration_id=arb,
        is_extended_id=bool(flags & bc.EXTENDED),
        is_remote_frame=bool(flags & bc.REMOTE),
        is_error_frame=bool(flags & bc.ERROR),
        is_fd=bool(flags & bc.FD),
        bitrate_switch=bool(flags & bc.BRS),
        error_state_indicator=bool(flags & bc.ESI),
        dlc=dlc,
        data=data,
        channel=channel,
        is_rx=True,
    )


class UnixCanBus(can.BusABC):
    """A python-can bus on the server's socket. ``channel``: the socket's path, or a
    name in the per-user runtime directory (``bus``). ``bitrate`` and the other
    arguments of a real interface are accepted and ignored (the bus is virtual)."""

    def __init__(
        self,
        channel: str = "bus",
        receive_own_messages: bool = False,
        **kwargs: Any,
    ) -> None:
        path = bus_path(str(channel or "bus"))
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            sock.connect(path)
        except OSError as exc:
            sock.close()
            why = "no such socket" if exc.errno == errno.ENOENT else exc.strerror
            raise can.CanInitializationError(
                f"rtbus {path}: {why} (is the virtual rig running? sim-plant serve)"
            ) from None
        sock.setblocking(False)
        self._sock = sock
        self._fd = sock.fileno()
        self._own = receive_own_messages
        self._own_queue: list[can.Message] = []
        self.channel_info = f"rt-ctrl shared bus {path}"
        self.path = path
        self.frames_bad = 0
        super().__init__(channel=path, **kwargs)
        self._can_protocol = can.CanProtocol.CAN_FD

    def fileno(self) -> int:
        return self._fd

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        data = to_datagram(msg)
        try:
            self._sock.send(data)
        except BlockingIOError:
            # the server is behind: wait at most timeout for room, as a full tx queue would
            if timeout == 0.0 or not select.select([], [self._fd], [], timeout)[1]:
                raise can.CanOperationError("rtbus: transmit buffer full") from None
            self._sock.send(data)
        except OSError as exc:
            raise can.CanOperationError(f"rtbus: {exc.strerror or exc}") from exc
        if self._own:
            own = from_datagram(data, self.path)
            own.is_rx = False
            self._own_queue.append(own)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        # the driver drains without waiting twice a tick: one non-blocking recv
        if timeout is not None and timeout <= 0.0 and self._filters is None and not self._own:
            try:
                data = self._sock.recv(bc.MAX_DATAGRAM)
            except BlockingIOError:
                return None
            except OSError as exc:
                raise can.CanOperationError(f"rtbus: {exc.strerror or exc}") from exc
            return self._message(data)
        return super().recv(timeout)

    def _message(self, data: bytes) -> can.Message | None:
        if not data:
            raise can.CanOperationError("rtbus: the server closed the bus")
        try:
            return from_datagram(data, self.path)
        except bc.BusCodecError:
            self.frames_bad += 1
            return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._own_queue:
            return self._own_queue.pop(0), False
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                data = self._sock.recv(bc.MAX_DATAGRAM)
            except BlockingIOError:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0.0:
                    return None, False
                select.select([self._fd], [], [], left)
                continue
            except OSError as exc:
                raise can.CanOperationError(f"rtbus: {exc.strerror or exc}") from exc
            msg = self._message(data)
            if msg is not None:
                return msg, False

    def shutdown(self) -> None:
        if not self._is_shutdown:
            with contextlib.suppress(OSError):
                self._sock.close()
        super().shutdown()

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        path = bus_path("bus")
        return [{"interface": "rtbus", "channel": path}] if os.path.exists(path) else []


#: frames the server keeps for a participant that is behind [datagrams]: about two seconds
#: of the 1 kHz loop's traffic. The kernel's send buffer of a socket (net.core.wmem_default,
#: 208 KiB) holds only 278 frames, each charged with its buffer's overhead: tens of
#: milliseconds of the loop's traffic, less than a reader may stall on a loaded PC.
BACKLOG_FRAMES = 8192


class _Client:
    """One connected participant: its socket, its endpoint on the server's hub and the
    frames waiting for it while its socket is full."""

    __slots__ = ("backlog", "dropped", "endpoint", "pid", "sock")

    def __init__(self, sock: socket.socket, pid: int) -> None:
        self.sock = sock
        self.pid = pid
        self.dropped = 0
        self.endpoint: HubBus | None = None
        self.backlog: deque[bytes] = deque()


class BusServer:
    """The bus's server: a listening socket at ``path`` and a :class:`CanHub` behind it.

    In-process participants (the virtual drive, the SLCAN pty's bridge) are endpoints
    of :attr:`hub` (``hub.attach(handler)``); each socket client gets one too. The
    owner calls :meth:`service` with the descriptors ``select`` found ready
    (:meth:`fds`): it accepts, reads every waiting datagram and relays it. Nothing
    here blocks. ``on_event(dict)`` hears joins, leaves and refusals.
    """

    def __init__(
        self,
        path: str | Path,
        hub: CanHub | None = None,
        on_event: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        self.path = str(path)
        self.hub = hub if hub is not None else CanHub()
        self._on_event = on_event
        with contextlib.suppress(FileNotFoundError):
            # a socket left by a rig that died: the caller holds the directory's lock
            if not os.path.islink(self.path) and os.path.exists(self.path):
                os.unlink(self.path)
        self._listen = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            self._listen.bind(self.path)
        except OSError as exc:  # a path longer than sun_path (107 bytes), a read-only dir
            self._listen.close()
            raise DriverInitError(f"shared bus {self.path}: {exc.strerror or exc}") from None
        os.chmod(self.path, 0o600)
        self._listen.listen(16)
        self._listen.setblocking(False)
        self._clients: dict[int, _Client] = {}
        self.frames_bad = 0
        self.dropped = 0  #: frames a slow participant did not take
        self.refused = 0  #: connections of another user refused

    def fds(self) -> list[int]:
        """The descriptors to read: the listening socket and every participant's."""
        return [self._listen.fileno(), *self._clients]

    def fds_out(self) -> list[int]:
        """The participants with frames waiting: select them for writing."""
        return [fd for fd, c in self._clients.items() if c.backlog]

    def flush(self, ready: list[int]) -> None:
        """Send what waits for the participants whose sockets have room again."""
        for fd in ready:
            client = self._clients.get(fd)
            if client is not None:
                self._drain(client)

    def _drain(self, client: _Client) -> None:
        box, sock = client.backlog, client.sock
        while box:
            try:
                sock.send(box[0])
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                box.clear()  # gone: its hang-up is read next
                return
            box.popleft()

    @property
    def clients(self) -> int:
        return len(self._clients)

    def service(self, ready: list[int]) -> None:
        lfd = self._listen.fileno()
        for fd in ready:
            if fd == lfd:
                self._accept()
            else:
                client = self._clients.get(fd)
                if client is not None:
                    self._read(client)

    def _event(self, **ev: Any) -> None:
        if self._on_event is not None:
            self._on_event(ev)

    def _accept(self) -> None:
        while True:
            try:
                sock, _ = self._listen.accept()
            except (BlockingIOError, InterruptedError):
                return
            cred = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _CRED.size)
            pid, uid, _ = _CRED.unpack(cred)
            if uid not in (os.geteuid(), 0):
                self.refused += 1
                sock.close()
                self._event(event="bus_refused", pid=pid, uid=uid)
                continue
            sock.setblocking(False)
            client = _Client(sock, pid)
            client.endpoint = self.hub.attach(self._deliverer(client), channel=f"pid {pid}")
            self._clients[sock.fileno()] = client
            self._event(event="bus_join", pid=pid, clients=len(self._clients))

    def _read(self, client: _Client) -> None:
        sock, endpoint = client.sock, client.endpoint
        while endpoint is not None:
            try:
                data = sock.recv(bc.MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                data = b""
            if not data:
                self._leave(client)
                return
            try:
                msg = from_datagram(data)
            except bc.BusCodecError:
                self.frames_bad += 1
                continue
            endpoint.send(msg)

    def _deliverer(self, client: _Client) -> Callable[[can.Message], None]:
        return lambda msg: self._deliver(client, msg)

    def _deliver(self, client: _Client, msg: can.Message) -> None:
        data = to_datagram(msg)
        box = client.backlog
        if not box:
            try:
                client.sock.send(data)
                return
            except (BlockingIOError, InterruptedError):
                pass
            except OSError:
                return  # gone: its hang-up is read next
        if len(box) >= BACKLOG_FRAMES:  # this far behind: it loses frames, the bus goes on
            client.dropped += 1
            self.dropped += 1
            return
        box.append(data)

    def _leave(self, client: _Client) -> None:
        fd = client.sock.fileno()
        self._clients.pop(fd, None)
        if client.endpoint is not None:
            client.endpoint.shutdown()
        client.sock.close()
        self._event(event="bus_leave", pid=client.pid, dropped=client.dropped)

    def close(self) -> None:
        """Close every connection and remove the socket; safe twice."""
        for client in list(self._clients.values()):
            self._leave(client)
        if self._listen.fileno() >= 0:
            with contextlib.suppress(OSError):
                if os.path.exists(self.path) and not os.path.islink(self.path):
                    os.unlink(self.path)
            self._listen.close()
