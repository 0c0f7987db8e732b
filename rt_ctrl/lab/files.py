"""The lab's files (the CAN script, the udev rule, the systemd unit, docs/lab.md) from an
installed rt-ctrl: ``rt-ctrl lab-files --out DIR``.

``doctor``'s fixes name them as ``tools/...`` and ``docs/lab.md``; a clone has them
there, and the wheel installs them as data files under ``<prefix>/share/rt-ctrl``
(pyproject.toml), from where this copies them into ``DIR/tools`` and ``DIR/docs``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from rt_ctrl.errors import ConfigError

#: the lab files, as the repository and the fixes name them
LAB_FILES = (
    "tools/can-up.sh",
    "tools/99-rt-ctrl.rules",
    "tools/rt-ctrl.service",
    "tools/README.md",
    "docs/lab.md",
)
_EXECUTABLE = frozenset({"tools/can-up.sh"})


def source_dir() -> Path:
    """Where this installation keeps them: the clone rt_ctrl runs from, else the data
    files of the installed wheel (``sys.prefix/share/rt-ctrl``)."""
    clone = Path(__file__).resolve().parents[2]
    if all((clone / name).is_file() for name in LAB_FILES):
        return clone
    return Path(sys.prefix) / "share" / "rt-ctrl"


def write_lab_files(out: str | Path, force: bool = False) -> list[Path]:
    """Copy :data:`LAB_FILES` into ``out`` (its ``tools/`` and ``docs/``); return the paths.

    An existing file is refused (ConfigError naming it) unless ``force``; a symlink in
    its place is never followed. Raises ConfigError when this installation has none."""
    src = source_dir()
    missing = [n for n in LAB_FILES if not (src / n).is_file()]
    if missing:
        raise ConfigError(
            "rt-ctrl lab-files", "(installation)",
            f"expected the lab files under {src}, missing {', '.join(missing)}",
        )  # fmt: skip
    root = Path(out)
    written = []
    for name in LAB_FILES:
        dest = root / name
        dest.parent.mkdir(parents=True, exist_ok=True)
        flags = os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW | (os.O_TRUNC if force else os.O_EXCL)
        mode = 0o755 if name in _EXECUTABLE else 0o644
        try:
            fd = os.open(dest, flags, mode)
        except FileExistsError:
            raise ConfigError(
                "rt-ctrl lab-files", str(dest), "exists: expected a new file (--force replaces it)"
            ) from None
        except OSError as exc:
            raise ConfigError("rt-ctrl lab-files", str(dest), exc.strerror or str(exc)) from None
        with os.fdopen(fd, "wb") as fh:
            fh.write((src / name).read_bytes())
        written.append(dest)
    return written
