"""Step acceptance of the MPC's SQP: a backtracking line search with a one-entry filter.

The Gauss-Newton step of :mod:`uvms_opt.control.mpc.controller` is exact for the QP, which
linearises the shooting map, the residuals and the state rows at the iterate.  Far from the
reference (a keep-out zone in the way, thrusts saturated) the full step can land where that
linearisation no longer holds: the multiple-shooting gaps ``F(x_k, u_k) - x_k+1`` of the new
iterate grow instead of closing, the next linearisation is taken at states the model cannot
reach, and the iteration runs away.  :func:`accept_step` measures an iterate ``(X, U)`` by

* its cost ``f = 1/2 sum_k |r_k|^2`` (the tracking objective), and
* its infeasibility ``theta = |x_0 - X_0|_1 + sum_k |F(X_k, U_k) - X_k+1|_1 + sum_i v_i / unit_i``
  (the gaps, and each state row's violation ``v_i`` in its unit, as in the softened QP of
  :mod:`uvms_opt.control.mpc.state_qp`),

and takes the largest ``alpha`` of ``1, 1/2, 1/4, ...`` whose point ``(X + alpha dX, U + alpha dU)``
is acceptable to the filter made of the current point: ``theta`` or ``f`` reduced by a margin
proportional to the current ``theta`` (Fletcher & Leyffer 2002; Waechter & Biegler 2006,
Eqs. (18)-(19) with a single filter entry).  Where the linearisation holds (every nominal step
measured) ``alpha = 1``, the undamped real-time iteration; each trial costs one RK4 rollout and
one residual evaluation over the horizon (about 0.2 ms, against 5-20 ms for the QP).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from uvms_opt.dynamics.codegen import FastFunction
from uvms_opt.dynamics.integrators import rk4_batched

#: the filter's margin: a trial must reduce theta, or f by this times theta
FILTER_MARGIN = 1e-5
#: step sizes tried: 1, 1/2, ..., 2^-(STEP_HALVINGS); the last is taken if none is acceptable
STEP_HALVINGS = 5
#: an infeasibility below this (the rows' units, summed) is "feasible": the trial must then
#: decrease f (Armijo-like), as the filter's switching condition
THETA_FEASIBLE = 1e-8


class MeritFunctions(NamedTuple):
    """What the merit of an iterate is computed with: the mapped ``ode`` and ``residual``
    (:class:`~uvms_opt.dynamics.codegen.FastFunction`, their other inputs set), the mapped
    nonlinear ``path`` rows or None, the interval ``h`` (s) and its RK4 ``steps``, the box
    rows' state indices ``sel`` with bounds ``lb_x, ub_x``, the nonlinear rows' bounds
    ``lb_c, ub_c`` and violation units ``unit_c``."""

    ode: FastFunction
    residual: FastFunction
    path: FastFunction | None
    h: float
    steps: int
    sel: np.ndarray
    lb_x: np.ndarray
    ub_x: np.ndarray
    lb_c: np.ndarray
    ub_c: np.ndarray
    unit_c: np.ndarray


def infeasibility(m: MeritFunctions, X, xn, x0, c) -> float:
    """``theta`` of the iterate ``X`` (N+1, nx) from its shooting map's ends ``xn`` (N, nx), the
    measured state ``x0`` and its nonlinear rows' values ``c`` (N, n_c; unused without rows)."""
    theta = float(np.abs(x0 - X[0]).sum() + np.abs(xn - X[1:]).sum())
    if len(m.sel):
        xs = X[1:, m.sel]
        theta += float(np.maximum(m.lb_x - xs, 0.0).sum() + np.maximum(xs - m.ub_x, 0.0).sum())
    if m.path is not None:
        theta += float(((np.maximum(m.lb_c - c, 0.0) + np.maximum(c - m.ub_c, 0.0)) / m.unit_c).sum())
    return theta


def merit(m: MeritFunctions, X, U, x0) -> tuple[float, float]:
    """``(f, theta)`` of the iterate ``X`` (N+1, nx), ``U`` (N, nu) for the measured state ``x0``."""
    N = len(U)
    xn = rk4_batched(m.ode, X[:N], U, m.h, m.steps)
    c = None
    if m.path is not None:
        m.path.inputs[0][:] = X[1:]
        m.path.eval()
        c = m.path.outputs[0].reshape(N, -1)
    r = m.residual
    r.inputs[0][:] = X
    r.inputs[1][:N] = U
    r.inputs[1][N] = U[-1]
    r.eval()
    return 0.5 * float(np.sum(r.outputs[0] ** 2)), infeasibility(m, X, xn, x0, c)


def accept_step(m: MeritFunctions, X, U, dX, dU, x0, current: tuple[float, float] | None = None) -> float:
    """The step size ``alpha`` in (0, 1] for the SQP step ``(dX, dU)`` at ``(X, U)`` (see the
    module docstring); ``current`` is the merit of ``(X, U)`` if known."""
    f0, th0 = merit(m, X, U, x0) if current is None else current
    alpha = 1.0
    for i in range(STEP_HALVINGS + 1):
        alpha = 0.5**i
        f, th = merit(m, X + alpha * dX, U + alpha * dU, x0)
        if not (np.isfinite(f) and np.isfinite(th)):
            continue
        if th0 > THETA_FEASIBLE:
            if th <= (1.0 - FILTER_MARGIN) * th0 or (f <= f0 - FILTER_MARGIN * th0 and th <= th0):
                return alpha
        elif f <= f0 and th <= THETA_FEASIBLE:
            return alpha
    return alpha


#: the Levenberg-Marquardt weight after a rejected full step or a failed QP when it was 0
#: (in the QP's scaled controls, whose own weight is the ``thrust`` weight, 1 by default)
DAMPING_MIN = 1e2
#: its largest value (the step then moves the controls by ~1e-6 of their range per unit gradient)
DAMPING_MAX = 1e6
#: its factor up (a step shorter than DAMPING_ALPHA, a failed QP) and down (a full step)
DAMPING_UP = 10.0
DAMPING_DOWN = 10.0
#: a step at least this long (of 1) does not raise the weight
DAMPING_ALPHA = 0.5


class Damping:
    """The Levenberg-Marquardt weight ``weight`` added to the SQP step's QP Hessian
    (``weight/2 |dU / u_scale|^2``), adapted from solve to solve like a trust region (Moré
    1978; Nocedal & Wright, *Numerical Optimization*, Sec. 10.3): 0 while the full step is
    accepted (the plain Gauss-Newton step: nominal runs never see it), raised by
    :data:`DAMPING_FACTOR` from :data:`DAMPING_MIN` when the line search rejects the full step
    or the QP is not solved (the damped Hessian is better conditioned: its condition number
    is at most ``max|H| / weight``), lowered by the same factor, to 0, after each accepted full
    step.  The damping shortens the step without moving the SQP's fixed points."""

    def __init__(self):
        self.weight = 0.0

    def raise_(self) -> bool:
        """Raise the weight; False if it is already at :data:`DAMPING_MAX`."""
        if self.weight >= DAMPING_MAX:
            return False
        self.weight = min(DAMPING_MAX, max(DAMPING_MIN, DAMPING_UP * self.weight))
        return True

    def update(self, alpha: float) -> None:
        """After a step of size ``alpha`` (from :func:`accept_step`)."""
        if alpha < DAMPING_ALPHA:
            self.raise_()
        elif alpha >= 1.0:
            w = self.weight / DAMPING_DOWN
            self.weight = w if w >= DAMPING_MIN else 0.0
