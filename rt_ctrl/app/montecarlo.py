"""Monte Carlo over perturbed plants: the distributions of a run's metrics per control law.

Each sample is the run configuration with the ``--vary`` keys drawn from their
distributions; every law of ``laws`` runs on the same samples (the firmware against the
virtual rig, as ``rt-ctrl run``). Sample i draws from its own stream,
``numpy.random.default_rng([seed, i])``, the keys in the order given, so a sample's
values, and its results, never depend on how the samples are split into tasks or where
the tasks run. Laws that declare themselves vectorisable (:mod:`rt_ctrl.simulation.batched`)
run batched, bit for bit the scalar loop; the others run one by one in the scalar loop.

The metrics of a run (over the judged window, the second half of the run by default):
its class (origin, equilibrium_set, limit_cycle, decaying, or fault), the final error
|q_ref - q| [counts], the largest |q_ref - q| over the window's second half [counts],
the sticking fraction and the fault (if any). With ``scorecard`` every sample runs in
the scalar loop (as ``rt-ctrl run``, the compiled plant where numba is installed) and its
metrics add the scorecard's of its summary (:data:`SCORECARD_METRICS`,
:mod:`rt_ctrl.analysis.metrics`, :mod:`rt_ctrl.runtime.summary`): what ``rt-ctrl compare``
judges a law by, over perturbed plants instead of its fixed tasks. A metric a run does
not have (null: no settling, no reversal of q_ref) is left out of its distribution and
counted (``missing``); ``hunting`` is a share of the samples.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rt_ctrl.analysis.behaviour import classify, window_stats
from rt_ctrl.app.run import run_config
from rt_ctrl.config import Config, apply_overrides
from rt_ctrl.errors import ConfigError, LawError
from rt_ctrl.simulation import batched
from rt_ctrl.simulation.executor import Executor, executor_for
from rt_ctrl.simulation.regime_map import FAULT, firmware_tasks, in_order

#: the distributions of ``--vary KEY=DIST`` and their arguments
DISTS = {
    "uniform": "uniform(LO,HI)",
    "normal": "normal(MEAN,SD)",
    "lognormal": "lognormal(MEDIAN,SIGMA) (log of the value normal with that sd)",
    "loguniform": "loguniform(LO,HI) (LO, HI > 0)",
    "randint": "randint(LO,HI) (integers, both ends included)",
    "choice": "choice(A,B,...) (any config values, equally likely)",
}
METRICS = ("final_error_counts", "max_error_counts", "stick_fraction")
#: the scorecard's numeric metrics a run's summary gives (``scorecard``), beside METRICS
SCORECARD_METRICS = (
    "steady_error_counts", "settling_time_s", "rest_torque_nm", "tracking_rms_rad",
    "hunting_ptp_rad", "reversal_spike_rad", "peak_torque_nm", "energy_nm2s",
)  # fmt: skip
_DIST_RE = re.compile(r"^\s*([a-z]+)\s*\((.*)\)\s*$")


@dataclass(frozen=True)
class Vary:
    """One ``KEY=DIST``."""

    key: str
    dist: str
    args: tuple[str, ...]

    def draw(self, rng: np.random.Generator) -> str:
        """The value for one sample, as a config override's text."""
        if self.dist == "choice":
            return self.args[int(rng.integers(len(self.args)))]
        a, b = (float(x) for x in self.args)
        if self.dist == "uniform":
            v = rng.uniform(a, b)
        elif self.dist == "normal":
            v = rng.normal(a, b)
        elif self.dist == "lognormal":
            v = a * math.exp(rng.normal(0.0, b))
        elif self.dist == "loguniform":
            v = math.exp(rng.uniform(math.log(a), math.log(b)))
        else:  # randint
            return str(int(rng.integers(int(a), int(b) + 1)))
        return repr(float(v))


def parse_vary(text: str) -> Vary:
    """``KEY=DIST(ARGS)`` (see :data:`DISTS`)."""
    key, sep, rest = text.partition("=")
    m = _DIST_RE.match(rest)
    where = key.strip() or text
    if not sep or not m or m.group(1) not in DISTS:
        raise ConfigError(
            "--vary", where, f"KEY=DIST with DIST one of {', '.join(DISTS.values())}; got {text!r}"
        )
    dist = m.group(1)
    args = tuple(a.strip() for a in m.group(2).split(",") if a.strip())
    if dist == "choice":
        if not args:
            raise ConfigError("--vary", where, "choice(A,B,...) with at least one value")
        return Vary(key.strip(), dist, args)
    try:
        a, b = (float(x) for x in args)
    except ValueError:
        raise ConfigError("--vary", where, f"{DISTS[dist]}, got {text!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ConfigError("--vary", where, f"finite arguments, got {text!r}")
    if dist in ("uniform", "loguniform", "randint") and not a <= b:
        raise ConfigError("--vary", where, f"LO <= HI, got {text!r}")
    if dist in ("loguniform", "lognormal") and not a > 0.0:
        raise ConfigError("--vary", where, f"a positive first argument, got {text!r}")
    if dist in ("normal", "lognormal") and b < 0.0:
        raise ConfigError("--vary", where, f"a spread >= 0, got {text!r}")
    return Vary(key.strip(), dist, args)


def sample_overrides(varies: Sequence[Vary], seed: int, i: int) -> list[str]:
    """Sample ``i``'s overrides: its own stream, the keys in order."""
    rng = np.random.default_rng([seed, i])
    return [f"{v.key}={v.draw(rng)}" for v in varies]


def _metrics(label: str, x1_final: float, amp2: float, stick: float, fault: str,
             rpc: float) -> dict[str, Any]:  # fmt: skip
    return {
        "label": FAULT if fault else label,
        "final_error_counts": round(abs(x1_final) / rpc),
        "max_error_counts": round(amp2 / rpc),
        "stick_fraction": stick,
        "fault": fault,
    }


def _scalar(cfg: Config, transient_s: float, scorecard: bool = False) -> dict[str, Any]:
    res = run_config(cfg)
    log = res.log
    t = log.column("t_s")
    x1 = log.column("q_rad") - log.column("q_ref_rad")
    stuck = np.concatenate([[False], np.diff(log.column("counts")) == 0])
    st = window_stats(t, x1, stuck, transient_s)
    rpc = 2.0 * math.pi / cfg.encoder.counts_per_rev
    label = str(classify(st, origin_tol_rad=rpc)[()])
    fault = res.fault.name if res.fault else ""
    out = _metrics(label, float(x1[-1]), float(st.amp_second_half_rad[()]),
                   float(st.stick_fraction[()]), fault, rpc)  # fmt: skip
    if scorecard:
        out.update({k: res.summary.get(k) for k in SCORECARD_METRICS})
        out["hunting"] = res.summary.get("hunting")
    return out


def vectorised(cfg: Config) -> bool:
    """``cfg`` runs batched (its law declares itself vectorisable, the rig is in process)."""
    try:
        batched.check_vectorisable(cfg)
    except (LawError, ConfigError):
        return False
    return True


def _task(
    cfg: Config, varies: tuple[Vary, ...], seed: int, laws: tuple[str, ...], duration_s: float,
    transient_s: float, scorecard: bool, samples: Sequence[int],
) -> list[dict[str, dict[str, Any]]]:  # fmt: skip
    """One task: every law on ``samples``; per sample {law: metrics}."""
    base = apply_overrides(cfg, [f"loop.duration_s={duration_s!r}"])
    over = [sample_overrides(varies, seed, i) for i in samples]
    out: list[dict[str, dict[str, Any]]] = [{} for _ in samples]
    for law in laws:
        cfgs = [apply_overrides(base, [f"controller.law={law}", *o]) for o in over]
        if scorecard or not vectorised(cfgs[0]):
            for j, c in enumerate(cfgs):
                out[j][law] = _scalar(c, transient_s, scorecard)
            continue
        groups: dict[tuple, list[int]] = {}
        for j, c in enumerate(cfgs):
            groups.setdefault(batched.shared_values(c), []).append(j)
        for idx in groups.values():
            res = batched.simulate([cfgs[j] for j in idx], transient_s=transient_s)
            rpc = 2.0 * math.pi / cfgs[idx[0]].encoder.counts_per_rev
            lab = classify(res.stats, origin_tol_rad=rpc)
            for k, j in enumerate(idx):
                f = int(res.fault[k])
                out[j][law] = _metrics(
                    str(lab[k]), float(res.stats.q_rad[k]),
                    float(res.stats.amp_second_half_rad[k]),
                    float(res.stats.stick_fraction[k]), batched.Fault(f).name if f else "", rpc,
                )  # fmt: skip
    return out


@dataclass
class MonteCarlo:
    """The samples' overrides and, per law, each sample's metrics."""

    n: int
    seed: int
    varies: tuple[Vary, ...]
    laws: tuple[str, ...]
    duration_s: float
    transient_s: float
    overrides: list[list[str]]
    results: dict[str, list[dict[str, Any]]]
    scorecard: bool = False

    def metrics(self) -> tuple[str, ...]:
        """The metrics with a distribution in :meth:`summary`."""
        return METRICS + (SCORECARD_METRICS if self.scorecard else ())

    def summary(self) -> dict[str, dict[str, Any]]:
        """Per law: the share of each class, the fault count, and per metric the mean,
        the 5 %, 50 % and 95 % quantiles and the maximum over the samples that have it
        (``missing``: those that do not; all None where none has it); with the
        scorecard, the share of the samples that hunt."""
        out: dict[str, dict[str, Any]] = {}
        for law, rows in self.results.items():
            labels = [r["label"] for r in rows]
            s: dict[str, Any] = {
                "classes": {c: labels.count(c) / len(rows) for c in sorted(set(labels))},
                "faults": sum(1 for r in rows if r["fault"]),
            }
            for m in self.metrics():
                s[m] = _distribution([r.get(m) for r in rows])
            if self.scorecard:
                s["hunting"] = sum(1 for r in rows if r.get("hunting")) / len(rows)
            out[law] = s
        return out


def _distribution(values: Sequence[Any]) -> dict[str, Any]:
    v = np.array([x for x in values if x is not None], dtype=float)
    missing = len(values) - v.size
    if not v.size:
        return dict.fromkeys(("mean", "p5", "median", "p95", "max"), None) | {"missing": missing}
    q5, q50, q95 = np.quantile(v, [0.05, 0.5, 0.95])
    return {"mean": float(v.mean()), "p5": float(q5), "median": float(q50), "p95": float(q95),
            "max": float(v.max()), "missing": missing}  # fmt: skip


def montecarlo(
    cfg: Config,
    n: int,
    varies: Sequence[Vary],
    *,
    laws: Sequence[str] | None = None,
    seed: int = 0,
    duration_s: float = 20.0,
    transient_s: float | None = None,
    executor: Executor | None = None,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
    scorecard: bool = False,
) -> MonteCarlo:
    """``n`` samples of ``varies`` (see the module docstring), each run by every law of
    ``laws`` (default: the configured one) for ``duration_s``, judged after ``transient_s``
    (default: half of it); ``scorecard``: every run in the scalar loop, with the
    scorecard's metrics (the module docstring)."""
    if n < 1:
        raise ConfigError("--n", "n", f"at least 1 sample, got {n}")
    law_t = tuple(laws) if laws else (cfg.controller.law,)
    tr = 0.5 * duration_s if transient_s is None else transient_s
    vt = tuple(varies)
    overrides = [sample_overrides(vt, seed, i) for i in range(n)]
    # every key and value is checked before any work (an error names the key)
    base = apply_overrides(cfg, [f"loop.duration_s={duration_s!r}"])
    for law in law_t:
        for o in overrides[: min(n, 50)]:
            apply_overrides(base, [f"controller.law={law}", *o])
    fn = functools.partial(_task, cfg, vt, seed, law_t, duration_s, tr, scorecard)
    with executor_for(executor, workers) as ex:
        tasks = firmware_tasks(n, ex.workers, batch=20 if scorecard else 500)
        parts = ex.map(fn, [list(t) for t in tasks], progress=progress,
                       weights=[len(t) for t in tasks])  # fmt: skip
    rows = in_order(tasks, parts, n)
    results = {law: [r[law] for r in rows] for law in law_t}
    return MonteCarlo(n, seed, vt, law_t, duration_s, tr, overrides, results, scorecard)
