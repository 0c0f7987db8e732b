"""The scorecard: every control law on every task, in lockstep, over the analysis' executor.

``rt-ctrl compare`` is a thin wrapper over this::

    from rt_ctrl.app.compare import compare
    card = compare(laws=["pd_fc", "pid"], patterns=["setpoint*/exact"])
    card.tables["setpoint"].rows["pid"]["hunting"]      # '3/3'
    card.runs[0]["steady_error_counts"]

Each run is :func:`rt_ctrl.app.run_config` of the base configuration (``config``, then
``sets``), the task's shape and duration and ``controller.law``, against a virtual arm
built from the same configuration with the task's condition applied to the arm only
(:mod:`rt_ctrl.app.compare_tasks`). What a run gives is its summary's metrics
(:mod:`rt_ctrl.analysis.metrics`, :mod:`rt_ctrl.runtime.summary`), nothing the plant
knows that the firmware does not. Runs are independent and deterministic (the noise
is seeded), so the scorecard is the same whatever the number of processes and wherever
they run (:mod:`rt_ctrl.simulation.executor`: local processes by default, a Dask
cluster with ``rt-ctrl compare --scheduler``); it holds no wall times.

The tables (:class:`Table`, one per task family, laws as rows) aggregate a family's
tasks: the worst case over its starts and conditions for errors, times and torques,
the mean for energy, counts for hunting, settling and faults; the best value of a
column is marked. A second table per family gives its headline metric per condition.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rt_ctrl.app.compare_tasks import (
    CONDITIONS,
    SHAPES,
    Task,
    all_tasks,
    select,
    unavailable,
)
from rt_ctrl.app.run import run_config
from rt_ctrl.config import Config, load_config
from rt_ctrl.config.loader import apply_overrides
from rt_ctrl.configs import path as config_path
from rt_ctrl.drivers.inprocess import InProcessDriver
from rt_ctrl.errors import ConfigError
from rt_ctrl.plugins import CONTROL_LAWS
from rt_ctrl.sim_plant.rig import build_rig
from rt_ctrl.simulation.executor import Executor, executor_for

#: the summary keys a run keeps in the scorecard (JSON, CSV)
RUN_KEYS = (
    "ticks", "duration_s", "steady_error_counts", "final_error_counts", "peak_error_counts",
    "settling_time_s", "settling_after_ref_s", "hunting", "hunting_period_s", "hunting_ptp_rad",
    "rest_torque_nm", "tracking_rms_rad", "stick_fraction", "reversal_spike_rad",
    "peak_torque_nm", "energy_nm2s", "fault", "fault_reason",
)  # fmt: skip
#: points of a run's error trace kept for the plot (decimated evenly)
TRACE_POINTS = 1500


@dataclass(frozen=True)
class Column:
    """A scorecard column: ``key`` of a run, aggregated over a family's runs by ``agg``
    (max, mean, count of true, count of not-null), shown in ``unit``; lower is better."""

    label: str
    key: str
    agg: str
    unit: str = ""
    scale: str = ""  #: "counts": a value in rad shown in counts; "percent": a share in %


#: per family: its columns (the first is its headline, shown per condition)
COLUMNS: dict[str, tuple[Column, ...]] = {
    "setpoint": (
        Column("steady err", "steady_error_counts", "max", "counts"),
        Column("settle", "settling_time_s", "max", "s"),
        Column("hunting", "hunting", "count"),
        Column("hunt ptp", "hunting_ptp_rad", "max", "counts", "counts"),
        Column("rest torque", "rest_torque_nm", "max", "Nm"),
        Column("peak torque", "peak_torque_nm", "max", "Nm"),
        Column("energy", "energy_nm2s", "mean", "Nm^2 s"),
    ),
    "ramp": (
        Column("RMS err", "tracking_rms_rad", "max", "counts", "counts"),
        Column("lag", "steady_error_counts", "max", "counts"),
        Column("stuck", "stick_fraction", "max", "%", "percent"),
        Column("peak torque", "peak_torque_nm", "max", "Nm"),
        Column("energy", "energy_nm2s", "mean", "Nm^2 s"),
    ),
    "sine": (
        Column("RMS err", "tracking_rms_rad", "max", "counts", "counts"),
        Column("rev spike", "reversal_spike_rad", "max", "counts", "counts"),
        Column("stuck", "stick_fraction", "max", "%", "percent"),
        Column("peak torque", "peak_torque_nm", "max", "Nm"),
        Column("energy", "energy_nm2s", "mean", "Nm^2 s"),
    ),
    "p2p": (
        Column("end err", "steady_error_counts", "max", "counts"),
        Column("settle", "settling_after_ref_s", "max", "s"),
        Column("RMS err", "tracking_rms_rad", "max", "counts", "counts"),
        Column("rev spike", "reversal_spike_rad", "max", "counts", "counts"),
        Column("rest torque", "rest_torque_nm", "max", "Nm"),
        Column("peak torque", "peak_torque_nm", "max", "Nm"),
        Column("energy", "energy_nm2s", "mean", "Nm^2 s"),
    ),
}


@dataclass
class Table:
    """One family's table: ``rows[law][label]`` the shown text, ``values`` the numbers
    (None: no value), ``best[label]`` the laws with the best value, ``n`` tasks per law."""

    family: str
    columns: list[str]
    units: dict[str, str]
    rows: dict[str, dict[str, str]] = field(default_factory=dict)
    values: dict[str, dict[str, float | None]] = field(default_factory=dict)
    best: dict[str, list[str]] = field(default_factory=dict)
    n: int = 0


@dataclass
class Scorecard:
    """The result of :func:`compare`: runs (one dict each, in law-major task order),
    tables by family, per-condition tables (``by_condition``), what was left out."""

    laws: list[str]
    tasks: list[Task]
    runs: list[dict[str, Any]]
    tables: dict[str, Table]
    by_condition: dict[str, Table]
    unavailable: dict[str, str]
    counts_per_rev: int
    traces: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The scorecard as plain data (``rt-ctrl compare --json``): deterministic."""
        return {
            "laws": self.laws,
            "tasks": [
                {
                    "name": t.name,
                    "family": t.family,
                    "shape": t.shape.name,
                    "condition": t.condition.name,
                    "duration_s": t.duration_s,
                }
                for t in self.tasks
            ],
            "runs": self.runs,
            "tables": {f: dataclasses.asdict(t) for f, t in self.tables.items()},
            "by_condition": {f: dataclasses.asdict(t) for f, t in self.by_condition.items()},
            "unavailable": self.unavailable,
            "counts_per_rev": self.counts_per_rev,
        }

    def write_csv(self, path: str) -> None:
        """One row per run: law, task, family, shape, condition and :data:`RUN_KEYS`."""
        head = ["law", "task", "family", "shape", "condition", *RUN_KEYS]
        with open(path, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(head)
            for r in self.runs:
                w.writerow(["" if r.get(k) is None else r[k] for k in head])


# --------------------------------------------------------------------------- running


def task_configs(base: Config, task: Task, law: str) -> tuple[Config, Config]:
    """(the firmware's configuration, the virtual arm's) of one run."""
    shape = (
        *task.shape.sets,
        f"loop.duration_s={task.duration_s!r}",
        f"controller.law={law}",
        "loop.clock=lockstep",
        "driver.kind=sim",
    )
    fw = _with(base, shape)
    arm = _with(fw, task.condition.plant_sets) if task.condition.plant_sets else fw
    if task.condition.model_file is not None:
        ident = load_config(str(config_path(task.condition.model_file)))
        fw = dataclasses.replace(fw, model=ident.model)
    return fw, arm


def _with(cfg: Config, sets: Sequence[str]) -> Config:
    return apply_overrides(cfg, list(sets), "compare task")


def run_task(base: Config, task: Task, law: str, trace: bool = False) -> dict[str, Any]:
    """One law on one task: its scorecard entry (and, with ``trace``, its error trace
    under the key ``_trace``: t and q_ref - q, decimated)."""
    fw, arm = task_configs(base, task, law)
    result = run_config(fw, InProcessDriver(build_rig(arm)), keep_ticks=trace)
    s = result.summary
    out: dict[str, Any] = {
        "law": law, "task": task.name, "family": task.family,
        "shape": task.shape.name, "condition": task.condition.name,
    }  # fmt: skip
    out.update({k: s.get(k) for k in RUN_KEYS})
    if trace:
        ticks = result.log.ticks
        step = max(1, len(ticks) // TRACE_POINTS)
        sel = ticks[::step]
        out["_trace"] = np.stack((sel["t_s"], sel["q_ref_rad"] - sel["q_rad"]))
    return out


def _run_chunk(
    base: Config, jobs: list[tuple[int, Task, str]], trace: bool
) -> list[tuple[int, dict[str, Any]]]:
    return [(i, run_task(base, t, law, trace)) for i, t, law in jobs]


def _run_chunk_task(
    task: tuple[Config, list[tuple[int, Task, str]], bool],
) -> list[tuple[int, dict[str, Any]]]:
    return _run_chunk(*task)


def resolve_laws(laws: Iterable[str] | None) -> list[str]:
    """The laws asked for (all registered ones if None), checked against the registry."""
    names = CONTROL_LAWS.names()
    if laws is None:
        return names
    out = [n.strip() for n in laws if n.strip()]
    bad = [n for n in out if n not in CONTROL_LAWS]
    if bad or not out:
        raise ConfigError(
            "command line", "--laws",
            f"expected control laws among {', '.join(names)}, got {', '.join(bad) or 'none'}",
        )  # fmt: skip
    return out


def compare(
    laws: Iterable[str] | None = None,
    patterns: Iterable[str] | None = None,
    *,
    quick: bool = False,
    config: str | None = None,
    sets: Sequence[str] = (),
    workers: int | None = None,
    traces: bool = False,
    progress: Callable[[int, int], None] | None = None,
    executor: Executor | None = None,
) -> Scorecard:
    """Run every law on every selected task and build the scorecard.

    ``laws``: control-law names (default: every registered one). ``patterns``: task
    names or patterns (:func:`rt_ctrl.app.compare_tasks.select`; default: all).
    ``config`` and ``sets``: the base configuration (the task's shape, duration and
    condition override it). ``workers``: local processes (default: the CPUs; 1 runs here)
    unless ``executor`` is given (:mod:`rt_ctrl.simulation.executor`: in process, local
    processes or a Dask cluster; the same scorecard on each).
    ``traces``: keep each run's error trace for the plot. ``progress(done, total)``
    is called as runs finish.
    """
    names = resolve_laws(laws)
    tasks = select(all_tasks(quick), patterns)
    base = load_config(config, list(sets))
    for law in names:  # refuse a bad law section before any work
        task_configs(base, tasks[0], law)
    jobs = [(i, t, law) for i, (law, t) in enumerate((lw, t) for lw in names for t in tasks)]
    n_workers = max(1, min(workers or os.cpu_count() or 1, len(jobs)))
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    done = 0
    if n_workers == 1 and executor is None:
        for i, t, law in jobs:
            results[i] = run_task(base, t, law, traces)
            done += 1
            if progress is not None:
                progress(done, len(jobs))
    else:
        # small chunks, longest tasks first, so that no process waits on another's tail
        order = sorted(jobs, key=lambda j: -j[1].duration_s)
        chunks = [order[k : k + 2] for k in range(0, len(order), 2)]
        with executor_for(executor, n_workers) as ex:
            parts = ex.map(
                _run_chunk_task, [(base, c, traces) for c in chunks], progress=progress,
                weights=[len(c) for c in chunks],
            )  # fmt: skip
        for part in parts:
            for i, r in part:
                results[i] = r
    runs = [r for r in results if r is not None]
    trace_map = {(r["law"], r["task"]): r.pop("_trace") for r in runs if "_trace" in r}
    cpr = base.encoder.counts_per_rev
    return Scorecard(
        laws=names,
        tasks=tasks,
        runs=runs,
        tables=family_tables(runs, names, cpr),
        by_condition=condition_tables(runs, names, cpr),
        unavailable=unavailable(),
        counts_per_rev=cpr,
        traces=trace_map,
    )


# --------------------------------------------------------------------------- tables


def _value(run: dict[str, Any], col: Column, cpr: int) -> float | None:
    v = run.get(col.key)
    if v is None or isinstance(v, bool):
        return None if v is None else float(v)
    if col.scale == "counts":
        return float(v) * cpr / (2.0 * math.pi)
    if col.scale == "percent":
        return 100.0 * float(v)
    return float(v)


def _aggregate(runs: list[dict[str, Any]], col: Column, cpr: int) -> tuple[float | None, str]:
    """(the number that ranks, the text shown) of a column over one law's runs."""
    n = len(runs)
    if col.agg == "count":
        k = sum(1 for r in runs if r.get(col.key) is True)
        known = sum(1 for r in runs if r.get(col.key) is not None)
        return (float(k), f"{k}/{known}") if known else (None, "-")
    vals = [_value(r, col, cpr) for r in runs]
    finite = [v for v in vals if v is not None]
    if col.key in ("settling_time_s", "settling_after_ref_s"):
        missing = n - len(finite)
        if missing:  # not settled somewhere: the count ranks it after every settled law
            return float("inf") if not finite else 1e9 + missing, f"{missing}/{n} not"
    if not finite:
        return None, "-"
    v = max(finite) if col.agg == "max" else sum(finite) / len(finite)
    return v, _fmt(v)


def _fmt(v: float) -> str:
    a = abs(v)
    if a == 0.0:
        return "0"
    if a >= 1000:
        return f"{v:.0f}"
    if a >= 100:
        return f"{v:.0f}"
    if a >= 10:
        return f"{v:.1f}"
    if a >= 0.01:
        return f"{v:.3g}"
    return f"{v:.1e}"


def _mark_best(table: Table) -> None:
    for label in table.columns:
        vals = {law: table.values[law][label] for law in table.values}
        finite = [v for v in vals.values() if v is not None and v < float("inf")]
        if not finite:
            table.best[label] = []
            continue
        top = min(finite)
        table.best[label] = [law for law, v in vals.items() if v is not None and v <= top]


def family_tables(runs: list[dict[str, Any]], laws: list[str], cpr: int) -> dict[str, Table]:
    """One :class:`Table` per family that has runs: :data:`COLUMNS` over all its tasks,
    plus a ``faults`` count."""
    out = {}
    for family, cols in COLUMNS.items():
        fam = [r for r in runs if r["family"] == family]
        if not fam:
            continue
        labels = [c.label for c in cols] + ["faults"]
        t = Table(family, labels, {c.label: c.unit for c in cols} | {"faults": ""})
        for law in laws:
            mine = [r for r in fam if r["law"] == law]
            t.n = len(mine)
            t.rows[law], t.values[law] = {}, {}
            for c in cols:
                v, text = _aggregate(mine, c, cpr)
                t.values[law][c.label], t.rows[law][c.label] = v, text
            k = sum(1 for r in mine if r.get("fault"))
            t.values[law]["faults"], t.rows[law]["faults"] = float(k), str(k)
        _mark_best(t)
        out[family] = t
    return out


def condition_tables(runs: list[dict[str, Any]], laws: list[str], cpr: int) -> dict[str, Table]:
    """Per family, its headline column (the first of :data:`COLUMNS`) per condition: the
    worst over the family's shapes; an ``H`` after a set-point value: hunting there."""
    out = {}
    order = [c.name for c in CONDITIONS]
    for family, cols in COLUMNS.items():
        fam = [r for r in runs if r["family"] == family]
        if not fam:
            continue
        head = cols[0]
        conds = [c for c in order if any(r["condition"] == c for r in fam)]
        t = Table(family, conds, dict.fromkeys(conds, head.unit))
        for law in laws:
            t.rows[law], t.values[law] = {}, {}
            for c in conds:
                mine = [r for r in fam if r["law"] == law and r["condition"] == c]
                v, text = _aggregate(mine, head, cpr)
                if any(r.get("hunting") for r in mine):
                    text += " H"
                if any(r.get("fault") for r in mine):
                    text += " F"
                t.values[law][c], t.rows[law][c] = v, text
            t.n = len(fam) // max(1, len(laws) * len(conds))
        _mark_best(t)
        out[family] = t
    return out


__all__ = [
    "COLUMNS",
    "RUN_KEYS",
    "SHAPES",
    "Column",
    "Scorecard",
    "Table",
    "compare",
    "condition_tables",
    "family_tables",
    "resolve_laws",
    "run_task",
    "task_configs",
]
