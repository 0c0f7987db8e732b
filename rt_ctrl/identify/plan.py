"""The identification plan: limits, velocity loop and the four experiments, as frozen data.

A plan is what ``rt-ctrl identify`` runs (docs/identify.md). Every field has its
unit in its name and its allowed range in its metadata; :func:`plan_from_mapping`
validates a YAML mapping (``--plan FILE``) onto the defaults with one-line errors
naming the file, the key and what was expected, like the run configuration.

The defaults suit the lab rig of thesis Table 4.1 (friction about 0.4 to 0.6 Nm,
Stribeck velocity about 0.07 rad/s, J about 0.026 kg m^2) and take about 2.8
minutes of experiment time. :func:`quick_plan` is a shorter plan for tests.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from rt_ctrl.errors import ConfigError

EXPERIMENTS = ("breakaway", "presliding", "velocity", "inertia")


def _f(
    default: Any,
    doc: str,
    *,
    gt: float | None = None,
    ge: float | None = None,
    le: float | None = None,
) -> Any:
    meta = {"doc": doc, "gt": gt, "ge": ge, "le": le}
    if isinstance(default, tuple):
        return field(default_factory=lambda: default, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class Limits:
    """Bounds every experiment enforces; crossing one ends it at zero torque."""

    torque_nm: float = _f(1.5, "largest torque command; a ramp reaching it ends the run [Nm]", gt=0)
    speed_rad_s: float = _f(3.0, "|qhat| beyond this ends the run [rad/s]", gt=0)
    travel_rad: float = _f(3.0, "|q - q_start| beyond this ends the run [rad]", gt=0)


@dataclass(frozen=True)
class VelocityLoop:
    """The velocity loop on the observer's estimate that moves and holds the arm.

    u = kx (q_ref - q) + kv (v_ref - qhat) + feed-forward, with q_ref the integral of
    v_ref (the loop's integral action, kept exactly as a position). kx = J w^2 and
    kv = 2 zeta J w + extra_damping, with J the prior (the config's) inertia.
    """

    bandwidth_rad_s: float = _f(40.0, "natural frequency w of the loop [rad/s]", gt=0)
    damping: float = _f(1.0, "damping ratio zeta of the loop [-]", gt=0)
    extra_damping_nms_rad: float = _f(
        2.0, "damping added on top, to outweigh the falling Stribeck curve [Nm s/rad]", ge=0
    )
    accel_rad_s2: float = _f(10.0, "acceleration limit of the velocity reference [rad/s^2]", gt=0)
    observer_gain_per_s: float = _f(400.0, "gain L of the velocity observer [1/s]", gt=0)
    feedforward: float = _f(1.0, "share of the prior friction model fed forward [-]", ge=0, le=2)


@dataclass(frozen=True)
class BreakawayPlan:
    """Slow torque ramps from rest, both directions, at several positions, repeated."""

    positions_rad: tuple[float, ...] = _f((0.0, 0.8, -0.8), "ramp positions from the start [rad]")
    repeats: int = _f(2, "ramps per direction at each position", ge=1)
    start_fraction: float = _f(0.5, "ramp start torque as a share of the prior Fs [-]", ge=0, le=1)
    rate_nm_s: float = _f(0.2, "torque ramp rate up to the knee [Nm/s]", gt=0)
    knee_fraction: float = _f(
        0.9,
        "knee of the ramp as a share of the breakaway torque "
        "expected (the prior Fs, then the lowest seen) [-]",
        ge=0,
        le=1,
    )
    slow_rate_nm_s: float = _f(0.02, "torque ramp rate above the knee [Nm/s]", gt=0)
    detect_counts: int = _f(10, "motion from the ramp's start that ends the ramp [counts]", ge=1)
    confirm_ticks: int = _f(3, "ticks in a row beyond detect_counts that confirm motion", ge=1)
    settle_s: float = _f(0.4, "zero torque before each ramp, for the arm to rest [s]", gt=0)
    release_s: float = _f(0.3, "zero torque after each breakaway [s]", gt=0)
    move_speed_rad_s: float = _f(0.4, "speed of the moves between positions [rad/s]", gt=0)


@dataclass(frozen=True)
class PreslidingPlan:
    """A slow torque sinusoid at rest, well below breakaway: the presliding stiffness sigma0.

    u = A sin(2 pi f t), A = ``amplitude_fraction`` x the prior's smaller Fs, for
    ``periods`` periods after ``settle_s`` at zero torque (the rest noise); motion
    beyond ``max_motion_rad`` from the rest says the arm broke away and ends the run.
    """

    amplitude_fraction: float = _f(
        0.5, "torque amplitude as a share of the prior's smaller Fs [-]", gt=0, le=0.8
    )
    frequency_hz: float = _f(0.5, "frequency of the sinusoid [Hz] (quasi-static: slow)", gt=0)
    periods: int = _f(8, "periods of the sinusoid (one block each for the interval)", ge=3)
    settle_s: float = _f(0.5, "zero torque before, the arm at rest (its noise) [s]", gt=0)
    max_motion_rad: float = _f(
        1e-3,
        "motion from the rest beyond this (and 3 counts) says the arm broke away [rad]",
        gt=0,
    )
    release_s: float = _f(0.2, "zero torque after the sinusoid [s]", gt=0)


@dataclass(frozen=True)
class VelocityPlan:
    """Constant velocities, log-spaced, both directions: one friction point each."""

    v_min_rad_s: float = _f(0.02, "lowest speed (below the Stribeck velocity) [rad/s]", gt=0)
    v_max_rad_s: float = _f(2.0, "top speed [rad/s]", gt=0)
    n_speeds: int = _f(10, "number of speeds, log-spaced", ge=1)
    segment_s: float = _f(3.0, "longest time at one speed [s] (less if travel is short)", gt=0)
    settle_s: float = _f(0.6, "time at the start of a segment left out of the mean [s]", gt=0)
    travel_fraction: float = _f(0.8, "share of limits.travel_rad a segment may use [-]", gt=0, le=1)
    end_hold_s: float = _f(0.5, "hold at the end, bringing the arm to rest [s]", ge=0)


@dataclass(frozen=True)
class InertiaPlan:
    """A multisine torque around an offset velocity (the arm keeps slipping), both ways."""

    offset_rad_s: float = _f(0.6, "offset velocity the loop holds [rad/s]", gt=0)
    period_s: float = _f(0.5, "multisine period [s]: lines at k / period_s", gt=0)
    harmonics: tuple[int, ...] = _f((1, 2, 3, 4, 6, 8, 11, 15, 20), "excited harmonics k")
    amplitude_nm: float = _f(0.04, "torque amplitude of each line [Nm]", gt=0)
    segments: int = _f(4, "segments, alternating +offset and -offset", ge=2)
    discard_periods: int = _f(3, "periods at a segment's start left out (transient)", ge=0)
    loop_bandwidth_rad_s: float = _f(
        8.0, "natural frequency of the (softer) velocity loop here [rad/s]", gt=0
    )
    loop_damping: float = _f(1.0, "damping ratio of that loop [-]", gt=0)
    travel_fraction: float = _f(0.8, "share of limits.travel_rad a segment may use [-]", gt=0, le=1)
    end_hold_s: float = _f(0.5, "hold at the end, bringing the arm to rest [s]", ge=0)

    def periods_per_segment(self, travel_rad: float) -> int:
        """Whole periods per segment that the travel allows (at least discard + 1)."""
        n = int(self.travel_fraction * travel_rad / (self.offset_rad_s * self.period_s))
        return max(n, self.discard_periods + 1)


@dataclass(frozen=True)
class FitPlan:
    """How the measurements are fitted."""

    beta_free: bool = _f(False, "fit the Stribeck shape beta too (else fixed at beta)")
    beta: float = _f(1.0, "the Stribeck shape when it is not fitted [-]", gt=0)
    sigma_floor_nm: float = _f(
        1e-5,
        "torque uncertainty added to every constant-velocity point: the curve's model "
        "error [Nm] (the residuals widen the intervals where they show more)",
        gt=0,
    )
    command_delay_ticks: int = _f(
        1, "ticks from a command to the start of the period it acts over (CiA 402 CST: 1)", ge=0
    )


@dataclass(frozen=True)
class Plan:
    """The whole identification: limits, loop, experiments and fit."""

    limits: Limits = field(default_factory=Limits, metadata={"doc": "limits"})
    loop: VelocityLoop = field(default_factory=VelocityLoop, metadata={"doc": "velocity loop"})
    breakaway: BreakawayPlan = field(
        default_factory=BreakawayPlan, metadata={"doc": "breakaway experiment"}
    )
    presliding: PreslidingPlan = field(
        default_factory=PreslidingPlan, metadata={"doc": "presliding experiment"}
    )
    velocity: VelocityPlan = field(
        default_factory=VelocityPlan, metadata={"doc": "constant-velocity experiment"}
    )
    inertia: InertiaPlan = field(
        default_factory=InertiaPlan, metadata={"doc": "inertia experiment"}
    )
    fit: FitPlan = field(default_factory=FitPlan, metadata={"doc": "fit"})

    def speeds_rad_s(self) -> tuple[float, ...]:
        """The constant-velocity set-points, log-spaced from v_min to v_max."""
        v = self.velocity
        if v.n_speeds == 1:
            return (v.v_min_rad_s,)
        r = (v.v_max_rad_s / v.v_min_rad_s) ** (1.0 / (v.n_speeds - 1))
        return tuple(v.v_min_rad_s * r**i for i in range(v.n_speeds))


def quick_plan() -> Plan:
    """A short plan (about 40 s of experiment time) for tests and a first look."""
    return Plan(
        breakaway=BreakawayPlan(
            positions_rad=(0.0, 0.5),
            repeats=1,
            start_fraction=0.6,
            slow_rate_nm_s=0.04,
            settle_s=0.3,
            release_s=0.2,
        ),
        presliding=PreslidingPlan(frequency_hz=1.0, periods=4, settle_s=0.3),
        velocity=VelocityPlan(n_speeds=7, segment_s=1.6, settle_s=0.5, end_hold_s=0.3),
        inertia=InertiaPlan(segments=2, end_hold_s=0.3),
    )


# --------------------------------------------------------------------------- (de)serialising


def plan_to_dict(plan: Plan) -> dict[str, Any]:
    """The plan as plain data (tuples as lists), as kept in each record's metadata."""

    def conv(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: conv(x) for k, x in v.items()}
        if isinstance(v, tuple):
            return list(v)
        return v

    return conv(dataclasses.asdict(plan))


def _value(tp: Any, meta: Mapping[str, Any], value: Any, key: str, source: str) -> Any:
    if typing.get_origin(tp) is tuple:
        (item,) = {a for a in typing.get_args(tp) if a is not Ellipsis}
        if not isinstance(value, (list, tuple)) or not value:
            raise ConfigError(source, key, f"expected a non-empty list, got {value!r}")
        return tuple(_value(item, {}, v, f"{key}[{i}]", source) for i, v in enumerate(value))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, key, f"expected true or false, got {value!r}")
        return value
    kind = "an integer" if tp is int else "a number"
    ok = isinstance(value, int) if tp is int else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok or not math.isfinite(value):
        raise ConfigError(source, key, f"expected {kind}, got {value!r}")
    for k, sym, bad in (
        ("gt", ">", lambda a, b: not a > b),
        ("ge", ">=", lambda a, b: not a >= b),
        ("le", "<=", lambda a, b: not a <= b),
    ):
        if meta.get(k) is not None and bad(value, meta[k]):
            raise ConfigError(source, key, f"expected {kind} {sym} {meta[k]:g}, got {value!r}")
    return float(value) if tp is float else value


def _merge(inst: Any, data: Any, prefix: str, source: str) -> Any:
    if not isinstance(data, Mapping):
        raise ConfigError(
            source, prefix.rstrip(".") or "(top level)", f"expected a mapping of keys, got {data!r}"
        )
    hints = typing.get_type_hints(type(inst))
    fields = {f.name: f for f in dataclasses.fields(inst)}
    changes = {}
    for key, value in data.items():
        full = f"{prefix}{key}"
        if key not in fields:
            raise ConfigError(source, full, f"unknown key (known here: {', '.join(fields)})")
        current = getattr(inst, key)
        if dataclasses.is_dataclass(current):
            changes[key] = _merge(current, value, full + ".", source)
        else:
            changes[key] = _value(hints[key], fields[key].metadata, value, full, source)
    return dataclasses.replace(inst, **changes) if changes else inst


def plan_from_mapping(data: Any, source: str, base: Plan | None = None) -> Plan:
    """Validate a mapping (from YAML or a record's metadata) onto ``base`` (the defaults)."""
    plan = _merge(base or Plan(), {} if data is None else data, "", source)
    v = plan.velocity
    if v.v_max_rad_s < v.v_min_rad_s:
        raise ConfigError(
            source,
            "velocity.v_max_rad_s",
            f"expected >= v_min_rad_s = {v.v_min_rad_s:g}, got {v.v_max_rad_s!r}",
        )
    if v.v_max_rad_s >= plan.limits.speed_rad_s:
        raise ConfigError(
            source,
            "velocity.v_max_rad_s",
            f"expected below limits.speed_rad_s = {plan.limits.speed_rad_s:g}, "
            f"got {v.v_max_rad_s!r}",
        )
    if plan.inertia.offset_rad_s >= plan.limits.speed_rad_s:
        raise ConfigError(
            source,
            "inertia.offset_rad_s",
            f"expected below limits.speed_rad_s = {plan.limits.speed_rad_s:g}, "
            f"got {plan.inertia.offset_rad_s!r}",
        )
    if any(k < 1 for k in plan.inertia.harmonics):
        raise ConfigError(source, "inertia.harmonics", "expected harmonics >= 1")
    if any(abs(p) >= plan.limits.travel_rad for p in plan.breakaway.positions_rad):
        raise ConfigError(
            source,
            "breakaway.positions_rad",
            f"expected every |position| < limits.travel_rad = {plan.limits.travel_rad:g}",
        )
    return plan
