"""Figures of ``rt-ctrl analyze`` (matplotlib, headless Agg backend)."""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from rt_ctrl.files import save_figure

_LABELS = {
    "L": "observer gain L [1/s]",
    "r": "compensation scale r [-]",
    "kp": "kp [Nm/rad]",
    "kd": "kd [Nm s/rad]",
}


def _others(gains: dict[str, float], param: str) -> str:
    return ", ".join(f"{k} = {v:g}" for k, v in gains.items() if k != param)


def plot_sweep(
    rows: list[dict],
    param: str,
    gains: dict[str, float],
    path: str,
    critical_gain: float | None = None,
) -> None:
    """Extremes of x1 over the equilibrium set against ``param`` (as thesis Figs. 4.4, 4.6)."""
    x = np.array([r["value"] for r in rows])
    fig, ax = plt.subplots(figsize=(8, 5))
    lo, hi = (np.array([r[k] for r in rows]) for k in ("x1_min_rad", "x1_max_rad"))
    lo0, hi0 = (np.array([r[k] for r in rows]) for k in ("x1_min_nocomp_rad", "x1_max_nocomp_rad"))
    r_txt = "" if param == "r" else f" (r = {gains['r']:g})"
    # the set may be detached from the origin (r > 1): shade each side apart
    in_neg, in_pos = (
        np.array([r[k] for r in rows]) for k in ("x1_inner_neg_rad", "x1_inner_pos_rad")
    )
    ax.fill_between(x, lo, in_neg, color="C0", alpha=0.25, lw=0)
    ax.fill_between(x, in_pos, hi, color="C0", alpha=0.25, lw=0)
    ax.plot(x, hi, "C0", label="with compensation" + r_txt)
    ax.plot(x, lo, "C0")
    if np.any(in_pos > 0.0):
        ax.plot(x, in_pos, "C0:", lw=0.8)
        ax.plot(x, in_neg, "C0:", lw=0.8)
    if param != "r":
        ax.plot(x, hi0, "C3--", label="without compensation (r = 0)")
        ax.plot(x, lo0, "C3--")
    if "sim_label" in rows[0]:
        lab = np.array([r["sim_label"] for r in rows])
        rest = (lab == "origin") | (lab == "equilibrium_set")
        for key in ("sim_rest_min_rad", "sim_rest_max_rad"):
            y = np.array([math.nan if r[key] is None else r[key] for r in rows])
            ax.plot(
                x[rest],
                y[rest],
                "k.",
                ms=3,
                label=None
                if key.endswith("max_rad")
                else f"simulated rest points ({rows[0]['sim_method']})",
            )
        cyc = ~rest
        if cyc.any():
            a = np.array([r["sim_amplitude_rad"] for r in rows])
            ax.plot(x[cyc], a[cyc], "o", color="C1", mfc="none", ms=3, label="simulated: max |x1|")
            ax.plot(x[cyc], -a[cyc], "o", color="C1", mfc="none", ms=3)
    if critical_gain is not None and x.min() <= critical_gain <= x.max():
        ax.axvline(critical_gain, color="k", lw=0.8, ls=":")
        ax.annotate(
            f"L_c = {critical_gain:.2f}",
            (critical_gain, 0.0),
            xytext=(5, 10),
            textcoords="offset points",
        )
    ax.axhline(0.0, color="0.5", lw=0.6)
    ax.set_xlabel(_LABELS[param])
    ax.set_ylabel("x1 = q - q_ref on the equilibrium set [rad]  (error = -x1)")
    ax.set_title(f"Extremes of the equilibrium set ({_others(gains, param)})")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def plot_bifurcation(rows: list[dict], param: str, gains: dict[str, float], path: str) -> None:
    """Bifurcation diagram (as thesis Fig. 4.7): set, rest points and cycle amplitude."""
    x = np.array([r["value"] for r in rows])
    lab = np.array([r["label"] for r in rows])
    amp = np.array([r["amplitude_rad"] for r in rows])

    def col(key: str) -> np.ndarray:
        return np.array([math.nan if r[key] is None else r[key] for r in rows], dtype=float)

    fig, (ax, ax2) = plt.subplots(
        2, 1, figsize=(8, 7), sharex=True, gridspec_kw={"height_ratios": [3, 1.3]}
    )
    lo, hi = col("set_x1_min_rad"), col("set_x1_max_rad")
    if np.isfinite(lo).any():  # the theory's set, where it covers the law
        ax.fill_between(x, lo, hi, color="0.6", alpha=0.45, lw=0, label="equilibrium set (exact)")
    rest = (lab == "equilibrium_set") | (lab == "origin")
    if rest.any():
        ax.plot(x[rest], col("rest_min_rad")[rest], "k.", ms=4, label="simulated rest points")
        ax.plot(x[rest], col("rest_max_rad")[rest], "k.", ms=4)
    cyc = lab == "limit_cycle"
    if cyc.any():
        ax.plot(
            x[cyc],
            amp[cyc],
            "o",
            color="C1",
            mfc="none",
            ms=4,
            label="limit cycle: max |x1| (stable)",
        )
        ax.plot(x[cyc], -amp[cyc], "o", color="C1", mfc="none", ms=4)
        ax.plot(x[cyc], np.zeros(cyc.sum()), "--", color="C3", lw=1.0, label="origin (unstable)")
    dec = lab == "decaying"
    if dec.any():
        ax.plot(x[dec], amp[dec], "x", color="C4", ms=4, label="still decaying at the end")
    fw = [r.get("firmware") for r in rows]
    if any(f is not None for f in fw):
        fa = np.array([f["amplitude_rad"] if f else math.nan for f in fw])
        ax.plot(x, fa, "s", color="C2", mfc="none", ms=5, label="firmware + virtual plant")
    ax.axhline(0.0, color="0.5", lw=0.6)
    ax.set_ylabel("x1 = q - q_ref [rad]  (error = -x1)")
    ax.set_title(f"Bifurcation diagram in {param} ({_others(gains, param)})")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    ax2.plot(x, col("period_s"), "C1.-", ms=3, label="continuous loop")
    if any(f is not None for f in fw):
        fp = np.array([f["period_s"] if f and f["period_s"] is not None else math.nan for f in fw])
        ax2.plot(x, fp, "s", color="C2", mfc="none", ms=4, label="firmware + virtual plant")
        ax2.legend(loc="upper right", fontsize=8)
    ax2.set_ylabel("cycle period [s]")
    tw = ax2.twinx()
    tw.plot(x, col("stick_fraction"), "C0.", ms=3)
    tw.set_ylabel("sticking fraction [-]", color="C0")
    tw.set_ylim(-0.05, 1.05)
    ax2.set_xlabel(_LABELS[param])
    ax2.grid(True, alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def plot_trajectory(
    samples: np.ndarray, stick: list[tuple[float, float]], info: dict, path: str
) -> None:
    """One closed-loop run: q; v and qhat; u_c, u_fc and u; stick intervals shaded."""
    t, q, v, qh, uc, ufc = (samples[:, i] for i in range(6))
    fig, axs = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    axs[0].plot(t, q, "C0", lw=1.0, label="q = x1 (q_ref = 0: the error q_ref - q is -q)")
    axs[0].set_ylabel("q [rad]")
    axs[1].plot(t, v, "C0", lw=1.0, label="true velocity v")
    axs[1].plot(t, qh, "C1", lw=1.0, ls="--", label="estimate qhat")
    axs[1].set_ylabel("[rad/s]")
    axs[2].plot(t, uc, "C2", lw=1.0, label="u_c (PD)")
    axs[2].plot(t, ufc, "C3", lw=1.0, label="u_fc (compensator)")
    axs[2].plot(t, uc + ufc, "k", lw=0.6, alpha=0.6, label="u = u_c + u_fc")
    axs[2].set_ylabel("torque [Nm]")
    axs[2].set_xlabel("t [s]")
    for ax in axs:
        for i, (a, b) in enumerate(stick):
            ax.axvspan(
                a,
                max(b, a + 1e-9),
                color="0.8",
                alpha=0.6,
                lw=0,
                label="stuck (v = 0)" if i == 0 else None,
            )
        ax.axhline(0.0, color="0.5", lw=0.5)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    g = info["params"]
    axs[0].set_title(
        f"closed loop ({info['method']}): kp = {g['kp']:g}, kd = {g['kd']:g}, L = {g['L']:g}, "
        f"r = {g['r']:g}; {info['label']}"
    )
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def plot_law_trajectory(
    tr: dict[str, np.ndarray], stick: list[tuple[float, float]], info: dict, path: str
) -> None:
    """A control law's run on the exact plant: q and q_ref; v (and qhat if the law has
    one); u and the law's torque signals; the law's other signals; stuck shaded."""
    t = tr["t_s"]
    core = {"t_s", "q_rad", "v_rad_s", "q_ref_rad", "u_nm", "stuck"}
    signals = [n for n in tr if n not in core]
    torque = [n for n in signals if n.endswith("_nm")]
    speed = [n for n in signals if n.endswith("_rad_s")]
    other = [n for n in signals if n not in torque and n not in speed]
    n_ax = 4 if other else 3
    fig, axs = plt.subplots(n_ax, 1, figsize=(9, 2.6 * n_ax), sharex=True)
    axs[0].plot(t, tr["q_rad"], "C0", lw=1.0, label="q")
    axs[0].plot(t, tr["q_ref_rad"], "k--", lw=0.8, label="q_ref")
    axs[0].set_ylabel("[rad]")
    axs[1].plot(t, tr["v_rad_s"], "C0", lw=1.0, label="true velocity v")
    for i, n in enumerate(speed):
        axs[1].plot(t, tr[n], f"C{i + 1}", lw=1.0, ls="--", label=n)
    axs[1].set_ylabel("[rad/s]")
    axs[2].plot(t, tr["u_nm"], "k", lw=0.8, label="u_nm (command)")
    for i, n in enumerate(torque):
        axs[2].plot(t, tr[n], f"C{i + 2}", lw=1.0, label=n)
    axs[2].set_ylabel("torque [Nm]")
    if other:
        for i, n in enumerate(other):
            axs[3].plot(t, tr[n], f"C{i}", lw=1.0, drawstyle="steps-post", label=n)
    axs[-1].set_xlabel("t [s]")
    for ax in axs:
        for i, (a, b) in enumerate(stick):
            ax.axvspan(a, max(b, a + 1e-9), color="0.8", alpha=0.6, lw=0,
                       label="stuck (v = 0)" if i == 0 else None)  # fmt: skip
        ax.axhline(0.0, color="0.5", lw=0.5)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axs[0].set_title(
        f"{info['control_law']} on the exact plant ({info['plant_friction_law']}), "
        f"step {info['step_s']:g} s: {info['label']}"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
