"""Configuration: every class of bad value stops with one line naming file, key and expectation."""

from __future__ import annotations

import subprocess
import sys

import pytest

from rt_ctrl.cli import main
from rt_ctrl.config import Config, apply_overrides, describe_fields, load_config
from rt_ctrl.errors import ConfigError

BAD = [
    ("controller:\n  Lx: 3\n", "controller.Lx", "unknown key"),
    ("controller:\n  L: fast\n", "controller.L", "expected a number > 0"),
    ("controller:\n  L: 0\n", "controller.L", "expected a number > 0"),
    ("controller:\n  L: -5\n", "controller.L", "expected a number > 0"),
    ("loop:\n  rate_hz: 0\n", "loop.rate_hz", "expected a number > 0"),
    ("model:\n  inertia_kgm2: -0.026\n", "model.inertia_kgm2", "expected a number >= 1e-06"),
    ("encoder:\n  counts_per_rev: 0\n", "encoder.counts_per_rev", "expected an integer >= 1"),
    ("encoder:\n  counts_per_rev: 8000.5\n", "encoder.counts_per_rev", "expected an integer"),
    ("plant:\n  substeps: true\n", "plant.substeps", "expected an integer"),
    ("plant:\n  friction_set: median\n", "plant.friction_set", "expected one of mean, asymmetric"),
    ("reference:\n  kind: square\n", "reference.kind", "expected one of hold, step, ramp, sine"),
    ("plant: 3\n", "plant", "expected a mapping"),
    ("- a\n- b\n", "(top level)", "expected a mapping"),
    ("controller:\n  L: [80\n", "line", "expected valid YAML"),
    ("model:\n  positive:\n    fc_nm: 0.9\n", "model.positive.fc_nm", "expected Fc <= Fs"),
    ("loop:\n  duration_s: .inf\n", "loop.duration_s", "expected a finite number"),
]


@pytest.mark.parametrize("text,key,expected", BAD, ids=[b[1] + ":" + b[2] for b in BAD])
def test_bad_file_gives_one_line(tmp_path, capsys, text, key, expected):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: {key}")
    assert expected in msg and "\n" not in msg
    # and the CLI prints just that line, exit status 2, no traceback
    assert main(["run", "--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and expected in err and "Traceback" not in err


def test_missing_file(capsys):
    assert main(["run", "--config", "/nonexistent/x.yaml"]) == 2
    assert "/nonexistent/x.yaml" in capsys.readouterr().err


@pytest.mark.parametrize(
    "override,expected",
    [
        ("controller.L=0", "controller.L: expected a number > 0, got 0"),
        ("controller.nope=1", "controller.nope: unknown key"),
        ("controller=3", "expected section.key=value"),
        ("plant.encoder.x=1", "plant.encoder: unknown key"),
        ("controller.L", "expected section.key=value"),
    ],
)
def test_bad_override_names_the_override(override, expected):
    with pytest.raises(ConfigError) as info:
        apply_overrides(Config(), [override])
    assert f"--set {override}" in str(info.value) and expected in str(info.value)


def test_override_is_applied_and_typed():
    cfg = load_config("configs/default.yaml", ["controller.L=40", "encoder.counts_per_rev=8000"])
    assert cfg.controller.L == 40.0 and isinstance(cfg.controller.L, float)
    assert cfg.encoder.counts_per_rev == 8000
    assert cfg.controller.kp == 0.4  # the rest untouched


def test_config_is_frozen():
    cfg = load_config(None)
    with pytest.raises(AttributeError):
        cfg.controller.L = 1.0  # type: ignore[misc]


def test_every_field_is_documented():
    for key, doc, _default in describe_fields():
        assert doc, key


def test_installed_command_prints_no_traceback():
    out = subprocess.run(
        [sys.executable, "-m", "rt_ctrl", "run", "--set", "loop.rate_hz=-1"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "Traceback" not in out.stderr
    assert "loop.rate_hz" in out.stderr


def test_a_torque_actual_margin_past_the_limit_is_refused():
    cfg = load_config(None, ["driver.torque_actual_margin_nm=0.2"])
    assert cfg.driver.torque_actual_margin_nm == 0.2
    with pytest.raises(ConfigError, match=r"expected <= controller.torque_limit_nm = 2, got 2.5"):
        load_config(None, ["driver.torque_actual_margin_nm=2.5"])
    with pytest.raises(ConfigError, match=r"driver\.torque_actual_margin_nm"):
        load_config(None, ["driver.torque_actual_margin_nm=-0.1"])
