"""The driver interface: a small lifecycle around four abstract methods.

Lifecycle (as ros2_control's hardware interface)::

    CLOSED --open()--> INACTIVE --enable_step() until True--> ACTIVE
       ^                  |  ^                                   |
       +----close()-------+  +-----------disable()---------------+
                     any error in read/write --> FAULT (commands refused)

* INACTIVE: samples can be read, commands are refused.
* ACTIVE: ``write`` is allowed.
* ``read(t_s, timeout_s)`` starts the cycle of the tick at t_s (on CAN: sends
  SYNC) and waits, at most timeout_s, for that tick's sample.
* ``enable_step(t_s)`` decides from the sample of the same tick: it must follow a
  successful ``read(t_s)`` with the same t_s (the drive's state is only known
  from a fresh sample); called without one it raises DriverStateError and
  commands nothing.
* ``write(torque_nm)`` queues the command; the device applies it at the next
  sample instant (CiA 402 cyclic synchronous torque semantics). It does I/O only.
* ``disable()`` commands zero torque and leaves ACTIVE; ``close()`` disables
  first, then releases the link; both are safe to call any number of times.
* ``with driver:`` opens and always disables and closes on exit, error or not.

Errors: every exception out of a subclass method becomes a typed
:class:`~rt_ctrl.errors.DriverError` (an OS error or anything unexpected is a
:class:`~rt_ctrl.errors.DriverFaultError` naming it, with the original as
``__cause__``); whether it is transient is the error class's ``transient``
attribute. ``disable()`` and ``close()`` never raise: what goes wrong there is
logged and kept in :attr:`Driver.shutdown_errors`, for the loop's result.

Subclasses implement ``_open``, ``_read``, ``_write`` and ``_close``; they may
override ``_enable_step`` (default: enabled at once) and ``_disable``.
"""

from __future__ import annotations

import enum
import logging
import math
from abc import ABC, abstractmethod
from collections.abc import Callable

from rt_ctrl.errors import DriverError, DriverFaultError, DriverInitError, DriverStateError

try:  # mypyc's class options (mypy_extensions comes with mypy, the extra ``native``)
    from mypy_extensions import mypyc_attr
except ImportError:  # pure: the decorator does nothing

    def mypyc_attr(*_args: object, **_kwargs: object) -> Callable[[type], type]:  # type: ignore[misc]
        return lambda cls: cls


_log = logging.getLogger(__name__)
_NAN = math.nan


def typed_error(exc: BaseException, name: str, where: str) -> DriverError:
    """exc as a DriverError of device ``name``: an OS error is a lost link, anything else
    unexpected is named (drivers and sensors both classify through this)."""
    if isinstance(exc, DriverError):
        return exc
    if isinstance(exc, OSError):
        return DriverFaultError(f"{name}: link lost: {exc}")
    return DriverFaultError(f"{name}.{where}: unexpected {type(exc).__name__}: {exc}")


class DriverState(enum.Enum):
    CLOSED = "closed"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FAULT = "fault"


# the states the tick compares with, as module names: an enum member read through its
# class is a descriptor call in Python 3.11 (about 0.15-0.3 us), a module name is not
_CLOSED = DriverState.CLOSED
_ACTIVE = DriverState.ACTIVE


class Measurement:
    """One tick's sample: raw encoder ``counts`` (wrapping) taken at ``t_s`` [s].

    ``status`` is the device's status word where it has one (CiA 402), else 0;
    ``torque_nm`` the torque the drive reports applying [Nm] (CiA 402 0x6077), NaN
    where the device reports none. A driver owns one instance and updates it in
    place on every read, so the tick allocates nothing: it is valid until the next
    read (``copy()`` keeps it).
    """

    __slots__ = ("counts", "status", "t_s", "torque_nm")

    def __init__(
        self, counts: int = 0, t_s: float = 0.0, status: int = 0, torque_nm: float = math.nan
    ) -> None:
        self.counts = counts
        self.t_s = t_s
        self.status = status
        self.torque_nm = torque_nm

    def copy(self) -> Measurement:
        return Measurement(self.counts, self.t_s, self.status, self.torque_nm)

    def __repr__(self) -> str:
        return (
            f"Measurement(counts={self.counts}, t_s={self.t_s!r}, status=0x{self.status:04X}, "
            f"torque_nm={self.torque_nm!r})"
        )


@mypyc_attr(allow_interpreted_subclasses=True)  # every driver outside the compiled set
class Driver(ABC):
    """Base of every driver; see the module docstring for the lifecycle."""

    def __init__(self) -> None:
        self.state = DriverState.CLOSED
        self.last_error: DriverError | None = None
        #: what went wrong in disable() or close(), in order (kept, never raised)
        self.shutdown_errors: list[DriverError] = []
        self._armed = False  # True from open/enable until the next disable
        self._read_t = _NAN  # t_s of the last successful read (enable_step needs this tick's)
        #: ``on_event(kind, text)``: where the driver reports what happened (bring-up
        #: steps, EMCY, link trouble); the loop points it at the run record. Never
        #: called from the tick's normal path, only when something happens.
        self.on_event: Callable[[str, str], None] | None = None

    # ---------------------------------------------------------------- template methods

    def open(self) -> None:
        """Open the link and configure the device; ends INACTIVE."""
        if self.state is not DriverState.CLOSED:
            return
        try:
            self._open()
        except Exception as exc:
            err = self._typed(exc, "open")
            if not isinstance(err, DriverInitError):  # a failed open is never transient
                code = err.code
                err = DriverInitError(f"{type(self).__name__}.open: {err}")
                err.code = code  # the text above already shows it
            self.last_error = err
            self.state = DriverState.FAULT
            raise err from exc
        self.state = DriverState.INACTIVE
        self._armed = True  # the device's state is unknown until disabled once

    def enable_step(self, t_s: float) -> bool:
        """One bring-up step toward ACTIVE, once per tick after ``read(t_s)``; True once enabled.

        The step is decided from the sample of this tick: without a successful
        ``read`` at the same ``t_s`` [s] (none yet, or it failed) it raises
        DriverStateError and sends nothing.
        """
        if self.state is DriverState.ACTIVE:
            return True
        if self.state is not DriverState.INACTIVE:
            raise DriverStateError(f"cannot enable a driver that is {self.state.value}")
        if t_s != self._read_t:
            raise DriverStateError(
                f"enable_step(t_s={t_s!r}) without a read at that instant (last read: "
                f"{self._read_t!r}): call read(t_s) first in the same tick"
            )
        self._armed = True
        if self._guard(self._enable_step, t_s):
            self.state = DriverState.ACTIVE
            return True
        return False

    def read(self, t_s: float, timeout_s: float) -> Measurement:
        """The sample of the tick at t_s [s], waiting at most timeout_s [s] for it."""
        if self.state is _CLOSED:
            raise DriverStateError("read on a closed driver")
        try:
            m = self._read(t_s, timeout_s)
        except Exception as exc:
            raise self._failed(exc, "read") from exc
        self._read_t = t_s
        return m

    def write(self, torque_nm: float) -> None:
        """Queue the torque command [Nm] for the next sample instant (ACTIVE only)."""
        if self.state is not _ACTIVE:
            raise DriverStateError(f"torque command refused: driver is {self.state.value}")
        try:
            self._write(torque_nm)
        except Exception as exc:
            raise self._failed(exc, "write") from exc

    def disable(self) -> None:
        """Command zero torque and leave ACTIVE. Never raises; a repeat does nothing."""
        if self._armed and self.state is not DriverState.CLOSED:
            self._armed = False
            try:
                self._disable()
            except Exception as exc:  # the safe stop must not itself stop halfway
                self._shutdown_failed(exc, "disable")
        if self.state is DriverState.ACTIVE:
            self.state = DriverState.INACTIVE

    def close(self) -> None:
        """Disable, then release the link. Safe to call twice; never raises."""
        if self.state is DriverState.CLOSED:
            return
        self.disable()
        try:
            self._close()
        except Exception as exc:  # a bus that died with the rig must not hide the summary
            self._shutdown_failed(exc, "close")
        finally:
            self.state = DriverState.CLOSED

    def __enter__(self) -> Driver:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _event(self, kind: str, text: str) -> None:
        """Report an event (not from the tick's normal path): to ``on_event`` and the log."""
        _log.info("%s: %s", kind, text)
        if self.on_event is not None:
            self.on_event(kind, text)

    def _guard(self, fn, *args):
        try:
            return fn(*args)
        except Exception as exc:
            raise self._failed(exc, fn.__name__.lstrip("_")) from exc

    def _typed(self, exc: BaseException, where: str) -> DriverError:
        return typed_error(exc, type(self).__name__, where)

    def _failed(self, exc: BaseException, where: str = "read") -> DriverError:
        """Record a link error and classify it by its ``transient`` attribute.

        A transient error (a timeout, a malformed frame) leaves the state alone,
        for the firmware's safety layer to count. A device fault, a failed
        bring-up, an OS-level error (the adapter or port is gone) or any other
        exception is not transient: it puts the driver in FAULT, which refuses
        commands.
        """
        err = self._typed(exc, where)
        self.last_error = err
        if not err.transient:
            self.state = DriverState.FAULT
        return err

    def _shutdown_failed(self, exc: BaseException, where: str) -> None:
        err = self._typed(exc, where)
        if err is not exc:
            err.__cause__ = exc
        self.last_error = err
        self.shutdown_errors.append(err)
        _log.error("%s %s failed: %s", type(self).__name__, where, err)

    # ---------------------------------------------------------------- for subclasses

    @abstractmethod
    def _open(self) -> None: ...

    @abstractmethod
    def _read(self, t_s: float, timeout_s: float) -> Measurement: ...

    @abstractmethod
    def _write(self, torque_nm: float) -> None: ...

    @abstractmethod
    def _close(self) -> None: ...

    def _enable_step(self, t_s: float) -> bool:
        return True

    def _disable(self) -> None:
        self._write(0.0)
