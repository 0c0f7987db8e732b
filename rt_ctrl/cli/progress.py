"""Progress of the long commands: a tqdm bar with an ETA on a terminal, one line otherwise.

The library's long loops (:func:`rt_ctrl.sim_plant.continuous.simulate`,
:func:`rt_ctrl.sim_plant.exact.simulate`) never print: they take a callback
``progress(done, total)`` and call it now and then. :class:`ProgressBar` is that
callback for the CLI. When its stream is a terminal it draws a tqdm bar (percent,
rate, elapsed and remaining time) rewritten in place with carriage returns; when it
is a file or a pipe (a log, CI, ``2> run.log``) it writes nothing while the work
runs and one plain line when it ends, so a log file gets a line, not thousands of
carriage-return updates.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from types import TracebackType
from typing import IO

from tqdm import tqdm

#: redraws of the bar at most this often [s] (tqdm's own rate limit)
MIN_REDRAW_S = 0.2
#: size assumed for a terminal that does not report its own [columns, lines]
FALLBACK_SIZE = (80, 24)


def is_terminal(stream: IO[str]) -> bool:
    """True when ``stream`` is an interactive terminal (a bar may be drawn on it)."""
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty and isatty())
    except (OSError, ValueError):  # closed or detached: certainly not a terminal to draw on
        return False


def _has_size(stream: IO[str]) -> bool:
    """True when the terminal reports its size (columns and lines)."""
    try:
        size = os.get_terminal_size(stream.fileno())
    except (AttributeError, OSError, ValueError):
        return False
    return size.columns > 0 and size.lines > 0


class ProgressBar:
    """``progress(done, total)`` for a library loop; a context manager that closes it.

    ``desc`` names the work ("simulating 60 cases"), ``unit`` what ``done`` counts
    ("step", "case", "run"). ``stream`` defaults to sys.stderr at construction.
    """

    def __init__(
        self, desc: str, total: int, unit: str = "it", stream: IO[str] | None = None
    ) -> None:
        self.desc = desc
        self.unit = unit
        self.total = int(total)
        self.done = 0
        self.stream = sys.stderr if stream is None else stream
        self.terminal = is_terminal(self.stream)
        self._t0 = time.perf_counter()
        self._closed = False
        self._bar: tqdm | None = None
        if self.terminal:
            sized = _has_size(self.stream)
            self._bar = tqdm(
                total=self.total,
                desc=desc,
                unit=unit,
                file=self.stream,
                mininterval=MIN_REDRAW_S,
                # follow a resized window; a terminal that reports no size (a bare pty,
                # some serial consoles) gets a fixed one: with 0 rows tqdm draws nothing
                dynamic_ncols=sized,
                ncols=None if sized else FALLBACK_SIZE[0],
                nrows=None if sized else FALLBACK_SIZE[1],
                leave=True,
            )

    def __call__(self, done: int, total: int | None = None) -> None:
        """``done`` of ``total`` units finished (absolute, not an increment)."""
        if total is not None and int(total) != self.total:
            self.total = int(total)
            if self._bar is not None:
                self._bar.total = self.total
        done = int(done)
        if self._bar is not None and done > self.done:
            self._bar.update(done - self.done)
        self.done = max(self.done, done)

    def close(self) -> None:
        """End the bar (terminal) or write the one line (file, pipe); safe twice."""
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
            return
        wall = time.perf_counter() - self._t0
        how = "done" if self.done >= self.total else "stopped"
        self.stream.write(
            f"{self.desc}: {how}, {self.done}/{self.total} {self.unit}s in {wall:.1f} s\n"
        )
        self.stream.flush()

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class LazyProgressBar:
    """A :class:`ProgressBar` made at the first ``progress`` call, not before: work that is
    refused or fails before it starts leaves no bar and no line. A context manager."""

    def __init__(self, desc: str, total: int, unit: str = "it") -> None:
        self._args = (desc, total, unit)
        self.bar: ProgressBar | None = None

    def __call__(self, done: int, total: int | None = None) -> None:
        if self.bar is None:
            self.bar = ProgressBar(*self._args)
        self.bar(done, total)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()

    def __enter__(self) -> LazyProgressBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def progress_arg(p: argparse.ArgumentParser) -> None:
    """``--no-progress`` (into ``args.no_progress``) for a command that may show a bar."""
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress on stderr (otherwise a bar with an ETA on a terminal, one line at "
        "the end into a file or pipe)",
    )


#: a record file of this size or more shows its progress [bytes]: about 20 minutes of
#: ticks at 1 kHz, a few seconds of reading
FILE_PROGRESS_MIN_BYTES = 32 << 20


class _FileProgress(LazyProgressBar):
    """Progress through a file in MiB, for ``progress(bytes done, bytes in all)``."""

    def __call__(self, done: int, total: int | None = None) -> None:
        super().__call__(_mib(done), None if total is None else max(1, _mib(total)))


def _mib(n: int) -> int:
    return -(-n // (1 << 20))  # rounded up: a whole file read is all of its MiBs


def file_progress(
    path: str | os.PathLike[str], desc: str, show: bool = True
) -> contextlib.AbstractContextManager[LazyProgressBar | None]:
    """A bar through the file at ``path`` (long records only: :data:`FILE_PROGRESS_MIN_BYTES`),
    or nothing; the callback takes bytes."""
    try:
        size = os.stat(path).st_size
    except OSError:
        size = 0
    if not show or size < FILE_PROGRESS_MIN_BYTES:
        return contextlib.nullcontext()
    return _FileProgress(f"{desc} {os.path.basename(path)}", max(1, _mib(size)), "MiB")
