"""The QP of one MPC SQP step with its state-constraint rows: screened, hard, or softened by
slacks with an exact L1 penalty.

:func:`hard_qp` solves the QP with the rows as constraints, only those near their bound at
``z = 0`` in it (rows its solution violates are added and the QP solved again: exact, a
relaxation's optimum feasible for every row is the whole QP's optimum).  :func:`softened_qp`
solves the relaxation below the same way, when the hard QP is not solved.

The Gauss-Newton QP of :mod:`uvms_opt.control.mpc.controller` bounds every predicted state
``x_1..x_N``.  Its first rows hardly depend on the controls (``x_1`` is one interval after the
measurement), so a measured state past a bound (a joint faster than its limit after a
disturbance, the vehicle pushed towards a keep-out zone) makes the QP infeasible, and a
feasible set only a sliver wide makes the active-set solver fail on it.  This module builds
the relaxation solved instead: for each near-active side ``j`` of a state row ``i``
(``a_i^T z <= u_i`` or ``a_i^T z >= l_i``) a slack ``sigma_j >= 0`` in units of the row
(``unit_i``: rad, rad/s, m for the state bounds, the bound's magnitude for the nonlinear rows)::

    min  1/2 z^T H z + g^T z + rho sum_j (sigma_j + 1/2 sigma_j^2)
    s.t. lb <= z <= ub,  a_i^T z - unit_i sigma_j <= u_i  (or  a_i^T z + unit_i sigma_j >= l_i),
         sigma >= 0.

The penalty is exact (Han & Mangasarian 1979; Nocedal & Wright, *Numerical Optimization*,
Thm. 17.3): for ``rho`` above the largest multiplier of the hard QP (times ``unit_i``) the
minimiser is the hard QP's whenever that one is feasible, and otherwise the point of least
weighted violation ``sum_j sigma_j`` that tracks best.  :func:`slack_penalty` takes ``rho``
far above the multipliers measured on the MPC's QPs.  The QP is always feasible (``z`` in its
box, the slacks free above).  The quadratic part only makes the Hessian positive definite, as
the QP solvers need, and keeps the slacks' unconstrained minimiser at ``sigma = -1`` (a slack
Hessian far below ``rho`` puts it at ``-rho / eps``, ~1e12 here, where the dual active-set
solver loses every digit and fails).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

#: rho of the exact penalty relative to the QP's scale ``1 + max|H| + max|g|``: the state rows'
#: multipliers measured on the keep-out scenario's QPs were at most ``1e-2`` of that scale
SLACK_PENALTY_FACTOR = 1e3


class SoftQP(NamedTuple):
    """The relaxed QP on ``w = [z; sigma]``: ``H`` (n + m, n + m), ``g`` (n + m), rows ``A``
    (m, n + m) with bounds ``lbA <= A w <= ubA``, variable bounds ``lb, ub`` (n + m), and the
    state row and side (+1 upper, -1 lower) of each slack: ``row`` (m,), ``side`` (m,)."""

    H: np.ndarray
    g: np.ndarray
    A: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    lbA: np.ndarray
    ubA: np.ndarray
    row: np.ndarray
    side: np.ndarray


def violation_units(lb_c: np.ndarray, ub_c: np.ndarray, inf: float) -> np.ndarray:
    """The violation unit of each nonlinear row with bounds ``lb_c, ub_c`` (``inf``: none): the
    magnitude of its finite bound, so that a manipulability bound of 1e-4 and a keep-out
    measure of 1 are both violated by "one unit" at zero (1 for a zero bound).  Box rows
    (rad, rad/s, m) have unit 1."""
    bound = np.where(np.abs(lb_c) < inf, np.abs(lb_c), np.abs(ub_c))
    return np.where((bound > 0) & (bound < inf), bound, 1.0)


def slack_penalty(H: np.ndarray, g: np.ndarray) -> float:
    """The exact penalty's ``rho`` for the QP ``(H, g)`` (see :data:`SLACK_PENALTY_FACTOR`)."""
    return SLACK_PENALTY_FACTOR * (1.0 + float(np.abs(H).max(initial=0.0)) + float(np.abs(g).max(initial=0.0)))


def near_sides(lbA: np.ndarray, ubA: np.ndarray, screen: float) -> tuple[np.ndarray, np.ndarray]:
    """``(row, side)`` of the row sides within ``screen`` of their bound at ``z = 0`` (or past it):
    upper sides where ``ubA < screen``, lower sides where ``-lbA < screen``."""
    up, lo = np.flatnonzero(ubA < screen), np.flatnonzero(-lbA < screen)
    return np.r_[up, lo], np.r_[np.ones(len(up), int), -np.ones(len(lo), int)]


def soft_qp(H, g, A, lb, ub, lbA, ubA, unit, row, side, inf: float) -> SoftQP:
    """The relaxed QP of the module docstring for the sides ``(row, side)`` of the rows
    ``A`` (M, n) with bounds ``lbA, ubA`` and violation units ``unit`` (M,); ``inf`` is the
    solvers' "no bound"."""
    n, m = H.shape[0], len(row)
    rho = slack_penalty(H, g)
    Hw = np.zeros((n + m, n + m))
    Hw[:n, :n] = H
    Hw[n:, n:] = rho * np.eye(m)
    Aw = np.zeros((m, n + m))
    Aw[:, :n] = A[row]
    up = side > 0
    # the upper side reads a z - unit sigma <= u, the lower side a z + unit sigma >= l
    Aw[np.arange(m), n + np.arange(m)] = -side * unit[row]
    lbw = np.where(up, -inf, lbA[row])
    ubw = np.where(up, ubA[row], inf)
    return SoftQP(Hw, np.r_[g, np.full(m, rho)], Aw, np.r_[lb, np.zeros(m)], np.r_[ub, np.full(m, inf)],
                  lbw, ubw, np.asarray(row), np.asarray(side))


def side_violations(v: np.ndarray, lbA: np.ndarray, ubA: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """``(row, side)`` of every row side that the row values ``v`` violate by more than ``tol``."""
    up, lo = np.flatnonzero(v > ubA + tol), np.flatnonzero(v < lbA - tol)
    return np.r_[up, lo], np.r_[np.ones(len(up), int), -np.ones(len(lo), int)]


def hard_qp(solve, Hs, gs, Acs, lbz, ubz, lbA, ubA, screen: float, tol: float):
    """``(z, rows)``: ``argmin 1/2 z^T Hs z + gs^T z`` s.t. ``lbz <= z <= ubz``, ``lbA <= Acs z <= ubA``
    by ``solve(H, g, A, lb, ub, lbA, ubA) -> z or None`` on the rows within ``screen`` of their
    bound (plus those the solution violates by more than ``tol``); ``(None, rows)`` if ``solve``
    fails or returns a non-finite ``z``."""
    rows = np.flatnonzero(np.minimum(-lbA, ubA) < screen)
    while True:
        z = solve(Hs, gs, Acs[rows], lbz, ubz, lbA[rows], ubA[rows])
        if z is None or not np.all(np.isfinite(z)):
            return None, rows
        v = Acs @ z
        bad = np.setdiff1d(np.flatnonzero((v < lbA - tol) | (v > ubA + tol)), rows)
        if not len(bad):
            return z, rows
        rows = np.union1d(rows, bad)


def softened_qp(solve, Hs, gs, Acs, lbz, ubz, lbA, ubA, unit, screen: float, tol: float, inf: float):
    """``(z, sides, slack)``: the relaxed QP (:func:`soft_qp`) with a slack on each row side
    within ``screen`` of its bound, sides its ``z`` violates beyond ``tol`` added and the QP
    solved again; ``slack`` is the largest ``unit_i sigma_j`` (the rows' own units).
    ``(None, sides, nan)`` if ``solve`` fails."""
    n = Hs.shape[0]
    row, side = near_sides(lbA, ubA, screen)
    while True:
        qp = soft_qp(Hs, gs, Acs, lbz, ubz, lbA, ubA, unit, row, side, inf)
        w = solve(qp.H, qp.g, qp.A, qp.lb, qp.ub, qp.lbA, qp.ubA)
        if w is None or not np.all(np.isfinite(w)):
            return None, len(row), float("nan")
        z, sigma = w[:n], np.maximum(w[n:], 0.0)
        bad_row, bad_side = side_violations(Acs @ z, lbA, ubA, tol)
        have = set(zip(row.tolist(), side.tolist()))
        new = [(r, s) for r, s in zip(bad_row.tolist(), bad_side.tolist()) if (r, s) not in have]
        if not new:
            return z, len(row), float(np.max(sigma * unit[row], initial=0.0))
        row = np.r_[row, [r for r, _ in new]].astype(int)
        side = np.r_[side, [s for _, s in new]].astype(int)
