"""``record info`` and ``record export`` in bounded memory: one pass over the ticks.

A record of an 8-hour run holds 29 million ticks; reading them into memory took
12 to 19 GB. Here the ticks stream through :func:`rt_ctrl.record.reader.scan_record`
a batch at a time (:data:`~rt_ctrl.record.reader.TICK_BATCH`), and what is kept is
the size of a batch plus a few running statistics:

* counts, firsts and lasts, maxima: exact;
* the 99th percentile of lateness from a histogram of log-spaced bins, 1024 per
  octave from 1 ns up (:class:`LogHistogram`): within 0.07 % of the exact
  percentile, whatever the record's length;
* the CSV is written a batch at a time (the one CSV writer,
  :mod:`rt_ctrl.record.csv_table`), the MF4 file through asammdf's appends, which it
  keeps in its own temporary file.

``progress(bytes read, bytes in all)`` is called once a batch, for a bar.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from rt_ctrl.files import write_via
from rt_ctrl.record.csv_table import CsvTable
from rt_ctrl.record.format import unit_of
from rt_ctrl.record.reader import (
    RecordError,
    RunRecord,
    config_differences,
    record_layout,
    require_mf4,
    scan_record,
)
from rt_ctrl.record.recorder import SAMPLE_MISSING, SAMPLE_REJECTED

Progress = Callable[[int, int], None]


class LogHistogram:
    """Non-negative values in log-spaced bins: ``bins_per_octave`` a factor of 2, from
    ``lowest`` up to 2**``octaves`` times it (beyond: the last bin; below: the first).

    Memory is fixed (``bins_per_octave * octaves`` counters, 320 kB by default); a
    quantile is the geometric middle of its bin, within half a bin's width (0.034 %
    at 1024 bins an octave) of the exact order statistic. Exact zeros are counted
    apart, so a lockstep record's lateness (all 0) gives exactly 0.
    """

    def __init__(self, lowest: float = 1e-9, octaves: int = 40, bins_per_octave: int = 1024):
        self.lowest = lowest
        self.per_octave = bins_per_octave
        self.counts = np.zeros(octaves * bins_per_octave, dtype=np.int64)
        self.zeros = 0
        self.n = 0

    def add(self, values: np.ndarray) -> None:
        v = np.asarray(values, dtype=np.float64)
        v = v[np.isfinite(v)]
        self.n += len(v)
        pos = v[v > 0.0]
        self.zeros += len(v) - len(pos)
        if not len(pos):
            return
        idx = np.floor(np.log2(pos / self.lowest) * self.per_octave).astype(np.int64)
        np.clip(idx, 0, len(self.counts) - 1, out=idx)
        self.counts += np.bincount(idx, minlength=len(self.counts))

    def quantile(self, q: float) -> float:
        """The q-quantile (0..1) of the values added, interpolated between the two order
        statistics around rank q (n - 1) as numpy's default ("linear") does."""
        if self.n == 0:
            return 0.0
        rank = q * (self.n - 1)
        i0 = math.floor(rank)
        lo = self._order_statistic(i0)
        hi = self._order_statistic(min(i0 + 1, self.n - 1))
        return lo + (rank - i0) * (hi - lo)

    def _order_statistic(self, i: int) -> float:
        """The i-th smallest value (0-based), as the geometric middle of its bin."""
        if i < self.zeros:
            return 0.0
        cum = self.zeros + np.cumsum(self.counts)
        b = min(int(np.searchsorted(cum, i + 1)), len(self.counts) - 1)
        return self.lowest * 2.0 ** ((b + 0.5) / self.per_octave)


class _InfoStats:
    """What ``record info`` says of the ticks, added a batch at a time."""

    def __init__(self) -> None:
        self.n = 0
        self.first: np.ndarray | None = None  # the first tick
        self.last: np.ndarray | None = None
        self.missing = 0
        self.rejected = 0
        self.max_late_s = 0.0
        self.max_run_s = 0.0
        self.late = LogHistogram()

    def add(self, t: np.ndarray) -> None:
        if not len(t):
            return
        if self.first is None:
            self.first = t[:1].copy()
        self.last = t[-1:].copy()
        self.n += len(t)
        self.missing += int(np.count_nonzero(t["sample"] == SAMPLE_MISSING))
        self.rejected += int(np.count_nonzero(t["sample"] == SAMPLE_REJECTED))
        self.max_late_s = max(self.max_late_s, float(t["late_s"].max()))
        self.max_run_s = max(self.max_run_s, float(t["run_s"].max()))
        self.late.add(t["late_s"])


def record_info(source: str | Path | RunRecord, progress: Progress | None = None) -> dict[str, Any]:
    """Duration, ticks, lateness, samples, faults, config changes, damage: ``record info``.

    ``source``: a record file (streamed, bounded memory) or a record read already."""
    st = _InfoStats()
    if isinstance(source, RunRecord):
        rec = source
        st.add(rec.ticks)
    else:
        rec = scan_record(source, st.add, progress)
    n = st.n
    first, last = st.first, st.last
    period = None
    skipped = 0
    duration = wall = 0.0
    if first is not None and last is not None:
        span_k = int(last["k"][0] - first["k"][0])
        if span_k > 0:
            period = float(last["t_s"][0] - first["t_s"][0]) / span_k
        skipped = span_k + 1 - n
        duration = float(last["t_s"][0] - first["t_s"][0] + (period or 0.0))
        wall = float(last["wall_s"][0] - first["wall_s"][0])
    faults = [e for e in rec.events if e.get("kind") == "fault"]
    return {
        "path": str(rec.path),
        "complete": rec.complete,
        "truncated": rec.truncated,
        "truncated_reason": rec.truncated_reason or None,
        "damaged": list(rec.damaged),
        "rt_ctrl_version": rec.meta.get("rt_ctrl_version"),
        "started_utc": rec.meta.get("start_utc"),
        "driver": rec.meta.get("driver_kind"),
        "clock": rec.meta.get("clock"),
        "ticks": n,
        "duration_s": duration,
        "wall_s": wall,
        "period_s": period,
        "skipped_periods": skipped,
        "missing_samples": st.missing,
        "rejected_samples": st.rejected,
        "p99_late_us": st.late.quantile(0.99) * 1e6,
        "max_late_us": st.max_late_s * 1e6,
        "max_tick_run_us": st.max_run_s * 1e6,
        "fault": faults[0].get("text") if faults else None,
        "events": len(rec.events),
        "config_usable": rec.config is not None,
        "config_changes": [
            {"key": k, "value": v, "default": d} for k, v, d in config_differences(rec.config)
        ],
    }


def export_csv(src: str | Path, out: str | Path, progress: Progress | None = None) -> RunRecord:
    """The ticks of the record ``src`` as CSV (units in the column names), streamed: the
    columns of its layout (the core fields and its control law's signals)."""
    names = record_layout(src).names
    with CsvTable(out, names, "--csv") as table:
        rec = scan_record(src, lambda t: table.columns([t[n] for n in names]), progress)
    return rec


def export_mf4(src: str | Path, out: str | Path, progress: Progress | None = None) -> RunRecord:
    """The ticks of ``src`` as ASAM MDF 4 (asammdf; ``pip install 'rt-ctrl[mf4]'``), streamed.

    One channel group whose master is the control time ``t_s`` [s]; every other field
    is a channel with its unit and meaning, values bit for bit. The file comment holds
    the record's metadata and summary. asammdf keeps appended samples in a temporary
    file of its own, so the export's memory does not grow with the record."""
    require_mf4(out)
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    fields = [f for f in record_layout(src).fields if f.name != "t_s"]
    state = {"started": False}

    def add(t: np.ndarray) -> None:
        times = np.ascontiguousarray(t["t_s"].astype(np.float64))
        if not state["started"]:
            signals = [
                Signal(
                    samples=np.ascontiguousarray(t[f.name]),
                    timestamps=times,
                    name=f.name,
                    unit=unit_of(f),
                    comment=f.doc,
                )
                for f in fields
            ]
            mdf.append(signals, comment=f"rt-ctrl ticks from {Path(src).name}")
            state["started"] = True
        else:
            mdf.extend(
                0, [(times, None), *((np.ascontiguousarray(t[f.name]), None) for f in fields)]
            )

    try:
        rec = scan_record(src, add, progress)
        if not state["started"]:
            raise RecordError(f"{src}: the record holds no ticks to export")
        mdf.header.comment = json.dumps(
            {"rt_ctrl": rec.meta, "summary": rec.summary}, sort_keys=True
        )
        write_via(out, lambda name: mdf.save(name, overwrite=True), "--mf4")
    finally:
        mdf.close()
    return rec
