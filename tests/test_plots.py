"""What the run plot shows a person: the whole error, every curve named, lateness on wall clock."""

from __future__ import annotations

import numpy as np

from rt_ctrl.app import run_config
from rt_ctrl.cli.plotting import run_figure
from rt_ctrl.config import load_config


def _figure(*overrides: str, wall_clock: bool = False):
    cfg = load_config(None, ["loop.duration_s=3", *overrides])
    ticks = run_config(cfg).log.ticks
    return ticks, run_figure(ticks, cfg.encoder.counts_per_rev, wall_clock=wall_clock)


def test_error_axis_contains_the_whole_error():
    # r = 0 from 2 rad: the arm stops 0.83 rad (17295 counts) short; the old plot clipped
    # its error axis at +-10000 counts
    ticks, fig = _figure("controller.r=0", "plant.q0_rad=2")
    err = (ticks["q_ref_rad"] - ticks["q_rad"]) * 131072 / (2 * np.pi)
    lo, hi = fig.axes[0 + 1].get_ylim()
    assert lo <= err.min() and err.max() <= hi
    assert abs(err[-1]) > 17000


def test_every_curve_is_in_a_legend():
    _, fig = _figure(wall_clock=True)
    for ax in fig.axes:
        lines = [ln for ln in ax.get_lines() if not ln.get_label().startswith("_")]
        legend = ax.get_legend()
        if lines:
            assert legend is not None, ax.get_ylabel()
            names = {t.get_text() for t in legend.get_texts()}
            assert all(ln.get_label() in names for ln in lines), ax.get_ylabel()
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert "lateness [us]" in labels and "error [counts]" in labels
