"""Checks of command-line input, done before any work: numbers, option ranges, output paths.

Every command of ``rt-ctrl`` and ``sim-plant`` parses with :class:`Parser`, so

* a usage error is one line (``<prog>: error: <problem> (see <prog> --help)``), exit 2;
* ``type=float`` options read numbers as the configuration does (``5e-5``, ``1e3``)
  and refuse NaN and infinities; ``type=int`` options accept an integral ``1e3``;
* :func:`check_options` bounds the options that size work or memory (:data:`LIMITS`)
  and checks every output path (:data:`OUTPUT_OPTIONS`) before the run, so a
  finished run's summary is never lost to a path that cannot be written.

A refusal raises :class:`~rt_ctrl.errors.ConfigError` naming the option.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import tempfile
from pathlib import Path
from typing import Any, NoReturn

from rt_ctrl.config.reader import parse_number, show
from rt_ctrl.errors import ConfigError

#: Values a sweep or bifurcation diagram computes at most: a figure needs a few hundred,
#: and every value is a full set computation or simulation (its state is held in memory).
MAX_STEPS = 10_000
#: Start positions of a bifurcation diagram at most (each multiplies the cases).
MAX_STARTS = 100
#: Simulated time of one bifurcation case at most [s]: 1e5 s at the default step is
#: 8e7 steps a case, hours of wall time.
MAX_SIM_TIME_S = 1e5
#: Time steps of one bifurcation case at most: (transient + record) / step (the
#: default is 64 000); beyond it a tiny --step never finishes.
MAX_CASE_STEPS = 1e9
#: Worker processes at most.
MAX_WORKERS = 256


def _finite_float(text: str) -> float:
    try:
        value = parse_number(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a finite number, got {show(text)}") from None
    if isinstance(value, int):
        if abs(value) > 1e300:
            raise argparse.ArgumentTypeError(f"expected a finite number, got {show(text)}")
        value = float(value)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {show(text)}")
    return value


def _integer(text: str) -> int:
    try:
        value = parse_number(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {show(text)}") from None
    if isinstance(value, float):
        if not (math.isfinite(value) and value.is_integer() and abs(value) <= 2**53):
            raise argparse.ArgumentTypeError(f"expected an integer, got {show(text)}")
        value = int(value)
    return value


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors and the configuration's reading of numbers.

    ``type=float`` and ``type=int`` are looked up in the parser's type registry,
    so registering them here changes every option of every subcommand at once.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.register("type", float, _finite_float)
        self.register("type", int, _integer)
        # argparse takes "-2E+4" for an option unless it looks like a negative number;
        # its own pattern (-1, -.5) knows no exponent (a private attribute, 3.11-3.12)
        self._negative_number_matcher = re.compile(r"^-(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?$")

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} -h)\n")


# --------------------------------------------------------------------------- option ranges

#: The "file" of an option's error: ``command line: --steps: expected ...``.
CMDLINE = "command line"

#: option dest -> (flag, minimum, maximum, why); None = unbounded on that side.
LIMITS: dict[str, tuple[str, float | None, float | None, str]] = {
    "duration": ("--duration", 0.0, None, "a time"),
    "steps": ("--steps", 1, MAX_STEPS, "every value is a full computation, held in memory"),
    "step": ("--step", 0.0, None, "a time step"),
    "transient": ("--transient", 0.0, MAX_SIM_TIME_S, "simulated seconds per case"),
    "record": ("--record", 0.0, MAX_SIM_TIME_S, "simulated seconds per case"),
    "workers": ("--workers", 1, MAX_WORKERS, "processes"),
    "settle_band_counts": ("--settle-band-counts", 0.0, None, "a band in counts"),
    "rt_priority": ("--rt-priority", 0, 99, "SCHED_FIFO priorities are 1..99"),
    "latency": ("--latency", 0.0, 60.0, "seconds of measurement"),
}
#: options that must be strictly above their minimum
STRICT_MIN = {"duration", "step", "record"}


def _check_limits(args: argparse.Namespace) -> None:
    for dest, (flag, lo, hi, why) in LIMITS.items():
        value = getattr(args, dest, None)
        if value is None:
            continue
        strict = dest in STRICT_MIN
        low_bad = lo is not None and (value <= lo if strict else value < lo)
        if low_bad or (hi is not None and value > hi):
            parts = [f"{'>' if strict else '>='} {lo:g}"] if lo is not None else []
            parts += [f"<= {hi:g}"] if hi is not None else []
            raise ConfigError(
                CMDLINE, flag, f"expected {' and '.join(parts)} ({why}), got {show(value)}"
            )
    q0 = getattr(args, "q0", None)
    if isinstance(q0, list) and len(q0) > MAX_STARTS:  # (simulate takes one float)
        raise ConfigError(CMDLINE, "--q0", f"expected at most {MAX_STARTS} starts, got {len(q0)}")
    step, transient, record = (getattr(args, k, None) for k in ("step", "transient", "record"))
    if step and transient is not None and record is not None:
        n = (transient + record) / step
        if n > MAX_CASE_STEPS:
            raise ConfigError(
                CMDLINE,
                "--step",
                f"expected (--transient + --record) / --step <= {MAX_CASE_STEPS:g} steps a case, "
                f"got {n:.3g}",
            )
    start, stop, steps = (getattr(args, k, None) for k in ("start", "stop", "steps"))
    if start is not None and stop is not None and (steps or 2) > 1 and not start < stop:
        raise ConfigError(
            CMDLINE, "--from/--to", f"expected --from A < --to B, got A = {start:g}, B = {stop:g}"
        )


# --------------------------------------------------------------------------- output paths

#: option dest -> (flag, kind): "image" (a figure format by its extension), "file", "dir".
OUTPUT_OPTIONS: dict[str, tuple[str, str]] = {
    "log": ("--log", "file"),
    "record_path": ("--record", "file"),
    "can_log": ("--can-log", "file"),
    "csv": ("--csv", "file"),
    "mf4": ("--mf4", "file"),
    "plot": ("--plot", "image"),
    "png": ("--png", "image"),
    "paths_file": ("--paths-file", "file"),
    "status_file": ("--status-file", "file"),
    "link_dir": ("--link-dir", "dir"),
    "record_dir": ("--record-dir", "dir"),
}


def image_formats() -> set[str]:
    """File extensions matplotlib can write (png, pdf, svg, ...)."""
    from matplotlib.backend_bases import FigureCanvasBase

    return set(FigureCanvasBase.get_supported_filetypes())


def _writable_dir(d: Path) -> bool:
    return d.is_dir() and os.access(d, os.W_OK | os.X_OK)


#: outputs made new while a run writes them: one that exists is refused without --force
NEW_FILE_OPTIONS = frozenset({"record_path", "can_log"})


def check_output_path(path: str, flag: str, kind: str = "file", replace: bool = True) -> None:
    """Refuse ``path`` unless a run can write it.

    file, image: not a directory or a symbolic link (a planted link must never
    redirect a write), in an existing directory where a file can be created (the
    outputs are written through a private temporary renamed over them, rt_ctrl.files);
    ``replace=False`` (``--record``, ``--can-log`` without ``--force``): not there yet.
    An image needs an extension matplotlib writes (else ``--plot DIR`` would write
    DIR.png). dir: created if missing (as ``sim-plant serve`` would).
    """
    where = f"{flag} {show(path)}"
    if not path or "\0" in path:
        raise ConfigError(CMDLINE, where, "expected a path")
    p = Path(path)
    if kind == "dir":
        if p.is_symlink():
            raise ConfigError(CMDLINE, where, "is a symbolic link: refused (give the real path)")
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(CMDLINE, where, f"cannot create it: {exc.strerror}") from None
        if not _writable_dir(p):
            raise ConfigError(CMDLINE, where, "expected a writable directory")
        return
    if p.is_symlink():
        raise ConfigError(CMDLINE, where, "is a symbolic link: refused (write to a real path)")
    if p.is_dir() or path.endswith(os.sep):
        raise ConfigError(CMDLINE, where, "expected a file name, got a directory")
    if not p.parent.is_dir():
        raise ConfigError(CMDLINE, where, f"directory {show(str(p.parent))} does not exist")
    if kind == "image":
        ext = p.suffix.lower().lstrip(".")
        formats = image_formats()
        if ext not in formats:
            raise ConfigError(
                CMDLINE,
                where,
                f"expected a file ending in one of .{', .'.join(sorted(formats))}, "
                f"got {show(p.suffix) if p.suffix else 'no extension'}",
            )
    if p.exists() and not p.is_file():
        return  # /dev/null, /dev/stdout: written as they are (opening a FIFO could block)
    if p.exists() and not replace:
        raise ConfigError(
            CMDLINE, where, "exists already (give --force to replace it, or --record-dir DIR)"
        )
    try:  # the directory must take a new file: the output's private temporary
        fd, probe = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".probe", dir=p.parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ConfigError(CMDLINE, where, f"cannot write: {exc.strerror or exc}") from None


def check_options(args: argparse.Namespace) -> None:
    """Every bounded option and every output path of ``args`` (raises ConfigError)."""
    _check_limits(args)
    for dest, (flag, kind) in OUTPUT_OPTIONS.items():
        value = getattr(args, dest, None)
        if value is not None:
            replace = dest not in NEW_FILE_OPTIONS or bool(getattr(args, "force", False))
            check_output_path(value, flag, kind, replace)


# --------------------------------------------------------------------------- stdout


def quiet_broken_pipe() -> None:
    """After a BrokenPipeError on stdout (``| head``): point stdout at devnull so the
    interpreter's final flush cannot raise again (the recipe of Python's signal docs)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout closed or not a real file: nothing to redirect
        pass


def parse_or_exit(parser: argparse.ArgumentParser, argv: list[str] | None) -> argparse.Namespace:
    """``parser.parse_args(argv)``, where what an option prints and exits on (``--help``,
    ``--print-completion``, ``--version``) meeting a closed stdout (``| head -1``) ends
    quietly with status 141 instead of a traceback."""
    try:
        return parser.parse_args(argv)
    except BrokenPipeError:
        quiet_broken_pipe()
        raise SystemExit(141) from None
