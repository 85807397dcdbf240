"""Worker processes that die with their parent: the initializer of every process pool of designopt.

A study or a multi-start killed by SIGKILL (the OOM killer, a scheduler's time limit, ``kill -9``)
runs no cleanup, and a worker busy in IPOPT only notices its parent is gone when it next talks to
it, minutes later. So each worker, as it starts, watches its parent two ways:

- Linux: ``prctl(PR_SET_PDEATHSIG, SIGKILL)``, the kernel kills the worker the moment its parent
  goes, even while the worker is deep in C code holding the GIL (SIGKILL, not SIGTERM: a worker
  has nothing to save, and a SIGTERM handler could keep it solving). The signal follows the *thread*
  that spawned the worker, not the process, so it is set only for pools created on the main
  thread (whose exit is the process's);
- everywhere: a daemon thread polls ``os.getppid()`` against the parent's pid (the parent passes
  its own, so a parent that died before the worker got this far is caught as well) and ends the
  worker with ``os._exit`` once the worker has been reparented.

Process pools: ``ProcessPoolExecutor(..., initializer=watch_parent, initargs=watch_args())``, or
``initializer=interrupts.start_worker`` (every pool of designopt: this, and SIGINT/SIGTERM handled).
Dask's local cluster: ``LocalCluster(..., **dask_worker_options())`` (a preload that does the same
in each worker process; Dask's own parent pipe is a thread, which a GIL-holding task starves).
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import time

#: seconds between two looks at the parent's pid
POLL_S = 0.5
#: the worker's exit status when its parent is gone
EXIT_ORPHANED = 70
#: the environment variable that hands a Dask worker its parent's pid
_PARENT_ENV = "DESIGNOPT_PARENT_PID"
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def watch_args() -> tuple:
    """The initargs of ``watch_parent``, evaluated in the parent: its pid, and whether the pool is
    created on the main thread (the parent-death signal is safe only then)."""
    return (os.getpid(), threading.current_thread() is threading.main_thread())


def watch_parent(parent_pid: int, pdeathsig: bool = True) -> None:
    """A worker's initializer: exit as soon as the process ``parent_pid`` is no longer its parent.

    Never raises (an initializer that raises breaks the whole pool)."""
    if pdeathsig:
        _set_pdeathsig(signal.SIGKILL)
    if os.getppid() != parent_pid:  # the parent died before we got here (or before prctl took)
        os._exit(EXIT_ORPHANED)
    threading.Thread(target=_poll_parent, args=(parent_pid,), name="designopt-parent-watch", daemon=True).start()


def _set_pdeathsig(sig) -> bool:
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _poll_parent(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(POLL_S)
    os._exit(EXIT_ORPHANED)


# --------------------------------------------------------------------------- Dask


def dask_worker_options() -> dict:
    """Keyword arguments of a ``LocalCluster`` (processes=True) whose workers watch this process:
    the nanny, which runs in this process, spawns each worker, which imports this module as a
    preload (``dask_setup``) with this process's pid in its environment."""
    return {"preload": [__name__], "env": {_PARENT_ENV: str(os.getpid())}}


def dask_setup(worker) -> None:
    """Dask's preload hook, run in each worker process as it starts. The parent-death signal is
    safe here: the nanny starts each worker process from a thread of its own (distributed's
    AsyncProcess), which lives as long as that process."""
    pid = os.environ.get(_PARENT_ENV)
    if pid and pid.isdigit():
        watch_parent(int(pid))
