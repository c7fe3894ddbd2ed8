"""Where work units run: in this process, on loky worker processes, or on a Dask cluster.

Every backend keeps one contract, so that a study never depends on where it ran:

- each task's outcome is yielded as ``(key, result)`` as soon as it completes;
- a task that kills the processes running it comes back as a :class:`TaskFailed` with the
  reason, and every other task still completes;
- on Ctrl-C or SIGTERM (a ``KeyboardInterrupt`` in the driver) the results that have
  already arrived are still yielded before the interrupt propagates, the workers are
  stopped and their resources released, so nothing computed is lost and nothing leaks.

Tasks are plain functions with plain-data arguments (importable by name in a worker).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Hashable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass
from typing import Any, Protocol

from joblib.externals.loky import get_reusable_executor
from joblib.externals.loky.process_executor import BrokenProcessPool

from satmpc_bench.core.errors import UserError

# A worker's linear algebra is on vectors of a few dozen entries: BLAS threads only spin
# (OpenBLAS's idle threads took ~0.2 core-s of the paper study on 2 cores). One thread
# each, unless the user's environment says otherwise.
_BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _worker_env() -> dict[str, str]:
    return {k: "1" for k in _BLAS_THREADS if k not in os.environ}


@dataclass(frozen=True)
class Task:
    """One unit of work: ``fn(*args)`` in some worker, identified by ``key``."""

    key: Hashable
    fn: Callable[..., Any]
    args: tuple[Any, ...]


@dataclass(frozen=True)
class TaskFailed:
    """The outcome of a task that killed its worker processes (segfault, OOM kill)."""

    reason: str


class Executor(Protocol):
    """Runs tasks somewhere and yields ``(key, result or TaskFailed)`` as they complete."""

    def run(self, tasks: Sequence[Task]) -> Iterator[tuple[Hashable, Any]]: ...

    def close(self) -> None: ...


def _first_line(err: BaseException, limit: int = 300) -> str:
    text = str(err).strip()
    return (text.splitlines()[0] if text else type(err).__name__)[:limit]


class InProcess:
    """Tasks one after another in this process (``jobs: 1``): no pool to start."""

    def run(self, tasks: Sequence[Task]) -> Iterator[tuple[Hashable, Any]]:
        for t in tasks:
            yield t.key, t.fn(*t.args)

    def close(self) -> None:
        pass


def _settle(
    futures: dict[Future[Any], Task], broken: list[tuple[Task, BaseException]]
) -> Iterator[tuple[Hashable, Any]]:
    """Yield the results of finished futures; collect those lost with a broken pool."""
    for fut, task in list(futures.items()):
        err = fut.exception()
        if err is None:
            yield task.key, fut.result()
        elif isinstance(err, BrokenProcessPool):
            broken.append((task, err))
        else:
            raise err  # a bug in the task: keep its traceback


def _collect(
    settled: Iterator[tuple[Hashable, Any]],
) -> tuple[list[tuple[Hashable, Any]], BaseException | None]:
    """The results of :func:`_settle` as a list, and the bug that stopped it, if any
    (raised by the caller after the results that came before it are handed over)."""
    results: list[tuple[Hashable, Any]] = []
    try:
        for item in settled:
            results.append(item)
    except Exception as err:  # a bug in a task: its traceback travels with it
        return results, err
    return results, None


def _has_live_workers(pool: Any) -> bool:
    """Is the executor still working: its manager thread and a worker process alive?

    True when it cannot tell (these are loky's private attributes).
    """
    try:
        manager = pool._executor_manager_thread
        if manager is not None and not manager.is_alive():
            return False
        return any(p.is_alive() for p in pool._processes.values())
    except Exception:  # never let the check itself fail
        return True


def _ignore_sigint() -> None:
    # Ctrl-C in a terminal reaches the whole foreground process group, workers included;
    # the driver decides what an interrupt means and stops the workers itself.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


#: A worker checks this often that its driver is still there.
ORPHAN_CHECK_SECONDS = 1.0


def _worker_init(driver: int) -> None:
    """Every loky worker: ignore Ctrl-C (above), and exit when the driver is gone.

    A driver killed with SIGKILL (the OOM killer, a CI timeout) cannot stop its workers;
    they were seen still alive 13 minutes later, and with them loky's resource tracker,
    which waits for every holder of its pipe. Each worker watches its parent instead: when
    it is no longer the driver (the worker was re-parented), the worker exits at once.
    """
    _ignore_sigint()

    def watch() -> None:
        while os.getppid() == driver:
            time.sleep(ORPHAN_CHECK_SECONDS)
        os._exit(3)  # orphaned: no one is left to take the results

    threading.Thread(target=watch, name="satmpc-orphan-watch", daemon=True).start()


#: loky's resource tracker (its own process, started with this interpreter's ``-W``
#: options) warns at exit about locks a worker killed mid-task left registered, which
#: it then removes itself (or finds already gone): noise after an interrupt, not a leak.
_TRACKER_FILTER = "ignore::UserWarning:joblib.externals.loky.backend.resource_tracker"


def _quiet_resource_tracker() -> None:
    # Effective for a tracker not started yet (the first pool of a process): the tracker
    # is launched with ``sys.warnoptions`` as ``-W`` flags; workers get it too, harmlessly.
    if _TRACKER_FILTER not in sys.warnoptions:
        sys.warnoptions.append(_TRACKER_FILTER)


class LokyExecutor:
    """``jobs`` loky worker processes on this machine, kept across runs of one process.

    At most ``jobs * PER_WORKER`` tasks are in flight, so when a worker dies the tasks
    that may have been running are known: each gets a strike and is run again, a task
    with a strike alone in the pool. A task whose second run kills its worker again is
    the culprit and becomes a :class:`TaskFailed`; the tasks that merely shared the pool
    with it complete.
    """

    #: Idle workers stay this many seconds, so runs in one process reuse them.
    IDLE_SECONDS = 300
    #: With tasks in flight and nothing finished for this long, check the workers live.
    WATCHDOG_SECONDS = 10.0
    #: Tasks in flight per worker: with one, a worker that finishes waits for the driver
    #: to receive its result and send the next (the paper's 61 lattice rows took a
    #: seventh longer with one: docs/performance-log.md, "PER_WORKER"). A task that
    #: kills its worker still runs alone on its retry (see _fill).
    PER_WORKER = 2
    #: On an interrupt, running tasks get this long to finish before workers are killed.
    GRACE_SECONDS = 2.0

    def __init__(self, jobs: int) -> None:
        self.jobs = jobs
        self._pool: Any = None

    def _executor(self) -> Any:
        _quiet_resource_tracker()
        # A broken executor is replaced by a fresh one on the next call.
        self._pool = get_reusable_executor(
            max_workers=self.jobs,
            timeout=self.IDLE_SECONDS,
            initializer=_worker_init,
            initargs=(os.getpid(),),
            env=_worker_env(),
        )
        return self._pool

    def run(self, tasks: Sequence[Task]) -> Iterator[tuple[Hashable, Any]]:
        queue = deque(tasks)
        strikes: Counter[Hashable] = Counter()
        inflight: dict[Future[Any], Task] = {}
        try:
            while queue or inflight:
                pool = self._executor()
                self._fill(pool, queue, inflight, strikes)
                done, _ = wait(inflight, timeout=self.WATCHDOG_SECONDS, return_when=FIRST_COMPLETED)
                if not done:
                    if not _has_live_workers(pool):
                        # Workers gone without breaking the pool (seen when idle workers
                        # time out as tasks arrive): start a fresh pool, no strikes.
                        self._shutdown()
                        queue.extendleft(reversed(list(inflight.values())))
                        inflight.clear()
                    continue
                broken: list[tuple[Task, BaseException]] = []
                results, bug = _collect(_settle({f: inflight.pop(f) for f in done}, broken))
                if not broken and bug is None:
                    # The next tasks first, then the results: the caller writes each
                    # chunk, and a worker should not wait for that.
                    self._fill(pool, queue, inflight, strikes)
                yield from results
                if bug is not None:
                    raise bug
                if not broken:
                    continue
                # The pool is gone: every task still in flight fails the same way soon.
                if inflight:
                    wait(inflight)
                yield from _settle(inflight, broken)
                inflight.clear()
                for task, err in reversed(broken):
                    strikes[task.key] += 1
                    if strikes[task.key] >= 2:
                        yield task.key, TaskFailed(f"worker died twice: {_first_line(err)}")
                    else:
                        queue.appendleft(task)
        except KeyboardInterrupt:
            # Hand over what has arrived, then stop the workers cleanly: tasks that are
            # about to finish get a moment (their results are saved too, and workers that
            # are idle when stopped leave no locks behind); the rest are killed.
            for fut in inflight:
                fut.cancel()  # not started yet: never starts
            try:
                wait(inflight, timeout=self.GRACE_SECONDS)
            finally:
                finished = [(t, f) for f, t in inflight.items() if f.done() and not f.cancelled()]
                self._shutdown(kill=not all(f.done() for f in inflight))
            for task, fut in finished:
                if fut.exception() is None:
                    yield task.key, fut.result()
            raise
        except GeneratorExit:  # the caller stopped listening (interrupted while writing)
            self._shutdown()
            raise

    def _fill(
        self,
        pool: Any,
        queue: deque[Task],
        inflight: dict[Future[Any], Task],
        strikes: Counter[Hashable],
    ) -> None:
        while queue and len(inflight) < self.jobs * self.PER_WORKER:
            if any(strikes[t.key] for t in inflight.values()):
                return  # a suspect runs alone
            if strikes[queue[0].key] and inflight:
                return
            task = queue.popleft()
            inflight[pool.submit(task.fn, *task.args)] = task

    def _shutdown(self, kill: bool = True) -> None:
        if self._pool is None:
            return
        pool, self._pool = self._pool, None
        # Killing workers mid-task races with loky's manager thread, which can then print
        # a traceback (KeyError on a work item it has just dropped) for a shutdown that
        # is ours and complete: not an error the user should see.
        hook = threading.excepthook

        def quiet(args: threading.ExceptHookArgs) -> None:
            if args.thread is not None and args.thread.name == "ExecutorManagerThread":
                return
            hook(args)

        threading.excepthook = quiet
        try:
            pool.shutdown(wait=True, kill_workers=kill)
        finally:
            threading.excepthook = hook

    def close(self) -> None:
        """Nothing to do: idle workers are kept for the next run and time out by themselves."""


class DaskExecutor:
    """Tasks on a Dask cluster: an existing scheduler, or a LocalCluster of ``jobs`` workers.

    Dask reschedules the tasks of a worker that dies; a task that has been running on
    ``distributed.scheduler.allowed-failures`` + 1 dying workers ends in ``KilledWorker``,
    which becomes a :class:`TaskFailed`. Workers may run several threads: every thread
    builds its own solvers (see ``runner``).
    """

    #: How long to try to reach an external scheduler before saying it cannot be.
    CONNECT_TIMEOUT = "10s"

    def __init__(self, jobs: int, scheduler: str | None) -> None:
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise UserError(
                "parallel.backend: dask needs the dask extra: pip install 'satmpc-bench[dask]'"
            ) from None
        self.cluster: Any = None
        if scheduler is not None:
            try:
                self.client: Any = Client(scheduler, timeout=self.CONNECT_TIMEOUT)
            except OSError as err:
                raise UserError(f"parallel.scheduler: cannot reach {scheduler}: {err}") from None
        else:
            self.cluster = LocalCluster(
                n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=None
            )
            self.client = Client(self.cluster)

    def run(self, tasks: Sequence[Task]) -> Iterator[tuple[Hashable, Any]]:
        from distributed import as_completed
        from distributed.scheduler import KilledWorker

        futures: dict[Any, Task] = {self.client.submit(t.fn, *t.args, pure=False): t for t in tasks}
        try:
            for fut in as_completed(list(futures)):
                task = futures.pop(fut)
                if fut.status == "error":
                    err = fut.exception()
                    if not isinstance(err, KilledWorker):
                        raise err
                    yield task.key, TaskFailed(f"workers died running it: {_first_line(err)}")
                else:
                    yield task.key, fut.result()
                fut.release()
        except KeyboardInterrupt:
            finished = [(t, f) for f, t in futures.items() if f.status == "finished"]
            results = [(t.key, f.result()) for t, f in finished]
            self.client.cancel(list(futures))
            yield from results
            raise
        except GeneratorExit:
            self.client.cancel(list(futures))
            raise

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def make_executor(backend: str, jobs: int, scheduler: str | None) -> Executor:
    """The executor for the ``parallel`` settings (``jobs`` already resolved, >= 1)."""
    if backend == "dask":
        return DaskExecutor(jobs, scheduler)
    if jobs == 1:
        return InProcess()
    return LokyExecutor(jobs)
