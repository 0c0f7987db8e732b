"""The run configuration's schema: frozen dataclasses, one per section.

Every field says its unit (in its name or its ``doc``), its default and its allowed
range in its metadata (:func:`spec`); :mod:`rt_ctrl.config.loader` validates YAML
against them and :mod:`rt_ctrl.config.checks` checks fields against each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from rt_ctrl.friction.dynamic import DynamicParams
from rt_ctrl.friction.law import FrictionLaw, FrictionSet
from rt_ctrl.friction.stribeck import (
    INERTIA_KGM2,
    TABLE_4_1,
    Stribeck,
    StribeckBranch,
    mean_branch,
    scaled_branch,
)
from rt_ctrl.params import spec
from rt_ctrl.plugins import CONTROL_LAWS, FRICTION_LAWS, Registry

# --------------------------------------------------------------------------- bounds

# Why each bound is where it is (printed with a refusal; README, "Limits"). The
# physical bounds also keep the plant's (|v|/vs)**beta finite: with J >= 1e-6,
# |tau| <= 1e3, |v0| <= 1e3, vs >= 1e-6 and beta <= 10 it stays below 1e308.
_TORQUE = "torques and friction beyond 1 kNm are not a one-link arm of this kind"
_INERTIA = "a small servo's rotor is ~1e-5 kg m^2; the plant's float range assumes >= 1e-6"
_VS = "below 1e-6 rad/s (0.02 counts/s at 17 bit) a Stribeck velocity cannot be identified"
_BETA = "identified Stribeck shapes lie in 0.5..2; beyond ~100 (|v|/vs)**beta overflows a float"
_Q0 = "159 turns; the start must stay well inside the encoder counter's range"
_V0 = "1000 rad/s = 9550 rpm, beyond the motors of this rig class"
_WAIT = "a longer wait looks like a hang"
_REF = (
    "159 turns; a set-point beyond the soft limit is a fault, beyond this it overflows the counts"
)
_PREFAULT = "more heap than a lab PC has: touching it would stop the run before it starts"
_BAUD = "above any UART or USB-serial adapter (12 MBd)"

# --------------------------------------------------------------------------- sections


@dataclass(frozen=True)
class LawSections:
    """The own parameters of plug-in laws by law name: ``model.<law>`` for friction laws,
    ``controller.<law>`` for control laws. Holds the sections a file or ``--set`` gave
    (each a law's ``Params`` dataclass); :meth:`get` gives any law's, defaults if not given.
    """

    given: tuple[tuple[str, Any], ...] = ()

    def get(self, name: str, params_cls: type | None) -> Any:
        """The ``Params`` of law ``name``: as given, else ``params_cls()`` (None: no params)."""
        for n, p in self.given:
            if n == name:
                return p
        return None if params_cls is None else params_cls()

    def with_section(self, name: str, params: Any) -> LawSections:
        """These sections with ``name``'s replaced or added."""
        rest = tuple((n, p) for n, p in self.given if n != name)
        return LawSections(tuple(sorted((*rest, (name, params)))))

    def names(self) -> list[str]:
        return [n for n, _ in self.given]


def law_sections(registry: Registry[type], doc: str) -> Any:
    """The field of a section's plug-in law parameters (the loader reads ``registry``)."""
    return field(default_factory=LawSections, metadata={"doc": doc, "registry": registry})


@dataclass(frozen=True)
class BranchConfig:
    """Friction parameters of one direction (a column of thesis Table 4.1: v > 0)."""

    fs_nm: float = spec(
        TABLE_4_1.positive.fs_nm, "static (breakaway) friction Fs [Nm]", ge=0.0, le=1e3,
        why=_TORQUE,
    )  # fmt: skip
    fc_nm: float = spec(
        TABLE_4_1.positive.fc_nm, "Coulomb friction Fc [Nm]", ge=0.0, le=1e3, why=_TORQUE
    )
    vs_rad_s: float = spec(
        TABLE_4_1.positive.vs_rad_s, "Stribeck velocity vs [rad/s]", ge=1e-6, le=1e3, why=_VS
    )
    beta: float = spec(
        TABLE_4_1.positive.beta, "Stribeck shape beta [-]", gt=0.0, le=10.0, why=_BETA
    )
    b_nms_rad: float = spec(
        TABLE_4_1.positive.b_nms_rad, "viscous friction b [Nm s/rad]", ge=0.0, le=1e3, why=_TORQUE
    )

    def to_branch(self) -> StribeckBranch:
        return StribeckBranch(self.fs_nm, self.fc_nm, self.vs_rad_s, self.beta, self.b_nms_rad)


@dataclass(frozen=True)
class NegativeBranchConfig(BranchConfig):
    """Friction parameters for v < 0 (thesis Table 4.1's second column)."""

    fs_nm: float = spec(
        TABLE_4_1.negative.fs_nm, "static (breakaway) friction Fs [Nm]", ge=0.0, le=1e3,
        why=_TORQUE,
    )  # fmt: skip
    fc_nm: float = spec(
        TABLE_4_1.negative.fc_nm, "Coulomb friction Fc [Nm]", ge=0.0, le=1e3, why=_TORQUE
    )
    vs_rad_s: float = spec(
        TABLE_4_1.negative.vs_rad_s, "Stribeck velocity vs [rad/s]", ge=1e-6, le=1e3, why=_VS
    )
    beta: float = spec(
        TABLE_4_1.negative.beta, "Stribeck shape beta [-]", gt=0.0, le=10.0, why=_BETA
    )
    b_nms_rad: float = spec(
        TABLE_4_1.negative.b_nms_rad, "viscous friction b [Nm s/rad]", ge=0.0, le=1e3, why=_TORQUE
    )


@dataclass(frozen=True)
class ModelConfig:
    """The identified model of the arm: inertia and friction (defaults: thesis Table 4.1).

    Both the virtual plant and the firmware's observer and compensator read it,
    so plant and compensator sit on the same parameters unless told otherwise; each
    picks its friction law by name (``plant.friction_law``, ``controller.friction_law``),
    built from the per-direction parameters here and the law's own section, if any.
    """

    inertia_kgm2: float = spec(
        INERTIA_KGM2, "link + driveline inertia J [kg m^2/rad]", ge=1e-6, le=1e3, why=_INERTIA
    )
    positive: BranchConfig = spec(BranchConfig(), "friction for v > 0")
    negative: BranchConfig = spec(NegativeBranchConfig(), "friction for v < 0")
    dynamic: DynamicParams = spec(
        DynamicParams(), "the dynamic friction laws' parameters (dahl, lugre, bliman_sorine)"
    )
    laws: LawSections = law_sections(FRICTION_LAWS, "friction laws' own parameters")

    def branches(
        self, which: FrictionSet, scale: float = 1.0
    ) -> tuple[StribeckBranch, StribeckBranch]:
        """(positive, negative) parameters: the mean of both or per direction, dry part x scale."""
        pos, neg = self.positive.to_branch(), self.negative.to_branch()
        if which is FrictionSet.MEAN:
            pos = neg = mean_branch(pos, neg)
        if scale != 1.0:
            pos, neg = scaled_branch(pos, scale), scaled_branch(neg, scale)
        return pos, neg

    def friction_law(self, name: str, which: FrictionSet, scale: float = 1.0) -> FrictionLaw:
        """The friction law ``name`` on these parameters (the mean or per-direction set)."""
        law_cls: Any = FRICTION_LAWS.get(name)
        pos, neg = self.branches(which, scale)
        if getattr(law_cls, "shared_params", None) == "dynamic":  # the dynamic laws' section
            return law_cls.from_model(pos, neg, self.dynamic)
        return law_cls.from_model(pos, neg, self.laws.get(name, law_cls.Params))

    def stribeck(self, which: FrictionSet = FrictionSet.ASYMMETRIC) -> Stribeck:
        """These parameters as the Stribeck law (the seed's theory and the identification
        read the model so), the mean of both directions or per direction."""
        return Stribeck(*self.branches(which))

    @property
    def observer_b_nms_rad(self) -> float:
        """The viscous coefficient of the firmware's observer [Nm s/rad] (the mean b)."""
        return 0.5 * (self.positive.b_nms_rad + self.negative.b_nms_rad)


@dataclass(frozen=True)
class EncoderConfig:
    """The position encoder: what the firmware reads and the virtual rig produces."""

    counts_per_rev: int = spec(131072, "counts per revolution (131072 = 17 bit)", ge=1)
    wrap_bits: int = spec(32, "width of the raw counter; it wraps modulo 2**wrap_bits", ge=2, le=64)


@dataclass(frozen=True)
class PlantConfig:
    """The virtual arm and its drive."""

    friction_law: str = spec("stribeck", "friction law of the arm (rt-ctrl laws)")
    friction_set: Literal["mean", "asymmetric"] = spec("mean", "friction parameters of the arm")
    friction_scale: float = spec(1.0, "scale on the arm's dry friction (model error) [-]", ge=0.0)
    substeps: int = spec(8, "Moreau-Jean substeps per control period", ge=1, le=100000)
    dynamic_substeps: int = spec(
        0, "implicit substeps per control period for the laws with states; 0 = the "
        "law's own (dahl, lugre 2; bliman_sorine 8)", ge=0, le=100000,
    )  # fmt: skip
    torque_lag_s: float = spec(0.0, "first-order drive torque time constant [s], 0 = none", ge=0.0)
    torque_limit_nm: float = spec(2.0, "drive torque limit [Nm]", gt=0.0, le=1e3, why=_TORQUE)
    q0_rad: float = spec(0.5, "initial position [rad]", ge=-1e3, le=1e3, why=_Q0)
    v0_rad_s: float = spec(0.0, "initial velocity [rad/s]", ge=-1e3, le=1e3, why=_V0)
    noise_counts: float = spec(0.0, "std. deviation of encoder noise [counts]", ge=0.0)
    seed: int = spec(0, "seed of the noise generator (runs are deterministic per seed)")


@dataclass(frozen=True)
class ControllerConfig:
    """The firmware: its control law, the shared gains and observer, safety.

    ``law`` picks the control law (rt-ctrl laws); kp, kd, L, r, the compensator's
    friction law and set and the observer's hold are shared by the laws that use them,
    and a law's own parameters are its section ``controller.<law>``. The rest is the
    one safety shell every law runs behind.
    """

    law: str = spec("pd_fc", "control law (rt-ctrl laws)")
    kp: float = spec(0.4, "proportional gain kp [Nm/rad]", ge=0.0)
    kd: float = spec(0.02, "derivative gain kd on the velocity estimate [Nm s/rad]", ge=0.0)
    L: float = spec(80.0, "observer gain L [1/s]", gt=0.0)
    r: float = spec(1.0, "friction compensation scale r [-] (1 = exact, 0 = off)", ge=0.0)
    friction_law: str = spec("stribeck", "compensator's friction law (rt-ctrl laws)")
    friction_set: Literal["mean", "asymmetric"] = spec("mean", "compensator's friction parameters")
    observer_hold: Literal["zoh", "foh"] = spec(
        "zoh", "observer discretisation of the measured q: zero- or first-order hold"
    )
    torque_limit_nm: float = spec(2.0, "command clamp [Nm]", gt=0.0, le=1e3, why=_TORQUE)
    soft_limit_rad: float = spec(6.2832, "|q| beyond this latches a fault [rad]", gt=0.0)
    max_bad_samples: int = spec(3, "consecutive bad or missing samples tolerated", ge=0)
    max_speed_rad_s: float = spec(
        0.0,
        "plausibility: the fastest the arm can move [rad/s]; a sample further from the last "
        "accepted one is rejected; 0 = derived from the model and torque limit",
        ge=0.0,
    )
    jump_margin_counts: int = spec(
        16, "plausibility: counts allowed on top of the speed limit (quantisation, noise)", ge=0
    )
    laws: LawSections = law_sections(CONTROL_LAWS, "control laws' own parameters")


@dataclass(frozen=True)
class ReferenceConfig:
    """The set-point generator q_ref(t).

    hold: offset. step: offset + amplitude once t >= start. ramp: offset +
    rate * (t - start) once t >= start. sine: offset + amplitude *
    sin(2 pi f (t - start)) once t >= start. p2p: point-to-point moves from offset
    to offset + amplitude and back, each a minimum-jerk profile of move_s followed by
    a dwell of dwell_s, repeated from start (period 2 (move_s + dwell_s)).
    """

    kind: Literal["hold", "step", "ramp", "sine", "p2p"] = spec("hold", "shape of q_ref")
    offset_rad: float = spec(
        0.0, "q_ref before start and the base of every shape [rad]", ge=-1e3, le=1e3, why=_REF
    )
    amplitude_rad: float = spec(
        0.0, "step height, sine amplitude or p2p travel [rad]", ge=-1e3, le=1e3, why=_REF
    )
    rate_rad_s: float = spec(0.0, "ramp slope [rad/s]", ge=-1e3, le=1e3, why=_V0)
    frequency_hz: float = spec(
        0.0, "sine frequency [Hz]", ge=0.0, le=1e4, why="beyond any loop rate of this firmware"
    )
    start_s: float = spec(0.0, "time the shape starts [s]", ge=0.0)
    move_s: float = spec(1.0, "p2p: duration of one move [s]", gt=0.0)
    dwell_s: float = spec(1.0, "p2p: dwell at each end after a move [s]", ge=0.0)


@dataclass(frozen=True)
class RtConfig:
    """Real-time settings of the controller process (applied by rt_ctrl/runtime/realtime.py).

    All off by default. A setting the OS refuses is a warning that says how to
    fix it, or an error when ``require`` is set.
    """

    priority: int = spec(0, "SCHED_FIFO priority 1..99, 0 = normal scheduling", ge=0, le=99)
    cpus: str = spec("", "CPU affinity, a list such as '1' or '0,2-3'; '' = leave as is")
    lock_memory: bool = spec(False, "mlockall current and future memory, touch the heap first")
    prefault_mib: int = spec(
        16, "with lock_memory: heap touched before the first tick [MiB]", ge=0, le=65536,
        why=_PREFAULT,
    )  # fmt: skip
    freeze_gc: bool = spec(False, "gc.freeze() and gc.disable() for the run, re-enabled after")
    require: bool = spec(False, "a refused setting stops the run (exit 3) instead of a warning")


@dataclass(frozen=True)
class LoopConfig:
    """The fixed-rate loop."""

    rate_hz: float = spec(1000.0, "control rate [Hz]", gt=0.0, le=100000.0)
    duration_s: float = spec(20.0, "run length [s]", gt=0.0)
    clock: Literal["lockstep", "realtime", "paced"] = spec(
        "lockstep",
        "lockstep: simulated time, at once; realtime: the wall clock, a late period skipped; "
        "paced: simulated time paced by the wall clock, a late tick run late and none "
        "skipped (for the virtual rig stepped by SYNC, sim-plant serve --mode sync)",
    )
    spin_s: float = spec(
        2e-4, "realtime, paced: busy-wait this long before each deadline [s]", ge=0.0
    )
    late_threshold_s: float = spec(
        1e-4, "realtime, paced: a tick later than this counts late [s]", ge=0.0
    )
    read_timeout_s: float = spec(
        5e-4, "deadline for the sample of a tick after SYNC [s]", gt=0.0, le=1.0, why=_WAIT
    )
    enable_timeout_s: float = spec(
        1.0, "time allowed to bring the drive to enabled [s]", gt=0.0, le=60.0, why=_WAIT
    )
    overrun: Literal["skip", "fault"] = spec(
        "skip", "realtime: skipped periods are counted (skip) or, past the limits, a fault"
    )
    max_missed_ticks: int = spec(
        10, "overrun fault: most periods skipped at once", ge=0, le=1000000
    )
    max_missed_per_s: int = spec(
        50, "overrun fault: most periods skipped within one second", ge=0, le=1000000
    )
    record: str = spec("", "run record file (.mcap) written while the loop runs; '' = none")
    can_log: str = spec("", "CAN capture (.blf, .asc, .log, .csv) of a CAN driver; '' = none")
    preflight_s: float = spec(
        0.0,
        "realtime: before the drive is touched, pace the clock this long and refuse (exit 3, "
        "one line) if this PC wakes the loop later than a tick allows [s]; 0 = off",
        ge=0.0,
        le=10.0,
    )
    rt: RtConfig = spec(RtConfig(), "real-time settings of the controller process")


@dataclass(frozen=True)
class CanBusConfig:
    """The CAN transport, in python-can's terms (interface, channel, bitrate)."""

    interface: str = spec("slcan", "python-can interface: slcan, socketcan, pcan, kvaser, ...")
    channel: str = spec("", "python-can channel: can0, /dev/ttyACM0, a pty path, ...")
    bitrate: int = spec(
        1000000, "CAN bitrate [bit/s]", ge=10_000, le=1_000_000, why="CiA 301's CAN bit rates"
    )
    tty_baudrate: int = spec(
        115200, "slcan only: baud rate of the serial link [Bd]", gt=0, le=50_000_000, why=_BAUD
    )
    sleep_after_open_s: float = spec(
        0.0, "slcan only: wait after opening the port [s]", ge=0.0, le=60.0, why=_WAIT
    )


@dataclass(frozen=True)
class EncoderLinkConfig:
    """The serial encoder line (used when driver.position_source is encoder)."""

    port: str = spec("", "serial device of the encoder: /dev/ttyUSB0, a pty path, ...")
    baudrate: int = spec(2500000, "encoder line baud rate [Bd]", gt=0, le=50_000_000, why=_BAUD)
    single_turn_bits: int = spec(17, "single-turn resolution of the encoder [bits]", ge=17, le=32)
    multi_turn_bits: int = spec(16, "multi-turn counter width [bits]", ge=1, le=16)


@dataclass(frozen=True)
class DriverConfig:
    """Which device the firmware talks to, and how.

    sim: the virtual rig called directly; sim_can: the virtual CiA 402 drive
    (and serial encoder) over the in-process protocol stack, lockstep; cia402:
    a CiA 402 drive over a python-can bus (the lab drive, or ``sim-plant serve``).
    """

    kind: Literal["sim", "sim_can", "cia402"] = spec("sim", "sim | sim_can | cia402")
    node_id: int = spec(1, "CANopen node id of the drive", ge=1, le=127)
    eds: str = spec("", "the drive maker's EDS file for doctor --probe; '' = configs/drive.eds")
    master_node_id: int = spec(127, "node id of the controller's heartbeat", ge=1, le=127)
    heartbeat_ms: int = spec(20, "controller heartbeat period [ms]", ge=1, le=65535)
    drive_heartbeat_ms: int = spec(
        100, "drive heartbeat period 0x1017 [ms], 0 = off", ge=0, le=65535
    )
    consumer_heartbeat_ms: int = spec(
        50, "drive's timeout on the controller heartbeat 0x1016 [ms], 0 = off", ge=0, le=65535
    )
    rpdo_deadline_ms: int = spec(
        10, "drive's RPDO deadline 0x1400 sub 5 [ms], 0 = off", ge=0, le=65535
    )
    lost_comm_action: Literal["none", "fault", "disable_voltage", "quick_stop"] = spec(
        "fault", "0x6007 reaction of the drive when heartbeat or RPDOs stop"
    )
    position_source: Literal["drive", "encoder"] = spec(
        "drive", "position from the drive's 0x6064 in its TPDO, or from the serial encoder"
    )
    sdo_timeout_s: float = spec(
        0.1,
        "SDO response timeout at bring-up and for the supervision reads [s]",
        gt=0.0,
        le=10.0,
        why=_WAIT,
    )
    step_timeout_s: float = spec(
        0.05, "time allowed per 402 state-machine step [s]", gt=0.0, le=10.0, why=_WAIT
    )
    fault_reset: bool = spec(True, "reset a drive fault at bring-up")
    allow_unsupervised: bool = spec(
        False, "accept a drive that keeps torque if the controller dies (0x6007 none, no deadline)"
    )
    torque_actual_margin_nm: float = spec(
        0.0,
        "how far the drive's torque actual 0x6077 may read beyond the torque limit before "
        "it is a fault (a real drive's ripple and measurement noise) [Nm]",
        ge=0.0,
    )
    rated_torque_min_nm: float = spec(
        0.01, "smallest plausible motor rated torque 0x6076 [Nm]; below it bring-up refuses", gt=0.0
    )
    rated_torque_max_nm: float = spec(
        100.0, "largest plausible motor rated torque 0x6076 [Nm]; above it bring-up refuses", gt=0.0
    )
    supervision_poll_ms: int = spec(
        2,
        "read one supervised drive object by SDO every this many ms (at least a tick), "
        "0 = off; each is read back within a drive deadline (docs/faults.md)",
        ge=0, le=65535,
    )  # fmt: skip
    can: CanBusConfig = spec(CanBusConfig(), "CAN transport")
    encoder: EncoderLinkConfig = spec(EncoderLinkConfig(), "serial encoder transport")


@dataclass(frozen=True)
class InjectConfig:
    """Faults the virtual rig injects (docs/faults.md): the in-process stack and sim-plant serve.

    ``faults`` holds ``KIND[:key=value,...]`` specs (rt_ctrl.config.fault_plan) separated by ``;``
    or new lines, e.g. ``enc_bit:dir=request,mask=0x60,start=300``.
    """

    faults: str = spec("", "faults to inject, KIND[:key=value,...] separated by ; (none: '')")
    seed: int = spec(0, "seed of the injector's random draws (same seed, same faults)")


@dataclass(frozen=True)
class SafetyConfig:
    """What the controller trusts only with a second opinion (docs/faults.md, "Second opinions").

    A cycle counter in the drive's TPDOs (freshness a replay cannot fool), the serial
    encoder checked against the drive's own position, a stuck position sensor, and the
    travel the arm may make between the controller's death and the drive's own reaction.
    """

    cycle_counter_object: int = spec(
        0x2010,
        "the drive's object with the counter of the SYNC a TPDO answers (UINT8, mapped into "
        "TPDO1 and TPDO2, the SYNC counter 0x1019 on); 0 = the drive has none (a TPDO one "
        "period late is then undetectable)",
        ge=0, le=0xFFFF,
    )  # fmt: skip
    position_margin_counts: int = spec(
        256,
        "two position sources (driver.position_source encoder, the drive's 0x6064 beside "
        "it): the largest difference after the offset calibrated at bring-up [counts]",
        ge=1,
    )
    position_offset_counts: int = spec(
        0,
        "the expected encoder - drive 0x6064 offset [counts]; a bring-up offset further "
        "than position_margin_counts from it refuses to start",
    )
    stuck_torque_margin_nm: float = spec(
        0.1,
        "a position that stays exactly the same for stuck_s while |u| exceeds the largest "
        "breakaway torque Fs by this much is a stuck sensor [Nm]",
        ge=0.0, le=1e3, why=_TORQUE,
    )  # fmt: skip
    stuck_s: float = spec(
        0.02, "how long the position may stand still under that torque [s]; 0 = off", ge=0.0
    )
    still_max_s: float = spec(
        0.0,
        "a position exactly unchanged this long whatever the torque is a stuck sensor (for "
        "an encoder whose noise never leaves it still) [s]; 0 = off",
        ge=0.0,
    )
    coast_travel_max_rad: float = spec(
        1.0,
        "the farthest the arm may travel at the speed limit between the controller's death "
        "and the drive's own torque off (RPDO deadline or heartbeat) [rad]",
        gt=0.0,
    )


@dataclass(frozen=True)
class Config:
    """A whole run: model, plant, controller, reference, loop and driver."""

    model: ModelConfig = spec(ModelConfig(), "identified model")
    plant: PlantConfig = spec(PlantConfig(), "virtual plant")
    encoder: EncoderConfig = spec(EncoderConfig(), "encoder")
    controller: ControllerConfig = spec(ControllerConfig(), "firmware")
    reference: ReferenceConfig = spec(ReferenceConfig(), "set-point")
    loop: LoopConfig = spec(LoopConfig(), "loop")
    driver: DriverConfig = spec(DriverConfig(), "driver")
    inject: InjectConfig = spec(InjectConfig(), "fault injection in the virtual rig")
    safety: SafetyConfig = spec(SafetyConfig(), "second opinions on what the controller trusts")

    def plant_friction(self) -> FrictionLaw:
        """The virtual arm's friction law: the plant's set, its dry part times friction_scale."""
        p = self.plant
        return self.model.friction_law(
            p.friction_law, FrictionSet(p.friction_set), p.friction_scale
        )

    def compensator_friction(self) -> FrictionLaw:
        """The friction law of the firmware's compensator (the controller's law and set)."""
        c = self.controller
        return self.model.friction_law(c.friction_law, FrictionSet(c.friction_set))

    def control_law_params(self, name: str | None = None) -> Any:
        """The own parameters of control law ``name`` (default: ``controller.law``), or None."""
        name = self.controller.law if name is None else name
        law_cls: Any = CONTROL_LAWS.get(name)
        return self.controller.laws.get(name, law_cls.Params)
