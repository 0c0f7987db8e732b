"""rt-ctrl analyze map (rt_ctrl/simulation/regime_map.py, rt_ctrl/cli/analyze_map.py): each
cell is the run of its configuration, the executor and the split change no number."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rt_ctrl.analysis.behaviour import classify, window_stats
from rt_ctrl.app import run_config
from rt_ctrl.cli import main
from rt_ctrl.config import apply_overrides, load_config
from rt_ctrl.errors import ConfigError
from rt_ctrl.simulation import regime_map as rm
from rt_ctrl.simulation.executor import InProcess, LocalProcesses

XS = [40.0, 73.5]
YS = [0.5, 1.0, 1.4]


@pytest.fixture(scope="module")
def small_map():
    cfg = load_config(None, [])
    return rm.regime_map(cfg, "controller.L", XS, "controller.r", YS, transient_s=2.0,
                         record_s=2.0, executor=InProcess())  # fmt: skip


def test_each_cell_is_the_scalar_run_of_its_configuration(small_map) -> None:
    m = small_map
    assert m.label.shape == (len(YS), len(XS))
    for j, i in ((0, 0), (1, 1), (2, 1)):
        cfg = load_config(None, [f"controller.L={XS[i]!r}", f"controller.r={YS[j]!r}",
                                 "loop.duration_s=4.0"])  # fmt: skip
        ticks = run_config(cfg).log.ticks
        x1 = ticks["q_rad"] - ticks["q_ref_rad"]
        stuck = np.concatenate([[False], np.diff(ticks["counts"]) == 0])
        st = window_stats(ticks["t_s"], x1, stuck, 2.0)
        rpc = 2.0 * math.pi / cfg.encoder.counts_per_rev
        label = str(classify(st, rpc)[()])
        assert m.label[j, i] == label
        want = abs(x1[-1]) if label in ("origin", "equilibrium_set") else st.amp_second_half_rad
        assert m.value[j, i] == pytest.approx(float(want), rel=1e-12, abs=1e-15)
    # the map is not one class: under-compensation rests off the set-point, r = 1.4 moves on
    assert m.label[0, 0] == "equilibrium_set"
    assert m.label[2, 1] in ("limit_cycle", "decaying")  # still moving after 4 s


def test_local_processes_and_any_split_give_the_same_map(small_map, monkeypatch) -> None:
    cfg = load_config(None, [])
    monkeypatch.setattr(rm, "FIRMWARE_BATCH", 2)  # three tasks of two cells
    assert len(rm.firmware_tasks(6, 2, batch=2)) == 4
    with LocalProcesses(2) as ex:
        m = rm.regime_map(cfg, "controller.L", XS, "controller.r", YS, transient_s=2.0,
                          record_s=2.0, executor=ex)  # fmt: skip
    assert (m.label == small_map.label).all()
    assert m.value.tobytes() == small_map.value.tobytes()
    assert np.array_equal(m.period_s, small_map.period_s, equal_nan=True)


def test_firmware_tasks_cover_every_cell_once() -> None:
    for n, w, b in ((1, 2, 2000), (10000, 2, 2000), (7, 3, 2), (5, 1, 10)):
        tasks = rm.firmware_tasks(n, w, b)
        assert sorted(i for t in tasks for i in t) == list(range(n))
        assert max(len(t) for t in tasks) <= b
        assert len(tasks) % w == 0 or len(tasks) == n
        if len(tasks) > 1:  # interleaved: every task spans the map (its cost balanced)
            assert all(t[0] < len(tasks) and t[-1] >= n - len(tasks) for t in tasks)


def test_the_moreau_map_broadcasts_the_continuous_loop() -> None:
    cfg = load_config(None, [])
    m = rm.regime_map(cfg, "controller.r", [0.5, 1.0], "controller.L", [40.0, 100.0],
                      method="moreau", transient_s=5.0, record_s=5.0)  # fmt: skip
    assert m.label.shape == (2, 2)
    assert m.label[0, 0] == "equilibrium_set"  # r 0.5, L 40: under-compensated, rests
    with pytest.raises(ConfigError, match="for --method moreau"):
        rm.regime_map(cfg, "plant.friction_scale", [1.0], "controller.L", [40.0],
                      method="moreau")  # fmt: skip


def test_the_command_prints_json_and_a_png(tmp_path, capsys) -> None:
    png = tmp_path / "map.png"
    rc = main(["analyze", "map", "--x", "controller.L=40:73.5", "--y", "controller.r=0.5:1.4",
               "--grid", "2x3", "--transient", "2", "--record", "2", "--workers", "1",
               "--plot", str(png), "--json", "--no-progress"])  # fmt: skip
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["x"] == XS and out["y"] == pytest.approx([0.5, 0.95, 1.4])
    assert out["label"][0][0] == "equilibrium_set"
    assert sum(out["counts"].values()) == 6
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("argv, msg", [
    (["--x", "controller.L=1:1", "--y", "controller.r"], "two different numbers"),
    (["--x", "controller.nothing", "--y", "controller.r"], "numeric configuration key"),
    (["--x", "controller.L", "--y", "controller.r", "--grid", "3by3"], "NXxNY"),
    (["--x", "controller.L", "--y", "controller.L"], "two different keys"),
])  # fmt: skip
def test_bad_axes_are_refused_with_the_key(argv, msg, capsys) -> None:
    assert main(["analyze", "map", *argv, "--workers", "1", "--no-progress"]) == 2
    assert msg in capsys.readouterr().err


def test_a_cell_that_faults_is_labelled_fault() -> None:
    cfg = apply_overrides(
        load_config(None, []),
        ["controller.soft_limit_rad=0.6", "plant.q0_rad=0.5", "controller.L=73.5"],
    )
    m = rm.regime_map(cfg, "controller.r", [1.0, 1.8], "controller.kp", [cfg.controller.kp,
                      cfg.controller.kp * 1.0001], transient_s=2.5, record_s=2.5,
                      executor=InProcess())  # fmt: skip
    assert (m.label[:, 1] == "fault").all() and (m.fault[:, 1] == "SOFT_LIMIT").all()
    assert (m.label[:, 0] != "fault").all()


def test_a_dask_cluster_on_the_loopback_gives_the_same_map(small_map) -> None:
    pytest.importorskip("distributed")
    from rt_ctrl.simulation.executor import DaskCluster

    cfg = load_config(None, [])
    with DaskCluster.local(2) as ex:
        m = rm.regime_map(cfg, "controller.L", XS, "controller.r", YS, transient_s=2.0,
                          record_s=2.0, executor=ex)  # fmt: skip
    assert (m.label == small_map.label).all()
    assert m.value.tobytes() == small_map.value.tobytes()
