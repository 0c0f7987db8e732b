"""The one CSV writer of rt-ctrl: every table a command writes goes through here.

A header row of column names (units in the names: ``t_s``, ``u_nm``), then one row
a record. Cells are written as a person and a program read them back:

* floats (Python's or numpy's) with ``repr`` of the Python float, so they read back
  bit for bit: ``0.1``, ``-3.5e-05``, ``nan``, ``inf`` (never ``np.float64(0.1)``);
* integers (numpy's too) in decimal, booleans as ``true``/``false``, None empty;
* text quoted where CSV needs it (the csv module's minimal quoting).

The file is written through :func:`rt_ctrl.files.atomic_output` (a private
temporary renamed over the target; a symbolic link there is refused), and can be
written a chunk of columns at a time (:meth:`CsvTable.columns`), so an export of
hours of ticks needs the memory of one chunk.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Mapping, Sequence
from contextlib import AbstractContextManager
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import numpy as np

from rt_ctrl.files import atomic_output

#: rows formatted at once by :meth:`CsvTable.columns`
ROWS_AT_ONCE = 4096


def cell(v: Any) -> str:
    """One value as its CSV text (see the module docstring)."""
    if v is None:
        return ""
    if isinstance(v, bool | np.bool_):
        return "true" if v else "false"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        return repr(float(v))
    return str(v)


def _column_cells(col: Any) -> list[str]:
    """A column (a numpy array or a sequence) as its cells; whole arrays at numpy's speed."""
    if isinstance(col, np.ndarray):
        if col.dtype.kind == "f":
            return [repr(x) for x in col.astype(np.float64).tolist()]
        if col.dtype.kind in "iu":
            return [str(x) for x in col.tolist()]
        if col.dtype.kind == "b":
            return ["true" if x else "false" for x in col.tolist()]
        col = col.tolist()
    return [cell(x) for x in col]


class CsvTable(AbstractContextManager["CsvTable"]):
    """A CSV file being written: ``with CsvTable(path, names) as t: t.columns([...])``.

    The file appears at ``path`` only when the block ends without an exception."""

    def __init__(self, path: str | Path, names: Sequence[str], what: str = "--csv") -> None:
        self.path = Path(path)
        self.names = list(names)
        self.rows = 0
        self._cm = atomic_output(self.path, what)
        self._fh: IO[str] | None = None
        self._w: Any = None

    def __enter__(self) -> CsvTable:
        self._fh = self._cm.__enter__()
        self._w = csv.writer(self._fh, lineterminator="\n")
        self._w.writerow(self.names)
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> bool | None:
        return self._cm.__exit__(exc_type, exc, tb)

    def columns(self, cols: Sequence[Any]) -> None:
        """A chunk of rows given as columns, one per name, all of one length.

        Formatted :data:`ROWS_AT_ONCE` rows at a time: the text of a row takes ten
        times the memory of its numbers."""
        if len(cols) != len(self.names):
            raise ValueError(f"expected {len(self.names)} columns, got {len(cols)}")
        n = len(cols[0]) if cols else 0
        if any(len(c) != n for c in cols):
            raise ValueError("columns of different lengths")
        for i in range(0, n, ROWS_AT_ONCE):
            cells = [_column_cells(c[i : i + ROWS_AT_ONCE]) for c in cols]
            self._w.writerows(zip(*cells, strict=True))
        self.rows += n

    def row(self, values: Sequence[Any]) -> None:
        self._w.writerow([cell(v) for v in values])
        self.rows += 1

    def records(self, rows: Iterable[Mapping[str, Any]]) -> None:
        """Rows as mappings by column name (a missing key is an empty cell)."""
        for r in rows:
            self.row([r.get(n) for n in self.names])


def write_columns(
    path: str | Path, names: Sequence[str], cols: Sequence[Any], what: str = "--csv"
) -> int:
    """A whole table from its columns; returns the rows written."""
    with CsvTable(path, names, what) as t:
        t.columns(cols)
    return t.rows


def write_records(
    path: str | Path,
    rows: Sequence[Mapping[str, Any]],
    what: str = "--csv",
    skip: Iterable[str] = (),
) -> int:
    """A table of mappings (the first row's keys are the columns, minus ``skip``)."""
    names = [k for k in rows[0] if k not in set(skip)] if rows else []
    with CsvTable(path, names, what) as t:
        t.records(rows)
    return t.rows


def write_ticks(
    path: str | Path, names: Sequence[str], chunks: Iterable[np.ndarray], what: str = "--csv"
) -> int:
    """Structured arrays (a record's ticks, one chunk at a time), the fields ``names``."""
    with CsvTable(path, names, what) as t:
        for ch in chunks:
            t.columns([ch[n] for n in names])
    return t.rows
