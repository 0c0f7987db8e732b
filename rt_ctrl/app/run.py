"""Wiring a run from a configuration: driver, firmware, clock, record, loop.

The composition root of a run (:mod:`rt_ctrl.app` re-exports its API): the one
place that knows both the firmware and the virtual rig; the firmware itself
never imports ``sim_plant``.
"""

from __future__ import annotations

import datetime
import functools
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np

from rt_ctrl import __version__
from rt_ctrl.analysis.metrics import MetricsAccumulator, MetricsSpec
from rt_ctrl.config import Config, config_to_dict
from rt_ctrl.config.checks import check_memory_ticks, protections, supervision_polls
from rt_ctrl.config.reader import show
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.control.law import ControlLaw
from rt_ctrl.drivers.base import Driver
from rt_ctrl.drivers.capture import CanCapture, CaptureBus, can_log_problem
from rt_ctrl.drivers.cia402 import LOST_COMM_ACTION_NAMES
from rt_ctrl.drivers.cia402_driver import Cia402Driver
from rt_ctrl.drivers.composed import compose
from rt_ctrl.drivers.inprocess import InProcessDriver
from rt_ctrl.drivers.rundir import RIG_NAMES
from rt_ctrl.drivers.sensor import EncoderClient, SerialEncoderSensor
from rt_ctrl.drivers.serial_encoder import SerialEncoderClient, open_serial_encoder
from rt_ctrl.drivers.serial_link import SerialPort
from rt_ctrl.errors import ConfigError, DriverInitError
from rt_ctrl.lab.preflight import check_start
from rt_ctrl.plugins import CONTROL_LAWS
from rt_ctrl.record.recorder import (
    CHUNK_S,
    LOCKSTEP_CHUNK_S,
    MemorySink,
    ProcessSink,
    ProgressSink,
    Recorder,
    Sink,
    TeeSink,
    TickLayout,
)
from rt_ctrl.record.sinks import TickLog
from rt_ctrl.runtime.loop import (
    Clock,
    LockstepClock,
    OverrunPolicy,
    PacedClock,
    RealtimeClock,
    RunResult,
    run,
    tick_layout,
)
from rt_ctrl.runtime.stop import StopRequest
from rt_ctrl.runtime.summary import band_rad, summarize
from rt_ctrl.sim_plant.can_stack import CanStack, build_can_stack
from rt_ctrl.sim_plant.rig import build_rig


def make_clock(cfg: Config) -> Clock:
    """The loop's clock: lockstep (simulated time), realtime (monotonic deadlines) or paced
    (simulated time on monotonic deadlines, late ticks run late)."""
    lp = cfg.loop
    if lp.clock == "realtime":
        return RealtimeClock(lp.rate_hz, spin_s=lp.spin_s, late_threshold_s=lp.late_threshold_s)
    if lp.clock == "paced":
        return PacedClock(lp.rate_hz, spin_s=lp.spin_s, late_threshold_s=lp.late_threshold_s)
    return LockstepClock(lp.rate_hz)


def make_driver(cfg: Config, capture: CanCapture | None = None) -> Driver:
    """The driver named by ``driver.kind``; ``capture`` taps its CAN bus (CAN drivers only)."""
    if cfg.driver.kind == "sim" and cfg.inject.faults.strip():
        raise ConfigError(
            "config", "driver.kind", "expected sim_can or cia402 with inject.faults set, got sim"
        )
    if cfg.driver.kind == "sim":
        return InProcessDriver(build_rig(cfg))
    if cfg.driver.kind == "sim_can":
        stack = build_can_stack(cfg)
        return cia402_driver(
            cfg, _tapped(stack.controller_bus, capture), stack_encoder_client(cfg, stack)
        )
    if cfg.driver.kind == "cia402":
        return cia402_driver(cfg, _tapped(open_can_bus(cfg), capture), open_encoder(cfg))
    raise ValueError(f"unknown driver kind {cfg.driver.kind!r}")  # config validation prevents this


def _tapped(bus: can.BusABC, capture: CanCapture | None) -> can.BusABC:
    return bus if capture is None else CaptureBus(bus, capture)


def open_can_bus(cfg: Config) -> can.BusABC:
    """The python-can bus of ``driver.can`` (interface, channel, bitrate)."""
    c = cfg.driver.can
    extra: dict[str, Any] = {}
    if c.interface in ("slcan", "rtslcan"):
        extra = {"tty_baudrate": c.tty_baudrate, "sleep_after_open": c.sleep_after_open_s}
    try:
        return can.Bus(interface=c.interface, channel=c.channel, bitrate=c.bitrate, **extra)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        hint = ""
        if c.channel in RIG_NAMES and "sim-plant" not in str(exc):
            hint = " (is the virtual rig running? sim-plant serve --config <this config>)"
        raise DriverInitError(f"CAN {c.interface} {c.channel!r}: {exc}{hint}") from exc


def open_encoder(cfg: Config) -> EncoderClient | None:
    """The serial encoder client if position comes from the encoder, else None."""
    if cfg.driver.position_source != "encoder":
        return None

    e = cfg.driver.encoder
    return open_serial_encoder(
        e.port, e.baudrate, cfg.encoder.counts_per_rev, e.single_turn_bits, e.multi_turn_bits
    )


def encoder_client(cfg: Config, port: SerialPort) -> SerialEncoderClient:
    """The serial encoder client of ``cfg`` on an open ``port`` (a device, a pty, a line)."""
    e = cfg.driver.encoder
    return SerialEncoderClient(
        port, cfg.encoder.counts_per_rev, e.single_turn_bits, e.multi_turn_bits
    )


def stack_encoder_client(cfg: Config, stack: CanStack) -> SerialEncoderClient | None:
    """The client on the in-process stack's encoder line; None when the stack has none."""
    return None if stack.encoder_port is None else encoder_client(cfg, stack.encoder_port)


def cia402_driver(cfg: Config, bus: can.BusABC, encoder: EncoderClient | None = None) -> Driver:
    """The CiA 402 drive of ``cfg`` on ``bus`` (it shuts the bus down on close), with its
    position from ``encoder`` (a :class:`~rt_ctrl.drivers.sensor.SerialEncoderSensor`
    beside it, requested right after each SYNC) or, without one, from its own 0x6064."""
    sensor = SerialEncoderSensor(encoder) if encoder is not None else None
    sf = cfg.safety
    check = (sf.position_margin_counts, sf.position_offset_counts)  # the drive's 0x6064 beside
    return compose(cia402_actuator(cfg, bus), sensor, check)


def cia402_actuator(cfg: Config, bus: can.BusABC) -> Cia402Driver:
    """The CiA 402 drive of ``cfg`` on ``bus`` alone (its sample's counts are 0x6064)."""
    d = cfg.driver
    return Cia402Driver(
        bus,
        node_id=d.node_id,
        period_s=1.0 / cfg.loop.rate_hz,
        max_torque_nm=cfg.controller.torque_limit_nm,
        master_node_id=d.master_node_id,
        heartbeat_ms=d.heartbeat_ms,
        drive_heartbeat_ms=d.drive_heartbeat_ms,
        consumer_heartbeat_ms=d.consumer_heartbeat_ms,
        rpdo_deadline_ms=d.rpdo_deadline_ms,
        lost_comm_action=LOST_COMM_ACTION_NAMES[d.lost_comm_action],
        sdo_timeout_s=d.sdo_timeout_s,
        step_timeout_s=d.step_timeout_s,
        fault_reset=d.fault_reset,
        rated_torque_range_nm=(d.rated_torque_min_nm, d.rated_torque_max_nm),
        poll_ms=d.supervision_poll_ms,
        allow_unsupervised=d.allow_unsupervised,
        torque_actual_margin_nm=d.torque_actual_margin_nm,
        cycle_counter_index=cfg.safety.cycle_counter_object,
        polls_per_tick=supervision_polls(cfg)[1],
        require_sync_stepped=cfg.loop.clock == "paced",
    )


def run_metadata(cfg: Config) -> dict[str, Any]:
    """What a record says about its run: versions, host, start time, driver, the config."""
    c = cfg.driver
    channel = {"sim": "in-process rig", "sim_can": "in-process CAN hub"}.get(
        c.kind, f"{c.can.interface} {c.can.channel}"
    )
    uname = platform.uname()
    return {
        "rt_ctrl_version": __version__,
        "git_revision": _git_revision(),
        "python": sys.version.split()[0],
        "os": f"{uname.system} {uname.release}",
        "kernel": uname.version,
        "host": uname.node,
        "argv": list(sys.argv),
        "start_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="milliseconds"),
        "start_unix_ns": time.time_ns(),
        "start_monotonic_s": time.monotonic(),
        "driver_kind": c.kind,
        "driver_channel": channel,
        "position_source": c.position_source if c.kind != "sim" else "rig",
        "clock": cfg.loop.clock,
        "rate_hz": cfg.loop.rate_hz,
        "seed": cfg.plant.seed,
        "config": config_to_dict(cfg),
    }


@functools.cache
def _git_revision() -> str:
    """The git revision of the source tree rt_ctrl runs from, where it is a clone; else ''.

    Asked once a process (two git calls, 4 to 8 ms): the code a process runs is the
    code it imported, whatever happens to the tree afterwards."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"],
            capture_output=True, text=True, timeout=2, check=False,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return ""
    rev = out.stdout.strip() if out.returncode == 0 else ""
    if rev:
        dirty = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=2, check=False,
        ).stdout.strip()  # fmt: skip
        rev += "+dirty" if dirty else ""
    return rev


def make_recorder(
    cfg: Config,
    *,
    record: str | Path | None = None,
    can_log: str | Path | None = None,
    keep_ticks: bool | None = None,
    settle_band_counts: float = 3.0,
    progress: Callable[[int, int], None] | None = None,
    overwrite: bool = False,
    record_dir: str | Path | None = None,
    layout: TickLayout | None = None,
) -> tuple[Recorder, CanCapture | None]:
    """The run's recorder: ticks to the ``record`` file (MCAP) and/or kept in memory.

    ``layout`` is the rows' (default: the core fields and ``controller.law``'s signals).

    ``keep_ticks`` (default: only without a record file) keeps every tick in memory
    for ``result.log``; a record file streams with bounded memory. A wall-clock run
    never waits on its writer (a chunk it cannot take is counted as lost); a
    lockstep run does. ``can_log`` captures the CAN bus of a CAN driver.
    ``progress(ticks done, ticks in all)`` is called at every chunk hand-over.
    The record and the CAN log are new files: one that exists is refused
    (:class:`~rt_ctrl.errors.OutputPathError`) unless ``overwrite``, a symbolic link always.
    ``record_dir`` instead of ``record``: a new record named by the UTC start time,
    ``DIR/run-YYYYmmddTHHMMSSZ.mcap`` (``-1``, ``-2``, ... if taken), made exclusively.
    """
    if record is not None and record_dir is not None:
        raise ConfigError(
            "command line", "--record-dir", "expected --record or --record-dir, not both"
        )
    streamed = record is not None or record_dir is not None
    keep = not streamed if keep_ticks is None else keep_ticks
    if keep:
        check_memory_ticks(cfg, "config")
    sinks: list[Sink] = [MemorySink()] if keep else []
    capture = None
    if streamed or can_log is not None:
        if can_log is not None and cfg.driver.kind == "sim":
            raise ConfigError("--can-log", "driver.kind", "expected sim_can or cia402, got sim")
        problem = can_log_problem(can_log) if can_log is not None else None
        if problem is not None:
            raise ConfigError("--can-log", show(str(can_log)), problem)
        proc = ProcessSink(
            # simulated time (lockstep, paced) waits for a full writer: nothing is lost
            record, can_log=can_log, blocking=cfg.loop.clock != "realtime",
            overwrite=overwrite, record_dir=record_dir,
        )  # fmt: skip
        proc.put_meta(run_metadata(cfg))
        sinks.append(proc)
        if can_log is not None:
            capture = CanCapture(proc.put_can)
    if progress is not None:
        sinks.append(ProgressSink(progress, round(cfg.loop.duration_s * cfg.loop.rate_hz)))
    sink = sinks[0] if len(sinks) == 1 else TeeSink(sinks) if sinks else Sink()
    band = band_rad(cfg.encoder.counts_per_rev, settle_band_counts)
    chunk_s = LOCKSTEP_CHUNK_S if cfg.loop.clock == "lockstep" else CHUNK_S
    if layout is None:
        law_cls: Any = CONTROL_LAWS.get(cfg.controller.law)
        layout = TickLayout.of_signals((s.name, s.doc) for s in law_cls.signals)
    period = 1.0 / cfg.loop.rate_hz
    metrics = MetricsAccumulator(
        MetricsSpec(cfg.encoder.counts_per_rev, period, cfg.loop.duration_s)
    )
    rec = Recorder(sink, period, layout=layout, band_rad=band, chunk_s=chunk_s, metrics=metrics)
    return rec, capture


def record_path_of(sink: Sink) -> Path | None:
    """The record file a sink writes (a ProcessSink, or one a TeeSink feeds), or None."""
    for s in sink.sinks if isinstance(sink, TeeSink) else [sink]:
        if isinstance(s, ProcessSink):
            return s.record_path
    return None


def run_config(
    cfg: Config,
    driver: Driver | None = None,
    *,
    record: str | Path | None = None,
    can_log: str | Path | None = None,
    keep_ticks: bool | None = None,
    settle_band_counts: float = 3.0,
    stop: StopRequest | None = None,
    on_enabled: Callable[[], None] | None = None,
    progress: Callable[[int, int], None] | None = None,
    law: ControlLaw | None = None,
    overwrite: bool = False,
    record_dir: str | Path | None = None,
) -> RunResult:
    """Run the closed loop described by ``cfg`` (against ``driver`` if given).

    Returns the result with its ``summary`` (:func:`rt_ctrl.runtime.summary.summarize`)
    and every tick in ``result.log.ticks``: kept in memory, or, when the run streamed
    them to its ``record`` (bounded memory however long), read back from that file
    the first time they are asked for (:class:`RecordedTicks`).
    The record file is finished (summary included) when this returns; see
    :func:`make_recorder` for ``record``, ``can_log`` and ``keep_ticks``.
    ``stop`` and ``on_enabled`` go to :func:`rt_ctrl.runtime.loop.run`; ``progress``,
    ``overwrite`` (replace an existing record or CAN log) and ``record_dir`` (a new,
    timestamped record there) to :func:`make_recorder`. ``summary["record_file"]``
    names the record written (or None). ``law`` is a control law built by hand,
    instead of ``controller.law``'s (it runs behind the same safety shell).
    """
    check_start(cfg)  # loop.preflight_s: a PC that cannot hold the loop refuses here
    fw = Firmware.from_config(cfg, law)
    recorder, capture = make_recorder(
        cfg, record=record, can_log=can_log, keep_ticks=keep_ticks,
        settle_band_counts=settle_band_counts, progress=progress, overwrite=overwrite,
        record_dir=record_dir, layout=tick_layout(fw),
    )  # fmt: skip
    lp = cfg.loop
    try:
        if driver is None:
            driver = make_driver(cfg, capture)
        result = run(
            driver,
            fw,
            make_clock(cfg),
            lp.duration_s,
            read_timeout_s=lp.read_timeout_s,
            enable_timeout_s=lp.enable_timeout_s,
            recorder=recorder,
            overrun=OverrunPolicy(lp.overrun, lp.max_missed_ticks, lp.max_missed_per_s),
            stop=stop,
            on_enabled=on_enabled,
        )
    except BaseException:
        recorder.close({"fault": "not run: the driver could not be built"})
        raise
    result.summary = summarize(result, cfg.encoder.counts_per_rev, settle_band_counts)
    recorder.close(result.summary)
    result.lost_record_rows = recorder.sink.lost_rows
    result.summary["lost_record_rows"] = result.lost_record_rows
    result.summary["record_error"] = recorder.sink.error
    path = record_path_of(recorder.sink)
    result.summary["record_file"] = str(path) if path is not None else None
    result.summary["protections"] = protections(cfg)
    if result.lost_record_rows or recorder.sink.error:
        result.summary["lost"] = True
    if record is not None and not result.log.kept:
        result.log = RecordedTicks(record, result.log.layout)
    return result


class RecordedTicks(TickLog):
    """The ticks of a run that streamed them to its record: read from the file when first
    asked for (the run itself kept none in memory), then held."""

    def __init__(self, path: str | Path, layout: TickLayout) -> None:
        super().__init__(None, layout)
        self.path = Path(path)
        self._ticks: np.ndarray | None = None

    @property
    def kept(self) -> bool:
        return True

    @property
    def ticks(self) -> np.ndarray:
        if self._ticks is None:
            from rt_ctrl.record.reader import read_record

            self._ticks = read_record(self.path).ticks
        return self._ticks
