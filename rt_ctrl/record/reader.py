"""Reading run records: the ticks as arrays, events, metadata; recovery of a cut file.

A record is the MCAP file of :mod:`rt_ctrl.record.writer`. :func:`read_record` reads
it sequentially, so a file cut short by a crash (no summary, no footer) reads up to
its last whole chunk; :func:`recover` writes that readable part out as a finished
file. :func:`record_info` is what ``rt-ctrl record info`` prints.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from mcap.exceptions import EndOfFile, McapError, RecordLengthLimitExceeded
from mcap.records import Channel, Footer, Message, Metadata
from mcap.stream_reader import CRCValidationError, StreamReader

from rt_ctrl.config import Config, parse_config
from rt_ctrl.errors import RtCtrlError
from rt_ctrl.files import atomic_output, write_via
from rt_ctrl.record.csv_table import write_ticks
from rt_ctrl.record.format import decode_ticks_cdr, unit_of
from rt_ctrl.record.recorder import (
    SAMPLE_MISSING,
    SAMPLE_REJECTED,
    TICK_DTYPE,
    TICK_FIELDS,
    TICK_NAMES,
)
from rt_ctrl.record.writer import RecordFileWriter

#: the largest MCAP record read [bytes]: chunks are 256 KiB (1 MiB in the first
#: records); a damaged length field must not make the reader allocate gigabytes
RECORD_SIZE_LIMIT = 64 << 20
#: what a damaged or cut file raises from mcap and its decompressors (zstd; lz4's
#: RuntimeError), from a length that overflows, or from json of a damaged record
_UNREADABLE = (
    McapError, EOFError, ValueError, struct.error, OSError, OverflowError, MemoryError,
    RuntimeError, zstandard.ZstdError,
)  # fmt: skip


def _why(exc: BaseException) -> str:
    """Why reading stopped, in the words a user can act on."""
    if isinstance(exc, CRCValidationError):
        return "a CRC does not match: the file is damaged there"
    if isinstance(exc, (zstandard.ZstdError, RuntimeError)):
        return "a chunk does not decompress: the file is damaged there"
    if isinstance(exc, (MemoryError, OverflowError, RecordLengthLimitExceeded)):
        return "a record length is implausible: the file is damaged there"
    if isinstance(exc, (EOFError, EndOfFile)):
        return "it ends in the middle of a record (cut by a crash?)"
    return f"{str(exc) or type(exc).__name__}: the file is damaged there"


class RecordError(RtCtrlError):
    """A record file cannot be read (not MCAP, not a record of rt-ctrl, unreadable)."""


@dataclass
class RunRecord:
    """What a record file holds."""

    path: Path
    meta: dict[str, str] = field(default_factory=dict)
    config: dict[str, Any] | None = None
    ticks: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=TICK_DTYPE))
    events: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, str] | None = None
    #: the file ended mid-way (a crash cut it); what was read is still valid
    truncated: bool = False
    #: why reading stopped early, if it did
    truncated_reason: str = ""

    @property
    def complete(self) -> bool:
        """The controller ended the record itself (not killed, not cut)."""
        return (
            not self.truncated
            and self.summary is not None
            and self.summary.get("complete") == "true"
        )

    def resolved_config(self) -> Config:
        """The run's configuration as the typed object (raises ConfigError if invalid)."""
        if self.config is None:
            raise RecordError(f"{self.path}: the record holds no configuration")
        return parse_config(self.config, f"{self.path} (recorded config)")

    def column(self, name: str) -> np.ndarray:
        return self.ticks[name]


def _decode_json_ticks(payloads: list[bytes]) -> np.ndarray:
    """/tick messages as JSON objects (the first records' encoding; still read)."""
    out = np.zeros(len(payloads), dtype=TICK_DTYPE)
    cols: dict[str, list[Any]] = {name: [] for name in TICK_NAMES}
    for p in payloads:
        d = json.loads(p)
        for name in TICK_NAMES:
            cols[name].append(d.get(name))
    for f in TICK_FIELDS:
        values = cols[f.name]
        if f.code == "d":
            out[f.name] = [math.nan if v is None else v for v in values]
        else:
            out[f.name] = [0 if v is None else v for v in values]
    return out


def read_record(path: str | Path) -> RunRecord:
    """Read a record file, whole or cut short (see :attr:`RunRecord.truncated`)."""
    path = Path(path)
    rec = RunRecord(path=path)
    try:
        fh = open(path, "rb")  # noqa: SIM115 - closed below, also on a cut file
    except OSError as exc:
        raise RecordError(f"{path}: cannot read: {exc.strerror or exc}") from None
    channels: dict[int, Channel] = {}
    ticks: list[bytes] = []
    tick_encoding = ""
    footer = False
    try:
        # CRCs: a damaged chunk or data section is an error, never ticks read wrong
        reader = StreamReader(fh, validate_crcs=True, record_size_limit=RECORD_SIZE_LIMIT)
        for r in reader.records:
            if isinstance(r, Channel):
                channels[r.id] = r
                if r.topic == "/tick":
                    if tick_encoding and r.message_encoding != tick_encoding:
                        raise RecordError(f"{path}: /tick channels of two encodings")
                    tick_encoding = r.message_encoding
            elif isinstance(r, Message):
                ch = channels.get(r.channel_id)
                topic = ch.topic if ch is not None else None
                if topic == "/tick":
                    ticks.append(r.data)
                elif topic == "/event":
                    rec.events.append(json.loads(r.data))
            elif isinstance(r, Metadata):
                if r.name == "rt_ctrl":
                    rec.meta = dict(r.metadata)
                elif r.name == "config":
                    rec.config = json.loads(r.metadata.get("json", "null"))
                elif r.name == "summary":
                    rec.summary = dict(r.metadata)
            elif isinstance(r, Footer):
                footer = True
    except _UNREADABLE as exc:
        if not ticks and not rec.meta:
            fh.close()
            raise RecordError(f"{path}: not a readable rt-ctrl record ({exc})") from None
        rec.truncated = True
        rec.truncated_reason = _why(exc)
    finally:
        fh.close()
    if not footer and not rec.truncated:
        rec.truncated = True
        rec.truncated_reason = "no footer"
    if not rec.meta and not ticks:
        raise RecordError(f"{path}: not an rt-ctrl record (no rt_ctrl metadata, no ticks)")
    rec.ticks = _decode_ticks(path, tick_encoding, ticks)
    return rec


def _decode_ticks(path: Path, encoding: str, payloads: list[bytes]) -> np.ndarray:
    if not payloads:
        return np.zeros(0, dtype=TICK_DTYPE)
    if encoding == "json":
        return _decode_json_ticks(payloads)
    if encoding != "cdr":
        raise RecordError(f"{path}: /tick messages encoded as {encoding!r}; expected 'cdr'")
    try:
        return decode_ticks_cdr(b"".join(payloads), len(payloads))
    except ValueError as exc:
        raise RecordError(f"{path}: {exc}") from None


def recover(src: str | Path, dst: str | Path) -> RunRecord:
    """Write the readable part of a (cut) record ``src`` as a finished record ``dst``."""
    rec = read_record(src)
    if Path(dst).resolve() == Path(src).resolve():
        raise RecordError(f"{dst}: recover into a new file, not over the record it reads")
    with atomic_output(dst, "record recover --out", binary=True) as fh:
        w = RecordFileWriter(fh)
        meta: dict[str, Any] = dict(rec.meta)
        if "start_unix_ns" in meta:
            meta["start_unix_ns"] = int(meta["start_unix_ns"])
        if "start_monotonic_s" in meta:
            meta["start_monotonic_s"] = float(meta["start_monotonic_s"])
        if rec.config is not None:
            meta["config"] = rec.config
        w.meta(meta)
        rows = rec.ticks.tobytes()  # TICK_DTYPE is TICK_STRUCT's layout
        events = sorted(rec.events, key=lambda e: e.get("t_s", 0.0))
        for ev in events:
            w.event(ev)
        w.ticks(rows)
        summary = dict(rec.summary or {})
        summary.pop("complete", None)
        summary["recovered_from"] = str(src)
        if rec.truncated:
            summary["recovered_reason"] = rec.truncated_reason
        w.end(summary, complete=rec.complete)
    return read_record(dst)


def config_differences(config: dict[str, Any] | None) -> list[tuple[str, Any, Any]]:
    """(key, recorded value, default) for every key where the record differs from defaults."""
    if config is None:
        return []
    default = dataclasses.asdict(Config())
    out: list[tuple[str, Any, Any]] = []

    def walk(rec: Any, dflt: Any, prefix: str) -> None:
        if isinstance(dflt, dict) and isinstance(rec, dict):
            for k in dflt:
                if k in rec:  # a key the record does not hold is not a difference
                    walk(rec[k], dflt[k], f"{prefix}{k}.")
            return
        if rec != dflt:
            out.append((prefix.rstrip("."), rec, dflt))

    walk(config, default, "")
    return out


def record_info(rec: RunRecord) -> dict[str, Any]:
    """Duration, ticks, lateness, samples, faults, config differences: ``rt-ctrl record info``."""
    t = rec.ticks
    n = len(t)
    period = float(np.median(np.diff(t["t_s"]))) if n > 1 else None
    skipped = int(t["k"][-1] - t["k"][0] + 1 - n) if n else 0
    faults = [e for e in rec.events if e.get("kind") == "fault"]
    late = t["late_s"] if n else np.zeros(0)
    return {
        "path": str(rec.path),
        "complete": rec.complete,
        "truncated": rec.truncated,
        "truncated_reason": rec.truncated_reason or None,
        "rt_ctrl_version": rec.meta.get("rt_ctrl_version"),
        "started_utc": rec.meta.get("start_utc"),
        "driver": rec.meta.get("driver_kind"),
        "clock": rec.meta.get("clock"),
        "ticks": n,
        "duration_s": float(t["t_s"][-1] - t["t_s"][0] + (period or 0.0)) if n else 0.0,
        "wall_s": float(t["wall_s"][-1] - t["wall_s"][0]) if n else 0.0,
        "period_s": period,
        "skipped_periods": skipped,
        "missing_samples": int(np.count_nonzero(t["sample"] == SAMPLE_MISSING)),
        "rejected_samples": int(np.count_nonzero(t["sample"] == SAMPLE_REJECTED)),
        "p99_late_us": float(np.percentile(late, 99) * 1e6) if n else 0.0,
        "max_late_us": float(late.max() * 1e6) if n else 0.0,
        "max_tick_run_us": float(t["run_s"].max() * 1e6) if n else 0.0,
        "fault": faults[0].get("text") if faults else None,
        "events": len(rec.events),
        "config_changes": [
            {"key": k, "value": v, "default": d} for k, v, d in config_differences(rec.config)
        ],
    }


def to_csv(rec: RunRecord, path: str | Path) -> None:
    """The ticks of a record as CSV (:func:`write_csv`)."""
    write_csv(rec.ticks, path)


def write_csv(t: np.ndarray, path: str | Path, what: str = "--csv") -> None:
    """Ticks as CSV, one column per field with its unit in the name (``q_rad``, ``u_nm``).

    Floats are written with ``repr`` (they read back bit for bit), NaN as ``nan``
    (:mod:`rt_ctrl.record.csv_table`, the one CSV writer).
    """
    write_ticks(path, TICK_NAMES, [t], what)


def require_mf4(path: str | Path) -> None:
    """Raise RecordError unless asammdf (the ``mf4`` extra) is installed."""
    if importlib.util.find_spec("asammdf") is None:
        raise RecordError(
            f"{path}: MF4 export needs the asammdf package (pip install 'rt-ctrl[mf4]')"
        )


def to_mf4(rec: RunRecord, path: str | Path) -> None:
    """The ticks of a record as ASAM MDF 4 (asammdf; ``pip install 'rt-ctrl[mf4]'``).

    One channel group whose master is the control time ``t_s`` [s]; every other field
    is a channel with its unit and meaning, values bit for bit. The file comment holds
    the record's metadata and summary."""
    require_mf4(path)
    from asammdf import MDF, Signal

    t = rec.ticks
    if not len(t):
        raise RecordError(f"{rec.path}: the record holds no ticks to export")
    times = t["t_s"].astype(np.float64)
    signals = [
        Signal(
            samples=np.ascontiguousarray(t[f.name]),
            timestamps=times,
            name=f.name,
            unit=unit_of(f),
            comment=f.doc,
        )
        for f in TICK_FIELDS
        if f.name != "t_s"
    ]
    mdf = MDF(version="4.10")
    mdf.header.comment = json.dumps({"rt_ctrl": rec.meta, "summary": rec.summary}, sort_keys=True)
    mdf.append(signals, comment=f"rt-ctrl ticks from {rec.path.name}")
    write_via(path, lambda name: mdf.save(name, overwrite=True), "--mf4")
    mdf.close()
