"""``rt-ctrl run``: summary, JSON keys, CSV log, plot, exit status."""

from __future__ import annotations

import csv
import json

from rt_ctrl.cli import main

SUMMARY_KEYS = {
    "ticks",
    "duration_s",
    "final_error_rad",
    "final_error_counts",
    "peak_error_rad",
    "peak_error_counts",
    "settle_band_counts",
    "settling_time_s",
    "final_ptp_counts",
    "late_ticks",
    "record_error",
    "record_file",
    "protections",
    "missed_ticks",
    "paced",
    "max_late_us",
    "p99_late_us",
    "bad_samples",
    "rejected_samples",
    "skipped_periods",
    "lost_record_rows",
    "lost",
    "rest_torque_nm",
    "torque_sign_changes",
    "steady_error_counts",
    "settling_after_ref_s",
    "hunting",
    "hunting_period_s",
    "hunting_ptp_rad",
    "tracking_rms_rad",
    "stick_fraction",
    "reversal_spike_rad",
    "peak_torque_nm",
    "energy_nm2s",
    "fault",
    "fault_reason",
    "wall_s",
    "realtime_factor",
    "native_tick",
}


def test_json_summary_has_the_documented_keys(capsys):
    assert main(["run", "--duration", "0.5", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert set(s) == SUMMARY_KEYS
    assert s["ticks"] == 500 and s["fault"] is None
    assert s["native_tick"] is False  # the suite runs the pure modules (conftest)
    assert s["peak_error_counts"] >= 10430 - 1


def test_text_summary(capsys):
    assert main(["run", "--duration", "0.2"]) == 0
    out = capsys.readouterr().out
    for word in ("final error", "peak error", "settling time", "late ticks", "fault"):
        assert word in out


def test_log_and_plot(tmp_path, capsys):
    log, png = tmp_path / "run.csv", tmp_path / "run.png"
    assert main(["run", "--duration", "0.3", "--log", str(log), "--plot", str(png)]) == 0
    rows = list(csv.DictReader(log.open()))
    assert {"t_s", "counts", "q_rad", "qhat_rad_s", "u_nm", "fault", "statusword"} <= set(rows[0])
    assert len(rows) == 300
    assert int(rows[0]["counts"]) == 10430  # 0.5 rad at 17 bit
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_fault_gives_nonzero_exit(capsys):
    args = ["run", "--duration", "2", "--json", "--set", "controller.soft_limit_rad=0.4"]
    assert main(args) == 1  # q0 = 0.5 rad is already beyond the soft limit
    s = json.loads(capsys.readouterr().out)
    assert s["fault"] == "SOFT_LIMIT" and s["ticks"] == 1


def test_config_file_and_set_combine(tmp_path, capsys):
    p = tmp_path / "c.yaml"
    p.write_text("controller:\n  L: 40\nloop:\n  duration_s: 0.1\n")
    assert main(["run", "--config", str(p), "--set", "controller.r=0", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["ticks"] == 100
