"""Running the identification: experiments through the configured driver, records, outputs.

Each experiment of :mod:`rt_ctrl.identify.experiments` runs through
:func:`rt_ctrl.runtime.loop.run` (the loop of ``rt-ctrl run``) against a fresh driver from
``driver_factory`` (default :func:`rt_ctrl.app.run.make_driver`): lockstep against the
virtual rig, or the HIL rig and the real drive by configuration. Its ticks go to a
run record (``<out>/<experiment>.mcap``, with the resolved config, the plan and the
experiment's name in the metadata) and to memory; the fit runs on the memory copy,
``--from`` on the files (:func:`load_records`), so the two can be compared.

The record's ``late_s`` and ``run_s`` are 0 (the loop does not hand them out per
tick), ``statusword`` 0 and ``torque_actual_nm`` NaN; phase changes are /event
messages of kind ``phase`` (phase name and segment), which the fits use.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import platform
import queue
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import IO, Any

import yaml

from rt_ctrl import __version__
from rt_ctrl.config import Config, config_to_dict, parse_config
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.control.safety import Fault
from rt_ctrl.drivers.base import Driver
from rt_ctrl.errors import ConfigError
from rt_ctrl.files import atomic_output
from rt_ctrl.identify.experiment import END_OF_PLAN, Experiment, Phase
from rt_ctrl.identify.experiments import EXPERIMENT_CLASSES
from rt_ctrl.identify.fit import ExperimentData, IdentifyError
from rt_ctrl.identify.plan import EXPERIMENTS, Plan, plan_from_mapping, plan_to_dict
from rt_ctrl.identify.report import (
    format_next_step,
    model_section,
    report_dict,
    report_markdown,
)
from rt_ctrl.identify.result import Identification, fit_all
from rt_ctrl.record.reader import read_record
from rt_ctrl.record.recorder import MemorySink, ProcessSink, Recorder, Sink, TeeSink, TickLayout
from rt_ctrl.runtime.loop import RunResult, run, tick_layout

#: per experiment: ticks run, periods the realtime clock skipped, late ticks, samples
#: missing or bad (tolerated by the safety layer), commands clamped at the torque limit
TIMING_KEYS = ("ticks", "missed_ticks", "late_ticks", "bad_samples", "saturated_ticks")


class Progress:
    """Progress lines on a stream, printed by a thread so the loop never waits on it.

    Not a terminal: one line per experiment step. A terminal: one line rewritten.
    Not the CLI's tqdm bar (:mod:`rt_ctrl.cli.progress`): the lines are experiment
    steps whose number and length the arm decides (a breakaway ramp ends when the arm
    moves), so an ETA would be invented, and they must leave the tick through this
    queue, which a bar redrawn from the loop's thread would not.
    """

    def __init__(self, stream: IO[str] | None) -> None:
        self.stream = stream
        self.tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())
        self._q: queue.SimpleQueue[str | None] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        if stream is not None:
            self._thread = threading.Thread(target=self._print, daemon=True)
            self._thread.start()

    def say(self, line: str, final: bool = False) -> None:
        if self.stream is not None:
            self._q.put(("\x00" if final else "") + line)

    def _print(self) -> None:
        assert self.stream is not None
        width = 0
        while (line := self._q.get()) is not None:
            final = line.startswith("\x00")
            line = line.lstrip("\x00")
            if self.tty and not final:
                self.stream.write("\r" + line.ljust(width))
                width = len(line)
            else:
                self.stream.write(
                    ("\r" + " " * width + "\r" if self.tty and width else "") + line + "\n"
                )
                width = 0
            self.stream.flush()

    def close(self) -> None:
        if self._thread is not None:
            self._q.put(None)
            self._thread.join(timeout=5.0)
            self._thread = None


class PhaseRecorder(Recorder):
    """The record of an experiment: the loop's rows, and each phase change an event and a line."""

    def __init__(self, sink: Sink, exp: Experiment, progress: Progress, layout: TickLayout) -> None:
        super().__init__(sink, exp.period_s, layout=layout)
        self.exp = exp
        self.progress = progress
        self._phase, self._segment = -1, -1

    def ticker(self, source: object, attrs: Sequence[str]) -> Callable[..., None]:
        """The loop's tick (:meth:`Recorder.ticker`), then the experiment's phase: a change
        of phase or segment becomes an event and a progress line (rare, off the tick's
        arithmetic)."""
        row = super().ticker(source, attrs)
        e = self.exp

        def tick(k: int, t_s: float, *rest: Any) -> None:
            row(k, t_s, *rest)
            if e.phase != self._phase or e.segment != self._segment:
                self._phase_changed(t_s, self._phase, self._segment)
                self._phase, self._segment = int(e.phase), e.segment

        return tick

    def _phase_changed(self, t: float, last_phase: int, last_segment: int) -> None:
        # Rare (one per experiment step): the event and the line are built here.
        e = self.exp
        ph = Phase(e.phase)
        self.event(t, "phase", f"{ph.name.lower()} {e.segment}", phase=ph.name, segment=e.segment)
        line = e.progress_line(last_phase, last_segment)
        if line:
            self.progress.say(line)


# --------------------------------------------------------------------------- running


@dataclasses.dataclass
class ExperimentRun:
    """One experiment as run: its data, the loop's result and where its record is."""

    name: str
    data: ExperimentData
    result: RunResult
    record_path: Path | None
    finished: bool
    experiment_s: float  #: control time it took [s]
    timing: dict[str, int] = dataclasses.field(default_factory=dict)  #: TIMING_KEYS


def _meta(cfg: Config, plan: Plan, name: str) -> dict[str, Any]:
    now = datetime.datetime.now(datetime.UTC)
    return {
        "rt_ctrl_version": __version__,
        "python": platform.python_version(),
        "host": platform.node(),
        "start_utc": now.isoformat(timespec="milliseconds"),
        "start_unix_ns": time.time_ns(),
        "driver_kind": cfg.driver.kind,
        "clock": cfg.loop.clock,
        "identify_experiment": name,
        "identify_plan": plan_to_dict(plan),
        "period_s": 1.0 / cfg.loop.rate_hz,
        "config": config_to_dict(cfg),
    }


def run_experiment(
    name: str, cfg: Config, plan: Plan, driver: Driver, out_dir: Path | None, progress: Progress
) -> ExperimentRun:
    """Run one experiment through the loop; record it; raise IdentifyError if it ended early.

    The record is closed (and kept) on every path; the loop has already stopped the
    drive at zero torque when this returns or raises.
    """
    from rt_ctrl.app.run import make_clock  # the composition root's clock for this config

    period = 1.0 / cfg.loop.rate_hz
    exp = EXPERIMENT_CLASSES[name](cfg, plan, period)
    mem = MemorySink()
    path = out_dir / f"{name}.mcap" if out_dir is not None else None
    sink: Sink = (
        TeeSink([ProcessSink(path, blocking=cfg.loop.clock == "lockstep", overwrite=True), mem])
        if path is not None
        else mem
    )
    sink.put_meta(_meta(cfg, plan, name))
    fw = Firmware.from_config(cfg, law=exp)
    recorder = PhaseRecorder(sink, exp, progress, tick_layout(fw))
    bound = exp.duration_bound_s()
    progress.say(f"{name:10s} start (it ends itself; capped at {bound:.0f} s)", final=True)
    result: RunResult | None = None
    try:
        result = run(
            driver,
            fw,
            make_clock(cfg),
            bound,
            read_timeout_s=cfg.loop.read_timeout_s,
            enable_timeout_s=cfg.loop.enable_timeout_s,
            recorder=recorder,
        )
    finally:
        finished = exp.finished and fw.fault == Fault.STOPPED and fw.fault_reason == END_OF_PLAN
        summary = {
            "experiment": name,
            "finished": finished,
            "ticks": recorder.rows,
            "fault": None if finished else (Fault(fw.fault).name if fw.fault else "UNFINISHED"),
            "fault_reason": None if finished else fw.fault_reason,
            "bad_samples": fw.bad_samples_total,
            "saturated_ticks": exp.saturated_ticks,
            "missed_ticks": result.missed_ticks if result is not None else 0,
            "late_ticks": result.late_ticks if result is not None else 0,
            "driver_errors": result.driver_errors if result is not None else [],
        }
        recorder.close(summary)
    lost = sink.lost_rows
    t_exp = recorder.rows * period
    data = ExperimentData.from_ticks(name, mem.ticks, mem.events, period)
    timing = {k: int(summary[k]) for k in TIMING_KEYS}  # type: ignore[call-overload]
    run_ = ExperimentRun(name, data, result, path, finished, t_exp, timing)
    if not finished:
        why = fw.fault_reason or f"the plan did not end within its bound of {bound:.0f} s"
        progress.say(f"{name:10s} ended early at t = {t_exp:.3f} s: {why}", final=True)
        raise IdentifyError(
            f"{name}: ended at zero torque after {t_exp:.3f} s: {why}"
            + (f" (record: {path})" if path else "")
        )
    if lost:
        raise IdentifyError(f"{name}: the record lost {lost} rows (writer too slow?)")
    progress.say(f"{name:10s} done: {t_exp:.1f} s, {fw.bad_samples_total} bad samples", final=True)
    return run_


def timing_problems(report: dict[str, Any]) -> str:
    """Ticks skipped or samples missing in any experiment, in words ("" if none)."""
    parts = []
    for name, t in report.get("timing", {}).items():
        lost = [f"{t[k]} {k.replace('_', ' ')}" for k in ("missed_ticks", "bad_samples") if t[k]]
        if lost:
            parts.append(f"{name}: {', '.join(lost)}")
    return "; ".join(parts)


@dataclasses.dataclass
class IdentifyOutcome:
    """What ``identify`` produced: the fits, the report and the files written."""

    ident: Identification
    report: dict[str, Any]
    runs: list[ExperimentRun]
    files: list[Path]
    experiment_s: float  #: control time of all experiments [s]
    wall_s: float


def identify(
    cfg: Config,
    plan: Plan,
    out_dir: str | Path | None,
    experiments: Iterable[str] = EXPERIMENTS,
    *,
    driver_factory: Callable[[Config], Driver] | None = None,
    progress: IO[str] | None = None,
    plots: Callable[[Identification, Path], list[Path]] | None = None,
) -> IdentifyOutcome:
    """Run the experiments in order, fit, and write the outputs into ``out_dir``.

    ``cfg`` is the run configuration (driver, loop, encoder, controller limits) and
    its model the prior (gains of the loops, feed-forward, next-step comparison).
    """
    if driver_factory is None:
        from rt_ctrl.app.run import make_driver

        driver_factory = make_driver
    names = _check_names(experiments)
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    prog = Progress(progress)
    wall0 = time.perf_counter()
    runs: list[ExperimentRun] = []
    try:
        for name in names:
            runs.append(run_experiment(name, cfg, plan, driver_factory(cfg), out, prog))
    finally:
        prog.close()
    data = {r.name: r.data for r in runs}
    ident = fit_all(data, plan, cfg.model, cfg.encoder.counts_per_rev / (2.0 * math.pi))
    report = report_dict(ident, cfg)
    t_exp = sum(r.experiment_s for r in runs)
    report["experiment_s"] = t_exp
    report["records"] = [str(r.record_path) for r in runs if r.record_path]
    report["timing"] = {r.name: r.timing for r in runs}
    files = write_outputs(ident, report, out, plots) if out is not None else []
    return IdentifyOutcome(ident, report, runs, files, t_exp, time.perf_counter() - wall0)


def virtual_arm_config(
    path: str | Path | None, overrides: Iterable[str], arm_overrides: Iterable[str]
) -> Config:
    """The configuration the virtual arm of an identification is built from.

    The ``model`` section of a run configuration is the identification's prior: its
    ``--set model.*`` overrides change what the experiments expect, not the arm they
    measure. The arm takes the file and the other overrides (plant, encoder, driver),
    then ``arm_overrides`` (``--plant-set``), which reach the arm alone. Only a virtual
    arm can be set: with ``driver.kind: cia402`` (a real drive, or sim-plant serve with
    its own configuration) ``arm_overrides`` are refused.
    """
    from rt_ctrl.config import load_config

    arm_overrides = list(arm_overrides)
    kept = [o for o in overrides if not o.strip().startswith("model.")]
    arm = load_config(path, [*kept, *arm_overrides])
    if arm_overrides and arm.driver.kind == "cia402":
        raise ConfigError(
            "rt-ctrl identify",
            "--plant-set",
            "sets the virtual arm of driver.kind sim or sim_can; with cia402 the arm is "
            "the lab's (or sim-plant serve's own --config)",
        )
    return arm


def _check_names(experiments: Iterable[str]) -> list[str]:
    names = list(dict.fromkeys(experiments))
    bad = [n for n in names if n not in EXPERIMENTS]
    if bad or not names:
        raise ConfigError(
            "rt-ctrl identify",
            "--experiments",
            f"unknown experiment {', '.join(bad) or '(none)'}: expected a comma-separated "
            f"subset of {','.join(EXPERIMENTS)}",
        )
    return [n for n in EXPERIMENTS if n in names]  # always in the plan's order


# --------------------------------------------------------------------------- records


def load_records(
    from_dir: str | Path, timing: dict[str, dict[str, int]] | None = None
) -> tuple[dict[str, ExperimentData], Plan, Config]:
    """The experiments' data, the plan and the config from the records in ``from_dir``.

    ``timing``, if given, receives each record's :data:`TIMING_KEYS` from its summary.
    """
    d = Path(from_dir)
    data: dict[str, ExperimentData] = {}
    plan: Plan | None = None
    cfg: Config | None = None
    for name in EXPERIMENTS:
        path = d / f"{name}.mcap"
        if not path.exists():
            continue
        rec = read_record(path)
        if rec.meta.get("identify_experiment") != name:
            raise IdentifyError(
                f"{path}: not a record of the {name} experiment of "
                "rt-ctrl identify (no identify_experiment metadata)"
            )
        summary = rec.summary or {}
        if summary.get("finished") != "true":
            raise IdentifyError(
                f"{path}: the experiment did not finish "
                f"({summary.get('fault_reason') or 'record cut short'})"
            )
        p = plan_from_mapping(json.loads(rec.meta["identify_plan"]), f"{path} (plan)")
        if plan is not None and p != plan:
            raise IdentifyError(f"{path}: recorded with another plan than the other records")
        plan = p
        cfg = cfg or rec.resolved_config()
        period = float(json.loads(rec.meta["period_s"]))
        data[name] = ExperimentData.from_ticks(name, rec.ticks, rec.events, period)
        if timing is not None:
            timing[name] = {k: int(json.loads(summary.get(k, "0"))) for k in TIMING_KEYS}
    if plan is None or cfg is None:
        raise IdentifyError(
            f"{d}: no identification records (breakaway.mcap, presliding.mcap, velocity.mcap, "
            "inertia.mcap) found"
        )
    return data, plan, cfg


def refit(
    from_dir: str | Path,
    out_dir: str | Path | None = None,
    *,
    plots: Callable[[Identification, Path], list[Path]] | None = None,
    cfg: Config | None = None,
) -> IdentifyOutcome:
    """Fit again from the records in ``from_dir`` (no rig); outputs into out_dir (default: it).

    ``cfg`` (default: the recorded config) gives the prior and the controller of the
    next step.
    """
    wall0 = time.perf_counter()
    timing: dict[str, dict[str, int]] = {}
    data, plan, rec_cfg = load_records(from_dir, timing)
    cfg = cfg or rec_cfg
    cpr = rec_cfg.encoder.counts_per_rev / (2.0 * math.pi)  # the recorded encoder's
    ident = fit_all(data, plan, cfg.model, cpr)
    report = report_dict(ident, cfg)
    report["experiment_s"] = sum(len(d.t) * d.period_s for d in data.values())
    report["records"] = [str(Path(from_dir) / f"{n}.mcap") for n in data]
    report["timing"] = timing
    out = Path(out_dir if out_dir is not None else from_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = write_outputs(ident, report, out, plots)
    return IdentifyOutcome(
        ident, report, [], files, report["experiment_s"], time.perf_counter() - wall0
    )


# --------------------------------------------------------------------------- outputs


def model_yaml(ident: Identification, report: dict[str, Any]) -> str:
    """The ``model:`` section as YAML that ``rt-ctrl run --config`` loads as it is."""
    head = (
        f"# identified by rt-ctrl identify {__version__} from: {', '.join(ident.experiments)}"
        f"\n# kept from the config (not measured): "
        f"{', '.join(report['kept_from_config']) or 'nothing'}\n"
    )
    section = model_section(
        ident.model,
        "dynamic.sigma0_nm_rad" in ident.identified,
        "dynamic.sigma1_nms_rad" in ident.identified,
    )
    return head + yaml.safe_dump(section, sort_keys=False)


def write_outputs(
    ident: Identification,
    report: dict[str, Any],
    out: Path,
    plots: Callable[[Identification, Path], list[Path]] | None,
) -> list[Path]:
    """model.yaml, report.json, report.md and (if given a plotter) the PNGs."""
    files = []
    text = model_yaml(ident, report)
    parse_config(yaml.safe_load(text), str(out / "model.yaml"))  # never write what won't load
    for fname, content in (
        ("model.yaml", text),
        ("report.json", json.dumps(report, indent=1, sort_keys=True, allow_nan=False) + "\n"),
        ("report.md", report_markdown(report)),
    ):
        path = out / fname
        with atomic_output(path, f"identify {fname}") as fh:
            fh.write(content)
        files.append(path)
    if plots is not None:
        files += plots(ident, out)
    return files


def next_step_text(report: dict[str, Any]) -> str:
    """The next step of a report, as printed."""
    return format_next_step(report["next_step"])
