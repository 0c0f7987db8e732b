"""Hostile and odd configuration input: one line, exit 2, never a traceback or a hang.

Each test here failed on the loader it replaced (yaml.safe_load of the whole file).
"""

from __future__ import annotations

import contextlib
import math
import time

import pytest

from rt_ctrl.cli import main
from rt_ctrl.config import Config, apply_overrides, load_config
from rt_ctrl.config.checks import MAX_LOG_TICKS
from rt_ctrl.config.reader import MAX_CONFIG_BYTES, MAX_DEPTH, parse_number, parse_yaml
from rt_ctrl.errors import ConfigError
from rt_ctrl.friction.stribeck import StribeckBranch


def _refused(path, capsys, *words: str) -> str:
    """The CLI refuses ``path`` with exit 2 and one line holding every word; returns it."""
    assert main(["run", "--config", str(path), "--duration", "0.01"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, err
    return err


# --------------------------------------------------------------------------- reading


def test_non_utf8_names_the_file_and_byte_offset(tmp_path, capsys):
    p = tmp_path / "latin1.yaml"
    p.write_bytes(b"controller:\n  L: \xff80\n")
    _refused(p, capsys, str(p), "byte 17", "line 2", "expected UTF-8", "0xff")


def test_dev_zero_is_not_read_without_bound(capsys):
    t0 = time.perf_counter()
    _refused("/dev/zero", capsys, "/dev/zero", f"at most {MAX_CONFIG_BYTES} bytes")
    assert time.perf_counter() - t0 < 30.0  # read 1 MiB, not forever (loose: CI is noisy)


def test_oversized_file_is_refused(tmp_path, capsys):
    p = tmp_path / "big.yaml"
    p.write_text("# " + "x" * MAX_CONFIG_BYTES + "\n")
    _refused(p, capsys, "at most 1048576 bytes (1 MiB)")


def test_billion_laughs_is_refused_at_the_first_alias(tmp_path, capsys):
    lines = ['a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, 10):
        lines.append(f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 9) + "]")
    p = tmp_path / "laughs.yaml"
    p.write_text("\n".join(lines) + "\n")
    _refused(p, capsys, "line 2", "alias *a0", "not allowed")


def test_duplicate_key_names_the_key_and_both_lines(tmp_path, capsys):
    p = tmp_path / "dup.yaml"
    p.write_text("controller:\n  L: 40\n  kp: 0.4\n  L: 50\n")
    _refused(p, capsys, "key 'L' given twice (lines 2 and 4)")


def test_duplicate_section_is_an_error(tmp_path):
    p = tmp_path / "dup2.yaml"
    p.write_text("loop:\n  rate_hz: 500\nloop:\n  duration_s: 1\n")
    with pytest.raises(ConfigError, match=r"key 'loop' given twice \(lines 1 and 3\)"):
        load_config(p)


@pytest.mark.parametrize("text", ["a: " + "[" * 10000 + "]" * 10000, "a:\n" + "- " * 10000 + "1"])
def test_deep_nesting_is_refused_cleanly(tmp_path, capsys, text):
    p = tmp_path / "deep.yaml"
    p.write_text(text + "\n")
    _refused(p, capsys, f"at most {MAX_DEPTH} levels of nesting")


@pytest.mark.parametrize("digits", [400, 5000])
def test_huge_integers_are_refused_with_the_range(tmp_path, capsys, digits):
    p = tmp_path / "huge.yaml"
    p.write_text("loop:\n  duration_s: " + "9" * digits + "\n")
    _refused(p, capsys, "loop.duration_s", "expected a number > 0", f"integer of {digits}")
    p.write_text("encoder:\n  counts_per_rev: " + "9" * digits + "\n")
    _refused(p, capsys, "encoder.counts_per_rev", "expected an integer >= 1")


def test_a_long_hex_integer_is_refused_not_converted(tmp_path, capsys):
    p = tmp_path / "hex.yaml"
    p.write_text("driver:\n  node_id: 0x" + "f" * 20000 + "\n")
    _refused(p, capsys, "driver.node_id", "expected an integer >= 1 and <= 127")


def test_an_invalid_date_is_a_yaml_error(tmp_path, capsys):
    p = tmp_path / "date.yaml"
    p.write_text("reference:\n  kind: 2001-02-30\n")
    _refused(p, capsys, "line 2", "cannot read this value")


def test_a_long_value_is_cut_in_the_message(tmp_path, capsys):
    p = tmp_path / "long.yaml"
    p.write_text("controller:\n  L: " + "x" * 100000 + "\n")
    err = _refused(p, capsys, "controller.L", "(100002 characters)")
    assert len(err) < 300


# --------------------------------------------------------------------------- numbers

SCI = [("5e-5", 5e-5), ("1e3", 1e3), ("-2E+4", -2e4), ("1.5e3", 1500.0), ("-.5", -0.5)]


@pytest.mark.parametrize("text,value", SCI)
def test_scientific_notation_in_files_and_set(tmp_path, text, value):
    p = tmp_path / "sci.yaml"
    p.write_text(f"plant:\n  friction_scale: {abs(value)!r}\nloop:\n  spin_s: {text}\n")
    with pytest.raises(ConfigError) if value < 0 else contextlib.nullcontext():  # spin_s >= 0
        assert load_config(p).loop.spin_s == value
    p.write_text(f"plant:\n  q0_rad: {text}\n")  # a signed key, |q0| <= 1000 rad
    if abs(value) <= 1000:
        assert load_config(p).plant.q0_rad == value
        assert load_config(None, [f"plant.q0_rad={text}"]).plant.q0_rad == value
    assert parse_yaml(f"k: {text}\n", "(file)")["k"] == value
    assert parse_number(text) == value


def test_scientific_notation_in_the_lab_keys_and_options(capsys):
    cfg = load_config(None, ["loop.spin_s=5e-5", "loop.read_timeout_s=8e-4"])
    assert cfg.loop.spin_s == 5e-5 and cfg.loop.read_timeout_s == 8e-4
    assert load_config(None, ["driver.can.bitrate=1e6"]).driver.can.bitrate == 1_000_000
    assert main(["run", "--duration", "1e-2", "--json"]) == 0
    assert '"ticks": 10' in capsys.readouterr().out


def test_integral_floats_only_for_integer_keys():
    with pytest.raises(ConfigError, match="expected an integer"):
        load_config(None, ["encoder.counts_per_rev=8e3.5"])  # a string
    with pytest.raises(ConfigError, match="expected an integer"):
        load_config(None, ["encoder.counts_per_rev=8000.5"])


@pytest.mark.parametrize("text", ["0x1F", "1_000", "0o17", "yes", "~", "'1:30'", ".inf", "2e"])
def test_set_reads_a_value_like_the_file(tmp_path, text):
    # --set and the file share one reader, so every scalar means the same in both
    assert parse_yaml(text, "(set)") == parse_yaml(f"k: {text}\n", "(file)")["k"]


@pytest.mark.parametrize(
    "text,why",
    [
        ("010", "octal"), ("-007", "octal"), ("0_10", "octal"),
        ("1:30", "base-60"), ("1:30.5", "base-60"), ("-2:00:00", "base-60"),
    ],
)  # fmt: skip
def test_yaml_1_1_surprises_are_refused_in_files_and_set(tmp_path, capsys, text, why):
    """YAML 1.1 reads 010 as 8 and 1:30 as 90; refused in one line, never taken."""
    p = tmp_path / "c.yaml"
    p.write_text(f"driver:\n  node_id: {text}\n")
    with pytest.raises(ConfigError, match=why):
        load_config(p)
    with pytest.raises(ConfigError, match=why):
        load_config(None, [f"reference.start_s={text}"])
    assert main(["run", "--set", f"driver.node_id={text}"]) == 2
    err = capsys.readouterr().err
    assert why in err and err.count("\n") == 1
    # what a person means is still read: decimal, hex, a quoted string, a plain zero
    assert load_config(None, ["driver.node_id=10"]).driver.node_id == 10
    assert load_config(None, ["driver.node_id=0x0A"]).driver.node_id == 10
    assert load_config(None, ["reference.start_s=0.5"]).reference.start_s == 0.5
    assert load_config(None, ["plant.seed=0"]).plant.seed == 0


def test_merge_keys_are_refused(tmp_path):
    p = tmp_path / "m.yaml"
    p.write_text("controller:\n  <<: {kp: 0.9}\n  kd: 0.02\n")
    with pytest.raises(ConfigError, match=r"merge key \(<<\) is not allowed"):
        load_config(p)


def test_non_finite_numbers_are_refused():
    for v in (".inf", "-.inf", ".nan", "1e999"):
        with pytest.raises(ConfigError, match="expected a finite number"):
            load_config(None, [f"controller.L={v}"])


# --------------------------------------------------------------------------- value ranges


def test_beta_beyond_the_bound_is_refused_with_the_reason(capsys):
    assert main(["run", "--set", "model.positive.beta=300"]) == 2
    err = capsys.readouterr().err
    assert "model.positive.beta: expected a number > 0 and <= 10" in err and "overflow" in err


def test_stribeck_curve_at_an_overflowing_power_is_coulomb():
    # (|v|/vs)**beta beyond a float: exp(-inf) = 0, so g is Fc, not an OverflowError
    br = StribeckBranch(0.5, 0.4, 1e-6, 10.0, 0.08)
    assert br.g(1e30) == 0.4
    assert br.g(0.0) == 0.5


def test_the_largest_bounds_together_run_without_a_crash(capsys):
    extreme = [
        *(f"model.{s}.beta=10" for s in ("positive", "negative")),
        *(f"model.{s}.vs_rad_s=1e-6" for s in ("positive", "negative")),
        "model.inertia_kgm2=1e-6",
        "plant.torque_limit_nm=1e3",
        "controller.torque_limit_nm=1e3",
        "plant.v0_rad_s=1e3",
        "controller.kp=1e3",
        "plant.friction_set=asymmetric",
        # the derived speed limit of this arm (1e3 Nm on 1e-6 kg m^2) would allow a jump
        # of more than half a turn per tick: the plausibility check asks for a limit
        "controller.max_speed_rad_s=100",
    ]
    argv = ["run", "--duration", "0.2", "--json"]
    for s in extreme:
        argv += ["--set", s]
    assert main(argv) in (0, 1)  # a fault is allowed, a traceback is not
    assert '"ticks"' in capsys.readouterr().out


def test_duration_beyond_the_log_says_the_maximum_and_why(capsys):
    assert main(["run", "--duration", "1e9"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "loop.duration_s: expected at most 5000 s at loop.rate_hz = 1000" in err
    assert f"at most {MAX_LOG_TICKS}" in err and "GB" in err and "--record" in err
    # the bound follows the rate: 10x the time at a tenth of it
    load_config(None, ["loop.rate_hz=100", "loop.duration_s=5e4"])


def test_cross_checks_run_once_after_every_set():
    # Fs = 0 first would have failed against the old Fc before Fc = 0 came
    cfg = apply_overrides(Config(), ["model.positive.fs_nm=0", "model.positive.fc_nm=0"])
    assert cfg.model.positive.fs_nm == 0.0
    with pytest.raises(ConfigError, match="expected Fc <= Fs"):
        apply_overrides(Config(), ["model.positive.fs_nm=0"])


# --------------------------------------------------------------------------- loop rate


@pytest.mark.parametrize("rate", [10, 40])
def test_low_rate_against_the_default_deadline_is_refused(capsys, rate):
    argv = ["run", "--set", "driver.kind=sim_can", "--set", f"loop.rate_hz={rate}"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    need = 3 * 1000 / rate
    assert f"driver.rpdo_deadline_ms: expected 0 (off) or >= 3 loop periods = {need:g} ms" in err
    assert "got 10" in err and err.count("\n") == 1


def test_consumer_heartbeat_must_cover_two_heartbeats():
    with pytest.raises(ConfigError) as info:
        load_config(None, ["driver.kind=cia402", "driver.heartbeat_ms=30"])
    assert "driver.consumer_heartbeat_ms: expected 0 (off) or >= 2" in str(info.value)
    assert "= 60 ms" in str(info.value) and "got 50" in str(info.value)
    # at 30 Hz the 20 ms heartbeat goes out once a tick, every 33.3 ms
    with pytest.raises(ConfigError, match=r"= 66\.67 ms"):
        load_config(None, ["driver.kind=sim_can", "loop.rate_hz=30", "driver.rpdo_deadline_ms=0"])


def test_read_timeout_below_the_period_in_realtime():
    with pytest.raises(
        ConfigError, match=r"loop.read_timeout_s: expected < the loop period 0.0005"
    ):
        load_config(None, ["driver.kind=cia402", "loop.rate_hz=2000", "loop.clock=realtime"])
    # lockstep waits in simulated time: a long read timeout is fine there
    load_config(None, ["driver.kind=cia402", "loop.read_timeout_s=0.5"])


def test_rate_checks_leave_the_direct_rig_alone():
    # driver.kind=sim has no drive, deadline or heartbeat (docs/analysis.md runs 50 kHz)
    load_config(None, ["loop.rate_hz=10", "controller.max_speed_rad_s=2"])
    load_config(None, ["loop.rate_hz=50000", "plant.substeps=1"])


@pytest.mark.parametrize("rate", [10, 40])
def test_the_smallest_accepted_deadlines_run_without_a_fault(capsys, rate):
    period_ms = 1000 / rate
    overrides = [
        "driver.kind=sim_can",
        f"loop.rate_hz={rate}",
        f"driver.rpdo_deadline_ms={math.ceil(3 * period_ms)}",
        f"driver.consumer_heartbeat_ms={math.ceil(2 * period_ms)}",
        "controller.max_speed_rad_s=2",  # at 10 Hz the derived limit spans half a turn
    ]
    argv = ["run", "--duration", "3", "--json"]
    for o in overrides:
        argv += ["--set", o]
    assert main(argv) == 0
    assert '"fault": null' in capsys.readouterr().out


@pytest.mark.parametrize("text", ["!!int", "!!int _", "!!float", "!!float ''", "!!timestamp x"])
def test_an_empty_tagged_number_is_a_yaml_error(text):
    # found by benchmarks/fuzz_inputs.py: PyYAML's constructors index an empty scalar
    with pytest.raises(ConfigError, match="cannot read this value"):
        load_config(None, [f"controller.L={text}"])


def test_a_huge_yaml_directive_number_is_a_yaml_error(tmp_path, capsys):
    # found by benchmarks/fuzz_inputs.py: the scanner's int() refuses 5000 digits
    p = tmp_path / "directive.yaml"
    p.write_text("%YAML 1." + "9" * 5000 + "\n---\nloop: {}\n")
    _refused(p, capsys, "expected valid YAML")


@pytest.mark.parametrize(
    "setting,key",
    [
        ("loop.rt.cpus=0-100000000", "loop.rt.cpus"),
        ("loop.rt.cpus=99999999999999999999", "loop.rt.cpus"),
        ("loop.rt.prefault_mib=1e8", "loop.rt.prefault_mib"),
        ("reference.amplitude_rad=1e308", "reference.amplitude_rad"),
        ("reference.offset_rad=-1e308", "reference.offset_rad"),
        ("reference.rate_rad_s=1e300", "reference.rate_rad_s"),
        ("reference.frequency_hz=1e300", "reference.frequency_hz"),
    ],
)
def test_configs_that_ended_in_exit_70_are_refused_in_one_line(capsys, setting, key):
    assert main(["run", "--duration", "0.1", "--set", setting]) == 2
    err = capsys.readouterr().err
    assert key in err and err.count("\n") == 1 and "internal error" not in err


def test_a_heap_that_cannot_be_touched_is_a_warning_not_a_crash(monkeypatch):
    from rt_ctrl.runtime import realtime

    def no_memory(n):
        raise MemoryError

    monkeypatch.setattr(realtime, "bytearray", no_memory, raising=False)
    out = realtime.prefault_heap(4096)
    assert not out.ok and "could not be allocated" in out.text and "prefault_mib" in out.fix


def test_the_summary_of_a_non_finite_error_says_so_instead_of_overflowing():
    from rt_ctrl.runtime.summary import _counts, format_summary

    assert _counts(float("inf"), 1e-4) is None and _counts(1e-3, 1e-4) == 10
    s = {
        "ticks": 1, "duration_s": 0.001, "final_error_rad": float("inf"),
        "final_error_counts": None, "peak_error_rad": float("inf"), "peak_error_counts": None,
        "settle_band_counts": 3.0, "settling_time_s": None, "final_ptp_counts": 0,
        "rest_torque_nm": None, "hunting": 0, "late_ticks": 0, "skipped_periods": 0,
        "p99_late_us": 0.0, "max_late_us": 0.0, "bad_samples": 0, "lost_record_rows": 0,
        "wall_s": 0.0, "realtime_factor": None, "fault": None, "lost": False,
    }  # fmt: skip
    assert "n/a counts" in format_summary(s)
