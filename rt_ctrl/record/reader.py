"""Reading run records: the ticks as arrays, events, metadata; recovery of a cut file.

A record is the MCAP file of :mod:`rt_ctrl.record.writer`. :func:`scan_record` reads
it sequentially and streams its ticks a batch at a time (:func:`read_record` keeps
them), so a file cut short by a crash (no summary, no footer) reads up to its last
whole chunk; :func:`recover` writes that readable part out as a finished file.
Every metadata record carries its own digest: one that does not match is left out
and named in :attr:`RunRecord.damaged` (a damaged configuration is never used, and
``recover`` never writes it into a clean-looking file). ``rt-ctrl record info`` and
``export`` are :mod:`rt_ctrl.record.info`.
"""

from __future__ import annotations

import json
import math
import os
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from mcap.exceptions import EndOfFile, McapError, RecordLengthLimitExceeded
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader

from rt_ctrl.config import Config, config_to_dict, parse_config
from rt_ctrl.errors import RtCtrlError
from rt_ctrl.files import atomic_output
from rt_ctrl.record.csv_table import write_ticks
from rt_ctrl.record.format import SEED_LAYOUT, TickLayout
from rt_ctrl.record.writer import DIGEST_KEY, RecordFileWriter, metadata_digest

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
    #: the rows' layout: the core fields and the control law's signals (from the file)
    layout: TickLayout = SEED_LAYOUT
    ticks: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=SEED_LAYOUT.dtype))
    events: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, str] | None = None
    #: the file ended mid-way (a crash cut it); what was read is still valid
    truncated: bool = False
    #: why reading stopped early, if it did
    truncated_reason: str = ""
    #: metadata found damaged (digest, or no digest and a failed CRC) and left out
    damaged: list[str] = field(default_factory=list)
    #: metadata records without a digest of their own (records of an older version)
    undigested: list[str] = field(default_factory=list)
    #: ticks read (also when they were streamed and not kept)
    tick_count: int = 0

    @property
    def complete(self) -> bool:
        """The controller ended the record itself (not killed, not cut, nothing damaged)."""
        return (
            not self.truncated
            and not self.damaged
            and self.summary is not None
            and self.summary.get("complete") == "true"
        )

    def resolved_config(self) -> Config:
        """The run's configuration as the typed object (raises ConfigError if invalid)."""
        if self.config is None:
            damage = next((d for d in self.damaged if d.startswith("config")), None)
            if damage is None and self.summary is not None:
                damage = self.summary.get("config_damaged")
            why = f": {damage}" if damage else ""
            raise RecordError(f"{self.path}: the record holds no usable configuration{why}")
        # what it ran with, as it is: a later version's rules for a new run's drive apply
        # to a new run, not to a replay
        return parse_config(self.config, f"{self.path} (recorded config)", deployment=False)

    def column(self, name: str) -> np.ndarray:
        return self.ticks[name]


def _decode_json_ticks(payloads: list[bytes]) -> np.ndarray:
    """/tick messages as JSON objects (the first records' encoding, the seed's law; still read)."""
    layout = SEED_LAYOUT
    out = np.zeros(len(payloads), dtype=layout.dtype)
    cols: dict[str, list[Any]] = {name: [] for name in layout.names}
    for p in payloads:
        d = json.loads(p)
        for name in layout.names:
            cols[name].append(d.get(name))
    for f in layout.fields:
        values = cols[f.name]
        if f.code == "d":
            out[f.name] = [math.nan if v is None else v for v in values]
        else:
            out[f.name] = [0 if v is None else v for v in values]
    return out


#: ticks decoded at once while a record is streamed (:func:`scan_record`): about 2 MB
TICK_BATCH = 1 << 14


def _verified(
    rec: RunRecord, name: str, data: dict[str, str], digest_expected: bool
) -> dict[str, str] | None:
    """A metadata record's entries if its digest holds (writer: ``digested``), else None.

    A record without a digest (written before digests) is taken as it is; the reader
    drops it later if the file's data CRC fails (:func:`_untrusted_undigested`)."""
    want = data.get(DIGEST_KEY)
    if want is None:
        if digest_expected:
            rec.damaged.append(f"{name}: its digest is missing (damaged): not used")
            return None
        rec.undigested.append(name)
        return data
    body = {k: v for k, v in data.items() if k != DIGEST_KEY}
    if metadata_digest(body) != want:
        rec.damaged.append(f"{name}: its digest does not match (damaged): not used")
        return None
    return body


#: why reading stopped that says nothing about the bytes read before (a crash's cut)
_CUT_REASONS = ("no footer", "it ends in the middle of a record (cut by a crash?)")


def _untrusted_undigested(rec: RunRecord, digests: bool) -> None:
    """Metadata without a digest: trusted only in an older record that reads clean or was
    merely cut short. In a file that has digests elsewhere, or one found damaged (a
    CRC, a chunk, a length), nothing says they are what was written: not used."""
    if not rec.undigested:
        return
    if not digests and (not rec.truncated or rec.truncated_reason in _CUT_REASONS):
        return
    for name in rec.undigested:
        rec.damaged.append(f"{name}: no digest of its own in a damaged file: not used")
        if name == "rt_ctrl":
            rec.meta = {}
        elif name == "config":
            rec.config = None
        elif name == "summary":
            rec.summary = None


def scan_record(
    path: str | Path,
    on_ticks: Callable[[np.ndarray], None] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> RunRecord:
    """Read a record file, whole or cut short, streaming its ticks (bounded memory).

    ``on_ticks(batch)`` gets the ticks in order, at most :data:`TICK_BATCH` at a time
    (a structured array of the record's layout, ``rec.layout``, set from the file's
    /tick schema before the first batch; the caller's to keep); the returned
    record holds everything else (metadata, config, events, summary, truncation,
    damage) and no ticks (``tick_count`` says how many were read). ``progress(bytes
    read, bytes in all)`` is called with each batch. A metadata record whose digest
    fails (or an undigested one in a file whose CRC fails) is left out and named in
    :attr:`RunRecord.damaged`: a damaged configuration is never used.
    """
    path = Path(path)
    rec = RunRecord(path=path)
    try:
        fh = open(path, "rb")  # noqa: SIM115 - closed below, also on a cut file
        total = os.fstat(fh.fileno()).st_size
    except OSError as exc:
        raise RecordError(f"{path}: cannot read: {exc.strerror or exc}") from None
    channels: dict[int, Channel] = {}
    schemas: dict[int, Schema] = {}
    pending: list[bytes] = []
    tick_encoding = ""
    footer = False
    digests = False  # a metadata record with a digest: this version writes them all

    def flush() -> None:
        if pending:
            batch = _decode_ticks(path, tick_encoding, rec.layout, pending)
            rec.tick_count += len(batch)
            pending.clear()
            if on_ticks is not None:
                on_ticks(batch)
        if progress is not None:
            progress(fh.tell(), total)

    try:
        # CRCs: a damaged chunk or data section is an error, never ticks read wrong
        reader = StreamReader(fh, validate_crcs=True, record_size_limit=RECORD_SIZE_LIMIT)
        for r in reader.records:
            if isinstance(r, Schema):
                schemas[r.id] = r
            elif isinstance(r, Channel):
                channels[r.id] = r
                if r.topic == "/tick":
                    if tick_encoding and r.message_encoding != tick_encoding:
                        raise RecordError(f"{path}: /tick channels of two encodings")
                    tick_encoding = r.message_encoding
                    rec.layout = _tick_layout(path, tick_encoding, schemas.get(r.schema_id))
            elif isinstance(r, Message):
                ch = channels.get(r.channel_id)
                topic = ch.topic if ch is not None else None
                if topic == "/tick":
                    pending.append(r.data)
                    if len(pending) >= TICK_BATCH:
                        flush()
                elif topic == "/event":
                    rec.events.append(json.loads(r.data))
            elif isinstance(r, Metadata):
                data = dict(r.metadata)
                digests = digests or DIGEST_KEY in data
                if r.name in ("rt_ctrl", "config", "summary"):
                    got = _verified(rec, r.name, data, digests)
                    if got is None:
                        continue
                    if r.name == "rt_ctrl":
                        rec.meta = got
                    elif r.name == "config":
                        rec.config = json.loads(got.get("json", "null"))
                    else:
                        rec.summary = got
            elif isinstance(r, Footer):
                footer = True
    except _UNREADABLE as exc:
        if not pending and not rec.tick_count and not rec.meta and not rec.damaged:
            fh.close()
            raise RecordError(f"{path}: not a readable rt-ctrl record ({exc})") from None
        rec.truncated = True
        rec.truncated_reason = _why(exc)
    except BaseException:
        fh.close()
        raise
    try:
        flush()
    finally:
        fh.close()
    if not footer and not rec.truncated:
        rec.truncated = True
        rec.truncated_reason = "no footer"
    _untrusted_undigested(rec, digests)
    if rec.summary is not None and rec.summary.get("recovered_damage"):
        rec.damaged.append(f"recovered from a damaged record: {rec.summary['recovered_damage']}")
    if not rec.meta and not rec.tick_count and not rec.damaged:
        raise RecordError(f"{path}: not an rt-ctrl record (no rt_ctrl metadata, no ticks)")
    return rec


def read_record(path: str | Path, progress: Callable[[int, int], None] | None = None) -> RunRecord:
    """Read a record file, whole or cut short (see :attr:`RunRecord.truncated`), with
    every tick in memory (:func:`scan_record` streams them instead)."""
    parts: list[np.ndarray] = []
    rec = scan_record(path, parts.append, progress)
    rec.ticks = np.concatenate(parts) if parts else np.zeros(0, dtype=rec.layout.dtype)
    return rec


def record_layout(path: str | Path) -> TickLayout:
    """The layout of a record's rows, read from its /tick schema (the first records only)."""
    path = Path(path)
    schemas: dict[int, Schema] = {}
    try:
        with open(path, "rb") as fh:
            reader = StreamReader(fh, validate_crcs=True, record_size_limit=RECORD_SIZE_LIMIT)
            for r in reader.records:
                if isinstance(r, Schema):
                    schemas[r.id] = r
                elif isinstance(r, Channel) and r.topic == "/tick":
                    return _tick_layout(path, r.message_encoding, schemas.get(r.schema_id))
                elif isinstance(r, Message):
                    break
    except OSError as exc:
        raise RecordError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except _UNREADABLE:
        pass
    return SEED_LAYOUT


def _tick_layout(path: Path, encoding: str, schema: Schema | None) -> TickLayout:
    """The rows' layout from the /tick schema in the file (the seed's for JSON ticks)."""
    if encoding != "cdr" or schema is None:
        return SEED_LAYOUT
    if schema.encoding != "ros2msg":
        raise RecordError(f"{path}: /tick schema encoded as {schema.encoding!r}; expected ros2msg")
    try:
        return TickLayout.from_ros2msg(schema.data.decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise RecordError(f"{path}: /tick schema: {exc}") from None


def _decode_ticks(
    path: Path, encoding: str, layout: TickLayout, payloads: list[bytes]
) -> np.ndarray:
    if not payloads:
        return np.zeros(0, dtype=layout.dtype)
    if encoding == "json":
        return _decode_json_ticks(payloads)
    if encoding != "cdr":
        raise RecordError(f"{path}: /tick messages encoded as {encoding!r}; expected 'cdr'")
    try:
        return layout.decode_cdr(b"".join(payloads), len(payloads))
    except ValueError as exc:
        raise RecordError(f"{path}: {exc}") from None


def recover(
    src: str | Path, dst: str | Path, progress: Callable[[int, int], None] | None = None
) -> RunRecord:
    """Write the readable part of a (cut) record ``src`` as a finished record ``dst``.

    Streamed (bounded memory). Damage is carried over, never laundered: metadata that
    was found damaged is left out (a damaged configuration is not written as if it
    were true), the new file's summary names what was damaged (``recovered_damage``,
    ``config_damaged``) and the new file is never marked complete unless ``src`` was.
    Returns the new file's record without its ticks (``tick_count`` says how many)."""
    if Path(dst).resolve() == Path(src).resolve():
        raise RecordError(f"{dst}: recover into a new file, not over the record it reads")
    head = scan_record(src)  # the metadata, the layout, the damage: before the ticks
    with atomic_output(dst, "record recover --out", binary=True) as fh:
        w = RecordFileWriter(fh, head.layout)
        meta: dict[str, Any] = dict(head.meta)
        if "start_unix_ns" in meta:
            meta["start_unix_ns"] = int(meta["start_unix_ns"])
        if "start_monotonic_s" in meta:
            meta["start_monotonic_s"] = float(meta["start_monotonic_s"])
        if head.config is not None:
            meta["config"] = head.config
        w.meta(meta)
        rec = scan_record(src, lambda batch: w.ticks(batch.tobytes()), progress)
        for ev in sorted(rec.events, key=lambda e: e.get("t_s", 0.0)):
            w.event(ev)
        summary = dict(rec.summary or {})
        summary.pop("complete", None)
        summary["recovered_from"] = str(src)
        if rec.truncated:
            summary["recovered_reason"] = rec.truncated_reason
        if rec.damaged:
            summary["recovered_damage"] = "; ".join(rec.damaged)
        config_damage = next((d for d in rec.damaged if d.startswith("config")), None)
        if config_damage is not None or (rec.config is None and "config_damaged" in summary):
            summary["config_damaged"] = config_damage or summary["config_damaged"]
        w.end(summary, complete=rec.complete)
    return scan_record(dst)


def config_differences(config: dict[str, Any] | None) -> list[tuple[str, Any, Any]]:
    """(key, recorded value, default) for every key where the record differs from defaults."""
    if config is None:
        return []
    default = config_to_dict(Config())
    out: list[tuple[str, Any, Any]] = []

    def walk(rec: Any, dflt: Any, prefix: str) -> None:
        if isinstance(rec, dict):
            dflt = dflt if isinstance(dflt, dict) else {}
            for k in rec:  # a key the record does not hold is not a difference
                walk(rec[k], dflt.get(k), f"{prefix}{k}.")
            return
        if rec != dflt:  # a law's own section has no default unless its law is the default's
            out.append((prefix.rstrip("."), rec, dflt))

    walk(config, default, "")
    return out


def to_csv(rec: RunRecord, path: str | Path) -> None:  # in memory: rt_ctrl.record.info streams
    """The ticks of a record as CSV (:func:`write_csv`)."""
    write_csv(rec.ticks, path)


def write_csv(t: np.ndarray, path: str | Path, what: str = "--csv") -> None:
    """Ticks as CSV, one column per field with its unit in the name (``q_rad``, ``u_nm``).

    Floats are written with ``repr`` (they read back bit for bit), NaN as ``nan``
    (:mod:`rt_ctrl.record.csv_table`, the one CSV writer).
    """
    write_ticks(path, t.dtype.names or (), [t], what)


def require_mf4(path: str | Path) -> None:
    """Raise RecordError unless asammdf (the ``mf4`` extra) is installed (and loaded)."""
    from rt_ctrl.drivers.capture import load_mf4

    if not load_mf4():
        raise RecordError(
            f"{path}: MF4 export needs the asammdf package (pip install 'rt-ctrl[mf4]')"
        )
