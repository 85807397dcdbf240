"""Interrupts that mean what they say: SIGINT (Ctrl-C) and SIGTERM stop a run within a second or two,
wherever it is (inside IPOPT and inside the CasADi callbacks that simulate an iterate too), and the
CLI exits 128 + the signal number (130, 143) with one line on stderr.

Why this needs more than Python's KeyboardInterrupt: raised inside a CasADi call (a SUNDIALS
right-hand side, a rootfinder, IPOPT's iteration check, a Python callback's ``eval``), CasADi turns
it into a failed evaluation. The integrator's failure is caught and retried or reported as a failed
simulation, IPOPT recovers from a failed evaluation and goes on, and the run ends writing a complete
result set with a misleading verdict. So here:

* the handler records the signal (``received``), mutes stderr (CasADi reports every evaluation the
  interrupt aborts there, through Python's ``sys.stderr``: noise beside the command's one line) and
  raises ``Interrupted`` once, where the main thread is; a second signal while the run stops is
  recorded only, so it cannot break the writing of the run directory;
* ``check()`` raises it again where CasADi may have swallowed it: at each integration and each
  callback evaluation of a simulation (designopt.engine.hybrid), so a simulation stops at its next
  integrator call, and inside IPOPT the exception leaves the callback as a KeyboardInterrupt, on
  which IPOPT stops at once;
* ``LastIterate`` (nlpsol's ``iteration_callback``) keeps IPOPT's last iterate and asks IPOPT to stop
  once a signal was received; ``solve_or_interrupt`` turns a solve stopped that way into
  ``RunInterrupted``, which carries the last iterate for the command to save;
* ``recorded`` makes a command's run directory say it was interrupted (summary.json, status
  "interrupted"); ``guarded`` runs a command with the handlers installed, and turns any exception
  raised after a signal (its consequence) into ``Interrupted``.
"""
from __future__ import annotations

import functools
import io
import json
import math
import multiprocessing
import os
import signal
import sys
import threading
from contextlib import contextmanager
from typing import Callable, Optional

import casadi as ca
import numpy as np

from designopt.engine.workers import watch_parent
from designopt.schema import to_plain, with_values
from designopt.version import __version__

#: the signals that stop a run
SIGNALS = (signal.SIGINT, signal.SIGTERM)

_received: Optional[int] = None      # the first signal received (None: none)
_stderr = None                       # the real sys.stderr while it is muted


class Interrupted(KeyboardInterrupt):
    """A run stopped by SIGINT or SIGTERM (a KeyboardInterrupt, so ``except Exception`` lets it by).

    ``detail``: what the command saved and how to continue, one sentence for the CLI's line;
    ``summary``: fields the command adds to its interrupted summary.json.
    """

    def __init__(self, signum: int, detail: str = "", summary: Optional[dict] = None):
        super().__init__(signum)
        self.signum, self.detail, self.summary = int(signum), detail, dict(summary or {})

    @property
    def signal_name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_status(self) -> int:
        """128 + the signal number, as a shell reports a process its signal ended."""
        return 128 + self.signum

    def __reduce__(self):   # crosses process pools (a worker's stopped solve)
        return type(self), (self.signum, self.detail, self.summary)


class RunInterrupted(Interrupted):
    """An optimizer stopped by an interrupt: ``last_iterate`` (its parameters, the start if it had
    not finished an iteration), after ``iterations`` iterations, NLP objective ``objective`` there."""

    def __init__(self, signum: int, last_iterate, iterations: int = 0, objective: float = math.nan,
                 detail: str = "", summary: Optional[dict] = None):
        super().__init__(signum, detail, summary)
        self.last_iterate = np.asarray(last_iterate, dtype=float).ravel()
        self.iterations, self.objective = int(iterations), float(objective)

    def __reduce__(self):
        return type(self), (self.signum, self.last_iterate, self.iterations, self.objective, self.detail,
                            self.summary)


def received() -> Optional[int]:
    """The signal that asked this run to stop, or None."""
    return _received


def check() -> None:
    """Raise ``Interrupted`` if a signal was received: where a CasADi failure may have swallowed it."""
    if _received is not None:
        raise Interrupted(_received)


def as_interrupt(err: BaseException) -> Optional[Interrupted]:
    """``err`` as the interrupt it is a consequence of (any exception once a signal was received:
    CasADi's RuntimeError for an aborted evaluation, a simulation failure), else None."""
    if isinstance(err, Interrupted):
        return err
    if _received is not None and isinstance(err, (Exception, KeyboardInterrupt)):
        return Interrupted(_received)
    return None


class _Discard(io.TextIOBase):
    """A text stream that drops what is written (stderr while the run stops)."""

    def write(self, text):
        return len(text)


def _on_signal(signum, frame):
    global _received, _stderr
    if _received is not None:
        return   # already stopping: let the run directory be written
    _received = signum
    if _stderr is None:
        _stderr, sys.stderr = sys.stderr, _Discard()
    raise Interrupted(signum)


def _install() -> dict:
    """Install the handlers (main thread only), except for a signal the process ignores (a
    background job's SIGINT, nohup); returns the previous handlers."""
    previous = {}
    if threading.current_thread() is not threading.main_thread():
        return previous
    for sig in SIGNALS:
        old = signal.getsignal(sig)
        if old is not signal.SIG_IGN:
            previous[sig] = old
            signal.signal(sig, _on_signal)
    return previous


@contextmanager
def handled():
    """Interrupts handled as this module says, for the body; afterwards the previous handlers,
    stderr and a fresh state again (``main`` may run more than once in a process, as in tests)."""
    global _received, _stderr
    _received = None
    previous = _install()
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
        if _stderr is not None:
            sys.stderr, _stderr = _stderr, None
        _received = None


def guarded(command: Callable[..., int]) -> Callable[..., int]:
    """``command`` (args -> exit status) run with the handlers installed. Whatever it raises after
    a signal is that signal's ``Interrupted`` (so the CLI neither reports a bug nor a failed
    simulation for it), and so is a normal return after one: the user asked the run to stop."""
    @functools.wraps(command)
    def run(args) -> int:
        with handled():
            try:
                status = command(args)
            except (Exception, KeyboardInterrupt) as err:
                interrupt = as_interrupt(err)
                if interrupt is None or interrupt is err:
                    raise
                raise interrupt from None
            check()
            return status
    return run


def start_worker(*watch_args) -> None:
    """A process pool's initializer: the worker dies with its parent (designopt.engine.workers.watch_parent)
    and stops on SIGINT and SIGTERM as the parent does, a solve raising ``RunInterrupted`` with its
    last iterate, which the pool hands back to the parent. Never raises (that breaks the pool)."""
    watch_parent(*watch_args)
    try:
        _install()
    except (ValueError, OSError):
        pass


def forward_to_workers(signum: int) -> None:
    """Pass a signal on to this process's worker processes: a SIGTERM sent to this process alone
    (a Ctrl-C reaches the whole process group anyway; a second signal only repeats the request)."""
    for child in multiprocessing.active_children():
        try:
            os.kill(child.pid, signum)
        except (ProcessLookupError, PermissionError):
            pass


def message(err: KeyboardInterrupt) -> str:
    """The CLI's one line for an interrupt (without the program name)."""
    if not isinstance(err, Interrupted):
        return "interrupted; files already written are complete (atomic writes)"
    return f"interrupted by {err.signal_name}; " + (err.detail or "files already written are complete (atomic writes)")


def exit_status(err: KeyboardInterrupt) -> int:
    """130 for SIGINT (and a plain KeyboardInterrupt), 143 for SIGTERM."""
    return err.exit_status if isinstance(err, Interrupted) else 128 + signal.SIGINT


# --------------------------------------------------------------------------- IPOPT


class LastIterate(ca.Callback):
    """An nlpsol ``iteration_callback`` that keeps IPOPT's last iterate (``x``, ``f``, ``iterations``;
    the start until the first iteration) and asks IPOPT to stop (User_Requested_Stop) once a signal
    was received. Iterates IPOPT reaches after the signal are not kept: evaluations were aborted.

    n_x, n_g, n_p: the NLP's sizes; ``decode``: NLP x -> the problem's parameters (``parameters``);
    ``on_iteration(k, x, f, g)``: called with each kept iterate (progress lines, iteration history).
    """

    def __init__(self, name: str, x0, n_g: int, n_p: int = 0, decode: Callable = lambda x: x,
                 on_iteration: Optional[Callable] = None):
        ca.Callback.__init__(self)
        self.x = np.asarray(x0, dtype=float).ravel().copy()
        self.n_x, self.n_g, self.n_p, self.decode = self.x.size, int(n_g), int(n_p), decode
        self.on_iteration = on_iteration
        self.f, self.iterations, self._calls = math.nan, 0, 0
        self.construct(name, {})

    def get_n_in(self): return ca.nlpsol_n_out()
    def get_n_out(self): return 1
    def get_name_in(self, i): return ca.nlpsol_out(i)
    def get_name_out(self, i): return "stop"

    def get_sparsity_in(self, i):
        size = {"x": self.n_x, "f": 1, "g": self.n_g, "lam_x": self.n_x, "lam_g": self.n_g, "lam_p": self.n_p}
        return ca.Sparsity.dense(size[ca.nlpsol_out(i)], 1)

    def eval(self, arg):
        if _received is None:
            self.x = np.asarray(arg[0], dtype=float).ravel().copy()
            self.f = float(arg[1])
            self.iterations, self._calls = self._calls, self._calls + 1   # the first call is iteration 0
            if self.on_iteration is not None:
                self.on_iteration(self.iterations, self.x, self.f, np.asarray(arg[2], dtype=float).ravel())
        return [1.0 if _received is not None else 0.0]

    def parameters(self) -> np.ndarray:
        return np.asarray(self.decode(self.x), dtype=float).ravel()


def solve_or_interrupt(solver: ca.Function, last: LastIterate, **arguments) -> dict:
    """``solver(**arguments)``; ``RunInterrupted`` with ``last``'s iterate if a signal arrived meanwhile
    (IPOPT then returns early, or CasADi raises for an evaluation the signal aborted)."""
    try:
        solution = solver(**arguments)
    except (Exception, KeyboardInterrupt) as err:
        if as_interrupt(err) is None:
            raise
        solution = None
    if _received is not None:
        raise RunInterrupted(_received, last.parameters(), last.iterations, last.f) from None
    return solution


# --------------------------------------------------------------------------- run directories


def recorded(command: Callable[..., dict]) -> Callable[..., dict]:
    """A command's run function (cfg, plain, rundir, args, say) -> summary whose run directory,
    when an interrupt stops it, says so: summary.json with status "interrupted", the signal and the
    command's ``Interrupted.summary`` fields, after the provenance files if none were written yet.
    (Every file is written atomically: what the directory holds is complete.)"""
    @functools.wraps(command)
    def run(cfg, plain, rundir, args, say) -> dict:
        try:
            return command(cfg, plain, rundir, args, say)
        except (Exception, KeyboardInterrupt) as err:
            interrupt = as_interrupt(err)
            if interrupt is None:
                raise
            write_interrupted_summary(rundir, plain, args, interrupt)
            interrupt.detail = interrupt.detail or (f"{rundir.path} holds what was complete, and its summary.json "
                                                    "says the run was interrupted")
            if interrupt is err:
                raise
            raise interrupt from None
    return run


def write_interrupted_summary(rundir, plain: dict, args, err: Interrupted) -> None:
    """summary.json of an interrupted run (and config.yaml, config_original.yaml, manifest.json if
    the run stopped before writing them)."""
    manifest = rundir.path / "manifest.json"
    if manifest.is_file():
        sha = json.loads(manifest.read_text(encoding="utf-8")).get("config_sha256")
    else:
        sha = rundir.write_provenance(plain, args.config.read_text(), args.argv)
    rundir.write_json("summary.json", {"status": "interrupted", "success": False, "signal": err.signal_name,
                                       "exit_status": err.exit_status, **err.summary, "config_sha256": sha,
                                       "designopt_version": __version__})


# --------------------------------------------------------------------------- the last iterate


def save_last_iterate(err: Interrupted, rundir, plain: dict, command: str, what: str, summary: dict,
                      continue_with: str | None = None) -> Interrupted:
    """Write ``plain`` (the config to continue from) as last_iterate.yaml and give ``err`` the line's
    detail (``what`` is saved there, and the command that continues: ``continue_with``, else
    ``designopt COMMAND last_iterate.yaml``) and the summary's fields."""
    rundir.write_yaml("last_iterate.yaml", {k: v for k, v in plain.items() if v is not None})
    path = rundir.path / "last_iterate.yaml"
    again = continue_with or f"designopt {command} {path}"
    err.detail = f"{what} is saved in {path}: continue with `{again}`"
    err.summary.update({**summary, "last_iterate": "last_iterate.yaml", "continue": again})
    return err


def save_calibration_iterate(cfg, plain: dict, rundir, err: RunInterrupted) -> RunInterrupted:
    """An interrupted calibration's (weapon or trace fit) last iterate as the config to continue
    from: the calibrated parameters at it, the calibration section as given."""
    paths = [fp.path for fp in cfg.calibration.parameters]
    resumed = cfg
    resumed = with_values(resumed, paths, err.last_iterate)
    resumed_plain = dict(to_plain(resumed), calibration=plain.get("calibration"))
    return save_last_iterate(err, rundir, resumed_plain, "calibrate",
                             f"IPOPT stopped after {err.iterations} iteration{'s' if err.iterations != 1 else ''}; "
                             "the last iterate",
                             {"stage": "calibration", "iterations": err.iterations,
                              "parameters": dict(zip(paths, map(float, err.last_iterate)))})
