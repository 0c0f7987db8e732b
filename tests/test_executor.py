"""The executors (rt_ctrl/simulation/executor.py): the same results bit for bit in process,
on local processes and on a Dask cluster (a LocalCluster on the loopback); the batching."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from rt_ctrl.analysis.equilibrium import ClosedLoopParams
from rt_ctrl.config import Config
from rt_ctrl.errors import ExecutorError
from rt_ctrl.simulation import exact
from rt_ctrl.simulation.executor import (
    InProcess,
    LocalProcesses,
    batches,
    make_executor,
    map_items,
)


def _square_plus(offset: int, items: list[int]) -> list[int]:
    return [i * i + offset for i in items]


def _exact_cases(executor) -> dict[str, np.ndarray]:
    p = ClosedLoopParams.from_config(Config(), L=73.5)
    res = exact.simulate(
        p, r=np.array([0.9, 1.2, 1.5])[:, None], q0_rad=np.array([0.5, -0.3])[None, :],
        transient_s=2.0, record_s=2.0, executor=executor,
    )  # fmt: skip
    return {
        k: np.asarray(getattr(res, k))
        for k in ("q_rad", "v_rad_s", "qhat_rad_s", "amp_second_half_rad", "crossings")
    }


def _same_bits(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    for k in a:
        assert a[k].tobytes() == b[k].tobytes(), k


def test_batches_cover_every_item_once_and_carry_enough_work() -> None:
    ex = LocalProcesses(2)
    for n, cost, interleave in ((1, 1.0, False), (17, 0.05, False), (1000, 0.3, True)):
        tasks = batches(n, cost, ex, interleave=interleave)
        assert sorted(i for t in tasks for i in t) == list(range(n))
        assert len(tasks) <= 2 * 4
        if len(tasks) > 1:
            assert min(len(t) for t in tasks) * cost >= 0.1
    # too little work for two tasks: one
    assert batches(10, 1e-4, ex) == [list(range(10))]
    # in process every item may be a task (the progress' unit), up to the cap
    assert len(batches(50, 1e-6, InProcess())) == 50


def test_map_items_keeps_the_order_and_counts_progress() -> None:
    seen: list[tuple[int, int]] = []
    with make_executor(2) as ex:
        out = map_items(ex, functools.partial(_square_plus, 1), list(range(40)),
                        item_cost_s=0.05, progress=lambda d, n: seen.append((d, n)))  # fmt: skip
    assert out == [i * i + 1 for i in range(40)]
    assert seen[-1] == (40, 40) and all(n == 40 for _, n in seen)


def test_the_exact_reference_is_bit_identical_in_process_and_on_local_processes() -> None:
    ref = _exact_cases(InProcess())
    with LocalProcesses(2) as ex:
        _same_bits(ref, _exact_cases(ex))


def test_the_exact_reference_is_bit_identical_on_a_dask_local_cluster() -> None:
    pytest.importorskip("distributed")
    from rt_ctrl.simulation.executor import DaskCluster

    ref = _exact_cases(InProcess())
    with DaskCluster.local(2) as ex:
        assert ex.workers == 2 and "Dask at tcp://127.0.0.1:" in ex.name
        _same_bits(ref, _exact_cases(ex))


def test_a_scheduler_that_does_not_answer_is_an_executor_error() -> None:
    pytest.importorskip("distributed")
    from rt_ctrl.simulation.executor import DaskCluster

    with pytest.raises(ExecutorError, match="not reachable"):
        DaskCluster("tcp://127.0.0.1:9", timeout_s=1.0)
