"""Plots of a run's ticks (matplotlib, headless Agg backend)."""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

#: |error| below this is drawn linearly on the symmetric-log error axis [counts]
ERROR_LINEAR_COUNTS = 5.0


def plot_run(
    ticks: np.ndarray, path: str, counts_per_rev: int, title: str = "", wall_clock: bool = False
) -> None:
    """q and q_ref; the error q_ref - q (counts and rad, symmetric log: it always fits);
    qhat; the torques; and for a wall-clock run the per-tick lateness and skipped periods.

    ``ticks`` is a record's structured array (:data:`rt_ctrl.record.TICK_DTYPE`).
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
    ax.legend(loc="upper right")

    ax = axes[1]
    err_counts = (ticks["q_ref_rad"] - ticks["q_rad"]) / rad_per_count
    ax.plot(t, err_counts, color="C3", lw=0.9, label="error q_ref - q")
    ax.set_yscale("symlog", linthresh=ERROR_LINEAR_COUNTS)
    ax.axhline(0.0, color="0.5", lw=0.5)
    peak = float(np.max(np.abs(err_counts))) if len(t) else 1.0
    lim = max(10.0, peak * 1.5)
    ax.set_ylim(-lim, lim)
    ax.set_ylabel("error [counts]")
    sec = ax.secondary_yaxis(
        "right", functions=(lambda c: c * rad_per_count, lambda r: r / rad_per_count)
    )
    sec.set_ylabel("[rad]")
    final = err_counts[-1] if len(t) else 0.0
    ax.legend(loc="upper right", title=f"final {final:+.0f} counts", title_fontsize="small")

    ax = axes[2]
    ax.plot(t, ticks["qhat_rad_s"], color="C2", label="qhat (observer)")
    ax.set_ylabel("velocity est. [rad/s]")
    ax.legend(loc="upper right")

    ax = axes[3]
    ax.plot(t, ticks["u_c_nm"], label="u_c (PD)")
    ax.plot(t, ticks["u_fc_nm"], label="u_fc (compensation)")
    ax.plot(t, ticks["u_nm"], "k", lw=0.8, label="u (command)")
    ax.set_ylabel("torque [Nm]")
    ax.legend(loc="upper right", ncols=3, fontsize="small")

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
        ax.legend(loc="upper right", fontsize="small")

    axes[-1].set_xlabel("control time t [s]")
    for a in axes:
        a.grid(True, alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
