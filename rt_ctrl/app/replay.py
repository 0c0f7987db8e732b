"""Replaying a run record through the firmware: the bit-exact check and what-if runs.

:func:`replay` builds the firmware from a configuration (by default the record's
own) and steps it on the recorded samples at the recorded control times: a
missing sample is replayed as missing, a command that could not be sent as a link
error, a skipped period as the longer step it was (the control time jumps). With
the record's own configuration the commands must come out identical, bit for bit,
for lockstep and wall-clock records alike; a changed configuration (``--set
controller.L=60``) gives the commands the firmware *would* have sent on the same
samples, open loop: the recorded arm never saw them.

:func:`replay_against_plant` instead closes the loop on the virtual plant from the
record's first position and with its reference, to compare the rig with the model.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rt_ctrl.config import Config, apply_overrides
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.control.safety import SAMPLE_MISSING
from rt_ctrl.record.reader import RunRecord
from rt_ctrl.record.recorder import FLAG_WRITE_FAILED


@dataclass
class ReplayResult:
    """Recorded and replayed commands, tick by tick, and where they first differ."""

    t_s: np.ndarray
    recorded_u_nm: np.ndarray
    replayed_u_nm: np.ndarray
    replayed_fault: np.ndarray
    config: Config

    @property
    def n(self) -> int:
        return len(self.t_s)

    @property
    def identical(self) -> int:
        """Ticks whose replayed command equals the recorded one bit for bit."""
        a = self.recorded_u_nm.view(np.int64)
        b = self.replayed_u_nm.view(np.int64)
        return int(np.count_nonzero(a == b))

    @property
    def first_difference(self) -> int | None:
        """Index of the first tick whose command differs (in any bit), or None."""
        diff = np.nonzero(self.recorded_u_nm.view(np.int64) != self.replayed_u_nm.view(np.int64))
        return int(diff[0][0]) if len(diff[0]) else None

    @property
    def max_abs_difference_nm(self) -> float:
        if not self.n:
            return 0.0
        return float(np.max(np.abs(self.replayed_u_nm - self.recorded_u_nm)))


#: ticks between two calls of a replay's ``progress``
PROGRESS_TICKS = 1 << 16


def replay(
    rec: RunRecord, cfg: Config | None = None, progress: Callable[[int, int], None] | None = None
) -> ReplayResult:
    """Step a firmware (of ``cfg``, default the record's config) on the record's samples.

    ``progress(ticks done, ticks in all)`` is called every :data:`PROGRESS_TICKS`."""
    cfg = cfg if cfg is not None else rec.resolved_config()
    fw = Firmware.from_config(cfg)
    t = rec.ticks
    n = len(t)
    out = np.empty(n, dtype=np.float64)
    faults = np.empty(n, dtype=np.uint8)
    times = t["t_s"].tolist()
    raw = t["raw_counts"].tolist()
    sample = t["sample"].tolist()
    flags = t["flags"].tolist()
    step, step_missing, link_error = fw.step, fw.step_missing, fw.link_error
    for i in range(n):
        if progress is not None and not i % PROGRESS_TICKS:
            progress(i, n)
        if sample[i] == SAMPLE_MISSING:
            step_missing(times[i])
        else:
            step(raw[i], times[i])
        if flags[i] & FLAG_WRITE_FAILED and not fw.fault:
            link_error()
        out[i] = fw.u  # what the record holds: the command after this tick's checks
        faults[i] = fw.fault
    if progress is not None:
        progress(n, n)
    return ReplayResult(t["t_s"].copy(), t["u_nm"].copy(), out, faults, cfg)


def what_if_config(rec: RunRecord, overrides: list[str]) -> Config:
    """The record's configuration with ``--set`` overrides applied (validated)."""
    return apply_overrides(rec.resolved_config(), overrides, deployment=False)


@dataclass
class PlantComparison:
    """The virtual plant closed-loop from the record's start, beside the recorded run."""

    t_s: np.ndarray
    recorded_q_rad: np.ndarray
    simulated_q_rad: np.ndarray
    recorded_u_nm: np.ndarray
    simulated_u_nm: np.ndarray

    def rms(self, a: np.ndarray, b: np.ndarray) -> float:
        return float(np.sqrt(np.mean((a - b) ** 2))) if len(a) else 0.0

    @staticmethod
    def max_abs(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.abs(a - b).max()) if len(a) else 0.0

    @property
    def q_rms_rad(self) -> float:
        return self.rms(self.simulated_q_rad, self.recorded_q_rad)

    @property
    def q_max_rad(self) -> float:
        return self.max_abs(self.simulated_q_rad, self.recorded_q_rad)

    @property
    def u_rms_nm(self) -> float:
        return self.rms(self.simulated_u_nm, self.recorded_u_nm)

    @property
    def u_max_nm(self) -> float:
        return self.max_abs(self.simulated_u_nm, self.recorded_u_nm)

    #: where both runs came to rest and the rests differ: why, in one line (else None)
    rest_note: str | None = None
    #: the start: the record's own plant state (a record of the virtual plant), or its
    #: first measured position at rest
    start: str = ""


def _rest_index(q: np.ndarray) -> int | None:
    """The first index from which ``q`` does not change to the end (None: still moving
    in the last tick, or at rest for fewer than two ticks)."""
    if len(q) < 2 or q[-1] != q[-2]:
        return None
    moving = np.flatnonzero(q != q[-1])
    return int(moving[-1]) + 1 if len(moving) else 0


def _rest_note(cmp: PlantComparison, r: float) -> str | None:
    """Both runs at rest at the end, but not at the same rest: the rest point is not
    unique for this compensator, and the RMS over the rest says nothing about the model."""
    a, b = _rest_index(cmp.recorded_q_rad), _rest_index(cmp.simulated_q_rad)
    if a is None or b is None:
        return None
    q_rec, q_sim = float(cmp.recorded_q_rad[-1]), float(cmp.simulated_q_rad[-1])
    u_rec, u_sim = float(cmp.recorded_u_nm[-1]), float(cmp.simulated_u_nm[-1])
    if q_rec == q_sim and u_rec == u_sim:
        return None
    start = max(a, b)
    before = slice(0, min(a, b))
    motion = (
        f"; until the first came to rest the rms differences are "
        f"{cmp.rms(cmp.simulated_q_rad[before], cmp.recorded_q_rad[before]):.3g} rad and "
        f"{cmp.rms(cmp.simulated_u_nm[before], cmp.recorded_u_nm[before]):.3g} Nm"
        if min(a, b) > 0
        else ""
    )
    why = (
        "with r = 1 the compensator holds +-Fs with the sign qhat decays from, so a "
        "rest's holding torque may take either sign"
        if r == 1.0
        else f"with r = {r:g} every point of the equilibrium set is a rest (rt-ctrl analyze "
        "equilibrium), and where the arm stops depends on how it arrives"
    )
    return (
        f"the rest point is not unique: both runs are at rest from tick {start} on, the "
        f"record at q = {q_rec:.6f} rad holding {u_rec:+.4f} Nm, the plant at "
        f"{q_sim:.6f} rad holding {u_sim:+.4f} Nm ({why}){motion}"
    )


def replay_against_plant(
    rec: RunRecord, cfg: Config | None = None, progress: Callable[[int, int], None] | None = None
) -> PlantComparison:
    """Run ``cfg`` (default: the record's) on the virtual plant, in lockstep, from the
    record's first position at rest, for the record's duration; align by control time.
    ``progress(ticks done, ticks in all)`` as :func:`rt_ctrl.app.run_config`'s."""
    from rt_ctrl.app.run import run_config  # the app layer composes the virtual rig

    base = cfg if cfg is not None else rec.resolved_config()
    t = rec.ticks
    if not len(t):
        raise ValueError("the record has no ticks")
    period = 1.0 / base.loop.rate_hz
    duration = float(t["t_s"][-1]) + period
    if rec.meta.get("driver_kind") in ("sim", "sim_can"):
        # a record of the virtual plant itself: its own start (or the what-if's), not the
        # quantised reading of it
        q0, v0 = base.plant.q0_rad, base.plant.v0_rad_s
        start = f"the record's own plant start, q0 = {q0:.6f} rad, v0 = {v0:g} rad/s"
    else:
        q0, v0 = float(t["q_rad"][0]), 0.0
        start = f"the record's first measured position, q0 = {q0:.6f} rad, at rest"
    sim_cfg = dataclasses.replace(
        base,
        plant=dataclasses.replace(base.plant, q0_rad=q0, v0_rad_s=v0),
        loop=dataclasses.replace(
            base.loop, clock="lockstep", duration_s=duration, record="", can_log=""
        ),
        driver=dataclasses.replace(base.driver, kind="sim"),
    )
    sim = run_config(sim_cfg, progress=progress).log.ticks
    # the record may have skipped periods: compare at the recorded ticks' indices
    idx = np.clip(t["k"], 0, len(sim) - 1)
    cmp = PlantComparison(
        t["t_s"].copy(),
        t["q_rad"].copy(),
        sim["q_rad"][idx],
        t["u_nm"].copy(),
        sim["u_nm"][idx],
        start=start,
    )
    cmp.rest_note = _rest_note(cmp, float(getattr(base.controller, "r", 1.0)))
    return cmp
