"""The Stribeck plant's float kernel (sim_plant/stribeck_substeps.py, what the compiled tick
runs) against the pure path, bit for bit: the substeps on random states, the stick test,
whole runs tick for tick; and when it is chosen. tests/test_native.py runs this file
compiled too, where the kernel is C arithmetic."""

from __future__ import annotations

import numpy as np
import pytest

from rt_ctrl.app import run_config
from rt_ctrl.config import load_config
from rt_ctrl.friction.law import FrictionSet
from rt_ctrl.friction.lugre import LuGre
from rt_ctrl.friction.stribeck import TABLE_4_1, Stribeck, StribeckBranch
from rt_ctrl.sim_plant import kernel, stribeck_substeps
from rt_ctrl.sim_plant.moreau import integrate
from rt_ctrl.sim_plant.stribeck_substeps import StribeckSubsteps

ODD = Stribeck(
    StribeckBranch(fs_nm=0.6, fc_nm=0.4, vs_rad_s=0.05, beta=0.7, b_nms_rad=0.08),
    StribeckBranch(fs_nm=0.5, fc_nm=0.38, vs_rad_s=0.09, beta=1.6, b_nms_rad=0.07),
)
LAWS = {"table": TABLE_4_1, "scaled": TABLE_4_1.scaled(1.3),
        "mean": TABLE_4_1.select(FrictionSet.MEAN), "beta != 1": ODD}  # fmt: skip


def _bits(x: tuple[float, ...]) -> bytes:
    return np.array(x, dtype=np.float64).tobytes()


@pytest.mark.parametrize("name", list(LAWS))
def test_the_substeps_are_the_pure_ones_bit_for_bit(name: str) -> None:
    law = LAWS[name]
    sub = StribeckSubsteps(law)
    rng = np.random.default_rng(len(name) + 11)
    slipped = 0
    for _ in range(3000):
        q, v = float(rng.normal(0.0, 0.5)), float(rng.choice([0.0, rng.normal(0.0, 0.3)]))
        tau, c = float(rng.normal(0.0, 0.8)), float(rng.normal(0.0, 1.2))
        n = int(rng.choice([1, 8, 16]))
        h = 1e-3 / n
        lag = float(rng.choice([0.0, 0.002]))
        want = integrate(q, v, tau, c, h, n, law, 0.026, lag)
        got = sub.integrate(q, v, tau, c, h, n, 0.026, lag)
        assert _bits(got) == _bits(want), (q, v, tau, c, n, lag)
        slipped += want[1] != 0.0
    assert slipped > 500  # the slip solve ran, not only the stick branch


@pytest.mark.parametrize("name", list(LAWS))
def test_the_stick_test_is_the_laws(name: str) -> None:
    law = LAWS[name]
    sub = StribeckSubsteps(law)
    edges = [law.fs_pos_nm, -law.fs_neg_nm]
    torques = [*edges, *(np.nextafter(e, s) for e in edges for s in (-9.0, 9.0)), 0.0, 2.0, -2.0]
    for t in torques:
        assert sub.sticks(float(t)) is bool(law.sticks(float(t))), t


def test_chosen_only_compiled_for_the_stribeck_law_under_auto(monkeypatch) -> None:
    lugre = LuGre.from_model(TABLE_4_1.positive, TABLE_4_1.negative)
    monkeypatch.setenv(kernel.KERNEL_ENV, "auto")
    if stribeck_substeps.COMPILED:
        assert isinstance(kernel.substeps_for(TABLE_4_1), StribeckSubsteps)
    else:  # interpreted it is slower than the pure path and numba's kernel
        assert kernel.substeps_for(TABLE_4_1) is None
    assert kernel.substeps_for(lugre) is None
    for other in ("python", "numba"):
        monkeypatch.setenv(kernel.KERNEL_ENV, other)
        assert kernel.substeps_for(TABLE_4_1) is None


CASES = {
    "default": [],
    "sine": ["reference.kind=sine", "reference.amplitude_rad=0.5", "reference.frequency_hz=0.2"],
    "lag, noise, asymmetric beta": [
        "plant.torque_lag_s=0.002", "plant.noise_counts=0.7", "plant.seed=7",
        "model.positive.beta=0.7", "model.negative.beta=1.6", "plant.friction_set=asymmetric",
    ],
}  # fmt: skip


@pytest.mark.parametrize("name", list(CASES))
def test_a_run_on_the_float_kernel_is_the_pure_run_tick_for_tick(monkeypatch, name) -> None:
    over = [*CASES[name], "loop.duration_s=5"]
    monkeypatch.setenv(kernel.KERNEL_ENV, "python")
    pure = run_config(load_config(None, over))
    monkeypatch.setenv(kernel.KERNEL_ENV, "auto")
    chosen: list[StribeckSubsteps] = []

    def forced(law):  # the float kernel whether or not this process runs compiled
        if type(law) is not Stribeck:
            return None
        chosen.append(StribeckSubsteps(law))
        return chosen[-1]

    monkeypatch.setattr(kernel, "substeps_for", forced)
    fast = run_config(load_config(None, over))
    assert chosen, "the plant did not take the float kernel"
    a, b = pure.log.ticks, fast.log.ticks
    assert len(a) == len(b) == 5000
    for field in ("counts", "q_rad", "u_nm", "torque_actual_nm"):  # not the wall-clock ones
        assert a[field].tobytes() == b[field].tobytes(), field
    assert np.count_nonzero(np.diff(a["counts"])) > 50  # the arm moved
