"""The scorecard's PNG panel: a row per shape, a column per condition, the laws overlaid.

Each cell is one task: the error q_ref - q [counts] against time for every law, on a
symmetric-log axis (linear within +-10 counts), so that a rest error of a count and
a stuck start of 10 000 counts are both read off the same panel.

In a cell the laws are drawn busiest first (by the path length of their trace on
the symlog axis), so that a dithering or chattering trace, a solid band at this
size, lies underneath and does not bury a law that has come to rest. Where a law's
trace is the same as a law's earlier in the list (a variant that acts only at rest,
on a moving reference: ``pd_fc_rest`` on the ramp is ``pd_fc``), it is drawn once,
and a line under the key says where, rather than hiding one colour under the other
unannounced.
"""

from __future__ import annotations

import math

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.colors import to_hex
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator

from rt_ctrl.app.compare import Scorecard
from rt_ctrl.cli.plotting import ERROR_LINEAR_COUNTS

#: a colour of its own for each of the first 14 laws: tab10, then four far from its
#: (with tab10 alone the 11th law drew in the 1st's blue, told apart only by a dash
#: that a chattering trace hides)
_COLOURS: tuple[str, ...] = (
    *(to_hex(plt.get_cmap("tab10")(i)) for i in range(10)),
    "black", "#00008b", "#ff00ff", "#7cfc00",
)  # fmt: skip
#: line styles, cycled over the laws beyond the colours
_STYLES = ("-", "--", ":", "-.")


def _layout(card: Scorecard) -> tuple[list[list[str | None]], bool]:
    """The cells' task names: shapes x conditions where the tasks fill that grid (a row per
    shape), else one task per cell in the scorecard's order, three to a row."""
    shapes = list(dict.fromkeys(t.shape.name for t in card.tasks))
    conds = list(dict.fromkeys(t.condition.name for t in card.tasks))
    names = [t.name for t in card.tasks]
    if len(names) == len(shapes) * len(conds) and len(names) > 3:
        return [[f"{sh}/{cn}" for cn in conds] for sh in shapes], True
    n_c = min(3, len(names))
    rows: list[list[str | None]] = []
    for k in range(0, len(names), n_c):
        row: list[str | None] = list(names[k : k + n_c])
        rows.append(row + [None] * (n_c - len(row)))
    return rows, False


def _drawn(
    card: Scorecard, name: str, same: dict[tuple[str, str], list[str]]
) -> list[tuple[str, np.ndarray]]:
    """The traces of cell ``name`` to draw, worst first; a trace equal to an earlier
    law's is left out and recorded in ``same``."""
    kept: list[tuple[str, np.ndarray]] = []
    for law in card.laws:
        tr = card.traces.get((law, name))
        if tr is None:
            continue
        twin = next((k for k, t in kept if np.array_equal(t, tr)), None)
        if twin is None:
            kept.append((law, tr))
        else:
            same.setdefault((law, twin), []).append(name)
    return sorted(kept, key=lambda lt: -_busy(lt[1][1] * card.counts_per_rev / (2.0 * math.pi)))


def _busy(e_counts: np.ndarray) -> float:
    """How much of a cell a trace covers: its path length on the plot's symlog axis
    (a chattering or dithering trace is a solid band, a settled one a flat line)."""
    y = np.sign(e_counts) * np.log10(1.0 + np.abs(e_counts) / ERROR_LINEAR_COUNTS)
    return float(np.abs(np.diff(y)).sum())


def _twins_note(same: dict[tuple[str, str], list[str]], card: Scorecard) -> str:
    """One line: which law's trace is another's on whole shapes (all their cells); the
    single cells where two traces happen to agree (both stuck from the start) counted."""
    cells_of: dict[str, list[str]] = {}
    for t in card.tasks:
        cells_of.setdefault(t.shape.name, []).append(t.name)
    parts, single = [], 0
    for (law, twin), names in same.items():
        where = []
        for shape, all_cells in cells_of.items():
            mine = [n for n in names if n in all_cells]
            if len(mine) == len(all_cells):
                where.append(shape)
            else:
                single += len(mine)
        if where:
            parts.append(f"{law} = {twin} on {', '.join(where)}")
    if single:
        cells = f"in {single} single cell{'s' if single > 1 else ''}"
        parts.append(f"and {cells}" if parts else cells)
    if not parts:
        return ""
    return "drawn once where the traces are the same: " + ";  ".join(parts)


def plot_scorecard(card: Scorecard, path: str) -> None:
    """Save the panel of ``card`` (which must hold its traces) as ``path``."""
    cells, grid = _layout(card)
    n_r, n_c = len(cells), len(cells[0])
    cell_w, cell_h = (2.7, 1.9) if grid else (4.2, 2.4)
    legend_h = 0.25 * math.ceil(len(card.laws) / 7) + 0.55
    fig_h = cell_h * n_r + legend_h + 0.4
    fig, axes = plt.subplots(n_r, n_c, figsize=(cell_w * n_c + 0.8, fig_h), squeeze=False)
    n_col = len(_COLOURS)
    style = {
        law: (_COLOURS[i % n_col], _STYLES[(i // n_col) % len(_STYLES)])
        for i, law in enumerate(card.laws)
    }
    counts_per_rad = card.counts_per_rev / (2.0 * math.pi)
    same: dict[tuple[str, str], list[str]] = {}  #: (law, its twin) -> the cells
    for i, row in enumerate(cells):
        for j, name in enumerate(row):
            ax = axes[i][j]
            if name is None:
                ax.set_axis_off()
                continue
            for law, tr in _drawn(card, name, same):
                colour, ls = style[law]
                ax.plot(tr[0], tr[1] * counts_per_rad, lw=0.7, color=colour, ls=ls)
            ax.set_yscale("symlog", linthresh=ERROR_LINEAR_COUNTS)
            ax.axhline(0.0, color="0.5", lw=0.5, zorder=1)  # under a law resting at 0
            ax.grid(True, lw=0.3, alpha=0.5)
            ax.tick_params(labelsize=6)
            ax.xaxis.set_major_locator(MaxNLocator(5))  # 0.0 2.5 ... 20.0 overlapped
            shape, cond = name.split("/")
            if grid:
                if i == 0:
                    ax.set_title(cond, fontsize=8)
                if j == 0:
                    ax.set_ylabel(f"{shape}\nq_ref - q [counts]", fontsize=7)
            else:
                ax.set_title(name, fontsize=8)
                if j == 0:
                    ax.set_ylabel("q_ref - q [counts]", fontsize=7)
            if i == n_r - 1 or (not grid and i + 1 < n_r and cells[i + 1][j] is None):
                ax.set_xlabel("t [s]", fontsize=7)
    handles = [Line2D([], [], color=style[law][0], ls=style[law][1], lw=2.5) for law in card.laws]
    top = 1.0 - legend_h / fig_h
    fig.legend(
        handles, card.laws, loc="lower center", bbox_to_anchor=(0.5, top),
        ncols=min(7, len(card.laws)), fontsize=8, frameon=False,
    )  # fmt: skip
    note = _twins_note(same, card)
    if note:
        fig.text(0.5, top, note, ha="center", va="top", fontsize=7, color="0.25")
    fig.suptitle(
        "rt-ctrl compare: the error q_ref - q of every law on every task "
        f"(symmetric log, linear within +-{ERROR_LINEAR_COUNTS:g} counts)",
        fontsize=9, y=1.0 - 0.1 / fig_h, va="top",
    )  # fmt: skip
    fig.tight_layout(rect=(0.0, 0.0, 1.0, top))
    fig.savefig(path, dpi=90)
    plt.close(fig)
