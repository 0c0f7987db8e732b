"""Command-line input of every CLI: checked before the work, one line and exit 2.

Output paths, numeric options, bounded options, BrokenPipe, strict JSON, the last
resort. Each test failed on the CLI it replaced, except where a docstring says
it guards a property that held already.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

import rt_ctrl.cli.run_cmd as run_cmd
from rt_ctrl.cli import EXIT_BROKEN_PIPE, EXIT_INTERNAL, EXIT_OUTPUT, main
from rt_ctrl.cli.checks import MAX_STEPS
from rt_ctrl.cli.sim_plant_cli import main as sim_plant_main
from rt_ctrl.runtime.summary import to_json


def _one_line(capsys, *words: str) -> str:
    cap = capsys.readouterr()
    err = cap.err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, err
    return cap.out


# --------------------------------------------------------------------------- output paths


@pytest.mark.parametrize(
    "option,name,words",
    [
        ("--log", "missing/run.csv", ("--log", "does not exist")),
        ("--log", ".", ("--log", "got a directory")),
        ("--plot", "missing/run.png", ("--plot", "does not exist")),
        ("--plot", "run.xyz", ("--plot", "expected a file ending in one of", ".png")),
    ],
)
def test_run_output_paths_are_checked_before_the_run(tmp_path, capsys, option, name, words):
    path = tmp_path / name
    assert main(["run", option, str(path)]) == 2
    out = _one_line(capsys, *words)
    assert out == ""  # refused before the run: no summary, no 20 s of work


def test_plot_into_a_directory_writes_nothing(tmp_path, capsys):
    d = tmp_path / "figs"
    d.mkdir()
    assert main(["run", "--duration", "0.1", "--plot", str(d)]) == 2
    _one_line(capsys, "--plot", "got a directory")
    assert not (tmp_path / "figs.png").exists()  # the old code wrote DIR.png


def test_a_write_that_fails_after_the_run_keeps_the_summary(tmp_path, capsys, monkeypatch):
    def disk_full(ticks, path, what="--log"):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(run_cmd, "write_csv", disk_full)
    rc = main(["run", "--duration", "0.2", "--json", "--log", str(tmp_path / "run.csv")])
    assert rc == EXIT_OUTPUT
    out = _one_line(capsys, "cannot write the output", "No space left")
    assert json.loads(out)["ticks"] == 200  # the summary is printed all the same


def test_log_to_dev_null_is_allowed(capsys):
    assert main(["run", "--duration", "0.05", "--log", "/dev/null"]) == 0


@pytest.mark.parametrize(
    "extra,words",
    [
        (["--csv", "nodir/x.csv"], ("--csv", "does not exist")),
        (["--png", "x"], ("--png", "no extension")),
        (["--png", "."], ("--png", "got a directory")),
    ],
)
def test_analyze_output_paths(tmp_path, capsys, monkeypatch, extra, words):
    monkeypatch.chdir(tmp_path)
    argv = ["analyze", "sweep", "--from", "40", "--to", "100", "--steps", "3", *extra]
    assert main(argv) == 2
    assert _one_line(capsys, *words) == ""


@pytest.mark.parametrize(
    "extra,words",
    [
        (["--paths-file", "nodir/p.json"], ("--paths-file", "does not exist")),
        (["--status-file", "."], ("--status-file", "got a directory")),
        (["--link-dir", "/proc/no/such/dir"], ("--link-dir", "cannot create it")),
        (["--duration", "nan"], ("--duration", "expected a finite number")),
        (["--duration", "-1"], ("--duration", "expected > 0")),
        (["--rt-priority", "150"], ("--rt-priority", "<= 99")),
    ],
)
def test_sim_plant_refuses_bad_input_before_it_serves(tmp_path, capsys, monkeypatch, extra, words):
    monkeypatch.chdir(tmp_path)
    try:
        rc = sim_plant_main(["serve", "--link-dir", str(tmp_path / "dev"), *extra])
    except SystemExit as exc:  # argparse's own refusal of a malformed number
        rc = exc.code
    assert rc == 2
    _one_line(capsys, *words)


# --------------------------------------------------------------------------- options


@pytest.mark.parametrize(
    "argv,words",
    [
        (["analyze", "bifurcation", "--from", "1", "--to", "2", "--steps", "1e7"], ("--steps",)),
        (["analyze", "sweep", "--from", "40", "--to", "100", "--steps", "0"], ("--steps",)),
        (["analyze", "sweep", "--from", "100", "--to", "40"], ("--from A < --to B",)),
        (["analyze", "bifurcation", "--from", "1", "--to", "1", "--steps", "2"], ("--from A",)),
        (["analyze", "bifurcation", "--from", "1", "--to", "2", "--workers", "0"], ("--workers",)),
        (["analyze", "bifurcation", "--from", "1", "--to", "2", "--record", "0"], ("--record",)),
        (
            ["analyze", "bifurcation", "--from", "1", "--to", "2", "--transient", "1e9"],
            ("<= 100000",),
        ),
        (["run", "--settle-band-counts", "-1"], ("--settle-band-counts", ">= 0")),
        (["analyze", "bifurcation", "--from", "1", "--to", "2", "--step", "1e-9"], ("1e+09",)),
    ],
)
def test_bounded_options_say_the_range(capsys, argv, words):
    assert main(argv) == 2
    _one_line(capsys, "command line", "expected", *words)


def test_steps_maximum_is_named(capsys):
    argv = ["analyze", "bifurcation", "--from", "1", "--to", "2", "--steps", "1e7"]
    assert main(argv) == 2
    _one_line(capsys, f"<= {MAX_STEPS}", "got 10000000")


@pytest.mark.parametrize(
    "argv",
    [
        ["analyze", "bifurcation", "--from", "1", "--to", "2", "--step", "nan"],
        ["analyze", "sweep", "--from", "inf", "--to", "2"],
        ["analyze", "sweep", "--from", "40", "--to", "-.inf"],
        ["analyze", "equilibrium", "--L", "nan"],
        ["run", "--duration", "nan"],
        ["run", "--settle-band-counts", "inf"],
        ["analyze", "sweep", "--from", "40", "--to", "100", "--steps", "2.5"],
    ],
)
def test_non_finite_or_malformed_numbers_are_a_usage_error(capsys, argv):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    _one_line(capsys, "error: argument", "(see rt-ctrl")


def test_numeric_options_read_scientific_notation(capsys):
    argv = ["analyze", "sweep", "--from", "4e1", "--to", "1e2", "--steps", "3e0", "--json"]
    assert main(argv) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [r["value"] for r in rows] == [40.0, 70.0, 100.0]
    assert main(["run", "--duration", "2e-2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["ticks"] == 20
    # a negative exponent form is a value, not an option
    argv = ["analyze", "sweep", "--param", "kd", "--from", "-2E-2", "--to", "1e-2", "--steps", "2"]
    assert main(argv) == 2
    _one_line(capsys, "controller.kd: expected a number >= 0, got -0.02")


def test_unknown_option_is_one_line(capsys):
    with pytest.raises(SystemExit) as info:
        main(["run", "--bogus"])
    assert info.value.code == 2
    _one_line(capsys, "unrecognized arguments: --bogus")


# --------------------------------------------------------------------------- stdout, JSON


def test_broken_pipe_exits_quietly():
    cmd = [sys.executable, "-m", "rt_ctrl", "analyze", "sweep", "--from", "40", "--to", "100"]
    proc = subprocess.Popen(
        [*cmd, "--steps", "2000"], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    assert proc.stdout.readline().startswith(b"equilibrium set")
    proc.stdout.close()  # as `| head -1` does; 2000 rows overflow the pipe buffer
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == EXIT_BROKEN_PIPE
    assert err == b""


def _strict(text: str):
    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_to_json_is_strict():
    obj = {"a": math.nan, "b": [math.inf, -math.inf, 1.5], "c": np.float64("nan"), "d": (1, 2)}
    obj["e"] = {"f": np.array([1.0, np.inf]), "g": np.int64(3), "h": np.bool_(True)}
    assert _strict(to_json(obj)) == {
        "a": None,
        "b": [None, None, 1.5],
        "c": None,
        "d": [1, 2],
        "e": {"f": [1.0, None], "g": 3, "h": True},
    }


def test_run_json_is_strict_with_a_non_finite_fault(capsys):
    # a gain so large the command overflows: the NON_FINITE fault, in strict JSON
    assert main(["run", "--duration", "0.5", "--json", "--set", "controller.kd=1e300"]) == 1
    s = _strict(capsys.readouterr().out)
    assert s["fault"] == "NON_FINITE"


# --------------------------------------------------------------------------- last resort


def test_an_unexpected_exception_is_one_line_and_status_70(capsys, monkeypatch):
    import rt_ctrl.cli.run_cmd as run_cmd

    def boom(cfg, **_):
        raise ZeroDivisionError("a bug\nover two lines")

    monkeypatch.setattr(run_cmd, "run_config", boom)
    monkeypatch.delenv("RT_CTRL_TRACEBACK", raising=False)
    assert main(["run"]) == EXIT_INTERNAL
    _one_line(capsys, "internal error: ZeroDivisionError: a bug over two lines")
    monkeypatch.setenv("RT_CTRL_TRACEBACK", "1")
    with pytest.raises(ZeroDivisionError):
        main(["run"])


def test_bifurcation_firmware_beyond_the_log_is_refused_before_the_simulation(capsys):
    argv = ["analyze", "bifurcation", "--from", "1", "--to", "2", "--steps", "2"]
    argv += ["--transient", "1e4", "--record", "1e4", "--firmware", "--no-progress"]
    assert main(argv) == 2
    _one_line(capsys, "--transient + --record: expected at most 5000 s")


def test_bifurcation_json_is_strict_with_an_extreme_gain(capsys):
    # kd = 1000 made the old fixed-step loop diverge and its output held NaN (not JSON);
    # the event-split step of the analysis now stays stable: the arm barely creeps
    argv = ["analyze", "bifurcation", "--from", "0.9", "--to", "1.1", "--steps", "2"]
    argv += ["--transient", "0.5", "--record", "0.5", "--workers", "1", "--json"]
    assert main([*argv, "--set", "controller.kd=1000.0"]) in (0, 1)
    out = _strict(capsys.readouterr().out)  # strict JSON whatever the numbers are
    amp = out["rows"][0]["amplitude_rad"]
    assert amp is None or 0.4 < amp <= 0.5


def test_sim_plant_broken_pipe_exits_quietly(tmp_path):
    cmd = [sys.executable, "-m", "rt_ctrl.sim_plant", "serve", "--mode", "wall"]
    cmd += ["--duration", "0.5", "--link-dir", str(tmp_path / "dev")]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert b'"event": "ready"' in proc.stdout.readline()
    proc.stdout.close()  # the next event line (at the stop) meets a closed pipe
    err = proc.stderr.read()
    assert proc.wait(timeout=60) == EXIT_BROKEN_PIPE
    assert err == b""


def _under_head_1(cmd: list[str]) -> tuple[int, bytes]:
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.readline()
    proc.stdout.close()  # as `| head -1` does
    err = proc.stderr.read()
    return proc.wait(timeout=120), err


@pytest.mark.parametrize(
    "args",
    [
        ["rt_ctrl", "--print-completion", "fish"],
        ["rt_ctrl", "--print-completion", "zsh"],
        ["rt_ctrl", "--print-completion", "bash"],
        ["rt_ctrl.sim_plant", "--print-completion", "bash"],
        ["rt_ctrl", "--help"],
        ["rt_ctrl", "run", "--help"],
        ["rt_ctrl", "laws"],
        ["rt_ctrl", "config", "list"],
        ["rt_ctrl", "config", "show", "hil"],
        ["rt_ctrl", "analyze", "critical-gain"],
        ["rt_ctrl", "run", "--duration", "0.2"],
        ["rt_ctrl", "doctor", "--latency", "0"],
    ],
)
def test_every_command_under_head_1_ends_without_a_traceback(args):
    """Newcomer 7: `rt-ctrl --print-completion fish | head -3` ended in a traceback."""
    code, err = _under_head_1([sys.executable, "-m", *args])
    assert b"Traceback" not in err and err == b"", err.decode()[-300:]
    assert code in (0, 1, EXIT_BROKEN_PIPE)  # 1: doctor's verdict on this machine
