"""The scorecard's tasks: reference shapes times plant conditions (``rt-ctrl compare``).

A task is one closed-loop run's setting apart from the control law: a **shape** (the
start and the reference: set-points from 0.5, 0.05 and -0.3 rad, a ramp below the
Stribeck velocity, a sine with reversals, point-to-point moves) under a
**condition** (how the arm differs from the firmware's model: not at all, dry friction
0.8 / 0.95 / 1.05 / 1.2 times the model's, per-direction friction against the mean
model, a model identified on an arm the firmware never saw, a LuGre arm against the
static model, 0.5 counts of encoder noise). Its name is ``shape/condition``
(``setpoint_0.5/scale_1.2``); :func:`select` takes names or shell patterns.

Each condition says how the **plant** differs (``plant_sets``, applied to the virtual
arm's configuration only) and, for the identified model, where the **firmware's**
model comes from (``model_file``). A condition that needs a friction law this
installation lacks (``lugre``) is listed by :func:`unavailable` and left out.

The identified condition's arm (:data:`HIDDEN_ARM`: Table 4.1 per direction, dry
friction 1.1 times, J = 0.030) and its model (``configs/identified.yaml``) were made
once with ``rt-ctrl identify``; the file's header holds the command.
"""

from __future__ import annotations

import fnmatch
from collections.abc import Iterable
from dataclasses import dataclass

from rt_ctrl.errors import ConfigError
from rt_ctrl.plugins import FRICTION_LAWS

#: the arm the identified model was fitted to (configs/identified.yaml), as overrides
HIDDEN_ARM = (
    "plant.friction_set=asymmetric",
    "plant.friction_scale=1.1",
    "model.inertia_kgm2=0.03",
)
#: the packaged file with the model rt-ctrl identify fitted to HIDDEN_ARM
IDENTIFIED_MODEL = "identified.yaml"


@dataclass(frozen=True)
class Shape:
    """A start and a reference; ``family`` groups shapes in the scorecard's tables."""

    name: str
    family: str
    sets: tuple[str, ...]
    duration_s: float
    quick_duration_s: float
    doc: str


@dataclass(frozen=True)
class Condition:
    """How the arm differs from the firmware's model."""

    name: str
    plant_sets: tuple[str, ...] = ()
    model_file: str | None = None
    needs_friction_law: str | None = None
    doc: str = ""


@dataclass(frozen=True)
class Task:
    """One shape under one condition: a run's setting apart from the control law."""

    name: str
    shape: Shape
    condition: Condition
    duration_s: float

    @property
    def family(self) -> str:
        return self.shape.family


#: the reference shapes, in the scorecard's order
SHAPES: tuple[Shape, ...] = (
    *(
        Shape(
            f"setpoint_{q0:g}",
            "setpoint",
            (f"plant.q0_rad={q0!r}", "reference.kind=hold"),
            30.0,
            20.0,
            f"regulation to q_ref = 0 from rest at {q0:g} rad",
        )
        for q0 in (0.5, 0.05, -0.3)
    ),
    Shape(
        "ramp",
        "ramp",
        ("plant.q0_rad=0.0", "reference.kind=ramp", "reference.rate_rad_s=0.02"),
        20.0,
        10.0,
        "q_ref = 0.02 t from rest at 0: a ramp well below the Stribeck velocity",
    ),
    Shape(
        "sine",
        "sine",
        (
            "plant.q0_rad=0.0",
            "reference.kind=sine",
            "reference.amplitude_rad=0.1",
            "reference.frequency_hz=0.2",
        ),
        30.0,
        15.0,
        "q_ref = 0.1 sin(2 pi 0.2 t): a velocity reversal every 2.5 s",
    ),
    Shape(
        "p2p",
        "p2p",
        (
            "plant.q0_rad=0.0",
            "reference.kind=p2p",
            "reference.amplitude_rad=0.3",
            "reference.move_s=1.0",
            "reference.dwell_s=2.0",
        ),
        21.0,
        9.0,
        "minimum-jerk moves 0 -> 0.3 rad and back in 1 s, 2 s dwell after each; it ends at "
        "the far end",
    ),
)

#: the plant conditions, in the scorecard's order
CONDITIONS: tuple[Condition, ...] = (
    Condition("exact", doc="the arm is the model"),
    *(
        Condition(
            f"scale_{s:g}",
            (f"plant.friction_scale={s!r}",),
            doc=f"the arm's dry friction is {s:g} times the model's",
        )
        for s in (0.8, 0.95, 1.05, 1.2)
    ),
    Condition(
        "asymmetric",
        ("plant.friction_set=asymmetric",),
        doc="the arm's friction per direction (Table 4.1), the model the mean of both",
    ),
    Condition(
        "identified",
        HIDDEN_ARM,
        model_file=IDENTIFIED_MODEL,
        doc="the firmware's model from rt-ctrl identify on an arm it was not told about",
    ),
    Condition(
        "lugre",
        ("plant.friction_law=lugre",),
        needs_friction_law="lugre",
        doc="a LuGre arm (presliding, frictional memory) against the static model",
    ),
    Condition(
        "noise",
        ("plant.noise_counts=0.5", "plant.seed=1"),
        doc="0.5 counts (std.) of encoder noise",
    ),
)

#: the tasks of --quick: shape, conditions
QUICK: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("setpoint_0.5", ("exact", "scale_1.2")),
    ("sine", ("noise",)),
    ("p2p", ("asymmetric",)),
)


def available(c: Condition) -> bool:
    """Whether this installation can run condition ``c``."""
    return c.needs_friction_law is None or c.needs_friction_law in FRICTION_LAWS


def unavailable() -> dict[str, str]:
    """The conditions left out here, with why."""
    return {
        c.name: f"needs the friction law {c.needs_friction_law!r}, which is not installed"
        for c in CONDITIONS
        if not available(c)
    }


def all_tasks(quick: bool = False) -> list[Task]:
    """Every task this installation can run (the --quick set with shorter runs)."""
    conds = {c.name: c for c in CONDITIONS if available(c)}
    if quick:
        shapes = {s.name: s for s in SHAPES}
        return [
            Task(f"{sh}/{cn}", shapes[sh], conds[cn], shapes[sh].quick_duration_s)
            for sh, names in QUICK
            for cn in names
            if cn in conds
        ]
    return [Task(f"{s.name}/{c.name}", s, c, s.duration_s) for s in SHAPES for c in conds.values()]


def select(tasks: list[Task], patterns: Iterable[str] | None) -> list[Task]:
    """The tasks matching any of ``patterns`` (names, families or shell patterns such as
    ``setpoint*/exact``, ``*/noise``, ``sine``), in the scorecard's order; all if None."""
    pats = [p.strip() for p in patterns or () if p.strip()]
    if not pats:
        return tasks
    out = [
        t
        for t in tasks
        if any(
            fnmatch.fnmatchcase(t.name, p) or p in (t.family, t.shape.name, t.condition.name)
            for p in pats
        )
    ]
    if not out:
        names = ", ".join(sorted({t.shape.name for t in tasks} | {t.condition.name for t in tasks}))
        raise ConfigError(
            "command line", "--tasks", f"no task matches {', '.join(pats)} (shapes and conditions: "
            f"{names})",
        )  # fmt: skip
    return out
