"""Where the analysis' tasks run: this process, local processes (the default) or a Dask
cluster, behind one interface, with the same results bit for bit whichever runs them.

A *task* is a module-level function applied to one batch of independent work items (a
block of map cells, a share of Monte Carlo samples, a handful of exact cases);
:meth:`Executor.map` runs them and returns their results in the order of the tasks.
Nothing an executor does reaches the arithmetic: each item's result is its own (the
simulators keep the cases of a batch independent, each sample draws from its own
seeded stream), so how the items are split into tasks and where the tasks run never
changes a number. :func:`batches` splits the items so that a task carries at least
:data:`MIN_TASK_S` of work: a process pool costs some 0.1 ms a task and a Dask
cluster some 2 ms, which 0.1 s of work makes a few percent at most.

* :class:`InProcess`: the tasks one after the other, here (``--workers 1``);
* :class:`LocalProcesses`: a pool of forked processes on this machine (the default,
  one per CPU);
* :class:`DaskCluster`: the workers of a Dask scheduler (``--scheduler
  tcp://HOST:PORT``, the optional extra ``cluster``; docs/scale.md sets one up on
  the lab's PCs), or a local cluster of its own (:meth:`DaskCluster.local`).

Dask rather than Ray: a task of a process pool costs 90-130 us, of a Dask LocalCluster
1.9-2.8 ms, of Ray 0.6-0.9 ms but Ray brings 246 MB and a slow start; with tasks of
0.1 s or more the difference is gone, and Dask's scheduler is one pip package that
runs on any PC of the lab (``dask scheduler``, ``dask worker``).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import math
import multiprocessing
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol, TypeVar, runtime_checkable

from rt_ctrl import __version__
from rt_ctrl.errors import ConfigError, ExecutorError
from rt_ctrl.sim_plant import kernel
from rt_ctrl.simulation import batch_compiled

T = TypeVar("T")
R = TypeVar("R")

#: A task carries at least this much work [s] (estimated), so that its overhead is small.
MIN_TASK_S = 0.1
#: Tasks per worker the batching aims at, so that a slow task does not idle the others.
TASKS_PER_WORKER = 4

Progress = Callable[[int, int], None]


@runtime_checkable
class Executor(Protocol):
    """Runs tasks: ``map(fn, tasks)`` is ``[fn(t) for t in tasks]``, wherever it runs."""

    #: what runs the tasks, for the output ("in process", "2 local processes", ...)
    name: str
    #: how many tasks run at once
    workers: int
    #: what a task costs beyond its work [s] (0 in process: any split is free)
    overhead_s: float

    def map(
        self,
        fn: Callable[[T], R],
        tasks: Sequence[T],
        *,
        progress: Progress | None = None,
        weights: Sequence[int] | None = None,
    ) -> list[R]:
        """The results of ``fn`` on each task, in the tasks' order. ``progress(done,
        total)`` is called as tasks finish, counting each task's ``weights`` entry
        (items, say; default 1 each)."""
        ...

    def close(self) -> None:
        """Release the workers (safe to call twice)."""
        ...


def _weights(tasks: Sequence[Any], weights: Sequence[int] | None) -> list[int]:
    return [1] * len(tasks) if weights is None else list(weights)


class InProcess:
    """The tasks one after the other in this process."""

    name = "in process"
    workers = 1
    overhead_s = 0.0

    def map(
        self,
        fn: Callable[[T], R],
        tasks: Sequence[T],
        *,
        progress: Progress | None = None,
        weights: Sequence[int] | None = None,
    ) -> list[R]:
        w = _weights(tasks, weights)
        total, done, out = sum(w), 0, []
        for task, wt in zip(tasks, w, strict=True):
            out.append(fn(task))
            done += wt
            if progress is not None:
                progress(done, total)
        return out

    def close(self) -> None:
        pass

    def __enter__(self) -> InProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def pool_context() -> multiprocessing.context.BaseContext:
    """The process start method of the local pools: fork where there is one (the
    workers start in milliseconds with this process's imports)."""
    return multiprocessing.get_context("fork" if sys.platform != "win32" else "spawn")


class LocalProcesses:
    """A pool of ``workers`` processes on this machine, started at the first map."""

    overhead_s = 1.3e-4

    def __init__(self, workers: int | None = None) -> None:
        self.workers = max(1, int(workers or os.cpu_count() or 1))
        self.name = f"{self.workers} local process" + ("es" if self.workers > 1 else "")
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None

    def map(
        self,
        fn: Callable[[T], R],
        tasks: Sequence[T],
        *,
        progress: Progress | None = None,
        weights: Sequence[int] | None = None,
    ) -> list[R]:
        w = _weights(tasks, weights)
        if self._pool is None:
            kernel.warm()  # the forked workers inherit the plant's loaded kernel
            batch_compiled.warm()  # and the batch's
            self._pool = concurrent.futures.ProcessPoolExecutor(
                self.workers, mp_context=pool_context()
            )
        futs = [self._pool.submit(fn, t) for t in tasks]
        index = {f: i for i, f in enumerate(futs)}
        total, done = sum(w), 0
        for f in concurrent.futures.as_completed(futs):
            done += w[index[f]]
            if progress is not None:
                progress(done, total)
        return [f.result() for f in futs]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> LocalProcesses:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _import_distributed() -> Any:
    try:
        import distributed
    except ImportError:
        raise ConfigError(
            "--scheduler", "scheduler",
            "a Dask cluster needs the extra 'cluster': pip install 'rt-ctrl[cluster]'",
        ) from None  # fmt: skip
    return distributed


def _worker_version() -> str:
    import rt_ctrl

    return rt_ctrl.__version__


class DaskCluster:
    """The workers of a Dask scheduler at ``address`` (``tcp://HOST:PORT``).

    Every worker must run this version of rt-ctrl (checked on connecting: the same
    code gives the same numbers); ``timeout_s`` bounds the wait for the scheduler.
    :meth:`local` starts a cluster of local worker processes instead (tests,
    benchmarks), listening on the loopback only.
    """

    overhead_s = 2.8e-3

    def __init__(self, address: str, *, timeout_s: float = 10.0, _cluster: Any = None) -> None:
        distributed = _import_distributed()
        self._cluster = _cluster
        try:
            self._client = distributed.Client(address, timeout=timeout_s, set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise ExecutorError(f"Dask scheduler {address}: not reachable ({exc})") from None
        workers = self._client.scheduler_info().get("workers", {})
        if not workers:
            self.close()
            raise ExecutorError(f"Dask scheduler {address}: no workers")
        versions = self._client.run(_worker_version)
        other = {w: v for w, v in versions.items() if v != __version__}
        if other:
            self.close()
            raise ExecutorError(
                f"Dask scheduler {address}: workers run another rt-ctrl than {__version__}: "
                + ", ".join(f"{w} ({v})" for w, v in sorted(other.items()))
            )
        self.workers = sum(int(w.get("nthreads", 1)) for w in workers.values())
        self.address = address
        self.name = f"Dask at {address} ({len(workers)} workers, {self.workers} threads)"

    @classmethod
    def local(cls, workers: int = 2) -> DaskCluster:
        """A Dask LocalCluster of ``workers`` single-threaded processes on 127.0.0.1."""
        distributed = _import_distributed()
        cluster = distributed.LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
            dashboard_address=None, protocol="tcp://",
        )  # fmt: skip
        try:
            return cls(cluster.scheduler_address, _cluster=cluster)
        except BaseException:
            cluster.close()
            raise

    def map(
        self,
        fn: Callable[[T], R],
        tasks: Sequence[T],
        *,
        progress: Progress | None = None,
        weights: Sequence[int] | None = None,
    ) -> list[R]:
        distributed = _import_distributed()
        w = _weights(tasks, weights)
        # pure=False: the same task twice is run twice (no result shared by key)
        futs = self._client.map(fn, list(tasks), pure=False)
        index = {f.key: i for i, f in enumerate(futs)}
        total, done = sum(w), 0
        try:
            for f in distributed.as_completed(futs, loop=self._client.loop):
                done += w[index[f.key]]
                if progress is not None:
                    progress(done, total)
            return list(self._client.gather(futs))
        except (OSError, TimeoutError) as exc:
            raise ExecutorError(f"Dask scheduler {self.address}: lost ({exc})") from None
        finally:
            self._client.cancel(futs)

    def close(self) -> None:
        client, self._client = getattr(self, "_client", None), None
        if client is not None:
            client.close()
        cluster, self._cluster = self._cluster, None
        if cluster is not None:
            cluster.close()

    def __enter__(self) -> DaskCluster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_executor(workers: int | None = None, scheduler: str | None = None) -> Executor:
    """The executor of the options: ``scheduler`` (a Dask address), else ``workers``
    local processes (None: one per CPU), in process for one."""
    if scheduler:
        return DaskCluster(scheduler)
    n = max(1, int(workers or os.cpu_count() or 1))
    return InProcess() if n == 1 else LocalProcesses(n)


def batches(
    n_items: int,
    item_cost_s: float,
    executor: Executor,
    *,
    min_task_s: float = MIN_TASK_S,
    per_worker: int = TASKS_PER_WORKER,
    interleave: bool = False,
) -> list[list[int]]:
    """The items 0..n-1 split into tasks for ``executor``: of at least ``min_task_s`` of
    estimated work (``item_cost_s`` each) and at most ``per_worker`` tasks per worker,
    or one item a task (at most :data:`IN_PROCESS_TASKS`) where a task costs nothing
    beyond its work (in process: the progress moves with every item); contiguous
    blocks, or ``interleave``d (item i to task i mod k) where costs cluster."""
    if n_items <= 0:
        return []
    if executor.overhead_s == 0.0:
        k = min(n_items, IN_PROCESS_TASKS)
    else:
        total = n_items * max(item_cost_s, 0.0)
        k = min(n_items, max(1, executor.workers) * per_worker, math.floor(total / min_task_s))
        k = max(1, k)
    if interleave:
        return [list(range(i, n_items, k)) for i in range(k)]
    size, extra = divmod(n_items, k)
    out, start = [], 0
    for i in range(k):
        stop = start + size + (1 if i < extra else 0)
        out.append(list(range(start, stop)))
        start = stop
    return out


#: Tasks at most in process (where a task costs nothing, it is the progress' unit).
IN_PROCESS_TASKS = 200


def map_items(
    executor: Executor,
    fn: Callable[[list[T]], list[R]],
    items: Sequence[T],
    *,
    item_cost_s: float,
    progress: Progress | None = None,
    interleave: bool = False,
    per_worker: int = TASKS_PER_WORKER,
) -> list[R]:
    """``fn`` (a batch of items -> one result per item) over ``items`` in tasks of
    :func:`batches`; the results in the items' order. ``progress(items done, items)``."""
    tasks = batches(len(items), item_cost_s, executor, interleave=interleave, per_worker=per_worker)
    parts = executor.map(
        fn, [[items[i] for i in t] for t in tasks], progress=progress,
        weights=[len(t) for t in tasks],
    )  # fmt: skip
    out: list[Any] = [None] * len(items)
    for t, part in zip(tasks, parts, strict=True):
        if len(part) != len(t):
            raise ExecutorError(f"a task returned {len(part)} results for {len(t)} items")
        for i, res in zip(t, part, strict=True):
            out[i] = res
    return out


@contextlib.contextmanager
def executor_for(executor: Executor | None, workers: int = 1) -> Iterator[Executor]:
    """``executor``, or one of ``workers`` local processes made (and closed) here."""
    if executor is not None:
        yield executor
        return
    own = make_executor(workers)
    try:
        yield own
    finally:
        own.close()
