"""Executors for independent tasks (Pareto points, multi-start, Sobol' samples): in this process,
in worker processes that die with their parent and stop on SIGINT/SIGTERM with it, or on a Dask
cluster. One interface: ``submit(fn, *args)`` -> a future, ``wait_first(pending)``, ``restart()``,
``interrupt(signum, grace_s)``, ``close()``."""
from __future__ import annotations

import os
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor
from concurrent.futures import wait as futures_wait
from multiprocessing import get_context
from typing import Optional

from designopt.engine import interrupts
from designopt.engine.workers import dask_worker_options, watch_args


class SerialExecutor:
    kind = "serial"

    def submit(self, fn, *args):
        fut = Future()
        try:
            fut.set_result(fn(*args))
        except BaseException as err:  # noqa: BLE001 - delivered through the future, like a pool's
            fut.set_exception(err)
        return fut

    def wait_first(self, pending):
        return set(pending)

    def restart(self):
        pass

    def interrupt(self, signum: int, grace_s: Optional[float] = None):
        pass

    def close(self):
        pass


class ProcessExecutor:
    """Worker processes (spawn: fresh interpreters; CasADi objects never cross a process), which
    exit when this process dies (designopt.engine.workers) and stop on SIGINT and SIGTERM as it does
    (designopt.engine.interrupts.start_worker)."""
    kind = "process"
    #: seconds an interrupted study gives its workers to stop their points before it kills them
    STOP_GRACE_S = 1.0

    def __init__(self, workers: int):
        self.workers = workers
        self.pool = self._new_pool()
        self.submitted: set = set()   # the futures not done

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=self.workers, mp_context=get_context("spawn"),
                                   initializer=interrupts.start_worker, initargs=watch_args())

    def interrupt(self, signum: int, grace_s: Optional[float] = None):
        """The study was interrupted: pass ``signum`` on to the workers (a SIGTERM sent to this
        process alone), cancel the tasks not started, give the running ones ``grace_s`` (default
        ``STOP_GRACE_S``) to stop (the signal stops IPOPT at once; a stopped solve hands back its
        last iterate through its future), then kill the workers: the pool would otherwise hold
        this process's exit until its running tasks end and its workers have exited."""
        processes = self._processes()
        interrupts.forward_to_workers(signum)
        running = [fut for fut in list(self.submitted) if not fut.cancel()]
        manager = self._shutdown()
        futures_wait(running, timeout=self.STOP_GRACE_S if grace_s is None else grace_s)
        _kill(processes)
        _join(manager)

    def kill(self):
        """Stop at once: the queued tasks cancelled, this pool's workers killed (and no other process
        of this one signalled), what they were doing lost."""
        processes = self._processes()
        manager = self._shutdown()
        _kill(processes)
        _join(manager)

    def _shutdown(self):
        """The pool shut down without waiting, its queued tasks cancelled; its manager thread (None
        if it never started), which the shutdown forgets."""
        manager = getattr(self.pool, "_executor_manager_thread", None)
        self.pool.shutdown(wait=False, cancel_futures=True)
        return manager

    def _processes(self) -> list:
        return list((getattr(self.pool, "_processes", None) or {}).values())

    def submit(self, fn, *args):
        fut = self.pool.submit(fn, *args)
        self.submitted.add(fut)
        fut.add_done_callback(self.submitted.discard)
        return fut

    def wait_first(self, pending):
        return futures_wait(pending, return_when=FIRST_COMPLETED)[0]

    def restart(self):
        self._shutdown()
        self.pool = self._new_pool()

    def close(self):
        """The queued tasks cancelled; the workers exit when their running tasks end (this returns
        at once then), else before this returns."""
        manager = self._shutdown()
        if all(fut.done() for fut in list(self.submitted)):   # a copy: done callbacks discard from it
            _join(manager)


def _kill(processes) -> None:
    for proc in processes:
        if proc.exitcode is None:
            proc.kill()


def _join(manager, timeout_s: float = 5.0) -> None:
    """Wait (at most ``timeout_s``) for a shut-down pool's manager thread to end. As it ends it
    closes the pipe by which Python's exit hook wakes it, and in CPython 3.11 nothing orders the two
    (python/cpython#125451 later gave the pipe its own lock): a process that exits while the thread
    closes it prints "OSError: [Errno 9] Bad file descriptor" with a traceback, as a failed
    `designopt simulate` did after saying why it failed (once in a suite run under load). Waiting
    costs nothing at exit, where the hook joins the thread anyway; elsewhere it is the workers' own
    exit, a fraction of a second."""
    if manager is not None and manager.is_alive():
        manager.join(timeout_s)


class DaskExecutor:
    """A Dask distributed cluster: the scheduler at ``address``, or a local cluster of processes."""
    kind = "dask"

    def __init__(self, workers: int, address: Optional[str]):
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise RuntimeError("executor kind 'dask' needs Dask distributed: pip install 'designopt[dask]'") from None
        self.cluster = None
        if address is None:
            # its workers exit when this process dies (designopt.engine.workers)
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                        dashboard_address=None, **dask_worker_options())
            self.client = Client(self.cluster)
        else:
            self.client = Client(address)

    def submit(self, fn, *args):
        return self.client.submit(fn, *args, pure=False)

    def wait_first(self, pending):
        from dask.distributed import wait
        return set(wait(list(pending), return_when="FIRST_COMPLETED").done)

    def restart(self):
        pass

    def interrupt(self, signum: int, grace_s: Optional[float] = None):
        pass   # close() ends a local cluster; a remote one releases this client's tasks as it closes

    def close(self):
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def make_executor(kind: str, workers: int, address: Optional[str] = None):
    if kind == "serial":
        return SerialExecutor()
    if kind == "process":
        return ProcessExecutor(workers)
    return DaskExecutor(workers, address)


def default_workers(requested: Optional[int]) -> int:
    return requested or os.cpu_count() or 1
