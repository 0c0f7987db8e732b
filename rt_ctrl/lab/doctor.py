"""Preflight of the lab PC for a run configuration: ``rt-ctrl doctor``.

Each check returns :class:`Check` (PASS, WARN or FAIL, one line of why, one
line of fix): the PC's in :mod:`rt_ctrl.lab.host` (kernel, limits, CPUs, read
below a root that tests point at a fake /proc and /sys tree), the devices' in
:mod:`rt_ctrl.lab.devices` (ports, the CAN interface, the drive probed by SDO
without enabling it). :func:`run_doctor` runs them all for a configuration.

FAIL means the run as configured will not work (or not safely); WARN means it
will work with less margin than it should have.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import can

from rt_ctrl.config import Config
from rt_ctrl.lab.devices import (
    check_eds,
    check_open_bus,
    check_protections,
    check_rated_torque,
    check_start_position,
    check_transport,
    default_eds,
    mapped_objects,
    probe_drive,
)
from rt_ctrl.lab.host import (
    CAP_IPC_LOCK,
    CAP_SYS_NICE,
    MAX_LATENCY_TIMER_MS,
    MIN_TXQUEUELEN,
    Check,
    Host,
    Status,
    _fail,
    check_governor,
    check_isolation,
    check_kernel,
    check_memlock,
    check_rt_settings,
    check_rtprio,
    check_smt,
)
from rt_ctrl.lab.preflight import check_latency

#: the doctor's checks and types, for scripts and tests: one place to import them from
__all__ = [
    "CAP_IPC_LOCK",
    "CAP_SYS_NICE",
    "MAX_LATENCY_TIMER_MS",
    "MIN_TXQUEUELEN",
    "Check",
    "Host",
    "Report",
    "Status",
    "check_eds",
    "check_rated_torque",
    "check_start_position",
    "default_eds",
    "mapped_objects",
    "probe_drive",
    "run_doctor",
]


@dataclass
class Report:
    checks: list[Check] = field(default_factory=list)

    @property
    def failed(self) -> bool:
        return any(c.status is Status.FAIL for c in self.checks)

    def counts(self) -> dict[str, int]:
        return {s.value: sum(c.status is s for c in self.checks) for s in Status}

    def to_json(self) -> dict[str, object]:
        return {
            "ok": not self.failed,
            "counts": self.counts(),
            "checks": [c.to_json() for c in self.checks],
        }

    def format(self) -> str:
        lines = []
        for c in self.checks:
            lines.append(f"{c.status.value}  {c.name}: {c.why}")
            if c.fix:
                lines.append(f"      fix: {c.fix}")
        n = self.counts()
        lines.append(f"{n['PASS']} pass, {n['WARN']} warn, {n['FAIL']} fail")
        return "\n".join(lines)


def run_doctor(
    cfg: Config,
    host: Host | None = None,
    *,
    probe: bool = False,
    open_bus: Callable[[Config], can.BusABC] | None = None,
    latency_s: float = 0.0,
) -> Report:
    """Every check for ``cfg``. ``open_bus`` (the CLI gives rt_ctrl.app.open_can_bus) opens
    the bus to see that python-can can; with ``probe`` the drive is read by SDO and the
    driver's PDO objects are checked in ``driver.eds``; ``latency_s`` [s] paces the loop's
    clock (at normal scheduling, then SCHED_FIFO where allowed) and recommends the
    settings the measured latency needs (0: not measured)."""
    host = host or Host()
    rep = Report()
    add = rep.checks.append
    add(check_kernel(host))
    add(check_rtprio(host, cfg))
    add(check_memlock(host, cfg))
    add(check_governor(host))
    add(check_smt(host))
    add(check_isolation(host, cfg))
    add(check_rt_settings(cfg))
    add(check_latency(cfg, latency_s))
    transport = list(check_transport(host, cfg))
    rep.checks.extend(transport)
    if cfg.driver.kind in ("sim_can", "cia402"):
        rep.checks.extend(check_protections(cfg))
    if cfg.driver.kind != "cia402":
        return rep
    bus: can.BusABC | None = None
    if any(c.status is Status.FAIL for c in transport):
        add(_fail("python-can bus", "not opened: a device check above failed", "fix that first"))
    elif open_bus is not None:
        check, bus = check_open_bus(cfg, open_bus)
        add(check)
    try:
        if probe:
            if bus is not None:
                rep.checks.extend(probe_drive(bus, cfg))
            else:
                add(_fail("drive answers SDO", "not probed: no bus", "fix the bus first"))
            eds = cfg.driver.eds or default_eds()
            rep.checks.extend(check_eds(eds, cfg.safety.cycle_counter_object))
    finally:
        if bus is not None:
            bus.shutdown()
    return rep
