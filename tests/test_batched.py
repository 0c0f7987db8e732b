"""The batched firmware (rt_ctrl/simulation/batched.py) against the scalar loop: the same
counts and commands tick for tick, the same statistics as analyze's firmware reduction,
the same faults; what it refuses. Each on both paths: numpy (the reference) and the
compiled kernel (rt_ctrl/simulation/batch_kernel_numba.py; skipped without numba);
tests/test_batch_compiled.py compares the two paths on mixed batches."""

from __future__ import annotations

import numpy as np
import pytest

from rt_ctrl.analysis.behaviour import classify, window_stats
from rt_ctrl.app import run_config
from rt_ctrl.config import load_config
from rt_ctrl.control.safety import Fault
from rt_ctrl.errors import ConfigError, LawError
from rt_ctrl.sim_plant import kernel
from rt_ctrl.simulation import batch_plant, batched

try:
    import numba  # noqa: F401
except ImportError:  # the extra 'fast' is not installed: the numpy path only
    HAVE_NUMBA = False
else:
    HAVE_NUMBA = True

#: The batch's paths: numpy (the reference, no numba) and the compiled kernel.
PATHS = [
    "numpy",
    pytest.param("compiled", marks=pytest.mark.skipif(not HAVE_NUMBA, reason="no numba")),
]


def simulate(path: str, cfgs, **kw) -> batched.BatchResult:
    """The batch on one path; numpy is the pure one (RT_CTRL_KERNEL=python: its arms in
    numpy too, not the plant's compiled kernel)."""
    with pytest.MonkeyPatch.context() as mp:
        if path == "numpy":
            mp.setenv(kernel.KERNEL_ENV, "python")
        return batched.simulate(cfgs, path=path, **kw)


#: The default and five others: L, r, q0, friction scale (and the asymmetric set), noise.
CASES = {
    "default": [],
    "L 40 (rests in the set)": ["controller.L=40"],
    "r 1.3, L 73.5 (limit cycle)": ["controller.r=1.3", "controller.L=73.5"],
    "q0 -0.8": ["plant.q0_rad=-0.8"],
    "friction x1.3, asymmetric": ["plant.friction_scale=1.3", "plant.friction_set=asymmetric"],
    "noise 0.7 counts, seed 7": ["plant.noise_counts=0.7", "plant.seed=7"],
}


@pytest.fixture(scope="module")
def cfgs():
    return [load_config(None, [*o, "loop.duration_s=20"]) for o in CASES.values()]


@pytest.fixture(scope="module")
def scalar(cfgs):
    """rt-ctrl run of each case (once for both paths)."""
    return [run_config(c) for c in cfgs]


@pytest.fixture(scope="module", params=PATHS)
def runs(request, cfgs):
    return cfgs, simulate(request.param, cfgs, keep=True, transient_s=10.0)


@pytest.mark.parametrize("i", range(len(CASES)), ids=list(CASES))
def test_the_same_counts_and_commands_as_the_scalar_loop_tick_for_tick(runs, scalar, i) -> None:
    cfgs, b = runs
    res = scalar[i]
    ticks = res.log.ticks
    assert res.fault == Fault.NONE and b.fault[i] == 0
    assert len(ticks) == b.ticks == 20000
    np.testing.assert_array_equal(ticks["counts"], b.counts[:, i])
    # bit for bit: the same operations in the same order
    assert ticks["q_rad"].tobytes() == b.q_rad[:, i].tobytes()
    assert ticks["u_nm"].tobytes() == b.u_nm[:, i].tobytes()
    # the statistics of analyze's firmware reduction (analyze_common.firmware_run) of the log
    t = ticks["t_s"]
    stuck = np.concatenate([[False], np.diff(ticks["counts"]) == 0])
    st = window_stats(t, ticks["q_rad"] - ticks["q_ref_rad"], stuck, 10.0)
    for name in ("q_rad", "amp_first_half_rad", "amp_second_half_rad", "crossings", "period_s",
                 "stick_fraction", "rest_at_end"):  # fmt: skip
        a, r = np.ravel(getattr(b.stats, name))[i], np.ravel(getattr(st, name))[0]
        if np.isnan(float(r)):
            assert np.isnan(float(a)), name
        else:
            assert a == pytest.approx(r, rel=1e-12, abs=1e-15), name
    rpc = 2.0 * np.pi / cfgs[i].encoder.counts_per_rev
    assert classify(b.stats, rpc)[i] == classify(st, rpc)[()]


@pytest.mark.parametrize("path", PATHS)
def test_a_fault_ends_the_run_at_the_same_tick(path) -> None:
    over = ["controller.soft_limit_rad=0.6", "plant.q0_rad=0.5", "controller.r=1.8",
            "controller.L=73.5", "loop.duration_s=5"]  # fmt: skip
    cfg = load_config(None, over)
    res = run_config(cfg)
    b = simulate(path, [cfg, load_config(None, ["loop.duration_s=5"])], keep=True)
    assert res.fault == Fault.SOFT_LIMIT and b.fault[0] == Fault.SOFT_LIMIT and b.fault[1] == 0
    assert b.fault_tick[0] == len(res.log.ticks) - 1
    n = len(res.log.ticks)
    np.testing.assert_array_equal(res.log.ticks["counts"], b.counts[:n, 0])


def test_what_it_cannot_step_is_refused() -> None:
    with pytest.raises(ValueError, match="path: expected auto, numpy or compiled"):
        batched.simulate([load_config(None, ["loop.duration_s=0.01"])], path="fastest")
    with pytest.raises(LawError, match="pd_fc_rest"):
        batched.simulate([load_config(None, ["controller.law=pd_fc_rest"])])
    with pytest.raises(LawError, match="coulomb"):
        batched.simulate([load_config(None, ["plant.friction_law=coulomb"])])
    with pytest.raises(ConfigError, match="the same values for every run"):
        batched.simulate(
            [load_config(None, ["loop.duration_s=1"]), load_config(None, ["loop.duration_s=2"])]
        )


def _laws():
    from rt_ctrl.friction.law import FrictionSet
    from rt_ctrl.friction.stribeck import TABLE_4_1, Stribeck, StribeckBranch

    odd = Stribeck(
        StribeckBranch(fs_nm=0.6, fc_nm=0.4, vs_rad_s=0.05, beta=0.7, b_nms_rad=0.08),
        StribeckBranch(fs_nm=0.5, fc_nm=0.38, vs_rad_s=0.09, beta=1.6, b_nms_rad=0.07),
    )
    return [TABLE_4_1, TABLE_4_1.scaled(1.3), TABLE_4_1.select(FrictionSet.MEAN), odd]


@pytest.mark.parametrize("which", [0, 1, 2, 3], ids=["table", "scaled", "mean", "beta != 1"])
def test_the_array_slip_solve_gives_the_scalar_solve_bit_for_bit(which) -> None:
    law = _laws()[which]
    rng = np.random.default_rng(which)
    n = 4000
    positive = rng.random(n) < 0.5
    fs = np.where(positive, law.fs_pos_nm, law.fs_neg_nm)
    pabs = fs * (1.0 + rng.exponential(0.5, n)) + 1e-12
    j_h = rng.choice([0.026 / 1.25e-4, 0.026 / 1e-3, 0.05 / 1e-4], n)
    solve = batch_plant._SlipSolve([law] * n)
    rows = np.arange(n)
    got = solve(pabs, j_h, positive, rows)
    want = np.array(
        [law.slip_speed(p, j, bool(s)) for p, j, s in zip(pabs, j_h, positive, strict=True)]
    )
    assert got.tobytes() == want.tobytes()


@pytest.mark.parametrize("path", PATHS)
def test_a_batch_beyond_the_scalar_slip_rows_agrees_tick_for_tick(path) -> None:
    """Enough moving runs that the slip solve takes numpy's path (on the numpy path)."""
    over = ["controller.r=1.3", "controller.L=73.5", "loop.duration_s=2"]
    cfgs = [load_config(None, [*over, f"plant.q0_rad={q:.3f}"]) for q in np.linspace(-0.8, 0.8, 40)]
    assert len(cfgs) > batch_plant._SCALAR_ROWS
    b = simulate(path, cfgs, keep=True)
    for i in (0, 17, 39):
        ticks = run_config(cfgs[i]).log.ticks
        np.testing.assert_array_equal(ticks["counts"], b.counts[:, i])
        assert ticks["u_nm"].tobytes() == b.u_nm[:, i].tobytes()


def test_without_numba_the_batch_takes_the_numpy_path(monkeypatch) -> None:
    import sys

    from rt_ctrl.simulation import batch_compiled

    cfgs = [load_config(None, ["loop.duration_s=0.2", f"plant.q0_rad={q}"]) for q in (0.3, 0.6)]
    want = simulate("numpy", cfgs, keep=True)
    monkeypatch.setattr(kernel, "_built", False)
    monkeypatch.setattr(kernel, "_compiled", None)
    monkeypatch.setitem(sys.modules, "rt_ctrl.sim_plant.kernel_numba", None)  # import fails
    monkeypatch.setenv(kernel.KERNEL_ENV, "auto")
    assert batch_compiled.module() is None
    got = batched.simulate(cfgs, keep=True)  # auto: numpy
    assert got.counts.tobytes() == want.counts.tobytes()
    assert got.u_nm.tobytes() == want.u_nm.tobytes()
    batch_compiled.warm()  # nothing to load: no error
