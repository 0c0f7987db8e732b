"""``rt-ctrl compare``: its tables, JSON, CSV and plot, and its refusals."""

from __future__ import annotations

import csv
import json

import pytest

from rt_ctrl.app.compare import COLUMNS, compare, family_tables
from rt_ctrl.app.compare_tasks import all_tasks, select
from rt_ctrl.cli import main
from rt_ctrl.errors import ConfigError

ARGS = ["compare", "--laws", "pd_fc,impulsive", "--tasks", "setpoint_0.05/exact,sine/noise",
        "--workers", "2", "--no-progress"]  # fmt: skip


def test_compare_prints_a_table_per_family_and_writes_json_csv_and_a_plot(tmp_path, capsys):
    out_csv, png = tmp_path / "card.csv", tmp_path / "card.png"
    assert main([*ARGS, "--csv", str(out_csv), "--plot", str(png)]) == 0
    text = capsys.readouterr().out
    assert "== setpoint: 1 tasks per law" in text and "== sine: 1 tasks per law" in text
    for label in (c.label for c in COLUMNS["setpoint"]):
        assert label in text
    assert "*" in text  # the best of a column is marked
    rows = list(csv.DictReader(out_csv.open()))
    assert [(r["law"], r["task"]) for r in rows] == [
        ("pd_fc", "setpoint_0.05/exact"), ("pd_fc", "sine/noise"),
        ("impulsive", "setpoint_0.05/exact"), ("impulsive", "sine/noise"),
    ]  # fmt: skip
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main([*ARGS, "--json"]) == 0
    card = json.loads(capsys.readouterr().out)
    assert set(card) == {"laws", "tasks", "runs", "tables", "by_condition", "unavailable",
                         "counts_per_rev"}  # fmt: skip
    assert card["tables"]["setpoint"]["rows"]["impulsive"]["rest torque"] == "0"
    assert card["runs"][0]["steady_error_counts"] == pytest.approx(0.0, abs=1.0)


def test_compare_lists_its_laws_and_tasks(capsys):
    assert main(["compare", "--list"]) == 0
    out = capsys.readouterr().out
    for word in ("pid_reset", "setpoint_-0.3", "scale_1.2", "identified", "noise"):
        assert word in out


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--laws", "nope"], "--laws: expected control laws among"),
        (["--tasks", "nothing/*"], "--tasks: no task matches nothing/*"),
        (["--workers", "0"], "--workers: expected >= 1"),
        (["--plot", "x.nope"], "--plot"),
    ],
)
def test_bad_options_are_one_line_exit_2(argv, words, capsys):
    assert main(["compare", *argv, "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err


def test_the_quick_set_and_the_task_patterns():
    quick = all_tasks(quick=True)
    assert 1 <= len(quick) < len(all_tasks())
    assert all(t.duration_s <= t.shape.duration_s for t in quick)
    names = [t.name for t in select(all_tasks(), ["setpoint*/exact"])]
    assert names == ["setpoint_0.5/exact", "setpoint_0.05/exact", "setpoint_-0.3/exact"]
    assert {t.condition.name for t in select(all_tasks(), ["noise"])} == {"noise"}
    assert {t.family for t in select(all_tasks(), ["sine"])} == {"sine"}


def test_the_best_of_a_column_and_settling_counts():
    runs = [
        {"law": "a", "family": "setpoint", "steady_error_counts": 3.0, "settling_time_s": 1.0,
         "hunting": False, "fault": None},
        {"law": "b", "family": "setpoint", "steady_error_counts": 1.0, "settling_time_s": None,
         "hunting": True, "fault": None},
    ]  # fmt: skip
    t = family_tables(runs, ["a", "b"], 131072)["setpoint"]
    assert t.best["steady err"] == ["b"] and t.rows["a"]["steady err"] == "3"
    assert t.best["settle"] == ["a"] and t.rows["b"]["settle"] == "1/1 not"
    assert t.best["hunting"] == ["a"] and t.rows["b"]["hunting"] == "1/1"


def test_compare_refuses_a_bad_law_parameter_before_any_run():
    with pytest.raises(ConfigError, match=r"controller\.pid\.kp"):
        compare(["pid"], ["setpoint_0.5/exact"], sets=["controller.pid.kp=-1"])


def test_the_panel_draws_busy_traces_first_and_a_twin_once_with_a_note():
    from types import SimpleNamespace

    import numpy as np

    from rt_ctrl.cli.compare_plot import _drawn, _twins_note

    t = np.linspace(0.0, 1.0, 200)
    rad = 2.0 * np.pi / 131072
    resting = np.stack((t, np.where(t < 0.1, 100.0, 0.0) * rad))
    chatter = np.stack((t, 5.0 * np.sin(400.0 * t) * rad))
    tasks = select(all_tasks(), ["sine/exact", "sine/noise"])
    traces = {}
    for task in tasks:
        traces[("calm", task.name)] = resting
        traces[("busy", task.name)] = chatter
        traces[("copy", task.name)] = resting.copy()  # the same trace as calm's
    card = SimpleNamespace(laws=["calm", "busy", "copy"], tasks=tasks, traces=traces,
                           counts_per_rev=131072)  # fmt: skip
    same: dict = {}
    for task in tasks:
        assert [law for law, _ in _drawn(card, task.name, same)] == ["busy", "calm"]
    assert same == {("copy", "calm"): ["sine/exact", "sine/noise"]}
    assert _twins_note(same, card).endswith("copy = calm on sine")
    del same[("copy", "calm")][1]
    assert _twins_note(same, card).endswith("same: in 1 single cell")
