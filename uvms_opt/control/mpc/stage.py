"""The MPC's stage functions (CasADi SX): the dynamics with their Jacobian and the tracking
residual with its Jacobians, on ``x = [eta; q; zeta]`` (``12 + 2 N``) and ``u = [f; tau_m]``
(thrusts N, joint torques N m)."""
from __future__ import annotations

from typing import NamedTuple

import casadi as ca
import numpy as np

from uvms_opt.dynamics import spatial as sp
from uvms_opt.dynamics.actuation import ThrusterActuation
from uvms_opt.dynamics.backend import CASADI


class StageFunctions(NamedTuple):
    """``ode_jac(x, u, current, d) -> (x_dot, jac)`` with ``jac = [dx_dot/dx, dx_dot/du]``
    (dense, ``(nx, nx + nu)``); ``ode(x, u, current, d) -> x_dot``;
    ``residual(x, u, p_ref, v_ref, a_ref, current, sqrt_w, d) -> (r, dr/dx, dr/du, u_ff)``."""

    ode_jac: ca.Function
    ode: ca.Function
    residual: ca.Function


def stage_functions(model, actuation: ThrusterActuation) -> StageFunctions:
    """The three SX stage functions of :class:`StageFunctions` for ``model`` and the thrusters
    of ``actuation`` (all of them: a failure bounds a thrust, it does not change ``B``).

    ``current`` (3, NED m/s); ``d`` (nv) a generalized-force disturbance added to
    ``[B f; tau_m]``; ``p_ref, v_ref, a_ref`` (6 + N) the reference ``[eta; q]`` and its
    derivatives.  The residual stacks the pose, joint, velocity, end-effector position and
    orientation errors and ``u - u_ff``, each multiplied by ``sqrt_w``; ``u_ff`` is the
    reference's inverse dynamics allocated by least squares.  The controls' scaling is in the
    weights ``sqrt_w``, so that one compiled library serves every thrust limit."""
    n, n_thr = model.n_joints, actuation.n_thrusters
    nv, nx, nu = model.nv, 12 + 2 * model.n_joints, n_thr + model.n_joints
    S = ca.SX.sym
    x, u, cur, dist = S("x", nx), S("u", nu), S("current", 3), S("d", nv)
    Bm = ca.DM(actuation.B)
    eta, q, zeta = x[0:6], x[6:6 + n], x[6 + n:]
    tau = actuation.generalized_force(CASADI, u) + dist
    zd = model.forward_dynamics(q, eta, zeta, tau, cur)
    kin = ca.vertcat(sp.eta_dot(CASADI, eta, zeta[0:6]), zeta[6:])
    # d zeta_dot / dx from the implicit function RNEA(x, zeta_dot) = tau: -M^-1 dRNEA/dx
    zd_s = S("zd", nv)
    rnea = model.inverse_dynamics(q, eta, zeta, zd_s, cur)
    jac_rnea = ca.Function("jr", [x, zd_s, cur], [ca.jacobian(rnea, x)])(x, zd, cur)
    M = model.mass_matrix(q)
    dtau_du = ca.blockcat([[Bm, ca.DM.zeros(6, n)], [ca.DM.zeros(n, n_thr), ca.DM.eye(n)]])
    dzd = ca.solve(M, ca.horzcat(-jac_rnea, dtau_du))
    # the kinematic rows [eta_dot; q_dot] (6 + N) do not depend on u
    J = ca.vertcat(ca.horzcat(ca.jacobian(kin, x), ca.DM.zeros(6 + n, nu)), dzd)
    # outputs dense: the buffer interface writes nonzeros only
    ode_jac = ca.Function("mpc_ode_jac", [x, u, cur, dist], [ca.vertcat(kin, zd), ca.densify(J)],
                          ["x", "u", "current", "d"],
                          ["x_dot", "jac"])
    ode = ca.Function("mpc_ode", [x, u, cur, dist], [ca.vertcat(kin, zd)], ["x", "u", "current", "d"], ["x_dot"])

    # residuals against the reference (p, v, a = [eta; q] and its derivatives)
    pr, vr, ar = S("p_ref", 6 + n), S("v_ref", 6 + n), S("a_ref", 6 + n)
    JRi, _, _ = sp.jr_inv_and_bias(CASADI, pr[0:6], ca.DM.zeros(6))
    nu_r = JRi @ vr[0:6]
    JRi, JRd_nu, _ = sp.jr_inv_and_bias(CASADI, pr[0:6], nu_r)
    zeta_r = ca.vertcat(nu_r, vr[6:])
    zd_r = ca.vertcat(JRi @ (ar[0:6] - JRd_nu), ar[6:])
    # the reference's feedforward: inverse dynamics, the wrench allocated by least squares
    tau_ff = model.inverse_dynamics(pr[6:], pr[0:6], zeta_r, zd_r, cur) - dist
    u_ff = ca.vertcat(ca.DM(actuation.B_pinv) @ tau_ff[0:6], tau_ff[6:])
    pe, Re = model.end_effector_pose(q, eta)
    pe_r, Re_r = model.end_effector_pose(pr[6:], pr[0:6])
    e = ca.vertcat(eta[0:3] - pr[0:3], sp.wrap_angle(CASADI, eta[3:6] - pr[3:6]), q - pr[6:], zeta - zeta_r,
                   pe - pe_r, sp.rotvec_error(CASADI, Re, Re_r), u - u_ff)
    w = S("sqrt_w", e.shape[0])
    r = w * e
    residual = ca.Function("mpc_residual", [x, u, pr, vr, ar, cur, w, dist],
                           [r, ca.densify(ca.jacobian(r, x)), ca.densify(ca.jacobian(r, u)), u_ff],
                           ["x", "u", "p_ref", "v_ref", "a_ref", "current", "sqrt_w", "d"],
                           ["r", "r_x", "r_u", "u_ff"])
    return StageFunctions(ode_jac, ode, residual)


def path_function(path, nx: int, inf: float):
    """``(fn, lb_c, ub_c)``: the nonlinear rows of ``path``
    (:class:`~uvms_opt.ocp.constraints.PathConstraints`; manipulability, keep-out) as one SX
    function ``mpc_path: x -> (c, dc/dx)`` on states of ``nx``, and their bounds clipped to
    ``inf``; ``(None, [], [])`` without ``path`` or rows."""
    none = (None, np.zeros(0), np.zeros(0))
    if path is None:
        return none
    x = ca.SX.sym("x", nx)
    cons = path.nonlinear(x)
    if not cons:
        return none
    c = ca.vertcat(*[e for _, e, _, _ in cons])
    lo = [np.broadcast_to(np.asarray(a, float), (e.numel(),)) for _, e, a, _ in cons]
    hi = [np.broadcast_to(np.asarray(b, float), (e.numel(),)) for _, e, _, b in cons]
    fn = ca.Function("mpc_path", [x], [ca.densify(c), ca.densify(ca.jacobian(c, x))], ["x"], ["c", "c_x"])
    return fn, np.minimum(np.concatenate(lo), inf), np.minimum(np.concatenate(hi), inf)
