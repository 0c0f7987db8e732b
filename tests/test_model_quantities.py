"""Derived model quantities have one source, and the copies of the stick test agree with it.

* the observer's viscous coefficient: ``ModelConfig.observer_b_nms_rad`` (firmware,
  analysis, verdict);
* the virtual arm's friction: ``Config.plant_friction()`` (rig, analysis); the
  compensator's: ``Config.compensator_friction()`` (firmware, analysis);
* the stick test: ``Stribeck.sticks``; the plant's kernel and the vectorised
  Moreau solver keep it written out (hot loops), so they are checked against it.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from rt_ctrl.analysis.critical_gain import critical_gain, verdict_gain
from rt_ctrl.analysis.equilibrium import ClosedLoopParams
from rt_ctrl.config import load_config
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.friction.law import FrictionSet
from rt_ctrl.friction.stribeck import TABLE_4_1
from rt_ctrl.sim_plant.moreau import velocity_update_array
from rt_ctrl.sim_plant.plant import Plant, moreau_step
from rt_ctrl.sim_plant.rig import plant_params

ASYM = [
    "model.positive.b_nms_rad=0.2",
    "model.negative.b_nms_rad=0.05",
    "controller.friction_set=asymmetric",
    "plant.friction_set=asymmetric",
    "plant.friction_scale=1.1",
]


def test_one_observer_b_for_the_firmware_the_analysis_and_the_verdict() -> None:
    cfg = load_config(None, ASYM)
    b = cfg.model.observer_b_nms_rad
    assert b == 0.5 * (0.2 + 0.05)
    J, L = cfg.model.inertia_kgm2, cfg.controller.L
    assert Firmware.from_config(cfg).law.observer._a == b / J + L
    assert ClosedLoopParams.from_config(cfg).observer_b_nms_rad == b
    fm = cfg.model.stribeck(FrictionSet.ASYMMETRIC)
    _, lc = verdict_gain(cfg)
    assert lc == max(critical_gain(fm.positive, J, b), critical_gain(fm.negative, J, b))
    # the mean set's b is the same number (the default run's observer is unchanged)
    assert TABLE_4_1.observer_b_nms_rad == TABLE_4_1.select(FrictionSet.MEAN).positive.b_nms_rad


def test_one_plant_friction_for_the_rig_and_the_analysis() -> None:
    cfg = load_config(None, ASYM)
    f = cfg.plant_friction()
    assert plant_params(cfg).friction == f == ClosedLoopParams.from_config(cfg).plant
    assert f.positive.fs_nm == 1.1 * cfg.model.positive.fs_nm
    assert f.negative.b_nms_rad == 0.05  # viscous friction is not scaled
    comp = cfg.compensator_friction()
    assert Firmware.from_config(cfg).law.friction == comp
    assert ClosedLoopParams.from_config(cfg).compensator == comp
    assert load_config().plant_friction() == TABLE_4_1.select(FrictionSet.MEAN)


_FS_P, _FS_N = TABLE_4_1.positive.fs_nm, TABLE_4_1.negative.fs_nm
_EDGES = [_FS_P, -_FS_N, np.nextafter(_FS_P, 9.0), np.nextafter(-_FS_N, -9.0), 0.0, -0.0]
torques = st.one_of(st.sampled_from(_EDGES), st.floats(-1.5, 1.5, allow_nan=False))


@given(u=torques)
def test_the_plant_kernel_sticks_exactly_where_the_model_says(u: float) -> None:
    p = plant_params(load_config(None, ["plant.friction_set=asymmetric"]))
    assert p.friction == TABLE_4_1
    sticks = bool(TABLE_4_1.sticks(u))
    assert sticks == (-_FS_N <= u <= _FS_P)
    # the Moreau kernel from rest with u held (no lag: P = u)
    assert (moreau_step((0.0, 0.0, 0.0), u, 1e-3, p)[1] == 0.0) == sticks
    # the plant's whole-period shortcut for a stuck arm takes the same decision
    plant = Plant(p, q0_rad=0.1, v0_rad_s=0.0, substeps=8)
    plant.tau = u if abs(u) <= p.torque_limit_nm else plant.tau
    plant.advance(1e-3, u)
    assert (plant.v == 0.0 and plant.q == 0.1) == sticks


@given(u=st.lists(torques, min_size=1, max_size=20))
def test_the_vectorised_solver_sticks_exactly_where_the_model_says(u: list[float]) -> None:
    ua = np.array(u)
    _, stuck = velocity_update_array(np.zeros_like(ua), ua, 1e-3, 0.026, TABLE_4_1)
    np.testing.assert_array_equal(stuck, TABLE_4_1.sticks(ua))
    np.testing.assert_array_equal(TABLE_4_1.sticks(ua), [bool(TABLE_4_1.sticks(x)) for x in u])
