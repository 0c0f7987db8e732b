"""Plots of a run's ticks (matplotlib, headless Agg backend)."""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from rt_ctrl.files import save_figure

#: |error| below this is drawn linearly on the symmetric-log error axis [counts]
ERROR_LINEAR_COUNTS = 10.0


def _legend(ax, **kw) -> None:
    """A legend above the panel, out of the curves' way."""
    ax.legend(
        loc="lower left", bbox_to_anchor=(0.0, 1.0), ncols=4, frameon=False,
        fontsize="small", borderaxespad=0.1, **kw,
    )  # fmt: skip


def _decades(lim: float) -> list[float]:
    """0 and +-10^k up to ``lim``: the ticks of the symmetric-log error axis."""
    out = [0.0]
    v = ERROR_LINEAR_COUNTS
    while v <= lim:
        out += [v, -v]
        v *= 10.0
    return sorted(out)


def plot_run(
    ticks: np.ndarray, path: str, counts_per_rev: int, title: str = "", wall_clock: bool = False
) -> None:
    """Save :func:`run_figure` as ``path`` (PNG)."""
    fig = run_figure(ticks, counts_per_rev, title, wall_clock)
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def run_figure(
    ticks: np.ndarray, counts_per_rev: int, title: str = "", wall_clock: bool = False
) -> Figure:
    """q and q_ref; the error q_ref - q (counts and rad, symmetric log: it always fits);
    qhat; the torques; and for a wall-clock run the per-tick lateness and skipped periods.

    ``ticks`` is a record's structured array (:data:`rt_ctrl.record.recorder.TICK_DTYPE`).
    The error panel is ``fig.axes[1]``.
    """
    t = ticks["t_s"]
    rad_per_count = 2.0 * math.pi / counts_per_rev
    n_panels = 5 if wall_clock else 4
    heights = [3, 2, 2, 2.5] + ([1.6] if wall_clock else [])
    fig, axes = plt.subplots(
        n_panels, 1, figsize=(9, 2.0 * sum(heights) / 1.6), sharex=True,
        gridspec_kw={"height_ratios": heights},
    )  # fmt: skip

    ax = axes[0]
    ax.plot(t, ticks["q_rad"], label="q (measured)")
    ax.plot(t, ticks["q_ref_rad"], "--", label="q_ref")
    ax.set_ylabel("position [rad]")
    _legend(ax)

    ax = axes[1]
    err_counts = (ticks["q_ref_rad"] - ticks["q_rad"]) / rad_per_count
    final = err_counts[-1] if len(t) else 0.0
    ax.plot(t, err_counts, color="C3", lw=0.9, label=f"error q_ref - q (final {final:+.0f} counts)")
    ax.set_yscale("symlog", linthresh=ERROR_LINEAR_COUNTS)
    ax.axhline(0.0, color="0.5", lw=0.5)
    peak = float(np.max(np.abs(err_counts))) if len(t) else 1.0
    lim = max(2 * ERROR_LINEAR_COUNTS, peak * 1.5)
    ax.set_ylim(-lim, lim)
    yt = _decades(lim)
    ax.set_yticks(yt, [f"{v:,.0f}" for v in yt])
    ax.set_ylabel("error [counts]")
    # the same ticks in rad on the right (a twin on the same symlog scale and limits)
    tw = ax.twinx()
    tw.set_yscale("symlog", linthresh=ERROR_LINEAR_COUNTS)
    tw.set_ylim(-lim, lim)
    tw.set_yticks(yt, [f"{v * rad_per_count:.2g}" for v in yt])
    tw.set_ylabel("error [rad]")
    _legend(ax)

    ax = axes[2]
    ax.plot(t, ticks["qhat_rad_s"], color="C2", label="qhat (observer)")
    ax.set_ylabel("velocity est. [rad/s]")
    _legend(ax)

    ax = axes[3]
    ax.plot(t, ticks["u_c_nm"], label="u_c (PD)")
    ax.plot(t, ticks["u_fc_nm"], label="u_fc (compensation)")
    ax.plot(t, ticks["u_nm"], "k", lw=0.8, label="u (command)")
    ax.set_ylabel("torque [Nm]")
    _legend(ax)

    if wall_clock:
        ax = axes[4]
        ax.plot(t, ticks["late_s"] * 1e6, ".", ms=1.5, color="C4", label="wake-up lateness")
        k = ticks["k"]
        jumps = np.nonzero(np.diff(k) > 1)[0]
        for i in jumps:
            ax.axvline(t[i + 1], color="C3", lw=0.8, alpha=0.7)
        if len(jumps):
            ax.plot([], [], color="C3", label=f"skipped periods ({int((np.diff(k) - 1).sum())})")
        ax.set_yscale("symlog", linthresh=100.0)
        ax.set_ylabel("lateness [us]")
        _legend(ax)

    axes[-1].set_xlabel("control time t [s]")
    for a in axes:
        a.grid(True, alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout(h_pad=1.8)
    return fig
