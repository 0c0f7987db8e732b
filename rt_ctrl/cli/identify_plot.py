"""The identification's figures (matplotlib, headless Agg backend).

* ``friction.png``: friction torque against velocity, measured points with their
  spread and the fitted curve per direction (the seed's Fig. 4.2), on a linear and
  on a logarithmic speed axis;
* ``breakaway.png``: every ramp's breakaway torque against its position, and the
  distribution per direction;
* ``frequency_response.png``: the measured position/torque response with the
  fitted model, magnitude and phase.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from rt_ctrl.files import save_figure
from rt_ctrl.identify.fit import DIRECTIONS, friction_curve
from rt_ctrl.identify.inertia import zoh_increment_response
from rt_ctrl.identify.result import Identification

COLORS = {"positive": "C0", "negative": "C3"}


def plot_identification(ident: Identification, out: Path) -> list[Path]:
    """Every figure the experiments allow; returns the files written."""
    files = []
    if ident.fits:
        files.append(plot_friction(ident, out / "friction.png"))
    if ident.breakaway:
        files.append(plot_breakaway(ident, out / "breakaway.png"))
    if ident.inertia is not None and ident.fr is not None:
        files.append(plot_frequency_response(ident, out / "frequency_response.png"))
    return files


def plot_friction(ident: Identification, path: Path) -> Path:
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    for name, sign in DIRECTIONS:
        if name not in ident.fits:
            continue
        fit = ident.fits[name]
        p = fit.params
        c = COLORS[name]
        pts = [q for q in ident.points if q.v_ref_rad_s * sign > 0]
        ok = [q for q in pts if not q.reason]
        bad = [q for q in pts if q.reason]
        v = np.array([abs(q.v_rad_s) for q in ok])
        f = np.array([abs(q.torque_nm) for q in ok])
        sd = np.array([q.sd_nm for q in ok])
        vmax = max(v.max() if len(v) else 1.0, 1e-3)
        grid_lin = np.linspace(0.0, vmax * 1.05, 600)
        grid_log = np.geomspace(max(v.min() if len(v) else 1e-3, 1e-4) / 3, vmax * 1.5, 400)
        label = (
            f"{name}: Fs={p['fs_nm']:.4f} Fc={p['fc_nm']:.4f} Nm, "
            f"vs={p['vs_rad_s']:.4f} rad/s, b={p['b_nms_rad']:.4f}"
        )
        for ax, grid in ((axes[0], grid_lin), (axes[1], grid_log)):
            model = friction_curve(
                grid, p["fs_nm"], p["fc_nm"], p["vs_rad_s"], p["b_nms_rad"], p["beta"]
            )
            x = sign * grid if ax is axes[0] else grid
            y = sign * model if ax is axes[0] else model
            ax.plot(x, y, color=c, lw=1.5, label=label if ax is axes[0] else f"{name}: fit")
            xs = sign * v if ax is axes[0] else v
            ys = sign * f if ax is axes[0] else f
            ax.errorbar(
                xs,
                ys,
                yerr=sd,
                fmt="o",
                ms=5,
                color=c,
                mfc="white",
                capsize=3,
                label=None if ax is axes[0] else f"{name}: measured (+- 1 sd)",
            )
            if bad:
                bv = np.array([abs(q.v_ref_rad_s) for q in bad])
                bf = np.array([abs(q.torque_nm) for q in bad])
                ax.plot(
                    sign * bv if ax is axes[0] else bv,
                    sign * bf if ax is axes[0] else bf,
                    "x",
                    color=c,
                    ms=7,
                    label=None,
                )
        st = ident.fs.get(name)
        if st is not None:
            axes[0].errorbar(
                [0.0],
                [sign * st.mean_nm],
                yerr=[max(st.std_nm, 1e-9)],
                fmt="s",
                color=c,
                mec="k",
                ms=8,
                capsize=4,
                zorder=5,
                label=f"{name}: breakaway Fs (+- 1 sd)",
            )
    ax = axes[0]
    ax.axhline(0.0, color="0.7", lw=0.6)
    ax.axvline(0.0, color="0.7", lw=0.6)
    ax.set_xlabel("velocity v [rad/s]")
    ax.set_ylabel("friction torque F(v) [Nm]")
    ax.set_title("friction against velocity (squares: breakaway Fs at v = 0)")
    ax.legend(loc="center right", fontsize=8)
    ax.grid(alpha=0.3)
    ax = axes[1]
    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax.set_xlabel("speed |v| [rad/s] (log)")
    ax.set_ylabel("|F(v)| [Nm]")
    ax.set_title("the Stribeck region on a log axis (x: rejected points)")
    ax.legend(loc="upper center", fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def plot_breakaway(ident: Identification, path: Path) -> Path:
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [3, 2]})
    ax = axes[0]
    for name, sign in DIRECTIONS:
        pts = [p for p in ident.breakaway if p.direction == sign and p.fs_nm is not None]
        if not pts:
            continue
        ax.plot(
            [p.position_rad for p in pts],
            [p.fs_nm for p in pts],
            "o",
            color=COLORS[name],
            label=f"{name} ramps",
        )
        st = ident.fs[name]
        if st is not None:
            ax.axhline(
                st.mean_nm,
                color=COLORS[name],
                lw=1,
                ls="--",
                label=f"{name} mean {st.mean_nm:.4f} Nm (sd {st.std_nm:.2g})",
            )
    ax.set_xlabel("position at the onset q [rad]")
    ax.set_ylabel("breakaway torque |u| [Nm]")
    ax.set_title("breakaway torque of every ramp")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax = axes[1]
    devs = {}
    for name, _ in DIRECTIONS:
        st = ident.fs.get(name)
        if st is not None:
            devs[name] = 1000.0 * (np.asarray(st.values_nm) - st.mean_nm)
    if devs:
        span = max(max(float(np.abs(d).max()) for d in devs.values()), 0.05)
        bins = np.linspace(-1.1 * span, 1.1 * span, 23)
        for name, d in devs.items():
            st = ident.fs[name]
            ax.hist(
                d,
                bins=bins,
                color=COLORS[name],
                alpha=0.6,
                label=f"{name}: n={len(d)}"
                + (f", mean {st.mean_nm:.4f} Nm, sd {1000 * st.std_nm:.2g} mNm" if st else ""),
            )
    ax.set_xlabel("breakaway torque - its direction's mean [mNm]")
    ax.set_ylabel("ramps")
    ax.set_title("distribution per direction")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def plot_frequency_response(ident: Identification, path: Path) -> Path:
    fr, fi = ident.fr, ident.inertia
    assert fr is not None and fi is not None
    h = fr.period_s
    delay = ident.plan.fit.command_delay_ticks
    f = np.asarray(fr.freqs_hz)
    grid = np.geomspace(f.min() / 1.5, f.max() * 1.5, 300)
    zg = np.exp(2j * np.pi * grid * h)
    fig, axes = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for name in fr.g:
        c = COLORS[name]
        # position / torque: the increments' response divided by (1 - z^-1)
        meas = fr.g[name] / (1.0 - 1.0 / fr.z)
        b = fi.b_local_nms_rad[name]
        model = zoh_increment_response(zg, fi.inertia_kgm2, b, h, delay) / (1.0 - 1.0 / zg)
        axes[0].plot(
            f,
            20 * np.log10(np.abs(meas)),
            "o",
            color=c,
            mfc="white",
            label=f"{name}: measured ({fr.periods[name]} periods)",
        )
        axes[0].plot(
            grid,
            20 * np.log10(np.abs(model)),
            color=c,
            label=f"{name}: fit J={fi.inertia_kgm2:.5f}, b'={b:.4f}",
        )
        axes[1].plot(f, np.degrees(np.unwrap(np.angle(meas))), "o", color=c, mfc="white")
        axes[1].plot(grid, np.degrees(np.unwrap(np.angle(model))), color=c)
    axes[0].set_xscale("log")
    axes[1].set_xticks(f)  # the excited lines
    axes[1].xaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
    axes[1].xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    axes[0].set_ylabel("|q / torque| [dB rad/Nm]")
    axes[0].set_title(
        f"frequency response around the offset velocity (J = "
        f"{fi.inertia_kgm2:.5f} +- {fi.inertia_ci95:.1g} kg m^2)"
    )
    axes[0].legend(fontsize=8)
    axes[0].grid(alpha=0.3, which="both")
    axes[1].set_ylabel("phase [deg]")
    axes[1].set_xlabel("frequency [Hz]")
    axes[1].grid(alpha=0.3, which="both")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path
