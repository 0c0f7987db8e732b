"""An in-process CAN bus as an explicit object: deterministic, no module globals.

``hub.bus()`` gives a python-can :class:`can.BusABC` endpoint whose ``send``
delivers the message to every *other* endpoint of the same hub, in the order
sent. ``hub.attach(handler)`` gives an endpoint that receives by having
``handler(msg)`` called at once, in the sender's thread: a virtual device
attached this way answers a SYNC before the sender's ``send`` returns, so a
single-threaded lockstep loop needs no thread and no wall-clock wait.

Delivery is breadth-first: a frame sent from inside a handler is queued and
delivered after the current frame has reached everyone, so the order of
frames on the hub is the order of ``send`` calls, as on a real bus.
(python-can's own ``virtual`` interface keeps its channels in a module-global
dict, which is why it is not used for the deterministic stack.)
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from typing import Final

import can

#: Final: compiled, a C static (a name imported from threading is a dict lookup per frame)
_get_ident: Final = threading.get_ident


class _Port:
    """The hub's side of one endpoint: all that sending and delivering a frame read.

    Not the endpoint itself: a python-can bus (:class:`HubBus` extends ``can.BusABC``)
    keeps its attributes in a dict, so each read is a lookup by name; compiled
    (:mod:`rt_ctrl.native`) this is a native class, whose fields are struct members.
    The lookups of a frame's path were a twentieth of the protocol stack's tick."""

    def __init__(self, hub: CanHub, handler: Callable[[can.Message], None] | None) -> None:
        self.hub = hub
        self.handler = handler
        self.queue: deque[can.Message] = deque()
        self.cond = threading.Condition()
        self.waiting = False
        self.shut = False
        self.frames_sent = 0


class HubBus(can.BusABC):
    """One endpoint of a :class:`CanHub`; frames it sends reach every other endpoint."""

    def __init__(
        self,
        hub: CanHub,
        handler: Callable[[can.Message], None] | None = None,
        channel: str = "hub",
    ) -> None:
        self._port = _Port(hub, handler)
        self._queue = self._port.queue
        self.channel_info = f"CanHub endpoint {channel}"
        super().__init__(channel=channel)
        self._can_protocol = can.CanProtocol.CAN_20

    @property
    def hub(self) -> CanHub:
        """The hub this endpoint is on."""
        return self._port.hub

    @property
    def handler(self) -> Callable[[can.Message], None] | None:
        """What receives this endpoint's frames (None: its queue, read with ``recv``)."""
        return self._port.handler

    @property
    def frames_sent(self) -> int:
        """Frames this endpoint has sent."""
        return self._port.frames_sent

    def set_handler(self, handler: Callable[[can.Message], None]) -> None:
        """Receive by ``handler(msg)`` from now on (an attached endpoint whose device is
        built after it: the device's own method, not a forwarding closure, each frame)."""
        if self._port.handler is None:
            raise ValueError("a queued endpoint (hub.bus) has no handler to replace")
        self._port.handler = handler

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        port = self._port
        if port.shut:
            raise can.CanOperationError("send on a shut-down hub endpoint")
        port.frames_sent += 1
        port.hub._deliver(port, msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        # Fast path of BusABC.recv for an unfiltered endpoint: the lockstep tick reads
        # a frame that is already queued, so skip the generic timing and filter loop.
        q = self._queue
        if self._filters is None:
            if q:
                return q.popleft()
            if timeout is not None and timeout <= 0.0:
                return None  # the driver's non-blocking drain, every tick
        return super().recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        q = self._queue
        if q:
            return q.popleft(), False
        if timeout is not None and timeout <= 0.0:
            return None, False
        port = self._port
        with port.cond:
            port.waiting = True
            try:
                if not q:
                    port.cond.wait(timeout)
            finally:
                port.waiting = False
            return (q.popleft() if q else None), False

    @property
    def pending(self) -> int:
        """Frames received and not yet read."""
        return len(self._queue)

    def shutdown(self) -> None:
        self._port.shut = True
        self._port.hub._detach(self._port)
        super().shutdown()

    def __del__(self) -> None:
        # An endpoint holds no OS resource: dropping it unclosed is harmless, so no warning.
        self._is_shutdown = True


class CanHub:
    """The in-process bus. Create endpoints with :meth:`bus` or :meth:`attach`."""

    def __init__(self) -> None:
        self._endpoints: list[_Port] = []
        self._lock = threading.Lock()
        self._pending: deque[tuple[_Port, can.Message]] = deque()
        self._dispatcher: int | None = None  # thread id of the delivering call
        self.frames = 0  #: frames carried so far

    def bus(self, channel: str = "hub") -> HubBus:
        """A queued endpoint (read with ``recv``), like any python-can bus."""
        ep = HubBus(self, None, channel)
        with self._lock:
            self._endpoints = [*self._endpoints, ep._port]  # copy on write: delivery iterates it
        return ep

    def attach(self, handler: Callable[[can.Message], None], channel: str = "device") -> HubBus:
        """An endpoint that receives by ``handler(msg)`` in the sender's thread."""
        ep = HubBus(self, handler, channel)
        with self._lock:
            self._endpoints = [*self._endpoints, ep._port]
        return ep

    def _detach(self, port: _Port) -> None:
        with self._lock:
            self._endpoints = [e for e in self._endpoints if e is not port]

    def _deliver(self, sender: _Port, msg: can.Message) -> None:
        if self._dispatcher == _get_ident():
            # sent from inside a handler: delivered by the outer call, after the current frame
            self._pending.append((sender, msg))
            return
        with self._lock:
            self._dispatcher = _get_ident()
            pending = self._pending
            try:
                while True:
                    self.frames += 1
                    for ep in self._endpoints:
                        if ep is not sender:  # the endpoint receives: its handler, or its queue
                            handler = ep.handler
                            if handler is not None:
                                handler(msg)
                            else:
                                ep.queue.append(msg)  # atomic; wake a reader only if one waits
                                if ep.waiting:
                                    with ep.cond:
                                        ep.cond.notify()
                    if not pending:
                        break
                    sender, msg = pending.popleft()
            finally:
                self._dispatcher = None
                pending.clear()
