"""The benchmark's three cases (benchmarks/ab_speed.py: rest, moving, stack), shortened,
bit for bit as before the per-tick work was cut (issue 22, the faster scalar loop).

Each digest covers every recorded tick's fields but the wall-clock ones (wall_s, late_s,
run_s) and the run's summary but its wall-clock keys: a cheaper tick must give the same
counts, torques, law signals, verdicts and summary, to the last bit. The digests were
measured at main 45b456c, before that work; the same digests with the plant's pure path
(RT_CTRL_KERNEL=python) show that they do not depend on the compiled kernel.
"""

from __future__ import annotations

import hashlib
import json

import pytest

from rt_ctrl.app import run_config
from rt_ctrl.config import load_config

#: the fields of the ticks and keys of the summary that depend on the machine's speed
WALL_FIELDS = ("wall_s", "late_s", "run_s")
WALL_KEYS = ("wall_s", "realtime_factor")

CASES = {
    "rest": ["loop.duration_s=30"],
    "moving": [
        "reference.kind=sine", "reference.amplitude_rad=0.5", "reference.frequency_hz=0.2",
        "loop.duration_s=20",
    ],
    "stack": ["driver.kind=sim_can", "loop.duration_s=5"],
    "noise, lag, asymmetric": [
        "plant.noise_counts=0.7", "plant.torque_lag_s=0.002", "plant.friction_set=asymmetric",
        "controller.friction_set=asymmetric", "loop.duration_s=10",
    ],
}  # fmt: skip

#: measured at 45b456c (`python -c` of digest() below on each case)
DIGESTS = {
    "rest": "146130b03dbc5a001973522ceca83c5a",
    "moving": "443397d603bb6236d319a6f891658695",
    "stack": "ef6db6e825fec83c938591edef5920d6",
    "noise, lag, asymmetric": "993a94fefeee99c1cbce8dc87d1f543d",
}


def digest(overrides: list[str]) -> str:
    """sha256 of a run's ticks (the fields but the wall-clock ones) and of its summary."""
    res = run_config(load_config(None, overrides))
    ticks = res.log.ticks
    h = hashlib.sha256()
    for name in ticks.dtype.names:
        if name not in WALL_FIELDS:
            h.update(name.encode())
            h.update(ticks[name].tobytes())
    summary = {k: v for k, v in res.summary.items() if k not in WALL_KEYS}
    h.update(json.dumps(summary, sort_keys=True, default=repr).encode())
    return h.hexdigest()[:32]


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_benchmark_cases_are_bit_identical_to_before(case: str) -> None:
    assert digest(CASES[case]) == DIGESTS[case]


def test_the_digests_tell_the_cases_apart() -> None:
    assert len(set(DIGESTS.values())) == len(CASES)
