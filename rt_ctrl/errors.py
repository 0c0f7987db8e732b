"""The one exception tree of rt-ctrl.

Everything the project raises on purpose derives from :class:`RtCtrlError`, so a
CLI can catch one type and print one line. Protocol errors carry the protocol's
own code (an SDO abort code, an EMCY error code, an encoder alarm byte), in the
way canopen's ``SdoAbortedError`` does.

Whether a driver error is transient is decided here, once, by the class attribute
:attr:`DriverError.transient`: a transient error (a timeout, a malformed frame)
is one bad sample for the firmware's safety layer to count; any other driver
error is a device fault that latches at once. The driver base class and the
loop both read this attribute and nothing else.
"""

from __future__ import annotations


class RtCtrlError(Exception):
    """Base of every error raised by rt-ctrl on purpose."""


class ConfigError(RtCtrlError):
    """A configuration file or override is invalid.

    The message is one line: ``<file>: <key>: <problem>``, where the problem says
    what was expected and what was found.
    """

    def __init__(self, source: str, key: str, problem: str) -> None:
        self.source = source
        self.key = key
        self.problem = problem
        super().__init__(f"{source}: {key}: {problem}")


class DriverError(RtCtrlError):
    """A device link failed. ``code`` is the protocol's code where it has one.

    ``transient`` (class attribute): True if the link may recover on the next
    tick (count a bad sample), False if the run must stop (latch a fault).
    """

    transient: bool = False

    def __init__(self, message: str, code: int | None = None) -> None:
        self.code = code
        super().__init__(message if code is None else f"{message} (code 0x{code:X})")


class DriverInitError(DriverError):
    """Opening, configuring or enabling a device failed."""


class DriverIOError(DriverError):
    """A frame could not be sent, or what arrived was malformed."""

    transient = True


# The codecs' own errors live here, not beside their codecs, because those modules are
# compiled (rt_ctrl.native): mypyc lays out a subclass of an interpreted exception with
# its __dict__ where the base keeps its weak references (both at offset 72 on CPython
# 3.11, mypy 2.5), and the garbage collector then reads a dict as a weakref list and
# crashes. The codecs import them from here; their old names stay importable.
class CodecError(DriverIOError):
    """A frame is malformed. ``field`` names what was wrong (``"dlc"``, ``"ccs"``, ...)."""

    def __init__(self, field: str, message: str, code: int | None = None) -> None:
        self.field = field
        super().__init__(f"{field}: {message}", code)


class OdAccessError(DriverIOError):
    """An object dictionary access failed; ``code`` is the SDO abort code to answer."""


class DriverTimeoutError(DriverError):
    """A device did not answer before its deadline."""

    transient = True


class DriverFaultError(DriverError):
    """The device itself reports a fault (a CiA 402 fault, an encoder alarm)."""


class DriverStateError(DriverError):
    """A call that the driver's lifecycle state does not allow (write while inactive)."""


class RealtimeError(RtCtrlError):
    """A real-time setting asked for with ``loop.rt.require`` was refused by the OS.

    The message names each refused setting, why, and how to fix it.
    """


class HostError(RtCtrlError):
    """This PC cannot do what the configuration asks (a wall-clock loop it cannot hold).

    The message is one line: what was measured, what the configuration needs, which
    setting would fix it."""


class OutputPathError(ConfigError):
    """An output file cannot be created safely: something is at its path already (a file
    that must not be overwritten, a symbolic link), or its directory refuses it.

    ``source`` is the path, ``key`` what the file is (``--record``, ``--log``)."""


class RegistryError(RtCtrlError):
    """A law (or other plug-in) is unknown by its name, or its module cannot be loaded."""


class LawError(RtCtrlError):
    """A friction or control law cannot do what it was asked (a law the analysis does not
    cover, parameters it cannot take); the message names the law and why."""


class ExecutorError(RtCtrlError):
    """The workers of an analysis could not be had or were lost (a Dask scheduler that
    does not answer, workers of another rt-ctrl version); the message names it."""
