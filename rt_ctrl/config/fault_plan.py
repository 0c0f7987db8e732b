"""A fault-injection plan as data: which fault, when, how often, with what parameters, which seed.

Pure and frozen, so a plan can sit in a run configuration (``inject:``), come
from ``sim-plant serve --inject KIND[:k=v,...]`` or be built in a test, and the
same plan with the same seed injects the same faults on every run. The virtual
rig executes it (:mod:`rt_ctrl.sim_plant.faults`); docs/faults.md lists the kinds.

Time base: ``tick`` counts the controller's SYNCs as the virtual drive sees them;
tick 0 is the first SYNC the drive answers in OPERATION ENABLED (the first control
tick of the loop), so ``start=300`` is 0.3 s into the control phase at 1 kHz.
A spec is active on ticks ``start .. start + duration - 1`` (``duration=0``: to the
end); in that window each opportunity (a frame, an encoder message, a tick) is hit
with probability ``rate``, at most ``count`` times (0: no limit).
"""

from __future__ import annotations

import enum
from collections.abc import Iterable
from dataclasses import dataclass

Value = int | float | str


class FaultKind(enum.Enum):
    """What is injected (the token before the colon in ``KIND:k=v,...``)."""

    ENC_BIT = "enc_bit"  #: bit errors on the encoder line
    ENC_DROP = "enc_drop"  #: bytes lost on the encoder line
    CAN_LOSE = "can_lose"  #: CAN frames lost
    CAN_DELAY = "can_delay"  #: CAN frames held back for ``periods`` ticks
    CAN_DUP = "can_dup"  #: CAN frames delivered ``1 + copies`` times
    CAN_GARBLE = "can_garble"  #: payload bits flipped and/or the DLC changed
    EXTRA_SYNC = "extra_sync"  #: a second SYNC producer: ``n`` extra SYNCs per hit
    SDO_WRITE = "sdo_write"  #: a second tool writes a drive object over SDO
    DRIVE_RESTART = "drive_restart"  #: the drive restarts (power cycle or NMT reset)
    RIG_DIES = "rig_dies"  #: the rig stops answering, exits or is killed
    CAN_REPLAY = "can_replay"  #: an old frame sent again right after the fresh one
    ENC_STUCK = "enc_stuck"  #: the encoder repeats one valid reading from ``start`` on
    ENC_OFFSET = "enc_offset"  #: the encoder's reading steps by ``counts`` from ``start`` on
    ENC_DRIFT = "enc_drift"  #: the encoder's reading drifts ``counts_per_tick`` a tick
    OBJ_CHANGE = "obj_change"  #: a drive object changes behind the bus (its service port)
    CTRL_DIES = "ctrl_dies"  #: the controller's frames stop reaching the drive (a crash)


_DIR_LINE = ("request", "reply", "both")
_DIR_CAN = ("to_drive", "from_drive", "both")
#: whose position reading an enc_* fault changes: the serial encoder's, or the drive's own
#: 0x6064 in its TPDO1 (a drive whose encoder input is wrong)
_SENSORS = ("encoder", "drive")

#: name -> (default, type or choices, min, max) for the keys every kind takes
COMMON: dict[str, tuple[Value | None, object, float | None, float | None]] = {
    "start": (1, int, 1, None),
    "start_s": (None, float, 0.0, None),
    "duration": (1, int, 0, None),
    "rate": (1.0, float, 0.0, 1.0),
    "count": (0, int, 0, None),
}

_COB = (-1, int, -1, 0x7FF)  # -1: any COB-ID

#: kind -> its own keys, as COMMON; a default of None means the key is required
PARAMS: dict[FaultKind, dict[str, tuple[Value | None, object, float | None, float | None]]] = {
    FaultKind.ENC_BIT: {
        "dir": ("request", _DIR_LINE, None, None),
        "mask": (0, int, 0, 0xFF),  # 0: flip ``bits`` random bits instead
        "bits": (1, int, 1, 64),
        "offset": (-1, int, -1, 255),  # -1: a random byte
    },
    FaultKind.ENC_DROP: {
        "dir": ("request", _DIR_LINE, None, None),
        "n": (1, int, 1, 255),
        "offset": (0, int, -1, 255),
    },
    FaultKind.CAN_LOSE: {"cob": _COB, "dir": ("both", _DIR_CAN, None, None)},
    FaultKind.CAN_DELAY: {
        "cob": _COB,
        "dir": ("both", _DIR_CAN, None, None),
        "periods": (1, int, 1, 100000),
    },
    FaultKind.CAN_DUP: {
        "cob": _COB,
        "dir": ("both", _DIR_CAN, None, None),
        "copies": (1, int, 1, 1000),
    },
    FaultKind.CAN_GARBLE: {
        "cob": _COB,
        "dir": ("both", _DIR_CAN, None, None),
        "bits": (1, int, 0, 64),
        "dlc": (-1, int, -1, 8),  # -1: keep the length
    },
    FaultKind.EXTRA_SYNC: {"n": (1, int, 1, 100000)},
    FaultKind.SDO_WRITE: {
        "index": (None, int, 0, 0xFFFF),
        "sub": (0, int, 0, 0xFF),
        "value": (None, int, -(1 << 31), (1 << 32) - 1),
        "size": (4, int, 1, 4),
        "node": (0, int, 0, 127),  # 0: the drive's own node id
    },
    FaultKind.DRIVE_RESTART: {"how": ("power", ("power", "reset_node", "reset_comm"), None, None)},
    FaultKind.RIG_DIES: {"how": ("hang", ("hang", "exit", "kill"), None, None)},
    FaultKind.CAN_REPLAY: {
        "cob": (0x181, int, 0, 0x7FF),
        "dir": ("from_drive", _DIR_CAN, None, None),
        "age": (20, int, 1, 10000),  # ticks: the frame of that many ticks ago
    },
    FaultKind.ENC_STUCK: {"sensor": ("encoder", _SENSORS, None, None)},
    FaultKind.ENC_OFFSET: {
        "counts": (None, int, -(1 << 31), (1 << 31) - 1),
        "sensor": ("encoder", _SENSORS, None, None),
    },
    FaultKind.ENC_DRIFT: {
        "counts_per_tick": (None, int, -(1 << 20), 1 << 20),
        "sensor": ("encoder", _SENSORS, None, None),
    },
    FaultKind.OBJ_CHANGE: {
        "index": (None, int, 0, 0xFFFF),
        "sub": (0, int, 0, 0xFF),
        "value": (None, int, -(1 << 31), (1 << 32) - 1),
    },
    FaultKind.CTRL_DIES: {},
}

#: kinds whose window is the whole run from ``start`` unless ``duration`` is given: a
#: persistent state, not one event (their default duration is 0)
PERSISTENT = frozenset({FaultKind.ENC_STUCK, FaultKind.ENC_OFFSET, FaultKind.ENC_DRIFT,
                        FaultKind.CTRL_DIES})  # fmt: skip


class FaultPlanError(ValueError):
    """A fault spec that cannot be used; the message says which key and what was expected."""


@dataclass(frozen=True)
class FaultSpec:
    """One fault: its kind, its window (ticks), rate, count and kind-specific parameters."""

    kind: FaultKind
    start: int = 1
    start_s: float | None = None
    duration: int = 1
    rate: float = 1.0
    count: int = 0
    params: tuple[tuple[str, Value], ...] = ()

    def __post_init__(self) -> None:
        given = dict(self.params)
        for key, value in given.items():
            if key not in PARAMS[self.kind]:
                known = ", ".join([*COMMON, *PARAMS[self.kind]])
                raise FaultPlanError(f"{self.kind.value}: unknown key {key!r} (known: {known})")
            _check(self.kind, key, PARAMS[self.kind][key], value)
        for key, spec in PARAMS[self.kind].items():
            if spec[0] is None and key not in given:
                raise FaultPlanError(f"{self.kind.value}: {key} is required")
        for key in COMMON:
            value = getattr(self, key)
            if value is not None:
                _check(self.kind, key, COMMON[key], value)
        if self.kind is FaultKind.SDO_WRITE:
            size, value = int(self.param("size")), int(self.param("value"))
            if size == 3:
                raise FaultPlanError("sdo_write: size: expected 1, 2 or 4 bytes, got 3")
            lo, hi = -(1 << (8 * size - 1)), (1 << (8 * size)) - 1
            if not lo <= value <= hi:
                raise FaultPlanError(f"sdo_write: value: expected {lo}..{hi} for size {size}")
        object.__setattr__(self, "params", tuple(sorted(given.items())))

    def param(self, key: str) -> Value:
        """The value of a kind-specific key (its default if not given)."""
        for k, v in self.params:
            if k == key:
                return v
        return PARAMS[self.kind][key][0]  # type: ignore[return-value]

    def text(self) -> str:
        """The canonical ``KIND:k=v,...`` form (parse_fault(spec.text()) == spec)."""
        parts = [f"start={self.start}" if self.start_s is None else f"start_s={self.start_s!r}"]
        if self.duration != 1:
            parts.append(f"duration={self.duration}")
        if self.rate != 1.0:
            parts.append(f"rate={self.rate!r}")
        if self.count:
            parts.append(f"count={self.count}")
        for k, v in self.params:
            hexed = k in ("cob", "index", "mask") and isinstance(v, int) and v >= 0
            parts.append(f"{k}={v:#x}" if hexed else f"{k}={v}")
        return f"{self.kind.value}:{','.join(parts)}"


@dataclass(frozen=True)
class FaultPlan:
    """The faults of a run and the seed of their random draws (each spec draws on its own)."""

    faults: tuple[FaultSpec, ...] = ()
    seed: int = 0

    def __bool__(self) -> bool:
        return bool(self.faults)


def _check(kind: FaultKind, key: str, spec: tuple, value: Value) -> None:
    _, tp, lo, hi = spec
    where = f"{kind.value}: {key}"
    if isinstance(tp, tuple):
        if value not in tp:
            raise FaultPlanError(f"{where}: expected one of {', '.join(tp)}, got {value!r}")
        return
    if tp is int and (isinstance(value, bool) or not isinstance(value, int)):
        raise FaultPlanError(f"{where}: expected an integer, got {value!r}")
    if tp is float and (isinstance(value, bool) or not isinstance(value, (int, float))):
        raise FaultPlanError(f"{where}: expected a number, got {value!r}")
    if value != value:  # NaN
        raise FaultPlanError(f"{where}: expected a number, got nan")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        rng = f"{lo:g}..{hi:g}" if hi is not None else f">= {lo:g}"
        raise FaultPlanError(f"{where}: expected {rng}, got {value!r}")


def _convert(kind: FaultKind, key: str, raw: str) -> Value:
    spec = COMMON.get(key) or PARAMS[kind].get(key)
    if spec is None:
        known = ", ".join([*COMMON, *PARAMS[kind]])
        raise FaultPlanError(f"{kind.value}: unknown key {key!r} (known: {known})")
    tp = spec[1]
    try:
        if tp is int:
            return int(raw, 0)
        if tp is float:
            return float(raw)
    except ValueError:
        what = "an integer (decimal or 0x hex)" if tp is int else "a number"
        raise FaultPlanError(f"{kind.value}: {key}: expected {what}, got {raw!r}") from None
    return raw


def parse_fault(text: str) -> FaultSpec:
    """One fault from ``KIND[:key=value,...]``, e.g. ``enc_bit:dir=request,mask=0x60,start=300``."""
    head, _, tail = text.strip().partition(":")
    try:
        kind = FaultKind(head.strip())
    except ValueError:
        kinds = ", ".join(k.value for k in FaultKind)
        raise FaultPlanError(f"unknown fault kind {head.strip()!r} (known: {kinds})") from None
    common: dict[str, Value] = {}
    params: dict[str, Value] = {}
    for item in filter(None, (p.strip() for p in tail.split(","))):
        key, eq, raw = item.partition("=")
        key = key.strip()
        if not eq:
            raise FaultPlanError(f"{kind.value}: expected key=value, got {item!r}")
        if key in common or key in params:
            raise FaultPlanError(f"{kind.value}: {key} given twice")
        value = _convert(kind, key, raw.strip())
        (common if key in COMMON else params)[key] = value
    if "start" in common and "start_s" in common:
        raise FaultPlanError(f"{kind.value}: give start or start_s, not both")
    if kind in PERSISTENT and "duration" not in common:
        common["duration"] = 0  # a state from start on, to the end of the run
    return FaultSpec(kind, params=tuple(params.items()), **common)  # type: ignore[arg-type]


def split_faults(text: str) -> list[str]:
    """The fault strings of a config value: separated by ``;`` or new lines."""
    return [p.strip() for p in text.replace("\n", ";").split(";") if p.strip()]


def parse_plan(texts: Iterable[str], seed: int = 0) -> FaultPlan:
    """A plan from fault strings (each as :func:`parse_fault`) and a seed."""
    return FaultPlan(tuple(parse_fault(t) for t in texts), seed)
