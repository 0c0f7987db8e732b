"""``rt-ctrl identify`` on the command line: outputs, --from, exit statuses and messages."""

from __future__ import annotations

import json
import re

from rt_ctrl.cli import main
from rt_ctrl.config import load_config


def test_identify_then_refit_from_the_records(tmp_path, capsys):
    out = tmp_path / "id"
    args = [
        "identify",
        "--quick",
        "--experiments",
        "velocity,inertia",
        "--out",
        str(out),
        "--set",
        "plant.friction_set=asymmetric",
    ]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "identified from inertia, velocity" in text
    assert "fs_nm" in text and "next step" in text and "critical gain L_c" in text
    for name in (
        "velocity.mcap",
        "inertia.mcap",
        "model.yaml",
        "report.json",
        "report.md",
        "friction.png",
        "frequency_response.png",
    ):
        assert (out / name).stat().st_size > 0, name
    assert not (out / "breakaway.png").exists()  # no breakaway experiment, no figure
    rep = json.loads((out / "report.json").read_text())
    assert "positive.fs_nm" in rep["identified"] and "positive.beta" in rep["kept_from_config"]
    cfg = load_config(out / "model.yaml")
    assert cfg.model.positive.fs_nm == rep["model"]["positive"]["fs_nm"]
    again = tmp_path / "again"
    assert main(["identify", "--from", str(out), "--out", str(again), "--json", "--no-plots"]) == 0
    assert json.loads(capsys.readouterr().out)["model"] == rep["model"]
    assert not (again / "friction.png").exists()


def test_usage_and_plan_errors_exit_2(tmp_path, capsys):
    assert main(["identify", "--quick"]) == 2
    assert "--out: expected a directory" in capsys.readouterr().err
    plan = tmp_path / "plan.yaml"
    plan.write_text("velocity:\n  n_speeds: 0\n")
    assert main(["identify", "--plan", str(plan), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert f"{plan}: velocity.n_speeds: expected an integer >= 1, got 0" in err
    assert main(["identify", "--experiments", "breakaway,wobble", "--out", str(tmp_path)]) == 2
    assert "unknown experiment wobble" in capsys.readouterr().err


def test_an_experiment_that_ends_early_exits_1_with_the_reason(tmp_path, capsys):
    args = [
        "identify",
        "--quick",
        "--experiments",
        "breakaway",
        "--out",
        str(tmp_path),
        "--set",
        "plant.friction_scale=4",
    ]
    assert main(args) == 1
    captured = capsys.readouterr()
    assert "rt-ctrl: breakaway: ended at zero torque after" in captured.err
    assert "no motion up to the torque limit 1.5 Nm" in captured.err
    assert "Traceback" not in captured.err
    assert (tmp_path / "breakaway.mcap").exists()
    assert main(["identify", "--from", str(tmp_path)]) == 1
    assert "the experiment did not finish" in capsys.readouterr().err


def _inertia(tmp_path, capsys, *extra: str) -> dict:
    argv = ["identify", "--quick", "--experiments", "inertia", "--out", str(tmp_path / "j"),
            "--json", "--no-plots", *extra]  # fmt: skip
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_set_model_changes_the_prior_and_plant_set_the_arm(tmp_path, capsys):
    prior = _inertia(tmp_path, capsys, "--set", "model.inertia_kgm2=0.04")
    assert prior["prior_model"]["inertia_kgm2"] == 0.04
    assert abs(prior["model"]["inertia_kgm2"] / 0.026 - 1.0) < 0.01  # the arm kept its J
    arm = _inertia(tmp_path, capsys, "--plant-set", "model.inertia_kgm2=0.05")
    assert arm["prior_model"]["inertia_kgm2"] == 0.026
    assert abs(arm["model"]["inertia_kgm2"] / 0.05 - 1.0) < 0.01  # measured on the arm


def test_plant_set_needs_a_virtual_arm(tmp_path, capsys):
    argv = ["identify", "--out", str(tmp_path), "--set", "driver.kind=cia402",
            "--plant-set", "model.inertia_kgm2=0.05"]  # fmt: skip
    assert main(argv) == 2
    assert "--plant-set: sets the virtual arm of driver.kind sim or sim_can" in (
        capsys.readouterr().err
    )


def test_a_lugre_arm_prints_sigma0_and_what_is_not_determined(tmp_path, capsys):
    argv = ["identify", "--quick", "--experiments", "breakaway", "--out", str(tmp_path),
            "--no-plots", "--plant-set", "plant.friction_law=lugre",
            "--plant-set", "plant.noise_counts=0.5"]  # fmt: skip
    assert main(argv) == 0
    text = capsys.readouterr().out
    sigma0 = re.search(
        r"sigma0 +([0-9.e+]+) +\+- ([0-9.e+]+) Nm/rad \(95 %, from the breakaway", text
    )
    assert sigma0 is not None, text
    assert abs(float(sigma0[1]) - 1e4) <= float(sigma0[2])  # the arm's default sigma0
    assert "sigma1_nms_rad: not determined, kept from the config" in text
    rep = json.loads((tmp_path / "report.json").read_text())
    assert "dynamic.sigma1_nms_rad" in rep["not_determined"]
    assert "next step" in text  # the next step takes the arm's Stribeck steady state
