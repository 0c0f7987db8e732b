"""The strategies of docs/strategies.md as control laws: the checks of the scorecard's theory.

Every law runs every task on the exact model to the end without a fault; a PID
against the exact set-valued Stribeck arm hunts for every ki > 0 (Armstrong-Helouvry
and Amin 1996), with the period and peak-to-peak in the summary; PD alone from 2 rad
stops short, at rest, without hunting; the Canudas de Wit et al. (1995) example hunts
with the pid law on a LuGre arm (where that friction law is installed).
"""

from __future__ import annotations

import math

import pytest

from rt_ctrl.app import run_config
from rt_ctrl.app.compare import compare
from rt_ctrl.app.compare_tasks import CONDITIONS, SHAPES, available
from rt_ctrl.config import load_config
from rt_ctrl.control.law import ControlLaw
from rt_ctrl.plugins import CONTROL_LAWS, FRICTION_LAWS

RAD_PER_COUNT = 2.0 * math.pi / 131072
STRATEGIES = (
    "pd_fc", "pd_fc_rest", "pid", "pid_reset", "dither", "impulsive", "adaptive", "dob",
    "learning", "robust", "fuzzy_pi", "lugre_fc", "robust_impulsive",
)  # fmt: skip


def _run(*sets: str) -> dict:
    return run_config(load_config(None, list(sets))).summary


def test_every_strategy_is_registered_with_its_parameters_documented():
    for name in STRATEGIES:
        cls = CONTROL_LAWS.get(name)
        assert cls.name == name and cls.summary
        for s in cls.signals:
            assert "[" in s.doc and "]" in s.doc, (name, s.name)  # a unit in every doc
        law = cls.build(load_config(None, [f"controller.law={name}"]), None)
        assert isinstance(law, ControlLaw)


@pytest.fixture(scope="module")
def exact_card():
    return compare(STRATEGIES, ["*/exact"], workers=2)


def test_every_law_runs_every_task_to_the_end_without_a_fault_on_the_exact_model(exact_card):
    assert len(exact_card.runs) == len(STRATEGIES) * len(SHAPES)
    for r in exact_card.runs:
        assert r["fault"] is None, (r["law"], r["task"], r["fault_reason"])
        task = next(t for t in exact_card.tasks if t.name == r["task"])
        assert r["duration_s"] == pytest.approx(task.duration_s), (r["law"], r["task"])


def test_every_condition_runs():
    conds = [c.name for c in CONDITIONS if available(c)]
    card = compare(["pd_fc_rest"], [f"setpoint_0.05/{c}" for c in conds], workers=2)
    assert [r["condition"] for r in card.runs] == conds
    assert all(r["fault"] is None for r in card.runs)


@pytest.mark.parametrize("ki", [26.0, 60.0, 220.0])
def test_pid_hunts_on_the_exact_stribeck_arm_for_any_ki(ki):
    """kp 7.8, kd 0.70 (the triple pole at 10 rad/s), any ki up to the linear loop's
    stability bound (b + kd) kp / J = 234: a stick-slip cycle about the set-point.
    (The default pid's kd = 1.87 nearly cancels the Stribeck curve's slope
    (Fs - Fc) / vs = 1.98 Nm s/rad: there the cycle dies out to the encoder's count,
    docs/strategies.md.)"""
    s = _run("controller.law=pid", "controller.pid.kp=7.8", "controller.pid.kd=0.70",
             f"controller.pid.ki={ki}", "loop.duration_s=60")  # fmt: skip
    assert s["fault"] is None
    assert s["hunting"] is True
    assert 0.5 < s["hunting_period_s"] < 30.0
    assert s["hunting_ptp_rad"] > 100 * RAD_PER_COUNT
    assert s["settling_time_s"] is None


def test_pd_alone_as_a_pid_without_ki_from_2_rad_stops_short_without_hunting():
    """ki = 0 is PD alone: from 2 rad it stops short where kp |e| meets stiction, at rest,
    without hunting (a point of the equilibrium set)."""
    s = _run("controller.law=pid", "controller.pid.ki=0", "plant.q0_rad=2.0",
             "loop.duration_s=20")  # fmt: skip
    assert s["fault"] is None and s["hunting"] is False
    e = abs(s["final_error_rad"])
    assert e > 20 * RAD_PER_COUNT  # short of the target
    assert s["rest_torque_nm"] is not None  # at rest, held by stiction
    # stuck where the PD's torque is below the breakaway torque of the mean set (0.5429 Nm)
    assert 48.75 * e < 0.5429 * 1.001


def test_pd_alone_from_2_rad_stops_short_without_hunting():
    """The seed's PD (pd_fc with r = 0) from 2 rad: 0.83 rad short (README)."""
    s = _run("controller.r=0", "plant.q0_rad=2.0")
    assert s["hunting"] is False and s["rest_torque_nm"] is not None
    assert abs(s["final_error_rad"]) == pytest.approx(0.829, abs=0.001)


#: The example of Canudas de Wit, Olsson, Astrom and Lischinsky (IEEE TAC 40(3), 1995,
#: sec. IV): unit inertia, LuGre friction sigma0 1e5, sigma1 sqrt(1e5), sigma2 0.4,
#: Fc 1, Fs 1.5, vs 0.001, (|v|/vs)^2; PID kp 3, ki 4, kd 6 towards q_ref 1 from rest.
CANUDAS_1995 = (
    "model.inertia_kgm2=1.0",
    *(f"model.{d}.{k}={v}" for d in ("positive", "negative")
      for k, v in (("fs_nm", 1.5), ("fc_nm", 1.0), ("vs_rad_s", 0.001), ("beta", 2.0),
                   ("b_nms_rad", 0.4))),
    "model.dynamic.sigma0_nm_rad=1e5",
    f"model.dynamic.sigma1_nms_rad={math.sqrt(1e5)!r}",
    "plant.friction_law=lugre",
    "plant.q0_rad=0.0",
    "plant.torque_limit_nm=20",
    "controller.torque_limit_nm=20",
    "controller.law=pid",
    "controller.pid.kp=3", "controller.pid.ki=4", "controller.pid.kd=6",
    "reference.kind=hold", "reference.offset_rad=1.0",
    "loop.duration_s=80",
)  # fmt: skip


@pytest.mark.skipif("lugre" not in FRICTION_LAWS, reason="needs the LuGre friction law")
def test_the_canudas_de_wit_1995_example_hunts_with_the_pid_law():
    s = _run(*CANUDAS_1995)
    assert s["fault"] is None
    assert s["hunting"] is True and s["hunting_period_s"] > 0.0
    assert s["hunting_ptp_rad"] > 1e-3


def test_the_scorecard_is_deterministic_and_independent_of_the_processes():
    laws = ["pd_fc", "pid", "impulsive", "robust_impulsive"]
    tasks = ["setpoint_0.5/noise", "sine/scale_1.2"]
    one = compare(laws, tasks, workers=1).to_json()
    two = compare(laws, tasks, workers=2).to_json()
    again = compare(laws, tasks, workers=2).to_json()
    assert one == two == again
    assert "wall_s" not in str(one)


def test_the_scorecard_is_the_same_on_the_shared_executors():
    """compare runs through the analysis' executor: in process, local processes, Dask."""
    from rt_ctrl.simulation.executor import DaskCluster, InProcess, LocalProcesses

    laws, tasks = ["pd_fc", "pid"], ["setpoint_0.5/noise", "sine/scale_1.2"]
    want = compare(laws, tasks, workers=1).to_json()
    with LocalProcesses(2) as ex:
        assert compare(laws, tasks, executor=ex).to_json() == want
    assert compare(laws, tasks, executor=InProcess()).to_json() == want
    pytest.importorskip("distributed")
    with DaskCluster.local(2) as ex:
        assert compare(laws, tasks, executor=ex).to_json() == want
