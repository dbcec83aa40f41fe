"""The vehicle integrated from a measured initial state under a prescribed arm motion.

State ``x = [p (3, NED m); quat (4, body-to-NED unit quaternion [w, x, y, z]); nu (6, FRD m/s,
rad/s)]`` (13), as the plant's (:mod:`uvms_opt.sim.plant`) without the arm, whose motion is
given: ``p_dot = R(quat) nu[0:3]``, ``quat_dot`` from ``nu[3:6]``, ``nu_dot`` of
:func:`uvms_opt.dynamics.prescribed.prescribed_acceleration` (interaction wrench of the arm,
hydrodynamics, weight and buoyancy, and a body-frame wrench ``tau_r`` if one is logged).

Each step of ``h`` s is one classical RK4 step (:func:`uvms_opt.dynamics.integrators.rk4`, the
quaternion renormalised after it).  RK4 evaluates the derivative at the start, the middle and
the end of the step; the arm's motion ``u = [q; qdot; qddot; tau_r]`` is therefore given on a
grid of ``h / 2`` s, and inside a step it is the quadratic through its three values there (in
the step's local time, which the integrator carries as a 14th state of rate 1), so each stage
sees exactly the prescribed motion at its own time.  A wrench held constant over each step (a
zero-order hold, :attr:`ArmMotion.tau_hold`, e.g. the thrust a simulation applied) replaces the
quadratic of ``tau_r`` by that constant.  The water current is a constant NED velocity given to
the predictor (default: the model's).  The steps of a whole prediction run in one CasADi
``mapaccum`` call.

Predictions (:func:`predict`):

* ``coupled``: the measured arm motion;
* ``coupling_off``: the arm held at its initial angles, ``qdot = qddot = 0`` (the vehicle that
  ignores the arm's motion, not its weight);
* ``at_rest``: the vehicle stays at its initial pose (no integration).
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from uvms_opt.dynamics import spatial as sp
from uvms_opt.dynamics.backend import CASADI as B
from uvms_opt.dynamics.integrators import rk4
from uvms_opt.dynamics.prescribed import prescribed_acceleration

PREDICTIONS = ("coupled", "coupling_off", "at_rest")
NX = 13  # p, quat, nu


def _lagrange(s, h):
    """Weights of the quadratic through the values at local times 0, h/2, h, evaluated at ``s``."""
    return (2 * (s - h / 2) * (s - h) / (h * h), -4 * s * (s - h) / (h * h), 2 * s * (s - h / 2) / (h * h))


def step_function(model, current=None, acceleration=None, parameters=None) -> ca.Function:
    """CasADi ``step(x, u) -> x_next``: one RK4 step of the vehicle state ``x`` (13, see the
    module docstring) over ``h = u[0]`` s, with ``u = [h; u0; u_mid; u1]`` the arm motion
    ``[q; qdot; qddot; tau_r]`` (3N + 6 each) at the step's start, middle and end, in the
    constant NED water velocity ``current`` (3, m/s; None: the model's).

    ``acceleration``, optional, replaces :func:`~uvms_opt.dynamics.prescribed.prescribed_acceleration`
    of ``model``: a callable ``(q, eta, nu, qdot, qddot, tau_r, current, rotation) -> nu_dot`` on
    CasADi SX; when it holds the SX symbol ``parameters`` (e.g. model parameters), the function is
    ``step(x, u, p)``."""
    n = model.n_joints
    if acceleration is None:
        def acceleration(q, eta, nu, qdot, qddot, tau_r, cur, rotation):
            return prescribed_acceleration(model, q, eta, nu, qdot, qddot, tau_r, cur, rotation=rotation)
    cur = None if current is None else ca.DM(np.asarray(current, float).reshape(3))
    nq = 3 * n + 6
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", 1 + 3 * nq)
    h = u[0]
    nodes = [u[1 + i * nq:1 + (i + 1) * nq] for i in range(3)]

    def f(xs, _):
        s, p, qt, nu = xs[0], xs[1:4], xs[4:8], xs[8:14]
        w = _lagrange(s, h)
        a = w[0] * nodes[0] + w[1] * nodes[1] + w[2] * nodes[2]
        R = sp.quaternion_to_rotation(B, qt)
        eta = ca.vertcat(p, 0, 0, 0)  # angles unused: the rotation is given
        nu_dot = acceleration(a[0:n], eta, nu, a[n:2 * n], a[2 * n:3 * n], a[3 * n:], cur, R)
        return ca.vertcat(1, R @ nu[0:3], sp.quaternion_rate(B, qt, nu[3:6]), nu_dot)

    def unit_quaternion(xs):
        return ca.vertcat(xs[0:4], xs[4:8] / ca.norm_2(xs[4:8]), xs[8:])

    xn = rk4(f, ca.vertcat(0, x), None, h, 1, post=unit_quaternion)
    if parameters is None:
        return ca.Function("replay_step", [x, u], [xn[1:]], ["x", "u"], ["x_next"])
    return ca.Function("replay_step", [x, u, parameters], [xn[1:]], ["x", "u", "p"], ["x_next"])


@dataclass(frozen=True)
class ArmMotion:
    """The prescribed motion on the half-step grid: ``t`` (2M + 1, s), ``q``, ``qdot``, ``qddot``
    (2M + 1, N; rad, rad/s, rad/s^2), ``tau_r`` (2M + 1, 6; body FRD N, N m); ``tau_hold``
    (M, 6; body FRD N, N m), optional: a wrench held constant over each step, used instead of
    ``tau_r`` (a zero-order hold)."""

    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    qddot: np.ndarray
    tau_r: np.ndarray
    tau_hold: np.ndarray | None = None

    def held(self) -> ArmMotion:
        """The arm held at its initial angles (zero rates and accelerations), same wrench."""
        z = np.zeros_like(self.q)
        return ArmMotion(self.t, np.broadcast_to(self.q[0], self.q.shape).copy(), z, z.copy(), self.tau_r,
                         self.tau_hold)

    def inputs(self) -> np.ndarray:
        """The step inputs ``u`` (1 + 3 (3N + 6), M), one column per step."""
        a = np.column_stack([self.q, self.qdot, self.qddot, self.tau_r])
        h = self.t[2] - self.t[0]
        steps = (len(self.t) - 1) // 2
        nodes = [a[0:2 * steps:2].copy(), a[1:2 * steps:2].copy(), a[2:2 * steps + 1:2].copy()]
        if self.tau_hold is not None:
            for node in nodes:
                node[:, -6:] = self.tau_hold[:steps]
        return np.vstack([np.full((1, steps), h), *(node.T for node in nodes)])


class Predictor:
    """The replay's integrator for one model (its CasADi step function built once), in the
    constant NED water velocity ``current`` (3, m/s; None: the model's)."""

    def __init__(self, model, current=None):
        self.model = model
        self.step = step_function(model, current)
        self._maps: dict[int, ca.Function] = {}

    def integrate(self, x0: np.ndarray, motion: ArmMotion) -> np.ndarray:
        """States (M + 1, 13) at the step times ``motion.t[::2]`` from ``x0`` (13)."""
        U = motion.inputs()
        m = U.shape[1]
        if m not in self._maps:
            self._maps[m] = self.step.mapaccum("replay", m)
        X = np.array(self._maps[m](x0, U)).T
        return np.vstack([x0, X])

    def predict(self, x0: np.ndarray, motion: ArmMotion) -> dict[str, np.ndarray]:
        """The three predictions (see the module docstring): name -> states (M + 1, 13)."""
        at_rest = np.tile(np.concatenate([x0[:7], np.zeros(6)]), (len(motion.t[::2]), 1))
        return {"coupled": self.integrate(x0, motion), "coupling_off": self.integrate(x0, motion.held()),
                "at_rest": at_rest}


__all__ = ["ArmMotion", "NX", "PREDICTIONS", "Predictor", "step_function"]
