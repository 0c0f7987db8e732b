"""Two runs' ``--log`` CSV files compared tick for tick (the cross-process determinism tests)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def assert_same_ticks(a: Path, b: Path, ticks: int) -> None:
    """Both logs have ``ticks`` rows and the same counts and torques, bit for bit."""
    x = np.genfromtxt(a, delimiter=",", names=True)
    y = np.genfromtxt(b, delimiter=",", names=True)
    assert len(x) == len(y) == ticks
    np.testing.assert_array_equal(x["counts"], y["counts"])
    np.testing.assert_array_equal(x["u_nm"], y["u_nm"])
