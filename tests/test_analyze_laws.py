"""The analysis says what it covers: the theory is pd_fc's, every law runs in the law loop."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rt_ctrl.analysis.equilibrium import ClosedLoopParams
from rt_ctrl.cli import main
from rt_ctrl.config import load_config
from rt_ctrl.simulation import continuous as cl
from rt_ctrl.simulation import law_loop


@pytest.mark.parametrize(
    "argv",
    [
        ["critical-gain", "--set", "controller.law=pd_fc_rest"],
        ["equilibrium", "--set", "controller.law=pd_fc_rest"],
        ["sweep", "--from", "40", "--to", "80", "--set", "controller.law=pd_fc_rest"],
        ["equilibrium", "--set", "plant.friction_law=karnopp"],
        ["simulate", "--set", "controller.law=pd_fc_rest", "--method", "exact"],
    ],
)
def test_the_theory_refuses_what_it_does_not_cover_in_one_line(argv, capsys) -> None:
    assert main(["analyze", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ("pd_fc" in err[0] or "karnopp" in err[0]), err


def test_simulate_runs_another_law_in_the_law_loop_and_says_so(capsys) -> None:
    argv = ["analyze", "simulate", "--set", "controller.law=pd_fc_rest", "--duration", "3"]
    assert main([*argv, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["method"] == "law" and out["control_law"] == "pd_fc_rest"
    assert abs(out["final"]["error_counts"]) <= 3 and out["at_rest_since_s"] is not None
    assert main(argv) == 0
    assert "stepped at 0.001 s on the exact plant" in capsys.readouterr().out


def test_bifurcation_of_a_law_the_theory_does_not_cover_has_no_set(capsys) -> None:
    argv = ["analyze", "bifurcation", "--param", "r", "--from", "0.9", "--to", "1.0",
            "--steps", "2", "--transient", "2", "--record", "2", "--step", "0.001",
            "--set", "plant.friction_law=karnopp", "--json"]  # fmt: skip
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["method"] == "law"
    assert all(r["set_x1_min_rad"] is None and r["rest_in_set"] is None for r in out["rows"])


def test_the_law_loop_of_pd_fc_converges_to_the_continuous_loop() -> None:
    """pd_fc stepped at h against the plant tends to the continuous loop as h -> 0 (first
    order: the command is held over each step)."""
    cfg = load_config(None, ["controller.L=40"])
    ref = cl.trajectory(ClosedLoopParams.from_config(cfg), 0.5, 0.0, 0.0, 1.0, 1e-4)
    worst = {}
    for h in (1e-3, 1e-4):
        tr = law_loop.trajectory(cfg, 1.0, h)
        worst[h] = max(
            abs(tr["q_rad"][round(t / h)] - ref[round(t / 1e-4), 1]) for t in (0.2, 0.5, 1.0)
        )
    assert worst[1e-4] < 5e-4 and worst[1e-4] < 0.5 * worst[1e-3]


def test_the_law_loop_statistics_do_not_depend_on_the_workers() -> None:
    cfgs = [
        load_config(None, ["controller.law=pd_fc_rest", f"plant.q0_rad={q}"]) for q in (0.5, -0.3)
    ]
    a = law_loop.simulate(cfgs, transient_s=1.0, record_s=1.0, workers=1)
    b = law_loop.simulate(cfgs, transient_s=1.0, record_s=1.0, workers=2)
    for name in law_loop.CASE_FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
