"""Progress of the long commands: a bar with an ETA on a terminal, one line into a file or pipe.

The simulators take a ``progress(done, total)`` callback and never print; the CLI's
:class:`rt_ctrl.cli.progress.ProgressBar` draws a tqdm bar on a terminal (a pseudo
terminal here) and writes one line at the end otherwise (a captured stderr).
"""

from __future__ import annotations

import ast
import io
import itertools
import os
import pty
import re
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from rt_ctrl.analysis.equilibrium import ClosedLoopParams
from rt_ctrl.cli import analyze_sweep, main
from rt_ctrl.cli.progress import ProgressBar
from rt_ctrl.config import Config
from rt_ctrl.simulation import continuous, exact

ROOT = Path(__file__).resolve().parents[1]


class PseudoTerminal:
    """A pty whose slave end is a text stream (isatty() True); a thread drains the master."""

    def __init__(self) -> None:
        self.master, slave = pty.openpty()
        self.stream = open(slave, "w", encoding="utf-8", buffering=1)  # noqa: SIM115
        self._chunks: list[bytes] = []
        self._reader = threading.Thread(target=self._drain, daemon=True)
        self._reader.start()

    def _drain(self) -> None:
        while True:
            try:
                data = os.read(self.master, 65536)
            except OSError:  # the slave closed: EIO
                return
            if not data:
                return
            self._chunks.append(data)

    def text(self) -> str:
        """Everything written, once the slave is closed."""
        self.stream.close()
        self._reader.join(timeout=10.0)
        os.close(self.master)
        return b"".join(self._chunks).decode("utf-8", "replace")


def _params() -> ClosedLoopParams:
    return ClosedLoopParams.from_config(Config())


# --------------------------------------------------------------------------- the bar itself


def test_off_a_terminal_nothing_while_it_runs_and_one_line_at_the_end():
    buf = io.StringIO()
    with ProgressBar("simulating 9 cases", 1000, "step", stream=buf) as bar:
        for k in range(0, 1001, 50):
            bar(k, 1000)
        assert buf.getvalue() == ""  # a log file gets no updates
    text = buf.getvalue()
    assert "\r" not in text and text.count("\n") == 1
    assert re.fullmatch(r"simulating 9 cases: done, 1000/1000 steps in \d+\.\d s\n", text)
    bar.close()  # safe twice: still one line
    assert buf.getvalue() == text


def test_an_interrupted_run_says_where_it_stopped():
    buf = io.StringIO()
    with pytest.raises(KeyboardInterrupt), ProgressBar("exact loop", 10, "case", buf) as bar:
        bar(3)
        raise KeyboardInterrupt
    assert buf.getvalue().startswith("exact loop: stopped, 3/10 cases in ")


def test_on_a_terminal_the_bar_is_drawn_with_an_eta():
    term = PseudoTerminal()
    bar = ProgressBar("simulating 9 cases", 100, "step", stream=term.stream)
    assert bar.terminal
    for k in range(1, 101):
        bar(k, 100)
    bar.close()
    text = term.text()
    assert "\r" in text  # redrawn in place
    assert "simulating 9 cases: 100%" in text and "100/100" in text
    # tqdm's [elapsed<remaining, rate]: the ETA
    assert re.search(r"\[\d\d:\d\d<\d\d:\d\d, ", text), text


# --------------------------------------------------------------------------- the simulators


def test_the_fixed_step_simulator_reports_through_the_callback_and_never_prints(capfd):
    calls: list[tuple[int, int]] = []
    p = _params()
    kw = {"r": np.array([0.9, 1.1]), "q0_rad": 0.5, "transient_s": 0.5, "record_s": 1.0}
    res = continuous.simulate(p, progress=lambda d, n: calls.append((d, n)), **kw)
    n_total = round(0.5 / continuous.DEFAULT_STEP_S) + round(1.0 / continuous.DEFAULT_STEP_S)
    assert calls[-1] == (n_total, n_total) and calls[0][0] == 1
    assert all(a[0] < b[0] for a, b in itertools.pairwise(calls))
    assert capfd.readouterr() == ("", "")
    # the callback changes nothing
    ref = continuous.simulate(p, **kw)
    assert np.array_equal(res.q_rad, ref.q_rad) and np.array_equal(res.qhat_rad_s, ref.qhat_rad_s)


@pytest.mark.parametrize("workers", [1, 2])
def test_the_event_driven_simulator_reports_every_case(capfd, workers):
    calls: list[tuple[int, int]] = []
    p = _params()
    kw = {"r": np.array([0.9, 1.0, 1.1]), "q0_rad": np.array([[0.5], [-0.5]])}
    kw.update(transient_s=0.5, record_s=1.0)
    res = exact.simulate(p, progress=lambda d, n: calls.append((d, n)), workers=workers, **kw)
    assert calls[-1] == (6, 6) and all(n == 6 for _, n in calls)
    assert [d for d, _ in calls] == sorted(d for d, _ in calls)
    assert capfd.readouterr() == ("", "")
    if workers > 1:  # more chunks than workers, so the bar moves: the cases are their own
        ref = exact.simulate(p, workers=1, **kw)
        assert np.array_equal(res.q_rad, ref.q_rad)
        assert np.array_equal(res.qhat_rad_s, ref.qhat_rad_s)


def test_only_the_cli_draws_progress():
    """The simulators and the library never import tqdm nor write to the standard streams."""
    offenders = []
    for folder in ("rt_ctrl", "sim_plant", "drivers"):
        for path in (ROOT / folder).rglob("*.py"):
            if "cli" in path.relative_to(ROOT).parts:
                continue
            tree = ast.parse(path.read_text(encoding="utf-8"))
            for node in ast.walk(tree):
                names = []
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom):
                    names = [node.module or ""]
                if any(n.split(".")[0] in ("tqdm", "rich") for n in names):
                    offenders.append(str(path))
    for name in ("continuous.py", "exact.py"):
        src = (ROOT / "rt_ctrl" / "simulation" / name).read_text(encoding="utf-8")
        if "stderr" in src or "\\r" in src:
            offenders.append(name)
    assert offenders == []


# --------------------------------------------------------------------------- the commands

BIFURCATION = ["analyze", "bifurcation", "--from", "0.9", "--to", "1.1", "--steps", "3"]
SHORT = ["--transient", "0.5", "--record", "1", "--workers", "1"]


def test_bifurcation_off_a_terminal_prints_one_progress_line(capsys, monkeypatch):
    monkeypatch.setattr(analyze_sweep, "PROGRESS_MIN_WORK", 0.0)
    assert main([*BIFURCATION, *SHORT, "--json"]) == 0
    err = capsys.readouterr().err
    assert "\r" not in err and err.count("\n") == 1
    assert re.fullmatch(r"simulating 9 cases: done, (\d+)/\1 steps in \d+\.\d s\n", err), err


def test_bifurcation_without_progress_or_below_the_threshold_is_silent(capsys, monkeypatch):
    assert main([*BIFURCATION, *SHORT, "--json"]) == 0  # a small run: no line at all
    assert capsys.readouterr().err == ""
    monkeypatch.setattr(analyze_sweep, "PROGRESS_MIN_WORK", 0.0)
    assert main([*BIFURCATION, *SHORT, "--json", "--no-progress"]) == 0
    assert capsys.readouterr().err == ""


def test_exact_bifurcation_on_a_terminal_draws_the_bar(capsys, monkeypatch):
    monkeypatch.setattr(analyze_sweep, "PROGRESS_MIN_EXACT_S", 0.0)
    term = PseudoTerminal()
    monkeypatch.setattr(sys, "stderr", term.stream)
    assert main([*BIFURCATION, *SHORT, "--method", "exact", "--json"]) == 0
    monkeypatch.undo()
    text = term.text()
    assert "\r" in text and "exact loop: 9 cases: 100%" in text and "9/9" in text
    capsys.readouterr()


def test_firmware_runs_of_a_bifurcation_report_one_line(capsys):
    argv = [*BIFURCATION, "--steps", "2", "--transient", "0.2", "--record", "0.3", "--firmware"]
    assert main([*argv, "--json"]) in (0, 1)
    err = capsys.readouterr().err
    assert "\r" not in err
    assert re.fullmatch(r"firmware runs of 0\.5 s: done, 2/2 runs in \d+\.\d s\n", err), err


def test_identify_progress_on_a_terminal_rewrites_one_line():
    """identify keeps its own thread (the loop never waits on a terminal): on a tty the
    step lines are rewritten in place, the start and done lines stay."""
    from rt_ctrl.app.identify import Progress

    term = PseudoTerminal()
    prog = Progress(term.stream)
    prog.say("inertia    start", final=True)
    prog.say("inertia    segment 1/2: multisine at +0.60 rad/s")
    prog.say("inertia    segment 2/2: multisine at -0.60 rad/s")
    prog.say("inertia    done", final=True)
    prog.close()
    text = term.text().replace("\r\n", "\n")  # the pty's output translation
    assert "\rinertia    segment 2/2" in text
    assert text.startswith("inertia    start\n") and text.endswith("inertia    done\n")
    assert text.count("\n") == 2  # the segment lines did not scroll


def test_a_long_lockstep_run_reports_progress_at_each_chunk(capsys):
    from rt_ctrl.app import run_config
    from rt_ctrl.config import load_config

    calls: list[tuple[int, int]] = []
    cfg = load_config(None, ["loop.duration_s=5.5"])
    res = run_config(cfg, progress=lambda d, n: calls.append((d, n)))
    # one call per hand-over: every 1 s of control time in lockstep, then the rest
    assert calls == [(1000 * i, 5500) for i in range(1, 6)] + [(5500, 5500)]
    assert res.ticks == 5500 and len(res.log.ticks) == 5500  # the memory log unchanged
    assert main(["run", "--duration", "300"]) == 0
    err = capsys.readouterr().err
    assert re.search(r"simulating 300 s: done, 300000/300000 ticks in [0-9.]+ s", err)
    assert main(["run", "--duration", "299"]) == 0
    assert "simulating" not in capsys.readouterr().err  # short runs stay quiet
    assert main(["run", "--duration", "300", "--no-progress"]) == 0
    assert "simulating" not in capsys.readouterr().err
    assert main(["run", "--duration", "1e5", "--set", "controller.kp=-1"]) == 2
    err = capsys.readouterr().err  # refused before the run: the refusal, no progress line
    assert err.count("\n") == 1 and "simulating" not in err


def test_long_records_show_progress_in_info_export_recover_and_replay(
    tmp_path, capsys, monkeypatch
):
    from rt_ctrl.cli import progress, replay_cmd
    from rt_ctrl.record import reader

    rec = tmp_path / "r.mcap"
    assert main(["run", "--duration", "2", "--record", str(rec)]) == 0
    capsys.readouterr()
    for cmd in (["record", "info", str(rec)], ["replay", str(rec)]):
        assert main(cmd) == 0
        assert "MiB" not in capsys.readouterr().err  # a short record: quiet
    monkeypatch.setattr(progress, "FILE_PROGRESS_MIN_BYTES", 0)  # as if it were hours long
    monkeypatch.setattr(replay_cmd, "PROGRESS_MIN_TICKS", 0)
    monkeypatch.setattr(reader, "TICK_BATCH", 256)  # many batches, many calls
    done = r"done, (\d+)/\1 MiBs in [0-9.]+ s"
    assert main(["record", "info", str(rec)]) == 0
    assert re.search(rf"reading r.mcap: {done}", capsys.readouterr().err)
    assert main(["record", "export", str(rec), "--csv", str(tmp_path / "x.csv")]) == 0
    assert re.search(rf"exporting to .*x.csv r.mcap: {done}", capsys.readouterr().err)
    assert main(["record", "recover", str(rec), "--out", str(tmp_path / "y.mcap")]) == 0
    assert re.search(rf"recovering r.mcap: {done}", capsys.readouterr().err)
    assert main(["replay", str(rec)]) == 0
    err = capsys.readouterr().err
    assert re.search(rf"reading r.mcap: {done}", err)
    assert re.search(r"replaying: done, 2000/2000 ticks in [0-9.]+ s", err)
    assert main(["replay", str(rec), "--no-progress"]) == 0
    assert "done" not in capsys.readouterr().err
