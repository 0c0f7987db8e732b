"""`rt-ctrl config list/show`: the packaged configurations, printed so that they load back."""

from __future__ import annotations

from pathlib import Path

import pytest

from rt_ctrl import configs
from rt_ctrl.cli import main
from rt_ctrl.cli.config_cmd import format_config
from rt_ctrl.config import Config, load_config

ROOT = Path(__file__).resolve().parents[1]


def test_packaged_configs_are_the_repository_files():
    assert configs.names() == sorted(p.name for p in (ROOT / "configs").glob("*.yaml"))
    assert configs.path("drive.eds").read_bytes() == (ROOT / "configs" / "drive.eds").read_bytes()


def test_a_directory_named_like_a_packaged_config_does_not_hide_it(tmp_path, monkeypatch):
    # `sim-plant serve --config desk --link-dir desk` then `rt-ctrl run --config desk`
    monkeypatch.chdir(tmp_path)
    (tmp_path / "desk").mkdir()
    assert load_config("desk") == load_config(str(configs.path("desk.yaml")))
    (tmp_path / "bus").write_text("loop:\n  rate_hz: 500.0\n", encoding="utf-8")
    assert load_config("bus").loop.rate_hz == 500.0  # a file here still wins


@pytest.mark.parametrize("name", configs.names())
def test_show_loads_back_to_the_same_config(name, tmp_path, capsys):
    assert main(["config", "show", name.removesuffix(".yaml")]) == 0
    out = tmp_path / "shown.yaml"
    out.write_text(capsys.readouterr().out, encoding="utf-8")
    assert load_config(out) == load_config(str(configs.path(name)))


def test_show_defaults_and_overrides(tmp_path, capsys):
    assert main(["config", "show", "--defaults"]) == 0
    text = capsys.readouterr().out
    assert "# proportional gain kp [Nm/rad]" in text
    out = tmp_path / "d.yaml"
    out.write_text(text, encoding="utf-8")
    assert load_config(out) == Config()
    assert main(["config", "show", "--set", "controller.L=40"]) == 0
    out.write_text(capsys.readouterr().out, encoding="utf-8")
    assert load_config(out).controller.L == 40.0


def test_format_config_of_a_changed_config_round_trips(tmp_path):
    cfg = load_config(None, ["controller.kp=0.123456789", "driver.can.channel=can1"])
    out = tmp_path / "c.yaml"
    out.write_text(format_config(cfg), encoding="utf-8")
    assert load_config(out) == cfg


def test_unknown_name_is_one_line_exit_2(capsys):
    assert main(["config", "show", "nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "expected one of bus, default, desk, hil, identified, rig" in err[0]
