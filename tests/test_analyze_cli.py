"""``rt-ctrl analyze``: JSON outputs, files, exit codes and help."""

from __future__ import annotations

import csv
import json

import pytest

from rt_ctrl.analysis.equilibrium import ClosedLoopParams, equilibrium_set
from rt_ctrl.cli import main
from rt_ctrl.config import Config


def _json(capsys, argv: list[str]) -> tuple[int, dict]:
    rc = main(argv)
    out = capsys.readouterr().out
    return rc, json.loads(out)


def test_critical_gain_json_and_verdict(capsys):
    rc, out = _json(capsys, ["analyze", "critical-gain", "--json"])
    assert rc == 0
    sets = {s["name"]: s for s in out["sets"]}
    assert round(sets["mean"]["critical_gain_per_s"], 2) == 73.07
    assert round(sets["positive"]["critical_gain_per_s"], 2) == 94.37
    assert round(sets["negative"]["critical_gain_per_s"], 2) == 55.15
    assert out["above"] is True and out["verdict_set"] == "mean"
    assert out["decay_rate_per_s"] == pytest.approx(0.0809 / 0.026 + 80.0)
    assert out["margin_per_s"] == pytest.approx(80.0 - 73.0704, abs=1e-4)


def test_critical_gain_check_exit_status(capsys):
    assert main(["analyze", "critical-gain", "--L", "40", "--check"]) == 1
    assert "BELOW" in capsys.readouterr().out
    assert main(["analyze", "critical-gain", "--L", "80", "--check"]) == 0
    capsys.readouterr()
    _, out = _json(
        capsys,
        ["analyze", "critical-gain", "--json", "--set", "controller.friction_set=asymmetric"],
    )
    assert out["verdict_set"] == "positive" and out["above"] is False


def test_equilibrium_json_matches_library(capsys):
    rc, out = _json(capsys, ["analyze", "equilibrium", "--L", "40", "--r", "0.9", "--json"])
    assert rc == 0
    eq = equilibrium_set(ClosedLoopParams.from_config(Config(), L=40.0, r=0.9))
    assert out["max_abs_x1_rad"] == pytest.approx(eq.max_abs_x1_rad, rel=1e-12)
    assert out["max_abs_x1_counts"] == pytest.approx(eq.max_abs_x1_rad * 131072 / 6.283185307179586)
    assert out["positive"]["x1_max_rad"] == 0.0 and out["positive"]["x1_min_rad"] < 0.0
    assert out["negative"]["x2_intervals_rad_s"][0][1] == 0.0
    assert out["no_compensation"]["max_abs_x1_rad"] > out["max_abs_x1_rad"]
    assert "firmware" not in out


def test_equilibrium_firmware_check(capsys):
    argv = [
        "analyze",
        "equilibrium",
        "--r",
        "0.8",
        "--L",
        "73.5",
        "--firmware",
        "--json",
        "--set",
        "loop.duration_s=8",
        "--set",
        "encoder.counts_per_rev=8000",
    ]
    rc, out = _json(capsys, argv)
    assert rc == 0
    fw = out["firmware"]
    assert fw["counts_per_rev"] == 8000 and fw["rate_hz"] == 1000.0
    assert fw["label"] == "equilibrium_set" and fw["in_set"]
    assert fw["continuous"]["label"] == "equilibrium_set" and fw["continuous"]["in_set"]
    # sampling and quantisation move the rest point, but both stay in the set
    assert abs(fw["final_x1_rad"] - fw["continuous"]["final_x1_rad"]) < 0.05


def test_sweep_writes_csv_and_png(tmp_path, capsys):
    csv_path, png_path = tmp_path / "s.csv", tmp_path / "s.png"
    rc, out = _json(
        capsys,
        [
            "analyze",
            "sweep",
            "--param",
            "L",
            "--from",
            "20",
            "--to",
            "100",
            "--steps",
            "9",
            "--csv",
            str(csv_path),
            "--png",
            str(png_path),
            "--json",
        ],
    )
    assert rc == 0 and len(out["rows"]) == 9
    rows = list(csv.DictReader(csv_path.open()))
    assert len(rows) == 9 and float(rows[-1]["max_abs_x1_rad"]) == 0.0  # L = 100 > L_c
    assert float(rows[0]["max_abs_x1_rad"]) > 0.0
    assert all(float(r["max_abs_x1_nocomp_rad"]) > float(r["max_abs_x1_rad"]) for r in rows)
    assert png_path.stat().st_size > 10_000


def test_bifurcation_small(tmp_path, capsys):
    png_path = tmp_path / "b.png"
    argv = [
        "analyze",
        "bifurcation",
        "--from",
        "0.8",
        "--to",
        "1.6",
        "--steps",
        "3",
        "--transient",
        "8",
        "--record",
        "8",
        "--png",
        str(png_path),
        "--json",
    ]
    rc, out = _json(capsys, argv)
    assert rc == 0
    assert out["params"]["L"] == 73.5  # the seed's gain by default
    labels = [r["label"] for r in out["rows"]]
    assert labels[0] == "equilibrium_set" and labels[-1] == "limit_cycle"
    assert all(r["rest_in_set"] for r in out["rows"])
    assert out["rows"][-1]["period_s"] > 0.0
    assert png_path.stat().st_size > 10_000


def test_bifurcation_with_firmware(capsys):
    argv = [
        "analyze",
        "bifurcation",
        "--from",
        "1.5",
        "--to",
        "1.5",
        "--steps",
        "1",
        "--transient",
        "6",
        "--record",
        "10",
        "--q0",
        "0.5",
        "--firmware",
        "--json",
    ]
    _, out = _json(capsys, argv)
    (row,) = out["rows"]
    fw = row["firmware"]
    assert row["label"] == fw["label"] == "limit_cycle"
    assert fw["amplitude_rad"] == pytest.approx(row["amplitude_rad"], rel=0.05)


@pytest.mark.parametrize(
    "argv",
    [
        ["analyze", "critical-gain", "--L", "-1"],
        ["analyze", "equilibrium", "--kp", "0"],
        ["analyze", "equilibrium", "--set", "controller.nope=1"],
        ["analyze", "sweep", "--param", "L", "--from", "-1", "--to", "10", "--steps", "3"],
        ["analyze", "equilibrium", "--L", "0", "--firmware"],
        ["analyze", "simulate", "--duration", "0"],
        ["analyze", "bifurcation", "--from", "1", "--to", "2", "--steps", "0"],
        ["analyze", "bifurcation", "--from", "1", "--to", "2", "--step", "0.5"],
    ],
)
def test_usage_and_config_errors_exit_2(argv, capsys):
    assert main(argv) == 2
    assert "config error" in capsys.readouterr().err


@pytest.mark.parametrize("tool", ["critical-gain", "equilibrium", "sweep", "bifurcation"])
def test_help_documents_json_keys(tool, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["analyze", tool, "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "JSON keys" in text and "exit status" in text


def test_simulate_json_png_and_csv(capsys, tmp_path):
    png, csv_path = tmp_path / "sim.png", tmp_path / "sim.csv"
    argv = ["analyze", "simulate", "--L", "40", "--r", "0.99", "--duration", "5", "--json"]
    rc, out = _json(capsys, [*argv, "--png", str(png), "--csv", str(csv_path)])
    assert rc == 0 and out["method"] == "exact"
    assert out["label"] == "equilibrium_set"
    assert out["at_rest_since_s"] == pytest.approx(1.0186, abs=1e-3)
    assert out["final"]["q_rad"] == pytest.approx(-0.0694531, abs=1e-6)
    assert out["events"]["stops"] == 2
    assert png.stat().st_size > 10_000
    with open(csv_path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["t", "q", "v", "qhat", "u_c", "u_fc", "stuck"]
    assert float(rows[-1]["stuck"]) == 1.0
    rc, mo = _json(capsys, [*argv, "--method", "moreau"])
    assert rc == 0 and mo["label"] == "equilibrium_set" and mo["step_s"] > 0
    assert mo["final"]["q_rad"] == pytest.approx(out["final"]["q_rad"], rel=5e-3)


def test_bifurcation_methods_agree_and_sweep_simulates_from_L_0(capsys):
    argv = ["analyze", "bifurcation", "--from", "0.9", "--to", "1.1", "--steps", "2"]
    argv += ["--transient", "10", "--record", "20", "--json", "--workers", "1"]
    _, mo = _json(capsys, argv)
    _, ex = _json(capsys, [*argv, "--method", "exact"])
    assert ex["step_s"] is None
    for a, b in zip(mo["rows"], ex["rows"], strict=True):
        assert a["label"] == b["label"]
        assert a["amplitude_rad"] == pytest.approx(b["amplitude_rad"], rel=1e-3)
    sweep = ["analyze", "sweep", "--param", "L", "--from", "0", "--to", "80", "--steps", "3"]
    rc, sw = _json(capsys, [*sweep, "--simulate", "--json"])
    assert rc == 0
    first, last = sw["rows"][0], sw["rows"][-1]
    assert first["value"] == 0.0 and first["max_abs_x1_rad"] == pytest.approx(0.46474, abs=1e-5)
    assert first["sim_label"] == "equilibrium_set" and last["sim_label"] == "origin"
    assert abs(first["sim_rest_max_rad"]) <= first["x1_max_rad"]
