"""The ``[plan.goal]`` of the planner's NLP: terminal constraints whose tolerances are NLP
parameters, so that one NLP can be solved with the goal loosened first (a homotopy on the
tolerance) and then with the tolerances asked for.

Tight goal tolerances (say 1e-5 m) make the interior-point iterations from the cold guess
crawl (the goal box is nearly an equality and its barrier terms are badly scaled: 219
iterations on the default plan against 26).  :class:`Goal` lets the planner's first, cold
phase run with every tolerance widened to at least the ``[plan.goal]`` default
(:data:`LOOSE_ETA_TOLERANCE`, :data:`LOOSE_END_EFFECTOR_TOLERANCE`) and the warm phase
finish on the real ones from that solution.
"""
from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np

from uvms_opt.config.plan import PlanSettings
from uvms_opt.config.table import field_default
from uvms_opt.dynamics import spatial as sp
from uvms_opt.dynamics.backend import NUMPY
from uvms_opt.ocp.constraints import ball

__all__ = ["Goal", "LOOSE_ETA_TOLERANCE", "LOOSE_END_EFFECTOR_TOLERANCE"]

#: the tolerances of the loosened goal (each widened to at least these): the defaults
LOOSE_ETA_TOLERANCE: np.ndarray = np.asarray(field_default(PlanSettings, "goal_eta_tolerance"), float)  #: m, rad
LOOSE_END_EFFECTOR_TOLERANCE: float = float(field_default(PlanSettings, "goal_end_effector_tolerance"))  #: m


class Goal:
    """The goal constraints of ``settings`` on an :class:`casadi.Opti` NLP.

    Parameters
    ----------
    opti : ca.Opti
    settings : PlanSettings
    ee : ca.Function ``x -> (position (3, NED m), vec(rotation) (9))`` of the NLP state
    n : int
        Joints; the velocities are ``x[6 + n:]`` (zero at rest in either formulation).
    """

    def __init__(self, opti: ca.Opti, settings, ee, n: int):
        self.s, self.ee, self.n = settings, ee, n
        s = settings
        self.eta_tol: ca.MX | None = opti.parameter(6) if s.goal_eta is not None else None
        self.ee_tol: ca.MX | None = opti.parameter() if s.goal_end_effector is not None else None

    @property
    def loosened(self) -> bool:
        """Whether a loosened goal differs from the real one (some tolerance is tighter than
        :data:`LOOSE_ETA_TOLERANCE`, :data:`LOOSE_END_EFFECTOR_TOLERANCE`)."""
        s = self.s
        return bool((self.eta_tol is not None and np.any(s.goal_eta_tolerance < LOOSE_ETA_TOLERANCE))
                    or (self.ee_tol is not None and s.goal_end_effector_tolerance < LOOSE_END_EFFECTOR_TOLERANCE))

    def set_tolerances(self, opti: ca.Opti, loose: bool = False) -> None:
        """Set the tolerance parameters on ``opti`` (the NLP or a copy of it): the settings',
        or with ``loose`` each widened to at least the defaults (:data:`LOOSE_ETA_TOLERANCE`,
        :data:`LOOSE_END_EFFECTOR_TOLERANCE`)."""
        s = self.s
        if self.eta_tol is not None:
            tol = s.goal_eta_tolerance
            opti.set_value(self.eta_tol, np.maximum(tol, LOOSE_ETA_TOLERANCE) if loose else tol)
        if self.ee_tol is not None:
            tol = s.goal_end_effector_tolerance
            opti.set_value(self.ee_tol, max(tol, LOOSE_END_EFFECTOR_TOLERANCE) if loose else tol)

    def constraints(self, xN) -> list:
        """``[(name, expr, lower, upper)]`` of the goal on the final NLP state ``xN``."""
        s, n = self.s, self.n
        out: list[tuple[str, Any, Any, Any]] = []
        if self.eta_tol is not None:
            out.append(("goal vehicle pose", xN[0:6] - ca.DM(s.goal_eta), -self.eta_tol, self.eta_tol))
        pe, Re = self.ee(xN)
        if self.ee_tol is not None:
            out.append(("goal end-effector position", *ball(pe, s.goal_end_effector, self.ee_tol)))
        if s.goal_rpy is not None:
            Rg = ca.DM(sp.rpy_matrix(NUMPY, *s.goal_rpy))
            cos_err = (ca.trace(Rg.T @ ca.reshape(Re, 3, 3)) - 1) / 2
            out.append(("goal end-effector orientation", cos_err, math.cos(s.goal_rpy_tolerance), 1.0))
        if s.rest_at_goal:
            out.append(("rest at the goal", xN[6 + n:], 0.0, 0.0))
        return out
