"""Where the record's chunks go: the sink interface and the sinks that stay in this process.

A :class:`Sink` takes whole chunks of packed rows (the run's
:class:`~rt_ctrl.record.format.TickLayout`), the metadata, events, CAN frames and the
summary. :class:`MemorySink` keeps them as arrays (the Python API, tests),
:class:`TeeSink` hands them to several sinks, :class:`ProgressSink` reports progress
per chunk. The file sink is :class:`~rt_ctrl.record.process_sink.ProcessSink`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from rt_ctrl.record.format import SEED_LAYOUT, TickLayout


class Sink:
    """Where whole chunks go. ``put_ticks`` gets a memoryview valid only during the call.

    ``layout`` is the rows' layout, set once before the first row (:meth:`set_layout`).
    """

    lost_rows = 0  #: rows the sink could not take (a run that lost some says so)
    layout: TickLayout = SEED_LAYOUT

    def set_layout(self, layout: TickLayout) -> None:
        self.layout = layout

    @property
    def error(self) -> str | None:
        """Why the sink lost rows, where it knows (a writer that died); else None."""
        return None

    def put_meta(self, meta: Mapping[str, Any]) -> None:
        pass

    def put_ticks(self, rows: memoryview) -> None:
        pass

    def put_event(self, event: Mapping[str, Any]) -> None:
        pass

    def put_can(self, frames: memoryview) -> None:
        pass

    def close(self, summary: Mapping[str, Any] | None = None) -> None:
        pass


class MemorySink(Sink):
    """Keeps everything in memory: the record as arrays for the Python API and tests."""

    def __init__(self) -> None:
        self.meta: dict[str, Any] = {}
        self.events: list[dict[str, Any]] = []
        self.summary: dict[str, Any] | None = None
        self._chunks: list[bytes] = []

    def put_meta(self, meta: Mapping[str, Any]) -> None:
        self.meta = dict(meta)

    def put_ticks(self, rows: memoryview) -> None:
        self._chunks.append(bytes(rows))

    def put_event(self, event: Mapping[str, Any]) -> None:
        self.events.append(dict(event))

    def close(self, summary: Mapping[str, Any] | None = None) -> None:
        self.summary = dict(summary) if summary is not None else None

    @property
    def ticks(self) -> np.ndarray:
        """Every row so far as a structured array (dtype: the layout's)."""
        return np.frombuffer(b"".join(self._chunks), dtype=self.layout.dtype)


class TickLog:
    """The ticks of a run kept in memory, read by field name (the run's tick layout).

    ``ticks`` is the structured array of the record's rows; ``column(name)`` one field
    as float64 (``q_rad``, ``u_nm``, a law's ``qhat_rad_s``). A run that streamed its
    ticks to a record file only keeps none here (``kept`` is False): read the file.
    """

    def __init__(self, sink: MemorySink | None, layout: TickLayout = SEED_LAYOUT) -> None:
        self._sink = sink
        self.layout = layout

    @property
    def kept(self) -> bool:
        """False when the run streamed its ticks to a file only (read them from there)."""
        return self._sink is not None

    @property
    def ticks(self) -> np.ndarray:
        if self._sink is None:
            return np.zeros(0, dtype=self.layout.dtype)
        return self._sink.ticks

    @property
    def n(self) -> int:
        return len(self.ticks)

    def column(self, name: str) -> np.ndarray:
        return self.ticks[name].astype(np.float64)


class TeeSink(Sink):
    """Everything to several sinks (a file and memory, say); lost rows are the worst of them."""

    def __init__(self, sinks: list[Sink]) -> None:
        self.sinks = sinks

    @property
    def lost_rows(self) -> int:  # type: ignore[override]
        return max(s.lost_rows for s in self.sinks)

    @property
    def error(self) -> str | None:
        return next((s.error for s in self.sinks if s.error is not None), None)

    def set_layout(self, layout: TickLayout) -> None:
        self.layout = layout
        for s in self.sinks:
            s.set_layout(layout)

    def put_meta(self, meta: Mapping[str, Any]) -> None:
        for s in self.sinks:
            s.put_meta(meta)

    def put_ticks(self, rows: memoryview) -> None:
        for s in self.sinks:
            s.put_ticks(rows)

    def put_event(self, event: Mapping[str, Any]) -> None:
        for s in self.sinks:
            s.put_event(event)

    def put_can(self, frames: memoryview) -> None:
        for s in self.sinks:
            s.put_can(frames)

    def close(self, summary: Mapping[str, Any] | None = None) -> None:
        for s in self.sinks:
            s.close(summary)


class ProgressSink(Sink):
    """Calls ``progress(rows so far, total_rows)`` at every chunk hand-over.

    The progress of a long lockstep run without a line in the tick: a chunk is 1 s
    of control time there. Keeps nothing."""

    def __init__(self, progress: Callable[[int, int], None], total_rows: int) -> None:
        self.progress = progress
        self.total_rows = total_rows
        self.rows = 0

    def put_ticks(self, rows: memoryview) -> None:
        self.rows += len(rows) // self.layout.struct.size
        self.progress(self.rows, self.total_rows)


def memory_of(sink: Sink) -> MemorySink | None:
    """The MemorySink that ``sink`` is or tees to, if any (where ``result.log`` reads)."""
    if isinstance(sink, MemorySink):
        return sink
    if isinstance(sink, TeeSink):
        return next((s for s in sink.sinks if isinstance(s, MemorySink)), None)
    return None
