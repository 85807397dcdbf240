"""The CasADi integrators of a HybridSystem's phases: the time-scaled DAE of each phase, compiled
(designopt.engine.codegen) or interpreted, built on first use."""
from __future__ import annotations

import io
import math
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Optional

import casadi as ca
import numpy as np

from designopt.engine.codegen import (_BUILD_ESTIMATE_S, _IMPLICIT_RECIPE, _PLAIN_RECIPE, _RECIPE, _blockwise_jacobian,
                                      _cache_dir, _cflags, _compiler, _dae_function, _implicit_dae, _last_line,
                                      _library_name, _load_dae, _quiet, _with_constants, build_libraries)
from designopt.engine.records import _CHUNKS, Phase


class PhaseIntegrators:
    """HybridSystem's integrator construction (a mixin: the state lives on the HybridSystem)."""

    def _compile(self, ph: Phase) -> None:
        p, dae = self._scaled_dae(ph)
        constants = None   # appended to every call's p: the values of a value-independent library
        if self.compile:
            if self._compiled is None:   # first phase: build every phase's library at once
                self._compiled = self._compile_daes()
            if self._compiled.get(ph.name) is not None:
                dae = self._compiled[ph.name]
                if self.values is not None:
                    constants = np.concatenate([self.values, ph.values_tail, self.x_scale])
        elif self.values is not None and self.method != "collocation":
            # interpreted, from the same value-independent DAE a library is generated from (the
            # reference compiled runs are compared with bit for bit)
            dae = self._scaled_dae(ph, values=True)[1]
            if ph.implicit_values is not None:   # its derivatives the implicit ones, as the library's
                key = id(ph.rhs_values)   # one for the phases that share it, as their library
                if key not in self._implicit_daes:
                    self._implicit_daes[key] = _implicit_dae(*self._dae_and_jacobian(ph, "dae_interpreted", dae,
                                                                                     self.n_p + 1))
                dae = self._implicit_daes[key]
            constants = np.concatenate([self.values, ph.values_tail, self.x_scale])
        grid = list(np.linspace(0, 1, ph.samples + 1)[1:])
        chunk = ph.max_duration_s / _CHUNKS
        if self.method == "collocation":
            # Radau IIA collocation (order 5) on a fixed mesh: elements no longer than max_step_s
            # (over the phase's maximum duration, so shorter segments get finer elements); the
            # mesh is finest in the short in-bore phases, i.e. refined around each shot
            def make(name, out_grid, elements, strict=True):
                F = ca.integrator(name, "collocation", dae, 0.0, out_grid, {
                    "number_of_finite_elements": max(1, int(elements)), "interpolation_order": 3,
                    "collocation_scheme": "radau", "rootfinder": "newton",
                    "rootfinder_options": {"abstol": 1e-10, "max_iter": 30, "error_on_fail": strict}})
                return F if constants is None else _with_constants(F, constants)
            n_end = math.ceil(ph.max_duration_s / ph.max_step_s)
            n_search = math.ceil(chunk / ph.samples / ph.max_step_s)
            self._factory[ph.name] = {
                "end": lambda: make(f"{ph.name}_end", [1.0], n_end),
                "piece": lambda span: make(f"{ph.name}_piece", [1.0], math.ceil(span / ph.max_step_s)),
                # the search may cross a split (a kink) inside an element, where Newton can fail: its
                # samples past the first crossing are discarded and the crossing itself is refined by
                # the strict short integrator, whose last element then ends on the kink
                "search": lambda: make(f"{ph.name}_search", grid, n_search, strict=False),
                # refinements: a finer mesh is tried where Newton fails on the coarse one (contact onsets)
                "short": lambda: [make(f"{ph.name}_short{i}", [1.0], max(n_search, 2) * 4 ** i) for i in range(3)],
            }
        else:
            opts = {"reltol": self.rtol, "abstol": self.atol, "max_num_steps": 100_000,
                    "max_step_size": ph.max_step_s / ph.max_duration_s}
            if self.method == "cvodes":
                opts["second_order_correction"] = False
                opts["fsens_err_con"] = True
            # the search integrates chunks of max_duration / _CHUNKS: its step bound in tau is larger
            search_opts = dict(opts, max_step_size=ph.max_step_s / chunk)

            def make(kind, out_grid, options):
                F = ca.integrator(f"{ph.name}_{kind}", self.method, dae, 0.0, out_grid, options)
                return F if constants is None else _with_constants(F, constants)
            self._factory[ph.name] = {
                "end": lambda: make("end", [1.0], opts),
                # a graph piece of about ``span`` seconds: its step bound in tau sized for that span
                "piece": lambda span: make("piece", [1.0], dict(opts, max_step_size=ph.max_step_s / span)),
                # ``count`` consecutive graph pieces of one length, about ``span`` seconds each, in one
                # call: the state at the end of each (``_advance_run``)
                "run": lambda span, count: make(f"run{count}", [float(i) for i in range(1, count + 1)],
                                                dict(opts, max_step_size=ph.max_step_s / span)),
                "search": lambda: make("search", grid, search_opts),
                # output refinement (``output_rows``): a stretch of a few samples, on the search's grid,
                # its steps bounded by a sixteenth of the stretch only
                "dense": lambda: make("dense", grid, dict(opts, max_step_size=1 / 16)),
                "short": lambda: [make("short", [1.0], {k: v for k, v in opts.items() if k != "max_step_size"})],
            }
        self._chunk[ph.name] = chunk

    def _rhs_fn(self, name: str) -> ca.Function:
        """(x, p) -> dx/dt of phase ``name``, for evaluation at many states (output rows, grid
        states): by its compiled library where it has one (the interpreted map of the paper
        burst's right-hand side over its output rows took 1.2 s of a 9 s `simulate`), else
        ``Phase.rhs``."""
        if name not in self._rhs_fns:
            ph, lib = self.phases[name], (self._compiled or {}).get(name)
            fn = ph.rhs
            if lib is not None:
                x, p = ca.MX.sym("x", self.n_x), ca.MX.sym("p", self.n_p)
                scale = ca.DM(self.x_scale)
                tail = [] if self.values is None else [self.values, ph.values_tail, self.x_scale]
                # the DAE is dur f(xs scale) / scale in the scaled state xs, with dur after p
                args = [0, x / scale, ca.DM(0, 1), ca.vertcat(p, 1, ca.DM(np.concatenate(tail) if tail else
                                                                       np.zeros(0))), ca.DM(0, 1)]
                fn = ca.Function(f"rhs_{name}_compiled", [x, p], [lib.call(args)[0] * scale])
            self._rhs_fns[name] = fn
        return self._rhs_fns[name]

    def compiled_outputs(self, fn: ca.Function) -> Optional[ca.Function]:
        """``fn`` (x, p, c) compiled to C: a function of the state whose numbers all come in c (the
        model's ``values`` then a phase's ``values_tail``, e.g. coupled's signals), evaluated along
        trajectories (history.csv's rows, the metrics' samples). A library of its own, without
        derivatives (``_plain_source``), cached by a content hash as the DAEs' are, built wherever
        this system runs on compiled DAEs (1.5-3 s of gcc once, also where the DAEs' libraries were
        cached by a command that evaluates no signals). None, and the caller evaluates ``fn``'s SX:
        not compiled on value-independent libraries, no DAE library (whose warning said why: the
        outputs do not try gcc again), no compiler, or its build failed (a line says why)."""
        if not self.compile or self.values is None or not any((self._compiled or {}).values()):
            return None
        key = fn.name()
        if key not in self._outputs:
            self._outputs[key] = self._compiled_output(fn)
        return self._outputs[key]

    def _compiled_output(self, fn: ca.Function) -> Optional[ca.Function]:
        fname = _library_name("out", _PLAIN_RECIPE, fn.serialize())
        cache = _cache_dir()
        lib = cache / f"{fname}.so"
        if not lib.exists() or (loaded := _load_dae(fname, lib)) is None:
            exe = shutil.which(_compiler())
            if exe is None:
                return None
            fd = ca.Function(fname, fn.sx_in(), fn.call(fn.sx_in()))   # named as the library's symbol
            started = time.perf_counter()
            print(f"designopt: compiling the output signals of this model to C ({Path(exe).name} {_cflags()[0]}, "
                  f"a few seconds; once for its structure: cached in {cache}) ...", end="",
                  file=sys.stderr if not _quiet() else io.StringIO(), flush=True)
            try:
                cache.mkdir(parents=True, exist_ok=True)
                error = build_libraries(exe, {fname: (fd, lib, "plain")}, 1)[fname]
            except OSError as err:
                error = _last_line(err)
            loaded = _load_dae(fname, lib) if error is None else None
            print(f" {'failed' if loaded is None else 'done'} in {time.perf_counter() - started:.0f} s",
                  file=sys.stderr if not _quiet() else io.StringIO(), flush=True)
            _log_builds({fname: (fd, lib, ["output signals"], None)}, time.perf_counter() - started)
            if loaded is None:
                print(f"designopt: warning: the output signals stay interpreted ({error or f'cannot load {lib}'})",
                      file=sys.stderr)
                return None
        return loaded

    def _flow(self, name: str) -> tuple:
        """(x, p, the right-hand side of phase ``name``) as SX: expanded once per phase for the
        rates of its guards and peaks (each call copies the whole right-hand side)."""
        if name not in self._flows:
            xp, p = ca.SX.sym("x", self.n_x), ca.SX.sym("p", self.n_p)
            self._flows[name] = (xp, p, self.phases[name].rhs(xp, p))
        return self._flows[name]

    def _guard_rate(self, key) -> ca.Function:
        """(phase, guard: -1 its own, i split i) -> Function (x, p) -> (g, dg/dt along the flow, f);
        made on first use (``_rate``): a design model's phases have many guards and peaks that a
        run never refines."""
        name, i = key
        ph = self.phases[name]
        xp, p, f = self._flow(name)
        g = (ph.guard if i == -1 else ph.splits[i])(xp, p)
        return ca.Function(f"{name}_grate{i + 1}", [xp, p], [g, ca.jtimes(g, xp, f), f])

    def _extremum_rate(self, key) -> ca.Function:
        """(peak, phase) -> Function (x, p) -> (e, de/dt, d^2e/dt^2 along the flow); on first use
        (``_peak_rate``)."""
        peak, name = key
        xp, p, f = self._flow(name)
        e = next(pk for pk in self.peaks if pk.name == peak).expr(xp, p)
        de = ca.jtimes(e, xp, f)
        return ca.Function(f"{peak}_{name}_rate", [xp, p], [e, de, ca.jtimes(de, xp, f)])

    def _scaled_dae(self, ph: Phase, values: bool = False):
        """(p, the integrator DAE of ``ph``): scaled state, time-scaled, duration as the parameter
        after p. ``values``: from ``rhs_values``, with the model's values c and the state scale
        as the parameters after the duration (a DAE that holds no number of the config)."""
        xs = ca.SX.sym("xs", self.n_x)        # scaled state
        p = ca.SX.sym("p", self.n_p)
        dur = ca.SX.sym("duration")
        if values:
            c = ca.SX.sym("c", self.values.size + len(ph.values_tail))
            scale = ca.SX.sym("x_scale", self.n_x)
            f = ph.rhs_values(xs * scale, p, c)
            return p, {"x": xs, "p": ca.vertcat(p, dur, c, scale), "ode": dur * f / scale}
        scale = ca.DM(self.x_scale)
        f = ph.rhs(xs * scale, p)
        return p, {"x": xs, "p": ca.vertcat(p, dur), "ode": dur * f / scale}

    def _dae_and_jacobian(self, ph: Phase, name: str, dae: dict, n_diff: Optional[int]) -> tuple:
        """(``dae`` of ``ph`` as a Function named ``name``, its implicit Jacobian or None): what a
        library is generated from (``_compile_daes``) and what the interpreted path integrates
        (``_compile``), made the same way, so the two take the same steps."""
        fd = _dae_function(name, dae)
        implicit = self.values is not None and ph.implicit_values is not None
        return fd, (self._implicit_jacobian(ph, fd, n_diff) if implicit else None)

    def _implicit_jacobian(self, ph: Phase, fd: ca.Function, n_diff: int) -> ca.Function:
        """``fd.jacobian()`` (name and scheme; ``fd`` a ``_scaled_dae(ph, values=True)``) with the
        robot's accelerations a differentiated implicitly: the right-hand side and the residual
        r = M a - (Q - bias) of ``ph.implicit_values`` differentiated with a held, then
        da = -M^-1 dr, M = dr/da (eq. 11; the implicit-function theorem), instead of through the
        operations of the symbolic solve that gives a. The same derivatives to round-off, in a
        fraction of the operations (benchmarks/implicit_accelerations.py). The blocks by the state
        and the first ``n_diff`` parameters (p and the duration); the others' are structurally zero,
        as in ``codegen._blockwise_jacobian``. Forward directions are this Jacobian times their
        seeds (``_implicit_dae``, ``codegen._load_dae``)."""
        rhs_a, accelerations = ph.implicit_values
        ins = fd.sx_in()
        xs, pf = ins[1], ins[3]
        n_c = self.values.size + len(ph.values_tail)
        p, dur = pf[:self.n_p], pf[self.n_p]
        c, scale = pf[self.n_p + 1:self.n_p + 1 + n_c], pf[self.n_p + 1 + n_c:]
        a = ca.SX.sym("a", accelerations.size1_out(0))
        f_a, r = rhs_a(xs * scale, p, c, a)
        ode_a = dur * f_a / scale
        by = [xs, pf[:n_diff]]
        da = -ca.solve(ca.jacobian(r, a), ca.horzcat(*[ca.jacobian(r, v) for v in by]))
        total = ca.horzcat(*[ca.jacobian(ode_a, v) for v in by]) + ca.mtimes(ca.jacobian(ode_a, a), da)
        total = ca.substitute(total, a, accelerations(xs * scale, p, c))
        ode_x = total[:, :xs.numel()]
        ode_p = ca.horzcat(total[:, xs.numel():], ca.SX(xs.numel(), pf.numel() - n_diff))
        return _blockwise_jacobian(fd, ins, fd.call(ins), n_diff, ode_blocks={1: ode_x, 3: ode_p})

    def _compile_daes(self) -> dict[str, Optional[ca.Function]]:
        """Every phase's integrator DAE compiled to C (``_CFLAGS``) and loaded by ``casadi.external``.

        A library is named by a hash of what its C source is generated from (the serialized DAE,
        the code-generation recipe ``_RECIPE``, casadi version, machine, compiler and flags), so
        phases with the same right-hand side (the carrier's return, the lock time and the
        settling all move the robot with the carrier in battery or returning) share one, and a
        warm cache costs neither differentiation nor code generation. Libraries live in
        $DESIGNOPT_CACHE (default ~/.cache/designopt). Missing ones are generated and compiled in
        parallel, each under a temporary name then moved into place (atomic), and each under a
        lock file, so that concurrent processes (Pareto workers, test workers) build it once. A
        phase whose library cannot be built (no compiler, compiler error) stays interpreted
        (None); one line on stderr says so.

        Long: the build of missing libraries (hash, lock, parallel gcc, atomic move) and the
        message when none can be built share the list of phases and their hashes.
        """
        cc = _compiler()
        cache = _cache_dir()
        out: dict[str, Optional[ca.Function]] = {}
        todo: dict[str, tuple] = {}   # fname -> (DAE Function, library, phases)
        # with values, the derivatives by p and the duration only: c and the scale are constants
        n_diff = self.n_p + 1 if self.values is not None else None
        # one hash per DAE: phases with one rhs_values share theirs, the others have their own
        named: dict = {}   # rhs_values id or phase name -> (fname, DAE, loaded library or None)
        for ph in self.phases.values():
            which = id(ph.rhs_values) if self.values is not None else ph.name
            shared = named.get(which)
            if shared is None:
                dae = self._scaled_dae(ph, values=self.values is not None)[1]
                implicit = self.values is not None and ph.implicit_values is not None
                fname = _library_name("dae", _IMPLICIT_RECIPE if implicit else _RECIPE,
                                      _dae_function("dae", dae).serialize(), n_diff)
                lib = cache / f"{fname}.so"
                shared = named[which] = (fname, dae, implicit,
                                         _load_dae(fname, lib, implicit) if lib.exists() else None)
            fname, dae, implicit, out[ph.name] = shared
            if out[ph.name] is None:   # missing, or unreadable (e.g. truncated by a crash)
                if fname not in todo:
                    fd, jac = self._dae_and_jacobian(ph, fname, dae, n_diff)
                    todo[fname] = (fd, cache / f"{fname}.so", [], n_diff, jac)
                todo[fname][2].append(ph.name)
        if not todo:
            return out
        failures = []
        exe = shutil.which(cc)
        if exe is None:
            failures.append(f"compiler {cc!r} not found")
        else:
            try:
                cache.mkdir(parents=True, exist_ok=True)
            except OSError as err:
                failures.append(_last_line(err))
            else:
                workers = max(1, min(len(todo), os.cpu_count() or 1))
                started = time.perf_counter()
                # one line: what is built and for how long, completed by the time it took
                print(f"designopt: compiling {len(todo)} right-hand side librar{'y' if len(todo) == 1 else 'ies'} "
                      f"of this model to C ({Path(exe).name} {_cflags()[0]}, {workers} at a time, roughly "
                      f"{_BUILD_ESTIMATE_S * math.ceil(len(todo) / workers):.0f} s on an idle 2-core machine, several times "
                      f"that when it is busy; once "
                      f"{'for its structure, whatever its values' if self.values is not None else 'for its values'}: "
                      f"cached in {cache}) ...", end="", file=sys.stderr if not _quiet() else io.StringIO(),
                      flush=True)
                errors = build_libraries(exe, {fname: (fd, lib, n_d, jac) for fname, (fd, lib, _, n_d, jac)
                                               in todo.items()}, workers)
                for fname, (_, lib, names, _, jac) in todo.items():
                    error = errors[fname]
                    loaded = _load_dae(fname, lib, jac is not None) if error is None else None
                    if error is None and loaded is None:
                        error = f"cannot load {lib}"
                    if error is not None:
                        failures.append(error)
                    for name in names:
                        out[name] = loaded
                print(f" {'failed' if failures else 'done'} in {time.perf_counter() - started:.0f} s",
                      file=sys.stderr if not _quiet() else io.StringIO(), flush=True)
                _log_builds(todo, time.perf_counter() - started)
        if failures:
            n = sum(v is None for v in out.values())
            print(f"designopt: warning: {n} of {len(out)} phase(s) not compiled, using the interpreted "
                  f"right-hand side ({failures[0]})", file=sys.stderr)
        return out


def _log_builds(todo: dict, seconds: float) -> None:
    """$DESIGNOPT_BUILD_LOG=FILE: a line per library built (its name, the build's seconds, the
    phases it serves and, under pytest, the test that built it), to find which tests of the
    suite pay for a model structure of their own."""
    path = os.environ.get("DESIGNOPT_BUILD_LOG")
    if not path:
        return
    test = os.environ.get("PYTEST_CURRENT_TEST", "").rsplit(" (", 1)[0]
    with open(path, "a") as log:
        for fname, (_, _, names, *_) in todo.items():
            log.write(f"{fname}\t{seconds:.1f}\t{','.join(names)}\t{test}\n")
