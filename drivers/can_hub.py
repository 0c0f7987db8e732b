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
from threading import get_ident

import can


class HubBus(can.BusABC):
    """One endpoint of a :class:`CanHub`; frames it sends reach every other endpoint."""

    def __init__(
        self,
        hub: CanHub,
        handler: Callable[[can.Message], None] | None = None,
        channel: str = "hub",
    ) -> None:
        self._hub = hub
        self._handler = handler
        self._queue: deque[can.Message] = deque()
        self._cond = threading.Condition()
        self._waiting = False
        self.channel_info = f"CanHub endpoint {channel}"
        self.frames_sent = 0
        super().__init__(channel=channel)
        self._can_protocol = can.CanProtocol.CAN_20

    def set_handler(self, handler: Callable[[can.Message], None]) -> None:
        """Receive by ``handler(msg)`` from now on (an attached endpoint whose device is
        built after it: the device's own method, not a forwarding closure, each frame)."""
        if self._handler is None:
            raise ValueError("a queued endpoint (hub.bus) has no handler to replace")
        self._handler = handler

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._is_shutdown:
            raise can.CanOperationError("send on a shut-down hub endpoint")
        self.frames_sent += 1
        self._hub._deliver(self, msg)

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
        with self._cond:
            self._waiting = True
            try:
                if not q:
                    self._cond.wait(timeout)
            finally:
                self._waiting = False
            return (q.popleft() if q else None), False

    @property
    def pending(self) -> int:
        """Frames received and not yet read."""
        return len(self._queue)

    def shutdown(self) -> None:
        self._hub._detach(self)
        super().shutdown()

    def __del__(self) -> None:
        # An endpoint holds no OS resource: dropping it unclosed is harmless, so no warning.
        self._is_shutdown = True


class CanHub:
    """The in-process bus. Create endpoints with :meth:`bus` or :meth:`attach`."""

    def __init__(self) -> None:
        self._endpoints: list[HubBus] = []
        self._lock = threading.Lock()
        self._pending: deque[tuple[HubBus, can.Message]] = deque()
        self._dispatcher: int | None = None  # thread id of the delivering call
        self.frames = 0  #: frames carried so far

    def bus(self, channel: str = "hub") -> HubBus:
        """A queued endpoint (read with ``recv``), like any python-can bus."""
        ep = HubBus(self, None, channel)
        with self._lock:
            self._endpoints = [*self._endpoints, ep]  # copy on write: delivery iterates it
        return ep

    def attach(self, handler: Callable[[can.Message], None], channel: str = "device") -> HubBus:
        """An endpoint that receives by ``handler(msg)`` in the sender's thread."""
        ep = HubBus(self, handler, channel)
        with self._lock:
            self._endpoints = [*self._endpoints, ep]
        return ep

    def _detach(self, ep: HubBus) -> None:
        with self._lock:
            self._endpoints = [e for e in self._endpoints if e is not ep]

    def _deliver(self, sender: HubBus, msg: can.Message) -> None:
        if self._dispatcher == get_ident():
            # sent from inside a handler: delivered by the outer call, after the current frame
            self._pending.append((sender, msg))
            return
        with self._lock:
            self._dispatcher = get_ident()
            pending = self._pending
            try:
                while True:
                    self.frames += 1
                    for ep in self._endpoints:
                        if ep is not sender:  # the endpoint receives: its handler, or its queue
                            handler = ep._handler
                            if handler is not None:
                                handler(msg)
                            else:
                                ep._queue.append(msg)  # atomic; wake a reader only if one waits
                                if ep._waiting:
                                    with ep._cond:
                                        ep._cond.notify()
                    if not pending:
                        break
                    sender, msg = pending.popleft()
            finally:
                self._dispatcher = None
                pending.clear()
