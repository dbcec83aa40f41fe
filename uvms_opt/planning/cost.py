"""The planner's stage cost: effort, mechanical energy and a small velocity regularisation.

The energy objective is ``∫ Σ |f_i v_i| + Σ |tau_k qdot_k| dt``: thruster ``i``'s thrust ``f_i``
(N) times its speed along its axis ``v_i = (B^T nu)_i`` (m/s), and joint ``k``'s torque (N m)
times its rate (rad/s).  ``|p|`` is not differentiable at ``p = 0``, where an energy-optimal
plan spends much of its time (a thruster that pushes while its axis does not move costs
nothing), and a smoothed ``sqrt(p^2 + eps^2) - eps`` is the worse the more exact it is: with
``eps = 1e-3`` W its curvature at 0 is 1000 and neither fatrop nor ipopt converged in 500
iterations each on the default plan.  So the NLP carries the exact ``|p|`` as an epigraph: one
slack ``s >= 0`` per power term in each interval's controls, ``s - p >= 0`` and ``s + p >= 0``,
and the cost ``Σ s`` (at the optimum ``s = |p|``): smooth, no smoothing error, and the
interior-point solvers treat it as the linear programme it is.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["StageCost", "VELOCITY_REGULARISATION"]

#: weight of the small regularisation of the velocities zeta: removes flat directions
VELOCITY_REGULARISATION = 1e-2


class StageCost:
    """The stage cost of one interval and, with an energy weight, the power terms its slacks
    bound.

    Parameters
    ----------
    weights : dict
        ``{"effort": w, "energy": w, "time": w}`` (the time weight is applied by the planner).
    actuation : ThrusterActuation
        Its configuration matrix ``B`` (6, n_thrusters) and control scales ``u_scale``.
    n_joints : int
    body_state : callable
        The formulation's map from the NLP state ``x`` (SX) to the physical state ``xb = [eta;
        q; zeta]``.

    Attributes
    ----------
    n_slack : int
        Slack variables per interval: ``n_thrusters + n_joints`` with an energy weight, else 0.
    cost : casadi.Function
        ``cost(x, u, s, h)``: ``h`` (s) times the weighted stage cost at the NLP state ``x``
        (physical state ``xb = [eta; q; zeta]``, NED / FRD, SI) under the controls ``u =
        [thrusts (N); joint torques (N m)]``, with the slacks ``s`` (W) standing for ``|power|``.
    power : casadi.Function
        ``power(x, u)``: the mechanical power of each thruster, then of each joint (W).
    slack : casadi.Function
        ``slack(x, u, s) = [s - p; s + p]`` (W), each ``>= 0`` in the NLP: the slacks bound
        ``|power|`` (no rows without an energy weight).
    """

    def __init__(self, weights: dict, actuation, n_joints: int, body_state):
        nt, n = actuation.n_thrusters, int(n_joints)
        self.n_slack = nt + n if weights["energy"] > 0 else 0
        x = ca.SX.sym("x", 12 + 2 * n)
        xb = body_state(x)
        u = ca.SX.sym("u", nt + n)
        s = ca.SX.sym("s", self.n_slack)
        h = ca.SX.sym("h")
        speed = ca.DM(actuation.B).T @ xb[6 + n:12 + n]  # each thruster's speed along its axis, m/s
        p = ca.vertcat(u[:nt] * speed, u[nt:] * xb[12 + n:])
        self.power = ca.Function("stage_power", [x, u], [p], ["x", "u"], ["power"])
        self.slack = ca.Function("stage_slack", [x, u, s], [ca.vertcat(s - p, s + p) if self.n_slack else ca.SX(0, 1)],
                                 ["x", "u", "s"], ["g"])
        effort = ca.sumsqr(u / ca.DM(actuation.u_scale))
        reg = VELOCITY_REGULARISATION * ca.sumsqr(xb[6 + n:])
        self.cost = ca.Function("stage_cost", [x, u, s, h],  # (no slacks: sum1 of nothing is 0)
                                [h * (weights["effort"] * effort + weights["energy"] * ca.sum1(s) + reg)],
                                ["x", "u", "s", "h"], ["cost"])

    def slack_guess(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The slacks at a guess: ``|power|`` (W) at the NLP state ``x`` under the controls
        ``u``, empty without an energy weight."""
        if not self.n_slack:
            return np.zeros(0)
        return np.abs(np.array(self.power(x, u)).reshape(-1))
