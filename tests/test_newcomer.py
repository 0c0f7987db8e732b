"""What a newcomer sees: the holding torque, integer counts, the real-time factor
and one sign convention (error = q_ref - q) in every command's text and JSON."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from rt_ctrl.cli import main
from rt_ctrl.runtime.summary import format_summary

#: breakaway torque of the default (mean) friction set [Nm]
FS_MEAN_NM = 0.5429


def _run_json(capsys, *argv: str) -> tuple[dict, str]:
    assert main(["run", "--json", *argv]) == 0
    text = capsys.readouterr().out
    return json.loads(text), text


@pytest.fixture(scope="module")
def runs() -> dict:
    """The summaries (and JSON texts) of the runs, each run once per module."""
    return {}


def _cached(runs: dict, capsys, *argv: str) -> tuple[dict, str]:
    if argv not in runs:
        runs[argv] = _run_json(capsys, *argv)
    return runs[argv]


# --------------------------------------------------------------------------- holding torque


def test_the_default_run_rests_holding_the_breakaway_torque(runs, capsys):
    """r = 1: g(qhat) sgn(qhat) tends to Fs as qhat decays, so the arm rests at 0 counts
    while the firmware commands Fs (the README's tour explains it)."""
    s, _ = _cached(runs, capsys)
    assert s["final_error_counts"] == 0 and s["final_ptp_counts"] == 0
    assert s["rest_torque_nm"] == pytest.approx(FS_MEAN_NM, rel=0.01)
    assert s["hunting"] is False and s["torque_sign_changes"] == 0


def test_without_compensation_the_rest_torque_is_the_pd_on_the_rest_error(runs, capsys):
    """r = 0 from 2 rad: the arm stops 0.83 rad short, held by the PD alone: about kp times
    the rest error, less kd times the observer's constant estimate at rest."""
    s, _ = _cached(runs, capsys, "--set", "controller.r=0", "--set", "plant.q0_rad=2")
    kp, kd, L, J, b_obs = 0.4, 0.02, 80.0, 0.026, 0.5 * (0.0828 + 0.079)
    e = abs(s["final_error_rad"])
    assert e == pytest.approx(0.829, abs=0.001)
    assert s["rest_torque_nm"] == pytest.approx(kp * e, rel=0.01)  # about 0.33 Nm
    assert s["rest_torque_nm"] == pytest.approx(0.33, abs=0.005)
    # exactly: at rest qhat -> kp e / (J A), A = (b + kd)/J + L, and u = kp e - kd qhat
    a = (b_obs + kd) / J + L
    assert s["rest_torque_nm"] == pytest.approx(kp * e * (1.0 - kd / (J * a)), rel=1e-4)


def test_a_moving_arm_has_no_rest_torque(runs, capsys):
    s, _ = _cached(runs, capsys, "--set", "encoder.counts_per_rev=8000")  # the loop hunts
    assert s["final_ptp_counts"] > 0 and s["rest_torque_nm"] is None and s["hunting"] is True


# --------------------------------------------------------------------------- integer counts


@pytest.mark.parametrize(
    "argv", [(), ("--set", "controller.r=0", "--set", "plant.q0_rad=2")], ids=["default", "r0"]
)
def test_json_counts_are_integers(runs, capsys, argv):
    s, text = _cached(runs, capsys, *argv)
    for key in ("final_error_counts", "peak_error_counts", "final_ptp_counts"):
        assert type(s[key]) is int, key
        # in the text too: no "-17295.0" or "-196.99999999999997"
        assert re.search(rf'"{key}": -?\d+[,}}]', text), key
    assert s["peak_error_counts"] == 10430 if not argv else s["final_error_counts"] == -17295


# --------------------------------------------------------------------------- the factor


@pytest.mark.parametrize(
    ("factor", "shown"),
    [(0.3, "0.3x real time"), (0.049, "0.049x real time"), (62.4, "62.4x"), (1234.5, "1234x")],
)
def test_the_real_time_factor_never_reads_0x(runs, capsys, factor, shown):
    s, _ = _cached(runs, capsys)
    text = format_summary({**s, "realtime_factor": factor})
    line = next(x for x in text.splitlines() if x.startswith("wall time"))
    assert shown in line and "(0x" not in line


# --------------------------------------------------------------------------- sign convention


def test_analyze_reports_the_error_with_the_sign_of_run(runs, capsys):
    """The firmware beside the continuous model in analyze equilibrium: the same
    final error, q_ref - q, as rt-ctrl run of the same configuration."""
    s, _ = _cached(runs, capsys, "--set", "controller.L=40")
    assert s["final_error_counts"] == 154  # rests 154 counts below q_ref = 0: q < q_ref
    assert main(["analyze", "equilibrium", "--L", "40", "--firmware", "--json"]) == 0
    fw = json.loads(capsys.readouterr().out)["firmware"]
    assert fw["final_error_counts"] == s["final_error_counts"]
    assert type(fw["final_error_counts"]) is int
    assert fw["final_error_rad"] == pytest.approx(s["final_error_rad"], abs=1e-12)
    assert fw["final_error_rad"] == -fw["final_x1_rad"]  # the state x1 = q - q_ref
    c = fw["continuous"]
    assert c["final_error_rad"] == -c["final_x1_rad"]
    # and in the text: the firmware column of the final error carries run's sign
    assert main(["analyze", "equilibrium", "--L", "40", "--firmware"]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if x.strip().startswith("final error"))
    assert f"{s['final_error_counts']:+d} c" in line and "q_ref - q" in line


def test_the_equilibrium_sides_state_the_error_interval(capsys):
    """Side x2 > 0 rests at x1 < 0: short of the set-point, a positive error q_ref - q."""
    assert main(["analyze", "equilibrium", "--L", "40"]) == 0
    out = capsys.readouterr().out
    pos = next(x for x in out.splitlines() if "side x2 > 0" in x)
    neg = next(x for x in out.splitlines() if "side x2 < 0" in x)
    assert "x1 in [-0.27294, +0] rad, error q_ref - q in [+0, +5694] counts" in pos
    assert "x1 in [+0, +0.27294] rad, error q_ref - q in [-5694, +0] counts" in neg


def test_simulate_gives_the_error_beside_the_state(capsys):
    argv = ["analyze", "simulate", "--L", "40", "--method", "moreau", "--duration", "2"]
    assert main([*argv, "--json"]) == 0
    f = json.loads(capsys.readouterr().out)["final"]
    assert f["error_rad"] == -f["q_rad"] and f["error_counts"] == pytest.approx(-f["counts"])
    assert main(argv) == 0
    assert f"error q_ref - q {f['error_counts']:+.1f} counts" in capsys.readouterr().out


# --------------------------------------------------------------------------- the README

README = Path(__file__).resolve().parents[1] / "README.md"


def test_the_readmes_run_sample_is_what_run_prints(runs, capsys):
    text = README.read_text(encoding="utf-8")
    block = text.split("for 20 s of\nsimulated time in lockstep and prints:\n\n```\n", 1)[1]
    sample = block.split("```", 1)[0].splitlines()
    s, _ = _cached(runs, capsys)
    printed = format_summary(s).splitlines()
    assert len(sample) == len(printed)
    for want, got in zip(sample, printed, strict=True):
        if got.startswith("wall time"):  # the machine's speed
            assert want.startswith("wall time") and "x real time)" in want
        else:
            assert want == got


def test_the_readmes_key_table_names_every_summary_key(runs, capsys):
    text = README.read_text(encoding="utf-8")
    table = text.split("Keys of `--json`", 1)[1].split("### Exit status", 1)[0]
    keys = set()
    for row in table.splitlines():
        if row.startswith("| `"):
            first = row.split("|")[1]
            keys |= set(re.findall(r"`([a-z_0-9]+)`", first))
    s, _ = _cached(runs, capsys)
    assert keys == set(s)


def test_run_config_with_a_record_still_gives_every_tick(tmp_path):
    """Newcomer 9: run_config(cfg, record=...) returned an empty log; the ticks it streamed
    to the file are read back from there when asked for, the same as kept ones."""
    from rt_ctrl.app import run_config
    from rt_ctrl.config import load_config

    cfg = load_config(None, ["loop.duration_s=0.5"])
    kept = run_config(cfg)
    streamed = run_config(cfg, record=tmp_path / "r.mcap")
    assert streamed.log.kept and streamed.log.n == kept.log.n == 500
    assert (streamed.log.column("u_nm") == kept.log.column("u_nm")).all()


def test_verbose_after_the_subcommand_and_the_exit_codes_in_run_help(capsys):
    """Newcomer 12: `rt-ctrl run -v` was refused (-v only before the subcommand), and the
    exit statuses were nowhere in `run --help`."""
    import argparse

    import pytest

    from rt_ctrl.cli import build_parser, main

    parser = build_parser()
    assert parser.parse_args(["run", "-v"]).verbose == 1
    assert (
        parser.parse_args(["-vv", "run"]).verbose == parser.parse_args(["run", "-vv"]).verbose == 2
    )
    assert parser.parse_args(["run"]).verbose == 0
    assert parser.parse_args(["run", "--log-level", "debug"]).log_level == "debug"
    assert parser.parse_args(["analyze", "critical-gain", "-v"]).verbose == 1
    assert main(["run", "-v", "--duration", "0.01"]) == 0
    assert "bring_up: drive enabled" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    for code in ("0 ok", "1 the run latched a fault", "3 a device", "4 completed", "141"):
        assert code in out, code
    assert isinstance(parser, argparse.ArgumentParser)


def test_a_fault_is_recorded_at_the_control_time_it_latched(tmp_path):
    """Newcomer 3: a soft-limit fault at 2.25 s was recorded at t_s 0.0."""
    from rt_ctrl.app import run_config
    from rt_ctrl.config import load_config
    from rt_ctrl.record.reader import read_record

    cfg = load_config(None, ["reference.kind=ramp", "reference.rate_rad_s=1",
                             "controller.soft_limit_rad=2", "loop.duration_s=5"])  # fmt: skip
    res = run_config(cfg, record=tmp_path / "sl.mcap")
    assert res.summary["fault"] == "SOFT_LIMIT"
    rec = read_record(tmp_path / "sl.mcap")
    (ev,) = [e for e in rec.events if e["kind"] == "fault"]
    last = float(rec.ticks["t_s"][-1])
    assert ev["t_s"] == last and 1.5 < last < 3.0
