"""The benchmark's three cases (benchmarks/ab_speed.py: rest, moving, stack), shortened,
bit for bit as before the per-tick work was cut (issue 22, the faster scalar loop).

Each digest covers every recorded tick's fields but the wall-clock ones (wall_s, late_s,
run_s) and the run's summary (its result keys of 45b456c, SUMMARY_KEYS): a cheaper tick
must give the same counts, torques, law signals, verdicts and summary, to the last bit.
The digests were
measured at main 45b456c, before that work; the same digests with the plant's pure path
(RT_CTRL_KERNEL=python) show that they do not depend on the compiled kernel.
"""

from __future__ import annotations

import hashlib
import json

import pytest

from rt_ctrl.app import run_config
from rt_ctrl.config import load_config

#: the fields of the ticks that depend on the machine's speed
WALL_FIELDS = ("wall_s", "late_s", "run_s")
#: the summary's keys at 45b456c but the wall-clock ones (wall_s, realtime_factor): keys
#: added later (such as paced) are not results of these runs
SUMMARY_KEYS = (
    "ticks", "duration_s", "final_error_rad", "final_error_counts", "steady_error_counts",
    "peak_error_rad", "peak_error_counts", "settle_band_counts", "settling_time_s",
    "settling_after_ref_s", "final_ptp_counts", "rest_torque_nm", "torque_sign_changes",
    "hunting", "hunting_period_s", "hunting_ptp_rad", "tracking_rms_rad", "stick_fraction",
    "reversal_spike_rad", "peak_torque_nm", "energy_nm2s", "late_ticks", "missed_ticks",
    "skipped_periods", "max_late_us", "p99_late_us", "bad_samples", "rejected_samples",
    "lost_record_rows", "record_error", "fault", "fault_reason", "lost", "record_file",
)  # fmt: skip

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

#: measured at 45b456c (digest() below on each case, with 45b456c's package tree)
DIGESTS = {
    "rest": "9b376c8199d5d8aafe631fa87c3ed8d1",
    "moving": "7a00a898aaa518250c2858ae5eb25ef4",
    "stack": "ef62826111d992da08298eb90151acd2",
    "noise, lag, asymmetric": "d7d15725e3962aca79f76df01b6d5a5f",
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
    summary = {k: res.summary[k] for k in SUMMARY_KEYS}
    h.update(json.dumps(summary, sort_keys=True, default=repr).encode())
    return h.hexdigest()[:32]


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_benchmark_cases_are_bit_identical_to_before(case: str) -> None:
    assert digest(CASES[case]) == DIGESTS[case]


def test_the_digests_tell_the_cases_apart() -> None:
    assert len(set(DIGESTS.values())) == len(CASES)
