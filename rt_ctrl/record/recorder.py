"""The run record: what every tick did, streamed to a sink while the loop runs.

The loop packs one fixed-size binary row per tick (the run's
:class:`~rt_ctrl.record.format.TickLayout`: the core fields and the control law's
signals) into a preallocated chunk with ``struct.pack_into`` and hands each full chunk (0.1 s of
control time) to a sink; nothing in the tick formats text, compresses or waits on a
disk. The sinks: :mod:`rt_ctrl.record.sinks` (memory, tee, progress) and
:class:`~rt_ctrl.record.process_sink.ProcessSink` (a writer process makes the MCAP
file, so a killed controller still leaves a finished one). This module keeps the
public names of both (``from rt_ctrl.record.recorder import ProcessSink`` as before).
"""

from __future__ import annotations

import keyword
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from rt_ctrl.analysis.metrics import MetricsAccumulator
from rt_ctrl.control.safety import SAMPLE_GOOD, SAMPLE_MISSING, SAMPLE_REJECTED
from rt_ctrl.record.format import (
    CHUNK_S,
    FLAG_WRITE_FAILED,
    LOCKSTEP_CHUNK_S,
    SEED_LAYOUT,
    TickLayout,
)
from rt_ctrl.record.process_sink import ProcessSink
from rt_ctrl.record.sinks import MemorySink, ProgressSink, Sink, TeeSink, memory_of


class Recorder:
    """The loop's side of the record: one packed row per tick, whole chunks to the sink.

    ``tick(...)`` is the hot path: one ``pack_into`` into a preallocated chunk and a
    row count; every ``chunk_s`` of control time (:data:`CHUNK_S` in a wall-clock run,
    :data:`LOCKSTEP_CHUNK_S` in lockstep) the chunk goes to the sink in one call. The
    last ``tail_s`` of control time stays in a ring of chunks (:meth:`tail`), so the
    summary of an 8-hour run needs no more memory than a minute's. Events (rare) go
    straight to the sink.

    Running statistics (from the first tick on): ``peak_error_rad`` (max |q_ref - q|),
    ``t_outside_s`` (the last control time at which |q_ref - q| exceeded
    ``band_rad``; None if never), ``t_after_outside_s`` (the time of the tick after
    that one; None while the last tick was outside), ``t_first_s``, ``rows``; and
    ``metrics``, if given, the scorecard's metrics (:mod:`rt_ctrl.analysis.metrics`),
    fed a whole chunk at each hand-over (numpy on the chunk, nothing in the tick). The
    statistics too are worked out over the rows with numpy (:meth:`_fold`), at each
    hand-over and whenever one is read, so they always cover every row recorded: the
    same numbers, bit for bit, as a comparison per tick (NaN errors never count).
    """

    def __init__(
        self,
        sink: Sink,
        period_s: float,
        *,
        layout: TickLayout = SEED_LAYOUT,
        band_rad: float = 0.0,
        tail_s: float = 0.5,
        chunk_s: float = CHUNK_S,
        metrics: MetricsAccumulator | None = None,
    ) -> None:
        self.sink = sink
        self.metrics = metrics
        self.layout = layout
        sink.set_layout(layout)
        self.period_s = period_s
        self.chunk_rows = max(1, round(chunk_s / period_s))
        size = layout.struct.size
        n_tail = max(1, math.ceil(tail_s / (self.chunk_rows * period_s))) + 1
        self._ring = [bytearray(self.chunk_rows * size) for _ in range(n_tail)]
        self._ring_fill = [0] * n_tail
        self._slot = 0
        self._buf = self._ring[0]
        self._pack = layout.struct.pack_into
        self._size = size
        self._n = 0
        self._rows_before = 0  # rows of the chunks handed over
        self._folded = 0  # rows of the current chunk in the statistics
        self.band_rad = band_rad
        self.tail_s = tail_s
        self._peak_error_rad = 0.0
        self._t_outside_s: float | None = None
        self._t_after_outside_s: float | None = None
        self._t_first_s: float | None = None
        self._tick_with_signals = _TICK_WITH_SIGNALS(self, None)

    @property
    def rows(self) -> int:
        """Rows recorded so far."""
        return self._rows_before + self._n

    @property
    def peak_error_rad(self) -> float:
        self._fold(self._n)
        return self._peak_error_rad

    @property
    def t_outside_s(self) -> float | None:
        self._fold(self._n)
        return self._t_outside_s

    @property
    def t_after_outside_s(self) -> float | None:
        self._fold(self._n)
        return self._t_after_outside_s

    @property
    def t_first_s(self) -> float | None:
        self._fold(self._n)
        return self._t_first_s

    def _fold(self, n: int) -> None:
        """Take the current chunk's rows up to n into the running statistics."""
        i = self._folded
        if n <= i:
            return
        rows = np.frombuffer(self._buf, dtype=self.layout.dtype, count=n)[i:]
        t = rows["t_s"]
        e = np.abs(rows["q_ref_rad"] - rows["q_rad"])
        if self._t_first_s is None and self._rows_before + i == 0:
            self._t_first_s = float(t[0])
        peak = float(np.fmax.reduce(e))  # NaN only if every error is NaN: never a peak
        if peak > self._peak_error_rad:
            self._peak_error_rad = peak
        outside = np.flatnonzero(e > self.band_rad)
        if len(outside):
            last = int(outside[-1])
            self._t_outside_s = float(t[last])
            self._t_after_outside_s = float(t[last + 1]) if last + 1 < len(t) else None
        elif self._t_after_outside_s is None:
            self._t_after_outside_s = float(t[0])
        self._folded = n

    def ticker(self, source: object, attrs: Sequence[str]) -> Callable[..., None]:
        """The per-tick function of a run whose law is ``source``: :meth:`tick` without its
        ``signals`` argument, the law's signals read from ``source``'s attributes ``attrs``
        (the layout's signal order). Generated for these attributes, as namedtuple and
        dataclasses generate their methods: the row is packed in one call with no
        argument tuple built and unpacked (that cost a tenth of a resting tick)."""
        if len(attrs) != len(self.layout.signal_names):
            raise ValueError(
                f"{len(attrs)} signal attributes for the layout's {self.layout.signal_names}"
            )
        for a in attrs:
            if not a.isidentifier() or keyword.iskeyword(a):
                raise ValueError(f"a signal attribute must be a plain name, got {a!r}")
        return _tick_factory("".join(f", src.{a}" for a in attrs), "")(self, source)

    def tick(
        self,
        k: int,
        t_s: float,
        wall_s: float,
        late_s: float,
        run_s: float,
        raw_counts: int,
        counts: int,
        sample: int,
        flags: int,
        q: float,
        q_ref: float,
        u: float,
        statusword: int,
        torque_actual_nm: float,
        fault: int,
        signals: tuple[float, ...],
    ) -> None:
        """One row: the core fields in :data:`~rt_ctrl.record.format.CORE_FIELDS`' order,
        then the law's ``signals`` in the layout's order (the loop uses :meth:`ticker`)."""
        self._tick_with_signals(
            k, t_s, wall_s, late_s, run_s, raw_counts, counts, sample, flags, q, q_ref, u,
            statusword, torque_actual_nm, fault, signals,
        )  # fmt: skip

    def _hand_over(self, n: int) -> None:
        self._fold(n)
        self._folded = 0
        self._rows_before += n
        slot = self._slot
        self._ring_fill[slot] = n
        self.sink.put_ticks(memoryview(self._buf)[: n * self._size])
        if self.metrics is not None:
            self.metrics.update(np.frombuffer(self._buf, dtype=self.layout.dtype, count=n))
        slot = (slot + 1) % len(self._ring)
        self._slot = slot
        self._buf = self._ring[slot]
        self._ring_fill[slot] = 0

    def flush(self) -> None:
        """Hand the partial chunk to the sink (at the end, or before a long pause)."""
        if self._n:
            self._hand_over(self._n)
            self._n = 0

    def tail(self) -> np.ndarray:
        """The rows of (at least) the last ``tail_s`` of control time, oldest first."""
        parts = []
        k = len(self._ring)
        for i in range(1, k + 1):  # the slot after the current one is the oldest
            slot = (self._slot + i) % k
            n = self._n if slot == self._slot else self._ring_fill[slot]
            if n:
                parts.append(bytes(self._ring[slot][: n * self._size]))
        return np.frombuffer(b"".join(parts), dtype=self.layout.dtype)

    def event(self, t_s: float, kind: str, text: str, **extra: Any) -> None:
        self.sink.put_event({"t_s": t_s, "kind": kind, "text": text, **extra})

    def close(self, summary: Mapping[str, Any] | None = None) -> None:
        self.flush()
        self.sink.close(summary)


# The one body of a tick, generated for a run's signals (Recorder.ticker) and for a
# tuple of them (Recorder.tick): a factory of the tick over ``self`` and ``src``, the
# object whose attributes are the signals (closure variables: the fastest lookups).
_TICK_SOURCE = """
def factory(self, src):
    pack, size, chunk_rows = self._pack, self._size, self.chunk_rows
    def tick(k, t_s, wall_s, late_s, run_s, raw_counts, counts, sample, flags, q, q_ref,
             u, statusword, torque_actual_nm, fault{extra_args}):
        n = self._n
        pack(self._buf, n * size, k, t_s, wall_s, late_s, run_s, raw_counts, counts,
             sample, flags, q, q_ref, u, statusword, torque_actual_nm, fault{signals})
        n += 1
        if n == chunk_rows:
            self._hand_over(n)
            n = 0
        self._n = n
    return tick
"""


def _tick_factory(signals: str, extra_args: str) -> Callable[..., Callable[..., None]]:
    ns: dict[str, Any] = {}
    exec(_TICK_SOURCE.format(signals=signals, extra_args=extra_args), ns)
    return ns["factory"]


_TICK_WITH_SIGNALS = _tick_factory(", *signals", ", signals")


__all__ = [
    "CHUNK_S",
    "FLAG_WRITE_FAILED",
    "LOCKSTEP_CHUNK_S",
    "SAMPLE_GOOD",
    "SAMPLE_MISSING",
    "SAMPLE_REJECTED",
    "SEED_LAYOUT",
    "MemorySink",
    "ProcessSink",
    "ProgressSink",
    "Recorder",
    "Sink",
    "TeeSink",
    "TickLayout",
    "memory_of",
]
