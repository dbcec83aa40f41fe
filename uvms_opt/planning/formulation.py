"""The coordinates in which the planner's NLP writes the dynamics (``[plan] formulation``).

Both formulations share the configuration ``[eta (6, NED m / zyx rad); q (N)]`` and differ in
the velocity part of the NLP state ``x = [eta; q; v]``:

* :class:`BodyFormulation` (``"body"``, the default): ``v = zeta = [nu; qdot]`` (body FRD,
  joint rates), the dynamics of Eq. (14) as the recursive inverse dynamics
  ``RNEA(q, eta, zeta, zeta_dot) = tau``; free of singularities (apart from the Euler-rate
  matrix at ``theta = +-pi/2``, which the roll/pitch bound excludes).
* :class:`EarthFixedFormulation` (``"earth_fixed"``): ``v = xi_dot = J zeta``, the velocity of
  ``xi = [eta; x_e]`` (the vehicle's Euler-angle rates and the selected rows of the end
  effector's earth-frame linear and angular velocity, Eqs. (15)-(18)), and the dynamics of
  Eq. (19) as they stand, ``M_e xi_ddot + C_e xi_dot + D_e xi_dot + g_e = J^-T tau`` with
  ``M_e = J^-T M J^-1``, ``C_e = J^-T (C - M J^-1 Jdot) J^-1``, ``D_e = J^-T D J^-1``,
  ``g_e = J^-T g`` (:meth:`uvms_opt.dynamics.model.UVMSModel.earth_frame`; with a current
  the Coriolis and damping terms act on the velocity relative to the water and the model's
  complete bias ``n_e`` replaces ``C_e xi_dot + D_e xi_dot + g_e``), evaluated in the
  factored form ``J^-T (RNEA(q, eta, zeta, zeta_dot) - tau)`` of the same value
  (:meth:`EarthFixedFormulation.residual`; the literal one is
  :meth:`EarthFixedFormulation.residual_literal`).  ``J^-1`` is applied, never formed:
  ``J_R^-1`` in closed form and one inverse of the task Jacobian ``S J_2`` (N x N) of the arm,
  which must stay regular along the whole path (see ``docs/model.md``, "Planning in body or
  earth-fixed coordinates").

The continuous problems are the same; the discrete ones differ at the order of the
collocation (the collocation polynomials interpolate ``zeta`` or ``xi_dot``).  Costs and path
constraints are written on the physical state ``[eta; q; zeta]`` through :meth:`to_body`.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from uvms_opt.dynamics import spatial as sp
from uvms_opt.dynamics.backend import CASADI

__all__ = ["Formulation", "BodyFormulation", "EarthFixedFormulation", "make_formulation"]


class Formulation:
    """The velocity coordinates ``v`` of the NLP state ``x = [eta; q; v]`` (``12 + 2 N``) and
    the dynamics written in them, on CasADi SX.

    Parameters
    ----------
    model : UVMSModel
    current : (3,) NED m/s
    """

    name = ""
    #: the C compiler's optimisation flag for the planner's compiled per-knot libraries
    compile_optimize = "-O1"
    #: whether the collocation residual merges the subexpressions that the kinematics and the
    #: residual at a point compute twice (``casadi.cse``; it changes the last bits of the values)
    merge_subexpressions = False

    def __init__(self, model, current):
        self.model, self.n, self.nv = model, model.n_joints, model.nv
        self.current = ca.DM(np.zeros(3) if current is None else current)
        self.has_current = bool(np.any(np.asarray(self.current) != 0))
        x = ca.SX.sym("x", 6 + self.n + self.nv)
        #: ``x -> [eta; q; zeta]``, and its inverse ``[eta; q; zeta] -> x``
        self.to_body = ca.Function(f"{self.name}_to_body", [x], [self.body_state(x)])
        self.from_body = ca.Function(f"{self.name}_from_body", [x], [self.state_from_body(x)])

    def split(self, x):
        n = self.n
        return x[0:6], x[6:6 + n], x[6 + n:]

    def body_state(self, x):
        """``[eta; q; zeta]`` (SX) of the NLP state ``x``."""
        raise NotImplementedError

    def state_from_body(self, xb):
        """The NLP state (SX) of the physical state ``xb = [eta; q; zeta]``."""
        raise NotImplementedError

    def position_rate(self, x):
        """``d/dt [eta; q]`` (6 + N, SX) at the NLP state ``x``."""
        raise NotImplementedError

    def residual(self, x, v_dot, tau):
        """The dynamics residual (nv, SX) at ``x`` with the velocity rate ``v_dot``, under the
        generalized force ``tau = [tau_r; tau_m]``: zero on the model's trajectories."""
        raise NotImplementedError

    def acceleration(self, x, tau):
        """``v_dot`` (nv, SX) at ``x`` under ``tau`` (the forward dynamics)."""
        raise NotImplementedError

    def to_nlp(self, xb: np.ndarray) -> np.ndarray:
        """Numeric NLP states of physical states ``xb`` ((nx,) or (K, nx))."""
        xb = np.asarray(xb, float)
        if xb.ndim == 1:
            return np.array(self.from_body(xb)).reshape(-1)
        return np.array(self.from_body.map(len(xb))(xb.T)).T

    def to_physical(self, x: np.ndarray) -> np.ndarray:
        """Numeric physical states ``[eta; q; zeta]`` of NLP states ``x`` ((nx,) or (K, nx))."""
        x = np.asarray(x, float)
        if x.ndim == 1:
            return np.array(self.to_body(x)).reshape(-1)
        return np.array(self.to_body.map(len(x))(x.T)).T


class BodyFormulation(Formulation):
    """``v = zeta``; the recursive inverse dynamics of Eq. (14) (see the module docstring)."""

    name = "body"

    def body_state(self, x):
        return x

    def state_from_body(self, xb):
        return xb

    def position_rate(self, x):
        eta, _q, zeta = self.split(x)
        return ca.vertcat(sp.eta_dot(CASADI, eta, zeta[0:6]), zeta[6:])

    def residual(self, x, v_dot, tau):
        eta, q, zeta = self.split(x)
        return self.model.inverse_dynamics(q, eta, zeta, v_dot, self.current) - tau

    def acceleration(self, x, tau):
        eta, q, zeta = self.split(x)
        return self.model.forward_dynamics(q, eta, zeta, tau, self.current)


class _TaskJacobian:
    """``J = [[J_R, 0], [S J_1, S J_2]]`` ((6 + N) x (6 + N)) at a configuration, applied to
    vectors without forming ``J^-1``: ``J_R^-1 = diag(R^T, T^-1)`` in closed form, and
    ``(S J_2)^-1`` (N x N, the only general inverse) built once and shared by every product."""

    def __init__(self, model, S, eta, q):
        J_R, J_1, J_2 = model.jacobians(q, eta)
        self.J_R, self.SJ1 = J_R, S @ J_1
        self.SJ2 = S @ J_2
        self.R = sp.rpy_matrix(CASADI, eta[3], eta[4], eta[5])
        self.T_inv = sp.euler_rate_matrix_inv(CASADI, eta[3], eta[4])
        self.SJ2_inv = ca.inv(self.SJ2)

    def times(self, zeta):
        """``J zeta``."""
        nu = zeta[0:6]
        return ca.vertcat(self.J_R @ nu, self.SJ1 @ nu + self.SJ2 @ zeta[6:])

    def solve(self, v):
        """``J^-1 v``: ``nu = J_R^-1 v[0:6]``, ``qdot = (S J_2)^-1 (v[6:] - S J_1 nu)``."""
        nu = ca.vertcat(self.R.T @ v[0:3], self.T_inv @ v[3:6])
        return ca.vertcat(nu, self.SJ2_inv @ (v[6:] - self.SJ1 @ nu))

    def solve_transposed(self, r):
        """``J^-T r``: ``y = (S J_2)^-T r[6:]``, ``J_R^-T (r[0:6] - (S J_1)^T y)`` above it."""
        y = self.SJ2_inv.T @ r[6:]
        top = r[0:6] - self.SJ1.T @ y
        return ca.vertcat(self.R @ top[0:3], self.T_inv.T @ top[3:6], y)


class EarthFixedFormulation(Formulation):
    """``v = xi_dot = J zeta``; Eq. (19) (see the module docstring).  N <= 6 joints.

    :meth:`residual` is the value of Eq. (19), evaluated in the factored form
    ``J^-T (RNEA(q, eta, zeta, zeta_dot) - tau)`` with ``zeta = J^-1 xi_dot`` and
    ``zeta_dot = J^-1 (xi_ddot - Jdot zeta)``: from ``M_e = J^-T M J^-1`` and
    ``n_e = J^-T (n - M J^-1 Jdot zeta)`` (``docs/model.md``, "The earth-fixed form"),
    ``M_e xi_ddot + n_e - J^-T tau = J^-T (M zeta_dot + n - tau)``, and the recursive inverse
    dynamics is ``M zeta_dot + n`` (the current included: it enters ``n`` only).  It is the
    same value as :meth:`residual_literal` (the matrices ``M_e``, ``C_e``, ``D_e``, ``g_e`` of
    :meth:`~uvms_opt.dynamics.model.UVMSModel.earth_frame` multiplied out) to rounding, the
    rows not rescaled, at a fraction of the operations: in the default problem's collocation
    residual 7.4 k SX instructions instead of 19 k, its Lagrangian Hessian 365 k instead of
    637 k (the body form's: 5.4 k and 157 k).
    """

    name = "earth_fixed"
    #: its derivative libraries are 2.3 (collocation) and 7 (costs and path constraints, through
    #: J^-1) times the body ones: ``-O0`` compiles them in 22 s of CPU instead of 92 s
    #: (``-O1``), for 1.6 times the solve time (4.0 s against 2.5 s on the default plan, the
    #: same iterates)
    compile_optimize = "-O0"
    merge_subexpressions = True  # J, J^-1 xi_dot: 7.4 k instructions instead of 10.3 k

    def __init__(self, model, current):
        if model.n_joints > 6:
            raise ValueError("the earth-fixed formulation needs at most 6 joints (J must be square)")
        self._S = ca.DM(model.task_selection())
        super().__init__(model, current)

    def _jacobian(self, eta, q) -> _TaskJacobian:
        return _TaskJacobian(self.model, self._S, eta, q)

    def body_state(self, x):
        eta, q, xi_dot = self.split(x)
        return ca.vertcat(eta, q, self._jacobian(eta, q).solve(xi_dot))

    def state_from_body(self, xb):
        eta, q, zeta = self.split(xb)
        return ca.vertcat(eta, q, self._jacobian(eta, q).times(zeta))

    def position_rate(self, x):
        eta, q, xi_dot = self.split(x)
        # eta_dot is the first block of xi_dot; qdot the joint part of zeta = J^-1 xi_dot
        return ca.vertcat(xi_dot[0:6], self._jacobian(eta, q).solve(xi_dot)[6:])

    def _j_dot_zeta(self, eta, q, zeta):
        """``Jdot zeta`` (6 + N) of the model's ``J_R_dot``, ``J_1_dot``, ``J_2_dot``."""
        _, _, _, J_R_dot, J_1_dot, J_2_dot = self.model.jacobians(q, eta, zeta)
        nu = zeta[0:6]
        return ca.vertcat(J_R_dot @ nu, self._S @ (J_1_dot @ nu + J_2_dot @ zeta[6:]))

    def residual(self, x, v_dot, tau):
        eta, q, xi_dot = self.split(x)
        J = self._jacobian(eta, q)
        zeta = J.solve(xi_dot)
        zeta_dot = J.solve(v_dot - self._j_dot_zeta(eta, q, zeta))
        return J.solve_transposed(self.model.inverse_dynamics(q, eta, zeta, zeta_dot, self.current) - tau)

    def residual_literal(self, x, v_dot, tau):
        """Eq. (19) as written, ``M_e xi_ddot + C_e xi_dot + D_e xi_dot + g_e - J^-T tau`` (with
        a current, the model's complete bias ``n_e`` for the last three terms), from the
        :class:`~uvms_opt.dynamics.kinematics.EarthFrameModel`: the reference that
        :meth:`residual` equals (not used by the planner: about 3 times the operations)."""
        eta, q, xi_dot = self.split(x)
        # zeta = J^-1 xi_dot with the model's own J^-1 (it does not depend on the velocity)
        J_inv = self.model.earth_frame(q, eta, ca.SX.zeros(self.nv), self.current).J_inv
        e = self.model.earth_frame(q, eta, J_inv @ xi_dot, self.current)
        if self.has_current:  # C_e, D_e on the relative velocity: the model's complete bias
            bias = e.n_e
        else:
            bias = e.C_e @ xi_dot + e.D_e @ xi_dot + e.g_e
        return e.M_e @ v_dot + bias - e.J_inv.T @ tau

    def acceleration(self, x, tau):
        # xi_ddot = J zeta_dot + Jdot zeta, zeta_dot of the articulated-body algorithm: Eq. (19)
        # solved for xi_ddot without a symbolic factorisation of M_e
        eta, q, xi_dot = self.split(x)
        J = self._jacobian(eta, q)
        zeta = J.solve(xi_dot)
        zeta_dot = self.model.forward_dynamics(q, eta, zeta, tau, self.current)
        return J.times(zeta_dot) + self._j_dot_zeta(eta, q, zeta)


FORMULATIONS = {"body": BodyFormulation, "earth_fixed": EarthFixedFormulation}


def make_formulation(name: str, model, current) -> Formulation:
    """The formulation ``name`` (``"body"`` or ``"earth_fixed"``) of ``model`` in the NED
    ``current`` (m/s)."""
    return FORMULATIONS[name](model, current)
