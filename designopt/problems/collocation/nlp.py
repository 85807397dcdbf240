"""A sparse NLP assembled block by block (variables, bounds, constraints) for IPOPT."""
from __future__ import annotations

import casadi as ca
import numpy as np

# =========================================================================== the sparse NLP


class BlockNLP:
    """An NLP whose constraints are sums of small nonlinear blocks plus a sparse linear part.

    g(z) = sum over blocks of scatter(fn(z[inputs], data)) + A z; the objective is linear. Each
    block Function gets dense derivatives of its own (SX Jacobian, upper-triangular Hessian of
    lambda' fn), mapped over its instances and scattered: the exact Jacobian and Hessian of the
    Lagrangian without a colouring of the whole NLP.
    """

    def __init__(self, n_z: int):
        self.n_z = n_z
        self.blocks = []
        self.lin_r, self.lin_c, self.lin_v = [], [], []
        self.lbg, self.ubg = [], []

    @property
    def n_g(self) -> int:
        return len(self.lbg)

    def rows(self, n: int, lb, ub) -> np.ndarray:
        start = self.n_g
        self.lbg += np.broadcast_to(lb, (n,)).astype(float).tolist()
        self.ubg += np.broadcast_to(ub, (n,)).astype(float).tolist()
        return np.arange(start, start + n)

    def linear(self, rows, cols, values) -> None:
        rows, cols = np.broadcast_arrays(np.asarray(rows), np.asarray(cols))
        self.lin_r.append(rows.ravel()); self.lin_c.append(cols.ravel())
        self.lin_v.append(np.broadcast_to(values, rows.shape).ravel().astype(float))

    def block(self, derivs: "BlockDerivatives", inputs, data, rows) -> None:
        inputs, rows = np.atleast_2d(inputs), np.atleast_2d(rows)
        data = np.zeros((0, inputs.shape[1])) if data is None else np.atleast_2d(data)
        for col in inputs.T:
            if np.unique(col).size != col.size:
                raise ValueError(f"block {derivs.fn.name()} takes a variable twice")
        self.blocks.append((derivs, inputs, data, rows))

    def _scatter(self, r, c, n_rows, values):
        """The n_rows x n_z matrix of entries (r, c, values), duplicates added (MX, or DM for DM values)."""
        key = c.astype(np.int64) * n_rows + r
        unique, where = np.unique(key, return_inverse=True)
        # index lists as Python ints (.tolist()): SWIG converts a list of NumPy integers element by
        # element, 28x slower (17 s of a 150 s collocation solve, measured)
        sp = ca.Sparsity.triplet(n_rows, self.n_z, (unique % n_rows).tolist(), (unique // n_rows).tolist())
        P = ca.DM(ca.Sparsity.triplet(unique.size, key.size, where.tolist(), list(range(key.size))), 1.0)
        nz = ca.mtimes(P, values)
        return ca.DM(sp, nz) if isinstance(nz, ca.DM) else ca.MX(sp, nz)

    def solver(self, objective: np.ndarray, opts: dict):
        z = ca.MX.sym("z", self.n_z)
        lam = ca.MX.sym("lam_g", self.n_g)
        p, lam_f = ca.MX.sym("p", 0), ca.MX.sym("lam_f")
        lin_r, lin_c = np.concatenate(self.lin_r), np.concatenate(self.lin_c)
        lin_v = np.concatenate(self.lin_v)
        g = ca.mtimes(ca.DM(self._scatter(lin_r, lin_c, self.n_g, ca.DM(lin_v))), z)
        jr, jc, jv = [lin_r], [lin_c], [ca.DM(lin_v)]
        hr, hc, hv = [], [], []
        for d, inputs, data, rows in self.blocks:
            n = inputs.shape[1]
            W = ca.reshape(z[inputs.ravel(order="F").tolist()], inputs.shape[0], n)
            L = ca.reshape(lam[rows.ravel(order="F").tolist()], rows.shape[0], n)
            D = ca.DM(data)
            out = d.fn.map(n)(W, D)
            S = ca.DM(ca.Sparsity.triplet(self.n_g, rows.size, rows.ravel(order="F").tolist(), list(range(rows.size))), 1.0)
            g += ca.mtimes(S, ca.vec(out))
            jr.append(rows[d.jac_rows].ravel(order="F")); jc.append(inputs[d.jac_cols].ravel(order="F"))
            jv.append(ca.vec(d.jac.map(n)(W, D)))
            a, b = inputs[d.hess_rows], inputs[d.hess_cols]
            hr.append(np.minimum(a, b).ravel(order="F")); hc.append(np.maximum(a, b).ravel(order="F"))
            hv.append(ca.vec(d.hess.map(n)(W, D, L)))
        J = self._scatter(np.concatenate(jr), np.concatenate(jc), self.n_g, ca.vertcat(*jv))
        H = self._scatter(np.concatenate(hr), np.concatenate(hc), self.n_z, ca.vertcat(*hv))
        c = ca.DM(objective)
        f = ca.dot(c, z)
        derivs = {
            "grad_f": ca.Function("grad_f", [z, p], [f, c], ["x", "p"], ["f", "grad_f_x"]),
            "jac_g": ca.Function("jac_g", [z, p], [g, J], ["x", "p"], ["g", "jac_g_x"]),
            "hess_lag": ca.Function("hess_lag", [z, p, lam_f, lam], [H], ["x", "p", "lam_f", "lam_g"],
                                    ["triu_hess_gamma_x_x"]),
        }
        nlp = {"x": z, "f": f, "g": g}
        return ca.nlpsol("collocation", "ipopt", nlp, dict(opts, **derivs)), nlp, derivs


class BlockDerivatives:
    """A block Function (w, data) -> out with the nonzeros of its Jacobian and Hessian."""

    def __init__(self, fn: ca.Function):
        self.fn = fn
        w, data = ca.SX.sym("w", fn.size1_in(0)), ca.SX.sym("data", fn.size1_in(1))
        out = fn(w, data)
        J = ca.jacobian(out, w)
        self.jac_rows, self.jac_cols = (np.array(v, dtype=int) for v in J.sparsity().get_triplet())
        self.jac = ca.Function(f"{fn.name()}_jac", [w, data], [J.nz[:]])
        lam = ca.SX.sym("lam", out.numel())
        H = ca.triu(ca.hessian(ca.dot(lam, out), w)[0])
        self.hess_rows, self.hess_cols = (np.array(v, dtype=int) for v in H.sparsity().get_triplet())
        h = H.nz[:]
        # NaN = 0 * inf where a power-law stop is disengaged; the term is identically 0 there
        self.hess = ca.Function(f"{fn.name()}_hess", [w, data, lam], [ca.fmax(h, 0) + ca.fmin(h, 0)])
