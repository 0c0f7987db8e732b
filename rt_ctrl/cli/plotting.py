"""Plots of a run's log (matplotlib, headless Agg backend)."""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from rt_ctrl.loop import LogBuffer


def plot_run(log: LogBuffer, path: str, counts_per_rev: int, title: str = "") -> None:
    """Three panels: q, q_ref; qhat; torques u_c, u_fc, u; error in counts on a twin axis."""
    t = log.column("t")
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    ax = axes[0]
    ax.plot(t, log.column("q"), label="q (measured)")
    ax.plot(t, log.column("q_ref"), "--", label="q_ref")
    ax.set_ylabel("position [rad]")
    err_counts = (log.column("q_ref") - log.column("q")) * counts_per_rev / (2 * math.pi)
    tw = ax.twinx()
    tw.plot(t, err_counts, color="0.6", lw=0.7, label="error")
    tw.set_ylabel("q_ref - q [counts]", color="0.4")
    lim = max(
        10.0, min(abs(err_counts[len(err_counts) // 2 :]).max() * 1.5 if len(t) > 1 else 10, 1e4)
    )
    tw.set_ylim(-lim, lim)
    ax.legend(loc="upper right")
    axes[1].plot(t, log.column("qhat"), color="C2", label="qhat (observer)")
    axes[1].set_ylabel("velocity estimate [rad/s]")
    axes[1].legend(loc="upper right")
    ax = axes[2]
    ax.plot(t, log.column("u_c"), label="u_c (PD)")
    ax.plot(t, log.column("u_fc"), label="u_fc (compensation)")
    ax.plot(t, log.column("u"), "k", lw=0.8, label="u (command)")
    ax.set_ylabel("torque [Nm]")
    ax.set_xlabel("t [s]")
    ax.legend(loc="upper right")
    for a in axes:
        a.grid(True, alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
