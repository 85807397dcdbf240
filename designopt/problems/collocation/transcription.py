"""The direct collocation (Radau) of the reduced robot on the reference's mesh: states,
defects, the peak epigraphs and constraints, and the metrics at each collocation point."""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from designopt.config import Config
from designopt.design_terms import COMPRESSIONS, TERMS
from designopt.model import dispersion
from designopt.problems.collocation.nlp import BlockDerivatives, BlockNLP
from designopt.problems.collocation.reduced import ReducedRobot
from designopt.problems.collocation.reference import Reference, radau
from designopt.problems.terms import SIMULATED_TERM

#: the peak and RMS terms (designopt.design_terms) -> the coordinate they measure (None: every
#: suspension unit's compression, the reduced robot's U)
PEAK_TERMS = {n: None if t.signals == COMPRESSIONS else t.signals[0] for n, t in TERMS.items() if t.kind == "peak"}
RMS_TERMS = {n: t.signals[0] for n, t in TERMS.items() if t.kind == "rms"}


# =========================================================================== the transcription


@dataclass
class Scales:
    """Nominal magnitudes of the free rows' deviation from rest, velocity, momentum and its rate."""

    q_base: np.ndarray
    q: np.ndarray
    v: np.ndarray
    p: np.ndarray
    f: np.ndarray

    @classmethod
    def of(cls, red: ReducedRobot, ref: Reference) -> "Scales":
        mom, rate = physics_along(red, ref, ref.q, ref.qdot, ref.theta)[:2]
        base = ref.q_rest[red.free]

        def size(a):
            peak = np.max(np.abs(a), axis=1)
            return np.maximum(peak, 1e-6 * peak.max())
        return cls(base, size(ref.q[red.free] - base[:, None]), size(ref.qdot[red.free]), size(mom), size(rate))


def physics_along(red: ReducedRobot, ref: Reference, q, qdot, theta):
    """ReducedRobot.physics at every collocation point of ``ref`` (numpy arrays, one column a point)."""
    out = red.physics.map(q.shape[1])(q, qdot, theta, ref.F_barrel[None, :])
    return [np.asarray(v) for v in out]


def suspension_scale(cfg: Config, norm: dict, weights: dict):
    """The length in which suspension travel enters the NLP (None: not needed)."""
    limit = cfg.design.constraints.suspension_travel_max_m
    if limit is not None:
        return limit
    return norm["suspension_travel"] if weights.get("suspension_travel", 0) > 0 else None


class Transcription:
    """The collocation NLP of one pass: its blocks and rows, the starting point from the
    reference, and the decoding of a solution."""

    def __init__(self, red: ReducedRobot, derivs: dict, scales: Scales, ref: Reference, cfg: Config, *,
                 scale, lower, upper, norm: dict, weights: dict):
        """The NLP's variable layout, then its rows block by block (defects, rest state, peaks,
        RMS, muzzle, constraints) and its start from the reference.

        Long: every block indexes the same layout arrays, built at the top."""
        design = cfg.design
        cons = design.constraints
        d = design.collocation.degree
        _, C, _ = radau(d)
        nr, n_p = len(red.free), red.n_p
        N = ref.times.size
        self.red, self.ref, self.scales, self.cfg = red, ref, scales, cfg
        self.scale = np.asarray(scale, dtype=float)
        self.norm, self.weights = norm, weights
        self.duration = cfg.simulation.duration_s
        names = red.names
        self.peaks = [t for t in PEAK_TERMS if weights.get(t, 0) > 0]
        self.rms = [t for t in RMS_TERMS if weights.get(t, 0) > 0]
        self.muzzle = weights.get("muzzle", 0) > 0
        for t in self.peaks + self.rms:
            dof = {**PEAK_TERMS, **RMS_TERMS}[t]
            if dof is not None and dof not in names:
                raise ValueError(f"objective term {t!r} needs the coordinate {dof!r}, which this robot locks")
        recoil = cons.recoil_travel_max_m if "recoil" in names else None
        self.travel = suspension_scale(cfg, norm, weights)
        n_u = 3 if self.travel else 0

        # --- variable layout. Point j holds y_q, y_v, y_p, y_f (and u: suspension travel from rest).
        # Whatever every point uses (the design, the rest state, the epigraph variables, the rest
        # compressions) has a copy per element, equal to the next one's by linear rows, and each
        # RMS integral is a running sum per element: no dense row or column, which the sparse
        # LDL' of the KKT system (MUMPS) would pay for in fill-in and delayed pivots
        n_el = N // d
        lifted = (("s", n_p), ("rest", nr), ("tau", len(self.peaks)), ("e", n_u), ("acc", len(self.rms)))
        layout, n = {}, 0
        for key, size in lifted + (("rho", len(self.rms)), ("mu", int(self.muzzle)), ("points", 4 * nr * N),
                                   ("u", n_u * N)):
            count = size * (n_el if key in dict(lifted) else 1)
            layout[key] = np.arange(n, n + count)
            n += count
        for key, size in lifted:
            layout[key] = layout[key].reshape(n_el, size)
        self.layout, self.n_z = layout, n
        Y = layout["points"].reshape(N, 4, nr)
        yq, yv, yp, yf = (Y[:, k, :] for k in range(4))    # (N, nr)
        U = layout["u"].reshape(N, n_u)
        el = np.arange(N) // d                              # element of each point
        # the copies each point uses
        s_of, rest_of, tau_of, e_of = (layout[key][el] for key in ("s", "rest", "tau", "e"))
        nlp = BlockNLP(n)
        self.nlp = nlp
        for key, size in lifted:
            if key != "acc" and size:
                rows = nlp.rows(size * (n_el - 1), 0.0, 0.0).reshape(n_el - 1, size, 1)
                nlp.linear(rows, np.stack([layout[key][1:], layout[key][:-1]], axis=-1), [1.0, -1.0])

        # --- collocation (linear): sum_k C[k, j] y_k = h f_j / S for q and p; q starts at rest, p at 0
        h = np.diff(ref.edges)
        for e in range(n_el):
            pts = np.arange(e * d, e * d + d)
            start_q = layout["rest"][0] if e == 0 else yq[e * d - 1]
            start_p = None if e == 0 else yp[e * d - 1]
            for j in range(d):
                for y, y_start, rate, ratio in ((yq, start_q, yv, scales.v / scales.q),
                                                (yp, start_p, yf, scales.f / scales.p)):
                    rows = nlp.rows(nr, 0.0, 0.0)
                    if y_start is not None:
                        nlp.linear(rows, y_start, C[0, j])
                    for k in range(d):
                        nlp.linear(rows, y[pts[k]], C[k + 1, j])
                    nlp.linear(rows, rate[pts[j]], -h[e] * ratio)

        # --- the points: momentum definition and balance, wheel loads (, compression - rest - u = 0)
        W4 = red.weight / 4
        rows = [nlp.rows(nr * N, 0.0, 0.0).reshape(N, nr).T, nlp.rows(nr * N, 0.0, 0.0).reshape(N, nr).T,
                nlp.rows(4 * N, design.wheel_load_margin_N / W4, np.inf).reshape(N, 4).T]
        if n_u:
            r = nlp.rows(3 * N, 0.0, 0.0).reshape(N, 3).T
            nlp.linear(r, e_of.T, -1.0)
            nlp.linear(r, U.T, -1.0)
            rows.append(r)
        nlp.block(derivs["point"], np.vstack([yq.T, yv.T, yp.T, yf.T, s_of.T]), ref.bolt_data, np.vstack(rows))

        # --- the rest state: static equations (, sinkage, compressions at rest = e)
        rest_rows = [nlp.rows(nr, 0.0, 0.0)]
        if cons.static_sinkage_max_m is not None:
            rest_rows.append(nlp.rows(4, -np.inf, 0.0))
        if n_u:
            r = nlp.rows(3, 0.0, 0.0)
            nlp.linear(r, layout["e"][0], -1.0)
            rest_rows.append(r)
        bolt_rest = ref.q_rest[red.bolt]
        nlp.block(derivs["rest"], np.concatenate([layout["rest"][0], layout["s"][0]])[:, None], [[bolt_rest]],
                  np.concatenate(rest_rows)[:, None])

        # --- peaks (epigraph), recoil travel: linear in the scaled deviations
        def deviation_rows(dof, lb, ub, factor):
            i = names.index(dof)
            rows = nlp.rows(N, lb, ub)
            nlp.linear(rows, yq[:, i], factor * scales.q[i])
            nlp.linear(rows, rest_of[:, i], -factor * scales.q[i])
            return rows
        for k, t in enumerate(self.peaks):
            for sign in (1.0, -1.0):
                if PEAK_TERMS[t] is None:   # suspension travel
                    rows = nlp.rows(3 * N, -np.inf, 0.0)
                    nlp.linear(rows, U.ravel(), sign * self.travel / norm[t])
                    nlp.linear(rows, np.repeat(tau_of[:, k], 3), -1.0)
                else:
                    rows = deviation_rows(PEAK_TERMS[t], -np.inf, 0.0, sign / norm[t])
                    nlp.linear(rows, tau_of[:, k], -1.0)
        if recoil is not None:
            deviation_rows("recoil", -1.0, 1.0, 1.0 / recoil)

        # --- RMS: acc_e = acc_(e-1) + sum over e's points of w_j (dev_j / norm)^2 / T; acc_last <= rho^2
        for k, t in enumerate(self.rms):
            i = names.index(RMS_TERMS[t])
            acc = layout["acc"][:, k]
            rows = nlp.rows(n_el, 0.0, 0.0)
            nlp.linear(rows, acc, -1.0)
            nlp.linear(rows[1:], acc[:-1], 1.0)
            coef = ref.weights / self.duration * (scales.q[i] / norm[t]) ** 2
            nlp.block(derivs["square"], np.vstack([yq[:, i], rest_of[:, i]]), coef[None, :], rows[el][None, :])
            last = nlp.rows(1, -np.inf, 0.0)
            nlp.linear(last, acc[-1:], 1.0)
            nlp.block(derivs["neg_square"], layout["rho"][k:k + 1, None], None, last[:, None])

        # --- muzzle: per round, theta <= mu norm (in hav form)
        if self.muzzle:
            exits = np.array(ref.exits, dtype=int)
            n_x = exits.size
            inputs = np.vstack([yq[exits].T, rest_of[exits].T, np.repeat(layout["mu"][:, None], n_x, axis=1)])
            data = np.vstack([ref.q[red.bolt, exits], np.full(n_x, bolt_rest), np.full(n_x, norm["muzzle"])])
            nlp.block(derivs["muzzle"], inputs, data, nlp.rows(n_x, -np.inf, 0.0)[None, :])

        # --- objective and bounds
        c = np.zeros(n)
        for key, terms in (("tau", self.peaks), ("rho", self.rms), ("mu", ["muzzle"] if self.muzzle else [])):
            c[layout[key][0] if key == "tau" else layout[key]] = [weights[t] for t in terms]
        self.objective = c
        self.lbx, self.ubx = np.full(n, -np.inf), np.full(n, np.inf)
        self.lbx[layout["s"]] = np.asarray(lower) / self.scale
        self.ubx[layout["s"]] = np.asarray(upper) / self.scale
        for key in ("tau", "rho", "mu"):
            self.lbx[layout[key]] = 0.0
        if n_u and cons.suspension_travel_max_m is not None:
            self.lbx[layout["u"]], self.ubx[layout["u"]] = -1.0, 1.0
        # the model is smooth only with its stops disengaged: the gun within its mount travel, each
        # hub below its droop stop (hub travel >= 0); bounds, so that no iterate reaches a stop
        limits = {hub: (0.0, np.inf) for hub in ("front_left_hub", "front_right_hub", "rear_hub") if hub in names}
        if "recoil" in names:
            # from the mount's free position (the recoil coordinate's zero): the stops, or a tighter limit
            travel = min(cfg.robot.mount.travel_m, cons.mount_travel_max_m or np.inf)
            limits["recoil"] = (-travel, travel)
        for name, (lo, hi) in limits.items():
            i = names.index(name)
            for cols in (yq[:, i], layout["rest"][:, i]):
                self.lbx[cols] = (lo - scales.q_base[i]) / scales.q[i]
                self.ubx[cols] = (hi - scales.q_base[i]) / scales.q[i]

    # -- values ----------------------------------------------------------------------------------
    def start(self) -> np.ndarray:
        """The reference as a point of this NLP: it solves the reduced model at its own design."""
        red, ref, sc, L = self.red, self.ref, self.scales, self.layout
        r = red.free
        mom, rate, _, dl, _ = physics_along(red, ref, ref.q, ref.qdot, ref.theta)
        z = np.zeros(self.n_z)
        z[L["s"]] = ref.theta / self.scale
        z[L["rest"]] = (ref.q_rest[r] - sc.q_base) / sc.q
        Y = np.stack([(ref.q[r] - sc.q_base[:, None]) / sc.q[:, None], ref.qdot[r] / sc.v[:, None],
                      mom / sc.p[:, None], rate / sc.f[:, None]], axis=1)   # (nr, 4, N)
        z[L["points"]] = np.transpose(Y, (2, 1, 0)).ravel()
        if self.travel:
            rest_dl = np.asarray(red.physics(ref.q_rest, 0 * ref.q_rest, ref.theta, 0)[3]).ravel()
            z[L["e"]] = rest_dl / self.travel
            z[L["u"]] = ((dl - rest_dl[:, None]) / self.travel).T.ravel()
        values = point_metrics(red, ref, ref.q, ref.qdot, ref.q_rest, ref.theta, self.duration)
        z[L["tau"]] = [values[t] / self.norm[t] for t in self.peaks]
        z[L["rho"]] = [values[t] / self.norm[t] for t in self.rms]
        d = self.cfg.design.collocation.degree
        for k, t in enumerate(self.rms):
            i = red.robot.index(RMS_TERMS[t])
            terms = ref.weights * (ref.q[i] - ref.q_rest[i]) ** 2 / self.duration / self.norm[t] ** 2
            z[L["acc"][:, k]] = np.cumsum(terms.reshape(-1, d).sum(axis=1))
        if self.muzzle:
            z[L["mu"]] = values["muzzle"] / self.norm["muzzle"]
        return z

    def decode(self, z):
        """(theta, full q and qdot at the points, full rest state) of a solution."""
        red, ref, sc, L = self.red, self.ref, self.scales, self.layout
        z = np.asarray(z)
        Y = z[L["points"]].reshape(-1, 4, len(red.free))
        q, qdot = ref.q.copy(), ref.qdot.copy()           # the bolt rows stay prescribed
        q[red.free] = sc.q_base[:, None] + sc.q[:, None] * Y[:, 0, :].T
        qdot[red.free] = sc.v[:, None] * Y[:, 1, :].T
        q_rest = ref.q_rest.copy()
        q_rest[red.free] = sc.q_base + sc.q * z[L["rest"][0]]
        return z[L["s"][0]] * self.scale, q, qdot, q_rest


def point_metrics(red: ReducedRobot, ref: Reference, q, qdot, q_rest, theta, duration: float) -> dict:
    """The objective terms (and the lowest wheel load) of full states at ``ref``'s collocation
    points: peaks and RMS of the deviation from ``q_rest``, muzzle error at the exits."""
    rm = red.robot
    _, _, loads, dl, direction = physics_along(red, ref, q, qdot, theta)
    rest = red.physics(q_rest, 0 * q_rest, theta, 0)
    out = {}
    for t, dof in list(PEAK_TERMS.items()) + list(RMS_TERMS.items()):
        if dof is None:
            dev = dl - np.asarray(rest[3])            # suspension units
        elif dof in rm.coordinates:
            dev = q[rm.index(dof)] - q_rest[rm.index(dof)]
        else:
            continue
        out[t] = (float(np.max(np.abs(dev))) if t in PEAK_TERMS
                  else math.sqrt(float(np.sum(ref.weights * dev ** 2)) / duration))
    e0 = np.asarray(rest[4]).ravel()
    out["muzzle"] = max((float(dispersion.pointing_error(dispersion.pointing_haversine(direction[:, k], e0)))
                         for k in ref.exits), default=0.0)
    out["wheel_load_min_N"] = float(np.min(loads))
    return out


def full_metrics(red: ReducedRobot, ref: Reference, duration: float) -> dict:
    """The full simulation's own metrics of the same terms (peaks on its dense output, muzzle
    errors at its events): what the reduced model's are compared with."""
    m = ref.run.metrics
    out = {}
    for t in point_metrics(red, ref, ref.q, ref.qdot, ref.q_rest, ref.theta, duration):
        key = SIMULATED_TERM.get(t, t)
        if key in m:
            out[t] = float(max(m[key]) if isinstance(m[key], list) else m[key])
    return out


def point_functions(red: ReducedRobot, sc: Scales, scale, *, travel=None, sinkage_max=None) -> dict:
    """The block Functions of the transcription (scaled), with their derivatives."""
    nr, n_p = len(red.free), red.n_p
    W4 = red.weight / 4
    base, size = ca.DM(sc.q_base), ca.DM(sc.q)
    y = ca.SX.sym("y", 4 * nr + n_p)
    yq, yv, yp, yf = (y[k * nr:(k + 1) * nr] for k in range(4))
    data = ca.SX.sym("forcing", 3)   # bolt, bolt_dot, F_barrel
    q = red.full(base + size * yq, data[0])
    qdot = red.full(ca.DM(sc.v) * yv, data[1])
    mom, rate, loads, dl, _ = red.physics(q, qdot, y[4 * nr:] * ca.DM(scale), data[2])
    out = [(mom - ca.DM(sc.p) * yp) / ca.DM(sc.p), yf - rate / ca.DM(sc.f), loads / W4]
    if travel:
        out.append(dl / travel)
    fns = {"point": ca.Function("point", [y, data], [ca.vertcat(*out)])}

    yr = ca.SX.sym("y", nr + n_p)
    bolt = ca.SX.sym("bolt_rest")
    theta = yr[nr:] * ca.DM(scale)
    _, rate, loads, dl, _ = red.physics(red.full(base + size * yr[:nr], bolt), ca.DM.zeros(nr + 1), theta, 0)
    out = [rate / red.weight]
    if sinkage_max is not None:
        # (load / k_z)^(2/3) <= limit, as load <= k_z limit^1.5 (smooth at any load)
        out.append((loads - ca.substitute(ca.SX(red.k_z), red.p, theta) * sinkage_max ** 1.5) / W4)
    if travel:
        out.append(dl / travel)
    fns["rest"] = ca.Function("rest", [yr, bolt], [ca.vertcat(*out)])

    a, c, rho = ca.SX.sym("a", 2), ca.SX.sym("c"), ca.SX.sym("rho")
    fns["square"] = ca.Function("square", [a, c], [c * (a[0] - a[1]) ** 2])
    fns["neg_square"] = ca.Function("neg_square", [rho, ca.SX.sym("none", 0)], [-rho ** 2])

    ym = ca.SX.sym("y", 2 * nr + 1)
    dm = ca.SX.sym("exit", 3)   # bolt at exit, bolt at rest, norm

    def bore(q_free, b):
        return red.physics(red.full(base + size * q_free, b), ca.DM.zeros(nr + 1), ca.DM.zeros(n_p), 0)[4]
    hav = dispersion.pointing_haversine(bore(ym[:nr], dm[0]), bore(ym[nr:2 * nr], dm[1]))
    fns["muzzle"] = ca.Function("muzzle", [ym, dm], [dispersion.pointing_error_row(hav, ym[-1], dm[2])])
    return {k: BlockDerivatives(f) for k, f in fns.items()}
