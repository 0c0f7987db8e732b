"""Regime maps: what the closed loop settles into over a grid of two configuration keys.

Each cell of the grid is the configuration with its two keys set; it is simulated and
labelled by the one classifier of :mod:`rt_ctrl.analysis.behaviour` (origin: at rest
at the set-point; equilibrium_set: at rest off it; limit_cycle; decaying: still moving,
its amplitude shrinking) or ``fault`` (the firmware latched one), with a colour value:
the rest error |x1| for the classes at rest, the cycle's amplitude (max |x1| over the
window's second half) for the moving ones.

Methods:

* ``firmware``: the firmware against the virtual rig, batched
  (:mod:`rt_ctrl.simulation.batched`: the counts of ``rt-ctrl run`` tick for tick),
  over any keys the batch may vary per run; cells of keys it must share (the rate, the
  duration, ...) run in batches of their own. The origin is within one count;
* ``moreau``: the seed's continuous loop at a fixed step
  (:mod:`rt_ctrl.simulation.continuous`), over the keys it broadcasts:
  ``controller.kp/kd/L/r`` and ``plant.q0_rad``.

The cells run as tasks on an executor (:mod:`rt_ctrl.simulation.executor`); each
cell's result is its own, so the split and the executor never change a number.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rt_ctrl.analysis.behaviour import classify
from rt_ctrl.analysis.equilibrium import ClosedLoopParams
from rt_ctrl.config import Config, apply_overrides
from rt_ctrl.errors import ConfigError
from rt_ctrl.simulation import batched
from rt_ctrl.simulation import continuous as cl
from rt_ctrl.simulation.executor import Executor, executor_for

METHODS = ("firmware", "moreau")
FAULT = "fault"
#: every class of a map, in the legend's order
CLASSES = (cl.ORIGIN, cl.EQUILIBRIUM_SET, cl.LIMIT_CYCLE, cl.DECAYING, FAULT)
#: the keys the continuous loop broadcasts, and its argument for each
MOREAU_KEYS = {
    "controller.kp": "kp", "controller.kd": "kd", "controller.L": "L", "controller.r": "r",
    "plant.q0_rad": "q0_rad",
}  # fmt: skip
#: Cells per batch of the firmware at most: the batch pays numpy's per-call cost once per
#: tick for all its runs, so a task is one batch as large as this allows (memory: a few
#: arrays of this length).
FIRMWARE_BATCH = 5000


@dataclass
class RegimeMap:
    """Per cell (rows: y values, columns: x values): ``label`` (str), ``value`` [rad] (the
    rest error or the amplitude), ``period_s`` (NaN without a cycle), ``fault`` (its name
    or "")."""

    x_key: str
    y_key: str
    x: np.ndarray
    y: np.ndarray
    method: str
    transient_s: float
    record_s: float
    label: np.ndarray
    value: np.ndarray
    period_s: np.ndarray
    fault: np.ndarray

    def counts(self) -> dict[str, int]:
        """Cells per class."""
        return {c: int((self.label == c).sum()) for c in CLASSES}


def _colour(label: np.ndarray, x1_final: np.ndarray, amp2: np.ndarray) -> np.ndarray:
    rest = (label == cl.ORIGIN) | (label == cl.EQUILIBRIUM_SET)
    return np.where(rest, np.abs(x1_final), amp2)


def _firmware_cells(
    cfg: Config, x_key: str, y_key: str, duration_s: float, transient_s: float,
    cells: list[tuple[float, float]],
) -> list[tuple[str, float, float, str]]:  # fmt: skip
    """One task: the cells' configurations, batched by what they must share."""
    cfgs = [
        apply_overrides(cfg, [f"{x_key}={x!r}", f"{y_key}={y!r}",
                              f"loop.duration_s={duration_s!r}"])
        for x, y in cells
    ]  # fmt: skip
    out: list[tuple[str, float, float, str]] = [("", math.nan, math.nan, "")] * len(cells)
    groups: dict[tuple, list[int]] = {}
    for i, c in enumerate(cfgs):
        groups.setdefault(batched.shared_values(c), []).append(i)
    for idx in groups.values():
        res = batched.simulate([cfgs[i] for i in idx], transient_s=transient_s)
        rpc = 2.0 * math.pi / cfgs[idx[0]].encoder.counts_per_rev
        lab = classify(res.stats, origin_tol_rad=rpc)
        col = _colour(lab, res.stats.q_rad, res.stats.amp_second_half_rad)
        for j, i in enumerate(idx):
            f = int(res.fault[j])
            name = batched.Fault(f).name if f else ""
            out[i] = (FAULT if f else str(lab[j]), float(col[j]), float(res.stats.period_s[j]),
                      name)  # fmt: skip
    return out


def firmware_tasks(n_cells: int, workers: int, batch: int = FIRMWARE_BATCH) -> list[range]:
    """Cells 0..n-1 in as few tasks as give every worker the same number of tasks of at
    most ``batch`` cells (a batch's cost per cell falls with its size), interleaved (cell
    i to task i mod k): neighbouring cells cost alike (a band of the map rests, another
    cycles), so contiguous blocks left one worker with most of the work."""
    if n_cells <= 0:
        return []
    w = max(1, workers)
    k = w * math.ceil(math.ceil(n_cells / batch) / w)
    k = min(k, n_cells)
    return [range(i, n_cells, k) for i in range(k)]


def in_order(tasks: Sequence[Sequence[int]], parts: Sequence[Sequence[Any]], n: int) -> list[Any]:
    """The tasks' results (``parts``, one per item of each task) in the items' order."""
    out: list[Any] = [None] * n
    for t, part in zip(tasks, parts, strict=True):
        for i, r in zip(t, part, strict=True):
            out[i] = r
    return out


def regime_map(
    cfg: Config,
    x_key: str,
    x_values: Sequence[float] | np.ndarray,
    y_key: str,
    y_values: Sequence[float] | np.ndarray,
    *,
    method: str = "firmware",
    transient_s: float = 10.0,
    record_s: float = 10.0,
    step_s: float = cl.DEFAULT_STEP_S,
    executor: Executor | None = None,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> RegimeMap:
    """The map of ``cfg`` over ``x_key`` x ``y_key`` (see the module docstring): each cell
    simulated for transient_s + record_s [s] and classified over the last record_s."""
    if x_key == y_key:
        raise ConfigError("--x/--y", "keys", f"two different keys, got {x_key} twice")
    xs = np.asarray(x_values, dtype=float)
    ys = np.asarray(y_values, dtype=float)
    # every cell's configuration is checked before any work (an error names the key)
    for xv in (xs[0], xs[-1]):
        for yv in (ys[0], ys[-1]):
            apply_overrides(cfg, [f"{x_key}={float(xv)!r}", f"{y_key}={float(yv)!r}"])
    if method == "moreau":
        return _moreau_map(cfg, x_key, xs, y_key, ys, transient_s, record_s, step_s,
                           executor, workers, progress)  # fmt: skip
    if method != "firmware":
        raise ConfigError("--method", "method", f"one of {', '.join(METHODS)}, got {method}")
    batched.check_vectorisable(cfg)
    cells = [(float(x), float(y)) for y in ys for x in xs]
    duration = transient_s + record_s
    fn = functools.partial(_firmware_cells, cfg, x_key, y_key, duration, transient_s)
    with executor_for(executor, workers) as ex:
        tasks = firmware_tasks(len(cells), ex.workers)
        parts = ex.map(
            fn, [[cells[i] for i in t] for t in tasks], progress=progress,
            weights=[len(t) for t in tasks],
        )  # fmt: skip
    rows = in_order(tasks, parts, len(cells))
    shape = (ys.size, xs.size)

    def col(i: int, dtype: type = float) -> np.ndarray:
        return np.array([r[i] for r in rows], dtype=dtype).reshape(shape)

    return RegimeMap(
        x_key, y_key, xs, ys, method, transient_s, record_s,
        label=col(0, object).astype(str), value=col(1), period_s=col(2),
        fault=col(3, object).astype(str),
    )  # fmt: skip


def _moreau_map(
    cfg: Config, x_key: str, xs: np.ndarray, y_key: str, ys: np.ndarray, transient_s: float,
    record_s: float, step_s: float, executor: Executor | None, workers: int,
    progress: Callable[[int, int], None] | None,
) -> RegimeMap:  # fmt: skip
    for key in (x_key, y_key):
        if key not in MOREAU_KEYS:
            raise ConfigError(
                "--x/--y", key,
                f"one of {', '.join(MOREAU_KEYS)} for --method moreau (any key: firmware)",
            )  # fmt: skip
    p = ClosedLoopParams.from_config(cfg)
    kw: dict[str, np.ndarray | float] = {
        MOREAU_KEYS[x_key]: xs[None, :],
        MOREAU_KEYS[y_key]: ys[:, None],
    }
    kw.setdefault("q0_rad", cfg.plant.q0_rad)
    res = cl.simulate(
        p, step_s=step_s, transient_s=transient_s, record_s=record_s, workers=workers,
        executor=executor, progress=progress, **kw,
    )  # fmt: skip
    lab = classify(res)
    shape = (ys.size, xs.size)
    lab = np.broadcast_to(lab, shape)
    return RegimeMap(
        x_key, y_key, xs, ys, "moreau", transient_s, record_s,
        label=np.asarray(lab).astype(str),
        value=np.broadcast_to(_colour(lab, res.q_rad, res.amp_second_half_rad), shape).copy(),
        period_s=np.broadcast_to(res.period_s, shape).copy(),
        fault=np.full(shape, ""),
    )  # fmt: skip
