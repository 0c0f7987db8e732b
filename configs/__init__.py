"""Example run configurations and the virtual drive's EDS, shipped as package data.

Read them with :func:`rt_ctrl.configs.path` (``importlib.resources``), so they are
found from a wheel as from a clone.
"""

from __future__ import annotations

from importlib import resources
from importlib.abc import Traversable


def path(name: str) -> Traversable:
    """The packaged file ``name`` (``default.yaml``, ``hil.yaml``, ``drive.eds``, ...)."""
    return resources.files(__name__) / name


def names() -> list[str]:
    """The packaged configuration files, sorted."""
    return sorted(p.name for p in resources.files(__name__).iterdir() if p.name.endswith(".yaml"))
