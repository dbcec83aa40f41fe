"""The Gauss-Newton QP of one MPC SQP step in its stage-wise sparse form, solved by HPIPM.

The dense path of :mod:`uvms_opt.control.mpc.controller` condenses the QP onto the controls
(``O(N^2)`` work, and an ``N nu`` dense QP that costs ``O(N^3)`` to factor).  This module keeps
the states as variables, ``w = [dx_0, z_0, dx_1, z_1, ..., dx_N]`` with ``z_k = du_k / u_scale``::

    min  sum_k 1/2 |r_k + Jx_k dx_k + Ju_k du_k|^2 + damping/2 |z_k|^2 + 1/2 |r_N + Jx_N dx_N|^2
    s.t. dx_k+1 = A_k dx_k + B_k du_k + b_k          (b_k = F(X_k, U_k) - X_k+1, the gap)
         dx_0 = x0 - X_0
         lb_u - U_k <= du_k <= ub_u - U_k
         lb_x - X_k <= dx_k[sel] <= ub_x - X_k         (k >= 1)
         lb_c - c(X_k) <= C(X_k) dx_k <= ub_c - c(X_k)   (k >= 1: manipulability, keep-out)

and hands it to HPIPM (Frison & Diehl 2020: an interior point whose Newton systems are solved
by a Riccati recursion, work linear in ``N``), shipped in CasADi's wheel as the ``hpipm``
``conic`` plugin.  The QP's data for the whole horizon -- the RK4 map with its exact
sensitivities, the residuals' Gauss-Newton blocks and the linearised path rows -- come from one
call of compiled stage functions mapped over the horizon; :meth:`StagewiseQP.solve` crosses
from Python into C twice per step (the data, then the QP), with no loop over the stages.

Eliminating the ``dx_k`` by the dynamics gives the condensed QP, so the two minimisers agree to
the solvers' tolerances (tests/control/test_stagewise_qp.py).  The state rows are hard here;
when HPIPM does not solve the QP (rows infeasible after a disturbance) the controller falls
back to the dense path's softened QP (:mod:`uvms_opt.control.mpc.state_qp`).
"""
from __future__ import annotations

from typing import NamedTuple

import casadi as ca
import numpy as np

from uvms_opt.control.hpipm import OcpQP
from uvms_opt.dynamics.codegen import FastFunction, compile_functions
from uvms_opt.dynamics.integrators import RK4_NODES, RK4_WEIGHTS

#: HPIPM's preset: "speed" needs 126 iterations (and then fails) on a step with every thrust
#: limited to 3 N that "balance" solves in 19; on the default scenario's steps both take 3-6
HPIPM_MODE = "balance"
#: HPIPM's exit tolerance of the stationarity, equality and inequality residuals (absolute)
HPIPM_TOLERANCE = 1e-8
#: HPIPM's exit tolerance of the complementarity residual: an active bound ends within
#: ``HPIPM_COMP_TOLERANCE / lam`` of itself, so this sets how exactly the step meets the active
#: set.  At 1e-8 the steps with thrust and state bounds active were 1e-8..4e-7 (relative) off
#: the active set's KKT solution; at 1e-12 they are within 5e-11, for 0.1-0.35 more
#: interior-point iterations per step on the default scenario (4.0 against 3.65-3.9)
HPIPM_COMP_TOLERANCE = 1e-12
#: HPIPM's floor of the multipliers (``balance``: 1e-16): an inactive bound ``d`` away keeps
#: ``lam t >= lam_min d``, which must stay below HPIPM_COMP_TOLERANCE for every bound of a
#: problem file (up to HPIPM_INF), not only for those within 1e4 of the iterate
HPIPM_LAM_MIN = 1e-30
#: interior-point iterations per QP (3-6 measured on the default scenario's RTI steps); an
#: infeasible QP runs to this limit before the softened fallback
HPIPM_ITER_MAX = 50
#: a bound beyond this is no bound: HPIPM has none infinite (the MPC's "none" is 1e20), so the
#: side is clipped to this stand-in and masked out
HPIPM_INF = 1e8


def structural_sparsity(fn: ca.Function, out: int) -> ca.Sparsity:
    """The structural nonzeros of output ``out`` of the SX function ``fn`` (its dense output
    evaluated symbolically, the constant zeros dropped): what a product with it needs to visit."""
    args = [ca.SX.sym(f"a{i}", fn.sparsity_in(i)) for i in range(fn.n_in())]
    return ca.sparsify(fn.call(args)[out]).sparsity()


def interval_function(ode_jac: ca.Function, steps: int, nx: int, nu: int) -> ca.Function:
    """``mpc_interval(x, u, current, d, h) -> (x_next, A, B)``: ``steps`` RK4 steps over ``h`` s
    with ``u`` held, and the exact Jacobians ``A = dx_next/dx`` (nx, nx) and ``B = dx_next/du``
    (nx, nu), propagated through the RK4 stages by the chain rule from ``ode_jac`` (MX: it is
    called ``4 steps`` times and its code generated once; the products visit only its structural
    nonzeros: the kinematic rows ``eta_dot = J(eta) nu``, ``q_dot`` are sparse)."""
    M = ca.MX.sym
    jac_sp = structural_sparsity(ode_jac, 1)
    x0, u, cur, d, h = M("x", nx), M("u", nu), M("current", 3), M("d", ode_jac.size1_in(3)), M("h")
    dt = h / steps
    # d[x; u]/d[x0; u] below a state's sensitivity S = dx/d[x0, u]: u's rows are [0, I]
    u_rows = ca.horzcat(ca.MX(nu, nx), ca.MX.eye(nu))
    x, S = x0, ca.horzcat(ca.MX.eye(nx), ca.MX(nx, nu))
    for _ in range(steps):
        acc_x: ca.MX = ca.MX(nx, 1)
        acc_S: ca.MX = ca.MX(nx, nx + nu)
        kx = kS = None
        for c, wgt in zip(RK4_NODES, RK4_WEIGHTS):
            xs = x if kx is None else x + c * dt * kx
            Ss = S if kS is None else S + c * dt * kS
            kx, J = ode_jac(xs, u, cur, d)
            kS = ca.mtimes(ca.project(J, jac_sp), ca.vertcat(Ss, u_rows))
            acc_x, acc_S = acc_x + wgt * kx, acc_S + wgt * kS
        x, S = x + dt / 6 * acc_x, S + dt / 6 * acc_S
    outputs = [ca.densify(x), ca.densify(S[:, :nx]), ca.densify(S[:, nx:])]
    return ca.Function("mpc_interval", [x0, u, cur, d, h], outputs,
                       ["x", "u", "current", "d", "h"], ["x_next", "A", "B"])


def stage_qp_function(interval: ca.Function, residual: ca.Function, nx: int, nu: int) -> ca.Function:
    """``mpc_stage_qp(x, u, x_next, p_ref, v_ref, a_ref, current, sqrt_w, d, u_scale, h)
    -> (A, B_s, gap, Q, S, R, q, r, cost)`` of one stage: the interval's Jacobians (``B_s`` on the
    scaled controls ``z = du / u_scale``), the gap ``F(x, u) - x_next``, the blocks of the
    Gauss-Newton Hessian ``[Q S^T; S R] = J^T J`` and gradient ``[q; r] = J^T r`` of the residual
    ``r + J [dx; z]``, and ``cost = 1/2 |r|^2``."""
    M = ca.MX.sym
    n6 = residual.size1_in(2)
    x, u, xn = M("x", nx), M("u", nu), M("x_next", nx)
    p, v, a = M("p_ref", n6), M("v_ref", n6), M("a_ref", n6)
    cur, w, d = M("current", 3), M("sqrt_w", residual.size1_in(6)), M("d", residual.size1_in(7))
    s, h = M("u_scale", nu), M("h")
    x_next, A, B = interval(x, u, cur, d, h)
    r, rx, ru, _ = residual(x, u, p, v, a, cur, w, d)
    # the residual's Jacobians are mostly diagonal (weighted errors): sparse products
    rx, ru = ca.project(rx, structural_sparsity(residual, 1)), ca.project(ru, structural_sparsity(residual, 2))
    rz = ca.mtimes(ru, ca.diag(s))
    return ca.Function("mpc_stage_qp", [x, u, xn, p, v, a, cur, w, d, s, h],
                       [ca.densify(e) for e in (A, ca.mtimes(B, ca.diag(s)), x_next - xn, ca.mtimes(rx.T, rx),
                                                ca.mtimes(rz.T, rx), ca.mtimes(rz.T, rz), ca.mtimes(rx.T, r),
                                                ca.mtimes(rz.T, r), 0.5 * ca.sumsqr(r))],
                       # dense outputs: the buffers hold every entry, column-major
                       ["x", "u", "x_next", "p_ref", "v_ref", "a_ref", "current", "sqrt_w", "d", "u_scale", "h"],
                       ["A", "B_s", "gap", "Q", "S", "R", "q", "r", "cost"])


def terminal_qp_function(residual: ca.Function, nx: int, nu: int) -> ca.Function:
    """``mpc_terminal_qp(x, u, p_ref, v_ref, a_ref, current, sqrt_w, d) -> (H, g, cost)``: the
    terminal residual's Gauss-Newton Hessian ``rx^T rx`` (nx, nx), gradient ``rx^T r`` and
    ``1/2 |r|^2`` (the terminal weights have no control rows)."""
    M = ca.MX.sym
    n6 = residual.size1_in(2)
    x, u = M("x", nx), M("u", nu)
    p, v, a = M("p_ref", n6), M("v_ref", n6), M("a_ref", n6)
    cur, w, d = M("current", 3), M("sqrt_w", residual.size1_in(6)), M("d", residual.size1_in(7))
    r, rx, _, _ = residual(x, u, p, v, a, cur, w, d)
    rx = ca.project(rx, structural_sparsity(residual, 1))
    return ca.Function("mpc_terminal_qp", [x, u, p, v, a, cur, w, d],
                       [ca.densify(ca.mtimes(rx.T, rx)), ca.densify(ca.mtimes(rx.T, r)), 0.5 * ca.sumsqr(r)],
                       ["x", "u", "p_ref", "v_ref", "a_ref", "current", "sqrt_w", "d"], ["H", "g", "cost"])


class StepData(NamedTuple):
    """What one stage-wise solve returns: the step ``dX`` (N+1, nx) and ``dU`` (N, nu), or None
    when HPIPM did not solve the QP; the iterate's tracking ``cost``, its gaps ``gap`` (N, nx:
    ``F(X_k, U_k) - X_k+1``) and its path rows' values ``c`` (N, n_c, at ``X[1:]``), for the line
    search; HPIPM's ``iterations`` and ``status`` (:data:`uvms_opt.control.hpipm.STATUS`)."""

    dX: np.ndarray | None
    dU: np.ndarray | None
    cost: float
    gap: np.ndarray
    c: np.ndarray
    iterations: int
    status: int


class StagewiseQP:
    """The stage-wise QP of the module docstring for a horizon of ``N`` intervals of ``h`` s.

    ``dx_0`` is eliminated (HPIPM's stage 0 has no state: ``b_0 = A_0 dx_0 + gap_0`` and
    ``r_0 + S_0 dx_0``), so the measured state enters as data, not as an equality bound.

    Parameters
    ----------
    stage, terminal : ca.Function
        :func:`stage_qp_function` and :func:`terminal_qp_function` (compiled or not).
    path : ca.Function or None
        ``x -> (c, dc/dx)`` of the nonlinear state rows (None without rows), bounds ``lb_c``,
        ``ub_c`` (n_c,).
    N, nx, nu, h : horizon, state and control sizes, interval (s)
    sel, lb_x, ub_x : the box-bounded state components and their bounds (rad, rad/s, m)
    current : (3,) NED m/s, the current the controller assumes
    w_stage, w_term, u_scale : residual weights (square roots) and control scaling
    """

    def __init__(self, stage: ca.Function, terminal: ca.Function, path, lb_c, ub_c, N: int, nx: int,
                 nu: int, h: float, sel, lb_x, ub_x, current, w_stage, w_term, u_scale):
        self.N, self.nx, self.nu = N, nx, nu
        self.m = m = 0 if path is None else len(lb_c)
        self.sel = sel = np.asarray(sel, int)
        self.lb_x, self.ub_x = np.asarray(lb_x, float), np.asarray(ub_x, float)
        self.lb_c = np.maximum(np.asarray(lb_c, float), -HPIPM_INF)
        self.ub_c = np.minimum(np.asarray(ub_c, float), HPIPM_INF)
        self.u_scale = np.asarray(u_scale, float)
        self._data = FastFunction(self._data_function(stage, terminal, path, h, current, w_stage, w_term))
        nb = len(sel)
        self.qp = qp = OcpQP(nx=[0] + [nx] * N, nu=[nu] * N + [0], nbx=[0] + [nb] * N, nbu=[nu] * N + [0],
                             ng=[0] + [m] * N, mode=HPIPM_MODE, iter_max=HPIPM_ITER_MAX, tol=HPIPM_TOLERANCE,
                             tol_comp=HPIPM_COMP_TOLERANCE, lam_min=HPIPM_LAM_MIN)
        qp.idxbx[1:] = sel
        qp.idxbu[:N] = np.arange(nu)
        # the sides with no bound leave the QP (their stand-in 1e8 away, kept, would hold the
        # complementarity residual at >= lam_min 1e8: 1e-8 at balance's floor, over the tolerance)
        qp.lbx_mask[1:] = self.lb_x > -HPIPM_INF
        qp.ubx_mask[1:] = self.ub_x < HPIPM_INF
        qp.lg_mask[1:] = self.lb_c > -HPIPM_INF
        qp.ug_mask[1:] = self.ub_c < HPIPM_INF
        self._eye_u = np.eye(nu, dtype=bool)

    def _data_function(self, stage, terminal, path, h, current, w_stage, w_term) -> ca.Function:
        """``(X, U, P, V, A, d) -> (A_k, B_k, gap, Q, S, R, q, r, cost, Q_N, q_N, cost_N, c, C)``:
        the stage function mapped over the horizon, the terminal one and the path rows at
        ``X[1:]`` (``X`` (nx, N+1) and the rest column-stacked; each stage's matrix block
        column-major, as :class:`~uvms_opt.control.hpipm.OcpQP` reads it)."""
        N, nx, nu, m = self.N, self.nx, self.nu, self.m
        n6 = stage.size1_in(3)
        M = ca.MX.sym
        X, U = M("X", nx, N + 1), M("U", nu, N)
        P, V, A, d = M("P", n6, N + 1), M("V", n6, N + 1), M("A", n6, N + 1), M("d", stage.size1_in(8))
        cur, ws, wt, s = ca.DM(current), ca.DM(w_stage), ca.DM(w_term), ca.DM(self.u_scale)
        out = list(stage.map(N)(X[:, :N], U, X[:, 1:], P[:, :N], V[:, :N], A[:, :N], cur, ws, d, s, h))
        out[-1] = ca.sum2(out[-1])
        out += list(terminal(X[:, N], U[:, N - 1], P[:, N], V[:, N], A[:, N], cur, wt, d))
        out += list(path.map(N)(X[:, 1:])) if m else [ca.MX(0, N), ca.MX(0, nx * N)]
        return ca.Function("mpc_stagewise_data", [X, U, P, V, A, d], out)

    def solve(self, X, U, x0, P, V, A, d, lb_u, ub_u, damping: float) -> StepData:
        """The step at the iterate ``X`` (N+1, nx), ``U`` (N, nu) for the measured state ``x0``
        (nx,), the reference ``P, V, A`` (N+1, nx/2), the disturbance ``d`` (nv), the control
        bounds ``lb_u, ub_u`` (nu,: N, N m) and the Levenberg-Marquardt ``damping`` (on ``z``)."""
        N, nx, nu, m = self.N, self.nx, self.nu, self.m
        f = self._data
        # the matrix inputs are column-major: (nx, N+1) holds X (N+1, nx) row by row
        for i, a in enumerate((X, U, P, V, A)):
            f.inputs[i].reshape(-1)[:] = a.reshape(-1)
        f.inputs[5][:] = d
        f.eval()
        # FastFunction's outputs are the column-major matrices' transposes: a stage's block
        # (rows, cols) is [k] of a (N, cols, rows) view, the C-ordered transpose OcpQP holds
        Ak, Bk, gap, Q, S, R, q, r, cost, QN, qN, costN, cv, Cx = f.outputs
        qp = self.qp
        dx0 = x0 - X[0]
        A3 = Ak.reshape(N, nx, nx)
        S3 = S.reshape(N, nx, nu)
        qp.A[1:] = A3[1:]
        qp.B[:] = Bk.reshape(N, nu, nx)
        qp.b[0] = dx0 @ A3[0] + gap[0]
        qp.b[1:] = gap[1:]
        qp.Q[1:N] = Q.reshape(N, nx, nx)[1:]
        qp.Q[N] = QN
        qp.S[1:N] = S3[1:]
        qp.R[:N] = R.reshape(N, nu, nu)
        qp.R[:N, self._eye_u] += damping
        qp.q[1:N] = q[1:]
        qp.q[N] = qN
        qp.r[:N] = r
        qp.r[0] += dx0 @ S3[0]
        sc = self.u_scale
        qp.lbu[:N] = (lb_u - U) / sc
        qp.ubu[:N] = (ub_u - U) / sc
        if len(self.sel):
            qp.lbx[1:] = np.maximum(self.lb_x - X[1:, self.sel], -HPIPM_INF)
            qp.ubx[1:] = np.minimum(self.ub_x - X[1:, self.sel], HPIPM_INF)
        c = cv.reshape(N, m)
        if m:
            qp.C[1:] = Cx.reshape(N, nx, m)
            qp.lg[1:] = self.lb_c - c
            qp.ug[1:] = self.ub_c - c
        ok = qp.solve()
        total = float(cost[0]) + float(costN[0])
        if not ok or not (np.all(np.isfinite(qp.x)) and np.all(np.isfinite(qp.u))):
            return StepData(None, None, total, gap.copy(), c.copy(), qp.iterations, qp.status)
        dX = np.vstack([dx0, qp.x[1:]])
        return StepData(dX, qp.u[:N] * sc, total, gap.copy(), c.copy(), qp.iterations, qp.status)


def build_stagewise(fns, path, lb_c, ub_c, *, N: int, nx: int, nu: int, h: float, steps: int, sel, lb_x, ub_x,
                    current, w_stage, w_term, u_scale, compile: bool) -> StagewiseQP:
    """The :class:`StagewiseQP` of an MPC from its SX stage functions ``fns``
    (:class:`~uvms_opt.control.mpc.stage.StageFunctions`) and its path rows' function ``path``
    (compiled or not; None without rows), the stage functions compiled to C with ``compile``
    (one library, ``uvms_mpc_qp``, cached like the model's)."""
    interval = interval_function(fns.ode_jac, steps, nx, nu)
    stage = stage_qp_function(interval, fns.residual, nx, nu)
    terminal = terminal_qp_function(fns.residual, nx, nu)
    if compile:
        # -O1: half -O3's compile time (8 s against 16 s here) for the same speed
        got, _, _ = compile_functions([stage, terminal], "uvms_mpc_qp", optimize="-O1")
        stage, terminal = got["mpc_stage_qp"], got["mpc_terminal_qp"]
    return StagewiseQP(stage, terminal, path, lb_c, ub_c, N, nx, nu, h, sel, lb_x, ub_x, current, w_stage, w_term,
                       u_scale)
