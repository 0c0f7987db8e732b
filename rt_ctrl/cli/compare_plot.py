"""The scorecard's PNG panel: a row per shape, a column per condition, the laws overlaid.

Each cell is one task: the error q_ref - q [counts] against time for every law, on a
symmetric-log axis (linear within +-10 counts), so that a rest error of a count and
a stuck start of 10 000 counts are both read off the same panel.
"""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.ticker import MaxNLocator

from rt_ctrl.app.compare import Scorecard
from rt_ctrl.cli.plotting import ERROR_LINEAR_COUNTS

#: a colour of its own for each of the first 14 laws: tab10, then four far from its
#: (with tab10 alone the 11th law drew in the 1st's blue, told apart only by a dash
#: that a chattering trace hides)
_COLOURS = (
    *(plt.get_cmap("tab10")(i) for i in range(10)),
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


def plot_scorecard(card: Scorecard, path: str) -> None:
    """Save the panel of ``card`` (which must hold its traces) as ``path``."""
    cells, grid = _layout(card)
    n_r, n_c = len(cells), len(cells[0])
    cell_w, cell_h = (2.7, 1.9) if grid else (4.2, 2.4)
    legend_h = 0.25 * math.ceil(len(card.laws) / 7) + 0.35
    fig_h = cell_h * n_r + legend_h + 0.4
    fig, axes = plt.subplots(n_r, n_c, figsize=(cell_w * n_c + 0.8, fig_h), squeeze=False)
    n_col = len(_COLOURS)
    style = {
        law: (_COLOURS[i % n_col], _STYLES[(i // n_col) % len(_STYLES)])
        for i, law in enumerate(card.laws)
    }
    counts_per_rad = card.counts_per_rev / (2.0 * math.pi)
    for i, row in enumerate(cells):
        for j, name in enumerate(row):
            ax = axes[i][j]
            if name is None:
                ax.set_axis_off()
                continue
            for law in card.laws:
                tr = card.traces.get((law, name))
                if tr is not None:
                    colour, ls = style[law]
                    ax.plot(tr[0], tr[1] * counts_per_rad, lw=0.9, color=colour, ls=ls,
                            label=law)  # fmt: skip
            ax.set_yscale("symlog", linthresh=ERROR_LINEAR_COUNTS)
            ax.axhline(0.0, color="0.5", lw=0.5)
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
    handles, labels = axes[0][0].get_legend_handles_labels()
    top = 1.0 - legend_h / fig_h
    leg = fig.legend(
        handles, labels, loc="lower center", bbox_to_anchor=(0.5, top), ncols=min(7, len(labels)),
        fontsize=8, frameon=False,
    )  # fmt: skip
    for line in leg.get_lines():  # a colour one can read off the key
        line.set_linewidth(2.5)
    fig.suptitle(
        "rt-ctrl compare: the error q_ref - q of every law on every task "
        f"(symmetric log, linear within +-{ERROR_LINEAR_COUNTS:g} counts)",
        fontsize=9, y=1.0 - 0.1 / fig_h, va="top",
    )  # fmt: skip
    fig.tight_layout(rect=(0.0, 0.0, 1.0, top))
    fig.savefig(path, dpi=90)
    plt.close(fig)
