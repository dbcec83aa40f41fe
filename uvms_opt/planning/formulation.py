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
  complete bias ``n_e`` replaces ``C_e xi_dot + D_e xi_dot + g_e``).  ``J`` is inverted in
  closed form: the form needs the task Jacobian ``S J_2`` (N x N) of the arm regular along the
  whole path (see ``docs/model.md``, "Planning in body or earth-fixed coordinates").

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


class EarthFixedFormulation(Formulation):
    """``v = xi_dot = J zeta``; Eq. (19) (see the module docstring).  N <= 6 joints."""

    name = "earth_fixed"

    def __init__(self, model, current):
        if model.n_joints > 6:
            raise ValueError("the earth-fixed formulation needs at most 6 joints (J must be square)")
        super().__init__(model, current)

    def _j_inv(self, eta, q):
        """``J^-1`` ((6 + N) x (6 + N)) at the configuration (independent of the velocity)."""
        return self.model.earth_frame(q, eta, ca.SX.zeros(self.nv), self.current).J_inv

    def body_state(self, x):
        eta, q, xi_dot = self.split(x)
        return ca.vertcat(eta, q, self._j_inv(eta, q) @ xi_dot)

    def state_from_body(self, xb):
        eta, q, zeta = self.split(xb)
        return ca.vertcat(eta, q, self.model.earth_frame(q, eta, zeta, self.current).xi_dot)

    def position_rate(self, x):
        eta, q, xi_dot = self.split(x)
        # eta_dot is the first block of xi_dot; qdot the joint part of zeta = J^-1 xi_dot
        return ca.vertcat(xi_dot[0:6], (self._j_inv(eta, q) @ xi_dot)[6:])

    def _model(self, x):
        eta, q, xi_dot = self.split(x)
        return self.model.earth_frame(q, eta, self._j_inv(eta, q) @ xi_dot, self.current), xi_dot

    def residual(self, x, v_dot, tau):
        e, xi_dot = self._model(x)
        if self.has_current:  # C_e, D_e on the relative velocity: the model's complete bias
            bias = e.n_e
        else:
            bias = e.C_e @ xi_dot + e.D_e @ xi_dot + e.g_e
        return e.M_e @ v_dot + bias - e.J_inv.T @ tau

    def acceleration(self, x, tau):
        # xi_ddot = J zeta_dot + Jdot zeta, zeta_dot of the articulated-body algorithm: Eq. (19)
        # solved for xi_ddot without a symbolic factorisation of M_e
        e, _xi_dot = self._model(x)
        eta, q, zeta = self.split(self.body_state(x))
        zeta_dot = self.model.forward_dynamics(q, eta, zeta, tau, self.current)
        return e.J @ zeta_dot + e.Jdot @ zeta


FORMULATIONS = {"body": BodyFormulation, "earth_fixed": EarthFixedFormulation}


def make_formulation(name: str, model, current) -> Formulation:
    """The formulation ``name`` (``"body"`` or ``"earth_fixed"``) of ``model`` in the NED
    ``current`` (m/s)."""
    return FORMULATIONS[name](model, current)
