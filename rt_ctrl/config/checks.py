"""Checks across the fields of a run configuration, and what they derive.

:func:`cross_checks` runs once on the final configuration (the file and every
``--set``): the friction parameters against each other, the loop rate against the
drive's deadlines and heartbeats, the encoder's counter and resolution against the
speed limit (:func:`max_speed_rad_s`, :func:`plausible_step_counts`, which the
firmware uses too), unsupervised torque, the real-time settings, the fault plan.
:func:`check_memory_ticks` bounds a run that keeps its ticks in memory.
Every refusal is one line: ``<source>: <key>: expected ..., got ...``.
"""

from __future__ import annotations

import math

from rt_ctrl.config.reader import show
from rt_ctrl.config.schema import BranchConfig, Config, DriverConfig
from rt_ctrl.errors import ConfigError, RegistryError
from rt_ctrl.plugins import CONTROL_LAWS, FRICTION_LAWS


def _digits(s: str) -> bool:
    """ASCII digits only (str.isdigit() also takes '¹' or '٣', which int() refuses)."""
    return s.isascii() and s.isdigit()


#: the largest CPU number Linux can have (CONFIG_NR_CPUS is at most 8192)
MAX_CPU = 8191


def parse_cpu_list(text: str) -> frozenset[int]:
    """CPUs of a list such as ``"0,2-3"`` (the kernel's cpu-list format); ValueError if bad.

    CPU numbers above :data:`MAX_CPU` are refused before a set is built: a range of
    ``0-100000000`` would take gigabytes to spell out."""
    cpus: set[int] = set()
    for part in text.replace(" ", "").split(","):
        lo, sep, hi = part.partition("-")
        if not _digits(lo) or (sep and not _digits(hi)):
            raise ValueError(f"expected a CPU list such as 0,2-3, got {text[:60]!r}")
        if len(lo) > 5 or len(hi) > 5 or max(int(lo), int(hi) if sep else 0) > MAX_CPU:
            raise ValueError(
                f"expected CPU numbers 0..{MAX_CPU} (Linux has at most {MAX_CPU + 1} CPUs), "
                f"got {part[:40]!r}"
            )
        a, b = int(lo), int(hi) if sep else int(lo)
        if b < a:
            raise ValueError(f"expected a CPU range low-high, got {part!r}")
        cpus.update(range(a, b + 1))
    return frozenset(cpus)


def _check_inject(cfg: Config, source: str) -> None:
    """Every fault spec parses (driver.kind sim, which has no protocol, is refused by app)."""
    from rt_ctrl.config.fault_plan import FaultPlanError, parse_plan, split_faults

    texts = split_faults(cfg.inject.faults)
    try:
        parse_plan(texts, cfg.inject.seed)
    except FaultPlanError as exc:
        problem = f"expected KIND[:key=value,...]: {exc}"
        raise ConfigError(source, "inject.faults", problem) from None


#: A run that keeps its ticks in memory (no record file) keeps at most this many: a
#: packed row is 118 bytes, read back into arrays it is held twice at the peak.
MAX_LOG_TICKS = 5_000_000
LOG_BYTES_PER_TICK = 240
#: The drive's RPDO deadline must cover this many loop periods (one RPDO a tick): one
#: late or lost command plus jitter must not fault the drive.
MIN_DEADLINE_PERIODS = 3
#: The drive's heartbeat consumer timeout must cover this many controller heartbeat
#: intervals (CiA 301 practice: the consumer time well above the producer time).
MIN_HEARTBEATS_PER_TIMEOUT = 2
#: Driver kinds that talk to a drive (deadlines, heartbeats, a read timeout that waits).
DRIVE_KINDS = ("sim_can", "cia402")


def check_memory_ticks(cfg: Config, source: str) -> None:
    """``loop.duration_s`` against the ticks a run keeps in memory (no record file).

    rt_ctrl.app.make_recorder calls it when the ticks are kept in memory; a run
    that streams to a record file has no such limit."""
    lp = cfg.loop
    ticks = lp.duration_s * lp.rate_hz
    if ticks > MAX_LOG_TICKS + 0.5:
        gb = MAX_LOG_TICKS * LOG_BYTES_PER_TICK / 1e9
        raise ConfigError(
            source,
            "loop.duration_s",
            f"expected at most {MAX_LOG_TICKS / lp.rate_hz:g} s at loop.rate_hz = {lp.rate_hz:g} "
            f"(ticks kept in memory: at most {MAX_LOG_TICKS}, about {gb:.1f} GB; a run with "
            f"--record streams to the file instead), "
            f"got {show(lp.duration_s)}",
        )


def _check_loop_rate(cfg: Config, source: str) -> None:
    """The loop period against the drive's deadlines and heartbeats, and the read timeout.

    Only for drivers that talk to a drive (``driver.kind`` sim_can or cia402): the
    controller sends one RPDO and one SYNC a tick and its heartbeat from the tick,
    so at a low rate a deadline made for 1 kHz fires on the first tick.
    """
    d, lp = cfg.driver, cfg.loop
    if d.kind not in DRIVE_KINDS:
        return
    period_ms = 1e3 / lp.rate_hz
    at = f"at loop.rate_hz = {lp.rate_hz:g}"

    def off_or_at_least(key: str, value_ms: int, need_ms: float, what: str) -> None:
        if value_ms and value_ms < need_ms - 1e-9:
            raise ConfigError(
                source, f"driver.{key}",
                f"expected 0 (off) or >= {what} = {need_ms:.4g} ms {at}, got {value_ms}",
            )  # fmt: skip

    off_or_at_least(
        "rpdo_deadline_ms", d.rpdo_deadline_ms, MIN_DEADLINE_PERIODS * period_ms,
        f"{MIN_DEADLINE_PERIODS} loop periods",
    )  # fmt: skip
    # The heartbeat goes out on the first tick at or after its due time.
    hb_ms = period_ms * max(1, math.ceil(d.heartbeat_ms / period_ms - 1e-9))
    off_or_at_least(
        "consumer_heartbeat_ms", d.consumer_heartbeat_ms, MIN_HEARTBEATS_PER_TIMEOUT * hb_ms,
        f"{MIN_HEARTBEATS_PER_TIMEOUT} controller heartbeats of {hb_ms:.4g} ms "
        f"(driver.heartbeat_ms = {d.heartbeat_ms}, sent on the tick at or after it)",
    )  # fmt: skip
    # In lockstep a tick may wait as long as it likes (simulated time); in realtime a
    # wait of a period or more is a missed tick before the sample is even late.
    if lp.clock == "realtime" and lp.read_timeout_s >= period_ms / 1e3:
        raise ConfigError(
            source,
            "loop.read_timeout_s",
            f"expected < the loop period {period_ms / 1e3:g} s {at}, got {show(lp.read_timeout_s)}",
        )


#: drive objects the CiA 402 driver reads back by SDO in turn while it runs: what scales
#: the torque or makes the drive's own reaction to a dead controller (0x6076, 0x6007,
#: 0x1400 sub 5, 0x1016 sub 1: rt_ctrl.drivers.cia402_bringup); 0x6061 and 0x6072 come
#: with TPDO2 on every SYNC
SUPERVISED_BY_SDO = 4


def drive_deadline_ms(cfg: Config) -> float | None:
    """How long the drive waits for a dead controller before its 0x6007 reaction [ms]:
    the RPDO deadline, else the heartbeat consumer time (None: neither, or no drive)."""
    d = cfg.driver
    if d.kind not in DRIVE_KINDS or d.lost_comm_action == "none":
        return None
    times = [t for t in (d.rpdo_deadline_ms, d.consumer_heartbeat_ms) if t > 0]
    return float(min(times)) if times else None


def torque_off_bound_ms(cfg: Config) -> float | None:
    """Torque off at most this long after the controller dies [ms] (None: no bound).

    The drive's deadline runs from the last frame it got: the last RPDO (one a tick) or
    the last heartbeat (every driver.heartbeat_ms, rounded up to whole ticks), up to one
    loop period before the death; then the drive reacts by its next cycle (a period)."""
    dl = drive_deadline_ms(cfg)
    if dl is None:
        return None
    period_ms = 1e3 / cfg.loop.rate_hz
    return dl + period_ms


def coast_travel_rad(cfg: Config) -> float | None:
    """The farthest the arm can travel between the controller's death and torque off [rad]:
    at the speed limit for the whole bound (the speed it may already have). Paced: 0, the
    arm advances only on SYNC (bring-up refuses a drive that does not say so, 0x2011),
    and a dead controller sends none."""
    b = torque_off_bound_ms(cfg)
    if b is None:
        return None
    return 0.0 if cfg.loop.clock == "paced" else max_speed_rad_s(cfg) * b / 1e3


def supervision_polls(cfg: Config) -> tuple[int, int]:
    """(ticks between two rounds of read-backs, read-backs in a round) for
    ``driver.supervision_poll_ms``: one object every that many ms; where a tick is
    longer, several in one tick (each sent when the one before is answered)."""
    period_ms = 1e3 / cfg.loop.rate_hz
    poll_ms = cfg.driver.supervision_poll_ms
    if poll_ms == 0:
        return 0, 0  # off
    ticks = max(1, round(poll_ms / period_ms))
    per_tick = min(SUPERVISED_BY_SDO, max(1, math.floor(period_ms / poll_ms + 1e-9)))
    return ticks, per_tick


def supervision_window_ms(cfg: Config) -> float | None:
    """Longest a changed supervised drive object can go unseen [ms] (None: never read).

    The objects are read in turn (:func:`supervision_polls`): each again after
    SUPERVISED_BY_SDO read-backs, its answer taken by the next tick."""
    d = cfg.driver
    if d.kind not in DRIVE_KINDS or d.supervision_poll_ms == 0:
        return None
    period_ms = 1e3 / cfg.loop.rate_hz
    ticks, per_tick = supervision_polls(cfg)
    return math.ceil(SUPERVISED_BY_SDO / per_tick) * ticks * period_ms + period_ms


def _check_blind_window(cfg: Config, source: str) -> None:
    """The supervision must see a changed drive object within one drive deadline, and the
    arm's travel until the drive's own torque off must stay within the allowance."""
    d = cfg.driver
    if d.kind not in DRIVE_KINDS:
        return
    dl = drive_deadline_ms(cfg)
    window = supervision_window_ms(cfg)
    if window is None and not d.allow_unsupervised:
        raise ConfigError(
            source,
            "driver.supervision_poll_ms",
            "expected > 0: with the read-back off, an object that scales the torque or "
            "turns off the drive's own reaction to a dead controller goes unseen (set "
            "driver.allow_unsupervised: true to accept that)",
        )
    if window is not None and dl is not None and window > dl + 1e-9:
        period_ms = 1e3 / cfg.loop.rate_hz
        most = math.floor(max(1.0, (dl - period_ms) / SUPERVISED_BY_SDO))
        raise ConfigError(
            source,
            "driver.supervision_poll_ms",
            f"expected <= {most:g} ms: the {SUPERVISED_BY_SDO} supervised objects are each "
            f"read back every {window:.4g} ms, beyond the drive's own deadline of {dl:g} ms "
            f"(a change and a controller crash in between would leave torque on), got "
            f"{d.supervision_poll_ms}",
        )
    travel = coast_travel_rad(cfg)
    limit = cfg.safety.coast_travel_max_rad
    if travel is not None and travel > limit + 1e-12:
        bound = torque_off_bound_ms(cfg)
        raise ConfigError(
            source,
            "safety.coast_travel_max_rad",
            f"expected >= {travel:.3g} rad: after the controller dies the drive takes the "
            f"torque off within {bound:.4g} ms (its deadline {dl:g} ms + a period at "
            f"loop.rate_hz = {cfg.loop.rate_hz:g}), in which the arm can travel "
            f"{travel:.3g} rad at the speed limit {max_speed_rad_s(cfg):.4g} rad/s; shorten "
            f"driver.rpdo_deadline_ms or allow the travel, got {show(limit)}",
        )


def protections(cfg: Config) -> dict[str, object]:
    """What guards this configuration's run, and what it lacks, in words and figures.

    For the summary (``protections``) and ``rt-ctrl doctor``: the second opinion on the
    position, the cycle counter, the supervision's blind window, the torque-off bound."""
    d, sf = cfg.driver, cfg.safety
    drive = d.kind in DRIVE_KINDS
    stuck = (
        f"a position standing still {sf.stuck_s:g} s under |u| > Fs + "
        f"{sf.stuck_torque_margin_nm:g} Nm is a stuck sensor"
        if sf.stuck_s > 0
        else "off (safety.stuck_s 0)"
    )
    if drive and d.position_source == "encoder":
        position = (
            f"the serial encoder against the drive's 0x6064 every tick, within "
            f"{sf.position_margin_counts} counts of the offset calibrated at bring-up "
            f"(expected {sf.position_offset_counts})"
        )
    else:
        one = "the drive's 0x6064" if drive else "the in-process rig's encoder"
        position = f"absent: one position source ({one}), no second opinion"
    if not drive:
        counter = "absent: driver.kind sim has no bus"
    elif sf.cycle_counter_object:
        counter = (
            f"0x{sf.cycle_counter_object:04X} in TPDO1 and TPDO2 (SYNC counter 0x1019): a TPDO "
            "of another SYNC is never a sample"
        )
    else:
        counter = (
            "absent (safety.cycle_counter_object 0): a TPDO one period late cannot be told "
            "from a fresh one; a second TPDO1 for one SYNC is still a fault"
        )
    return {
        "position_check": position,
        "stuck_sensor": stuck,
        "cycle_counter": counter,
        "supervision_window_ms": supervision_window_ms(cfg),
        "drive_deadline_ms": drive_deadline_ms(cfg),
        "torque_off_after_death_ms": torque_off_bound_ms(cfg),
        "coast_travel_rad": coast_travel_rad(cfg),
    }


def _check_laws(cfg: Config, source: str) -> None:
    """Every law named is registered (built in, or an installed package's entry point)."""
    for key, name, registry in (
        ("plant.friction_law", cfg.plant.friction_law, FRICTION_LAWS),
        ("controller.friction_law", cfg.controller.friction_law, FRICTION_LAWS),
        ("controller.law", cfg.controller.law, CONTROL_LAWS),
    ):
        if name not in registry:
            raise ConfigError(
                source, key, f"expected one of {', '.join(registry.names())}, got {show(name)}"
            )
        try:
            registry.get(name)
        except RegistryError as exc:
            raise ConfigError(source, key, str(exc)) from None


#: the python-can interfaces of rt-ctrl's virtual rig (sim-plant serve)
RIG_INTERFACES = ("rtbus", "rtslcan")


def _check_paced(cfg: Config, source: str) -> None:
    """A paced loop runs on simulated time: only against an arm stepped by SYNC."""
    d = cfg.driver
    if cfg.loop.clock != "paced" or d.kind != "cia402" or d.can.interface in RIG_INTERFACES:
        return
    raise ConfigError(
        source,
        "loop.clock",
        f"expected realtime with driver.can.interface {d.can.interface} (paced runs on "
        "simulated time, for the virtual rig stepped by SYNC: driver.can.interface "
        f"{' or '.join(RIG_INTERFACES)}; a real arm moves by the wall clock), got paced",
    )


def cross_checks(cfg: Config, source: str, *, deployment: bool = True) -> None:
    """Checks across fields, on the final configuration (file and every ``--set``).

    ``deployment=False`` leaves out what only concerns running a drive with it (the
    supervision's blind window, the torque-off bound after a controller death): a
    record's configuration replays whatever a later version asks of a new run."""
    _check_laws(cfg, source)
    _check_inject(cfg, source)
    for side in ("positive", "negative"):
        br: BranchConfig = getattr(cfg.model, side)
        if br.fc_nm > br.fs_nm:
            raise ConfigError(
                source,
                f"model.{side}.fc_nm",
                f"expected Fc <= Fs = {br.fs_nm:g} (Coulomb above stiction), got {br.fc_nm!r}",
            )
    _check_loop_rate(cfg, source)
    _check_paced(cfg, source)
    _check_encoder_plausibility(cfg, source)
    _check_drive_supervision(cfg.driver, source)
    if deployment:
        _check_blind_window(cfg, source)
    _check_rt(cfg, source)
    margin, limit = cfg.driver.torque_actual_margin_nm, cfg.controller.torque_limit_nm
    if margin > limit:
        # past the limit itself the check would pass a drive applying twice the limit
        raise ConfigError(
            source,
            "driver.torque_actual_margin_nm",
            f"expected <= controller.torque_limit_nm = {limit:g}, got {margin!r}",
        )


#: margin on the derived speed limit (model error in b, an initial velocity) [-]
SPEED_LIMIT_MARGIN = 1.5


def derived_max_speed_rad_s(cfg: Config) -> float:
    """The default of ``controller.max_speed_rad_s`` [rad/s], from the model and torque limit.

    Two bounds on |v| when the only torque on the arm is the command (at most
    torque_limit_nm = tau) and friction: (1) the viscous terminal speed tau / b
    (with the smaller b of the two directions; dry friction, which only slows
    the arm further, is left out so that an over-estimated Fc cannot make the
    bound too tight); (2) the speed reached from rest across the whole soft-limit
    range at full acceleration, sqrt(2 (tau / J) (2 soft_limit)), since leaving
    that range latches a fault anyway (this one keeps b = 0 finite). The smaller
    one, times SPEED_LIMIT_MARGIN, plus the acceleration term tau / J over one period.
    """
    c, m = cfg.controller, cfg.model
    accel = c.torque_limit_nm / m.inertia_kgm2
    v_range = math.sqrt(2.0 * accel * 2.0 * c.soft_limit_rad)
    b = min(m.positive.b_nms_rad, m.negative.b_nms_rad)
    v_term = c.torque_limit_nm / b if b > 0.0 else math.inf
    return SPEED_LIMIT_MARGIN * min(v_term, v_range) + accel / cfg.loop.rate_hz


def max_speed_rad_s(cfg: Config) -> float:
    """``controller.max_speed_rad_s``, or its derived default when it is 0 [rad/s]."""
    v = cfg.controller.max_speed_rad_s
    return v if v > 0.0 else derived_max_speed_rad_s(cfg)


def plausible_step_counts(cfg: Config) -> float:
    """The largest change between two consecutive samples one tick apart [counts]."""
    e = cfg.encoder
    rad_per_count = 2.0 * math.pi / e.counts_per_rev
    return (
        max_speed_rad_s(cfg) / cfg.loop.rate_hz / rad_per_count + cfg.controller.jump_margin_counts
    )


def _check_encoder_plausibility(cfg: Config, source: str) -> None:
    """Encoder resolution and counter width against the speed limit.

    * resolution: one count per tick must be a speed the arm can reach
      (2 pi / counts_per_rev * rate_hz <= max speed); coarser, the velocity
      estimate's smallest step is already beyond the speed limit and the loop
      cannot see the errors it should correct (counts_per_rev: 1 never moves);
    * plausible step: a tick's plausible step must stay below half a revolution,
      or a multi-turn jump cannot be told from motion;
    * counter width: half the counter range must exceed one revolution (and the
      soft limit) plus a tick's plausible step, or a whole turn aliases to motion
      and a position inside the soft limit can read as another one.
    """
    e, lp = cfg.encoder, cfg.loop
    v_max = max_speed_rad_s(cfg)
    how = (
        f"controller.max_speed_rad_s = {cfg.controller.max_speed_rad_s:g}"
        if cfg.controller.max_speed_rad_s > 0.0
        else f"the derived speed limit {v_max:.4g} rad/s"
    )
    min_cpr = math.ceil(2.0 * math.pi * lp.rate_hz / v_max)
    if e.counts_per_rev < min_cpr:
        raise ConfigError(
            source,
            "encoder.counts_per_rev",
            f"expected at least {min_cpr} counts per revolution (one count per tick at "
            f"{lp.rate_hz:g} Hz must be a speed below {how}), got {e.counts_per_rev!r}",
        )
    step = plausible_step_counts(cfg)
    if step >= e.counts_per_rev / 2:
        raise ConfigError(
            source,
            "controller.max_speed_rad_s",
            f"expected a plausible step per tick below half a revolution "
            f"({e.counts_per_rev // 2} counts), got {step:.0f} counts from {how} at "
            f"{lp.rate_hz:g} Hz (set controller.max_speed_rad_s lower)",
        )
    soft_counts = cfg.controller.soft_limit_rad / (2.0 * math.pi) * e.counts_per_rev
    need = max(e.counts_per_rev, soft_counts) + step
    half = 2 ** (e.wrap_bits - 1)
    if half <= need:
        min_bits = math.floor(math.log2(need)) + 2
        raise ConfigError(
            source,
            "encoder.wrap_bits",
            f"expected a counter whose half range exceeds one revolution or the soft limit "
            f"({max(e.counts_per_rev, soft_counts):.0f} counts) plus a tick's plausible step "
            f"({step:.0f} counts), i.e. wrap_bits >= {min_bits}, got {e.wrap_bits!r}",
        )


def _check_drive_supervision(d: DriverConfig, source: str) -> None:
    """A drive left without a deadline keeps its last torque when the controller dies:
    only with ``driver.allow_unsupervised: true``. The rated-torque range must be a range."""
    if not d.allow_unsupervised:
        if d.lost_comm_action == "none":
            raise ConfigError(
                source,
                "driver.lost_comm_action",
                "expected fault, disable_voltage or quick_stop: 'none' keeps the last torque "
                "if the controller dies (set driver.allow_unsupervised: true to accept that)",
            )
        if d.rpdo_deadline_ms == 0 and d.consumer_heartbeat_ms == 0:
            raise ConfigError(
                source,
                "driver.rpdo_deadline_ms",
                "expected > 0 while driver.consumer_heartbeat_ms is 0: with both 0 the drive "
                "keeps the last torque if the controller dies (or set driver.allow_unsupervised)",
            )
    if d.rated_torque_min_nm >= d.rated_torque_max_nm:
        raise ConfigError(
            source,
            "driver.rated_torque_min_nm",
            f"expected < driver.rated_torque_max_nm = {d.rated_torque_max_nm:g}, "
            f"got {d.rated_torque_min_nm!r}",
        )


def _check_rt(cfg: Config, source: str) -> None:
    if cfg.loop.rt.cpus:
        try:
            parse_cpu_list(cfg.loop.rt.cpus)
        except ValueError as exc:
            raise ConfigError(source, "loop.rt.cpus", str(exc)) from None
