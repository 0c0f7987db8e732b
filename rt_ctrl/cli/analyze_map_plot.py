"""The PNG of ``rt-ctrl analyze map``: the class of each cell and its colour value."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import BoundaryNorm, ListedColormap, LogNorm
from matplotlib.patches import Patch

from rt_ctrl.files import save_figure
from rt_ctrl.simulation import regime_map as rm

#: a colour per class, in :data:`rt_ctrl.simulation.regime_map.CLASSES`' order
CLASS_COLOURS = ("#2ca02c", "#1f77b4", "#d62728", "#ff7f0e", "#444444")


def _edges(v: np.ndarray) -> np.ndarray:
    """Cell edges around grid values (a single value gets a unit-wide cell)."""
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])


def plot_map(m: rm.RegimeMap, path: str) -> None:
    """Two panels: the class, and |x1| at rest / the amplitude when moving (log colour)."""
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(12, 5), constrained_layout=True)
    xe, ye = _edges(m.x), _edges(m.y)
    idx = np.vectorize(lambda c: rm.CLASSES.index(c) if c in rm.CLASSES else len(rm.CLASSES) - 1)(
        m.label
    )
    cmap = ListedColormap(CLASS_COLOURS)
    norm = BoundaryNorm(np.arange(len(rm.CLASSES) + 1) - 0.5, cmap.N)
    a0.pcolormesh(xe, ye, idx, cmap=cmap, norm=norm)
    counts = m.counts()
    a0.legend(
        handles=[
            Patch(color=col, label=f"{c} ({counts[c]})")
            for c, col in zip(rm.CLASSES, CLASS_COLOURS, strict=True)
        ],
        loc="lower left", bbox_to_anchor=(0.0, 1.0), ncols=3, frameon=False, fontsize="small",
    )  # fmt: skip
    a0.set_xlabel(m.x_key)
    a0.set_ylabel(m.y_key)
    val = np.where(np.isfinite(m.value) & (m.value > 0.0), m.value, np.nan)
    vmin = np.nanmin(val) if np.isfinite(val).any() else 1e-6
    vmax = np.nanmax(val) if np.isfinite(val).any() else 1.0
    mesh = a1.pcolormesh(
        xe, ye, np.ma.masked_invalid(val), cmap="viridis",
        norm=LogNorm(vmin=vmin, vmax=max(vmax, vmin * 10.0)),
    )  # fmt: skip
    fig.colorbar(mesh, ax=a1, label="|x1| at rest, amplitude when moving [rad]")
    a1.set_xlabel(m.x_key)
    a1.set_ylabel(m.y_key)
    a1.set_title("rest error / cycle amplitude (white: at the set-point exactly)", fontsize="small")
    fig.suptitle(
        f"regime map, method {m.method}: {m.transient_s:g} s transient, {m.record_s:g} s judged"
    )
    save_figure(fig, path, dpi=100)
    plt.close(fig)
