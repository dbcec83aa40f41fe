"""How the planner's NLP discretises the dynamics on each interval: :class:`Collocation`
(implicit form, the default) or :class:`MultipleShooting` (RK4 through the forward
dynamics), on the shared base :class:`Transcription`, of the dynamics in the coordinates of a
:class:`~uvms_opt.planning.formulation.Formulation`.

On the NLP state ``x = [eta (6, NED m / zyx rad); q (N); v (6 + N)]`` (``v = zeta = [nu;
qdot]`` in the body formulation, ``xi_dot = J zeta`` in the earth-fixed one) and the
controls ``u = [f (N); tau_m (N m)]`` held over an interval of ``h`` s, each interval carries
``nw`` further stage variables ``w`` (after ``u``), its next state is
:meth:`~Transcription.end_state` and :meth:`~Transcription.interior` constrains it inside.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from uvms_opt.dynamics.actuation import ThrusterActuation
from uvms_opt.dynamics.backend import CASADI
from uvms_opt.dynamics.integrators import rk4
from uvms_opt.planning.formulation import Formulation

__all__ = ["Transcription", "Collocation", "MultipleShooting", "make_transcription"]


class Transcription:
    """One interval of the NLP: ``nw`` stage variables ``w``, the next state and the interior
    constraints.  Subclasses define the four methods below."""

    name = ""
    nw = 0  #: stage variables per interval after the controls

    def end_state(self, x, w, u, h):
        """The state at the end of the interval (SX or MX, ``nphys``)."""
        raise NotImplementedError

    def interior(self, x, w, u, h):
        """Expressions that vanish inside the interval (``== 0``), or None."""
        raise NotImplementedError

    def guess(self, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
        """(nw,) initial guess of ``w`` between the guessed knot states ``x0`` and ``x1``."""
        raise NotImplementedError

    def defect(self, x, w, u, h: float, x_next) -> float:
        """Largest violation of the interval's dynamics at a numeric solution."""
        raise NotImplementedError

    def compilable(self) -> tuple[list[tuple[str, list[ca.Function], str]], str]:
        """``(libraries, reason)``: the functions worth compiling to C, as
        ``(tag, functions, optimize)`` per library, ``optimize`` the C compiler's optimisation
        flag (none: ``reason`` says why)."""
        return [], f"{self.name.replace('_', ' ')} is expanded, not compiled"

    def use_compiled(self, loaded: dict[str, ca.Function]) -> None:
        """Take the compiled versions (by name) of the functions of :meth:`compilable`."""


class MultipleShooting(Transcription):
    """``steps`` RK4 steps per interval through the forward dynamics (the formulation's
    :meth:`~uvms_opt.planning.formulation.Formulation.position_rate` and
    :meth:`~uvms_opt.planning.formulation.Formulation.acceleration`).

    Attributes
    ----------
    ode : ca.Function ``(x, u) -> x_dot``
    step : ca.Function ``(x, u, h) -> x_next``, the RK4 steps over ``h`` s
    """

    name = "multiple_shooting"

    def __init__(self, formulation: Formulation, actuation: ThrusterActuation, steps: int):
        model = formulation.model
        x = ca.SX.sym("x", 6 + model.n_joints + model.nv)
        u = ca.SX.sym("u", actuation.n_controls)
        h = ca.SX.sym("h")
        tau = actuation.generalized_force(CASADI, u)
        x_dot = ca.vertcat(formulation.position_rate(x), formulation.acceleration(x, tau))
        self.ode = ca.Function("ode", [x, u], [x_dot], ["x", "u"], ["x_dot"])
        self.step = ca.Function("F", [x, u, h], [rk4(self.ode, x, u, h, steps)], ["x", "u", "h"], ["x_next"])

    def end_state(self, x, w, u, h):
        return self.step(x, u, h)

    def interior(self, x, w, u, h):
        return None

    def guess(self, x0, x1):
        return np.zeros(0)

    def defect(self, x, w, u, h, x_next):
        return float(np.abs(np.array(self.step(x, u, h)).reshape(-1) - x_next).max())


class Collocation(Transcription):
    """Collocation (Radau IIA or Gauss-Legendre) of degree ``d`` on each interval with the
    dynamics in implicit form at each collocation point: the kinematics (the formulation's
    :meth:`~uvms_opt.planning.formulation.Formulation.position_rate`) and its
    :meth:`~uvms_opt.planning.formulation.Formulation.residual` (body: the recursive inverse
    dynamics ``RNEA(q, eta, zeta, zeta_dot) = [B f; tau_m]``; earth-fixed: Eq. (19)); the
    exact Hessian of the RNEA residual is about 100 times smaller than that of an RK4 step
    through forward dynamics.  Order 2d - 1 (Radau) or 2d (Legendre); the control is held
    over the interval.  The stage variables are the states at the ``d`` collocation points.

    Attributes
    ----------
    residual : ca.Function ``(x, w, u, h) -> residual`` (``d nphys``)
    end : ca.Function ``(x, w) -> x_end``
    tau_root : (d + 1,) the interval's normalised points, 0 first
    """

    name = "collocation"

    def __init__(self, formulation: Formulation, actuation: ThrusterActuation, degree: int, scheme: str):
        model = formulation.model
        n, d = model.n_joints, degree
        nphys = 6 + n + model.nv
        tau_root = np.r_[0.0, ca.collocation_points(d, scheme)]
        C = np.zeros((d + 1, d + 1))
        D = np.zeros(d + 1)
        for j in range(d + 1):
            p = np.poly1d([1.0])
            for r in range(d + 1):
                if r != j:
                    p = p * np.poly1d([1.0, -tau_root[r]]) / (tau_root[j] - tau_root[r])
            D[j] = p(1.0)
            dp = np.polyder(p)
            for r in range(d + 1):
                C[j, r] = dp(tau_root[r])
        self.tau_root, self.degree, self.nw = tau_root, d, d * nphys
        x = ca.SX.sym("x", nphys)
        u = ca.SX.sym("u", actuation.n_controls)
        h = ca.SX.sym("h")
        w = ca.SX.sym("w", d * nphys)
        pts = [x] + [w[j * nphys:(j + 1) * nphys] for j in range(d)]
        tau = actuation.generalized_force(CASADI, u)
        res = []
        for j in range(1, d + 1):
            xp = sum(C[r, j] * pts[r] for r in range(d + 1))  # h x_dot at point j
            res.append(h * formulation.position_rate(pts[j]) - xp[0:6 + n])
            res.append(formulation.residual(pts[j], xp[6 + n:] / h, tau))
        x_end = sum(D[r] * pts[r] for r in range(d + 1))
        self.end = ca.Function("collocation_end", [x, w], [x_end], ["x", "w"], ["x_end"])
        residual = ca.vertcat(*res)
        if formulation.merge_subexpressions:  # e.g. J^-1 xi_dot of the kinematics and residual
            residual = ca.cse(residual)
        self.residual = ca.Function("collocation_residual", [x, w, u, h], [residual], ["x", "w", "u", "h"],
                                    ["residual"])
        self.nphys = nphys
        self.compile_optimize = formulation.compile_optimize

    def end_state(self, x, w, u, h):
        return self.end(x, w)

    def interior(self, x, w, u, h):
        return self.residual(x, w, u, h)

    def guess(self, x0, x1):
        return np.concatenate([(1 - r) * x0 + r * x1 for r in self.tau_root[1:]])

    def defect(self, x, w, u, h, x_next):
        return max(float(np.abs(np.array(self.residual(x, w, u, h))).max()),
                   float(np.abs(np.array(self.end(x, w)).reshape(-1) - x_next).max()))

    def compilable(self):
        # a library of its own (the large one: it depends only on the model, the current and
        # the degree), so that a change of bounds, keep-out zones or objective does not
        # recompile it; at the formulation's optimisation level
        return [("uvms_plan_collocation", [self.residual], self.compile_optimize)], ""

    def use_compiled(self, loaded):
        self.residual = loaded[self.residual.name()]


def make_transcription(settings, formulation: Formulation, actuation: ThrusterActuation) -> Transcription:
    """The transcription the plan settings (:class:`~uvms_opt.config.plan.PlanSettings`) ask
    for (``transcription``, ``collocation_degree``, ``collocation_scheme``,
    ``integrator_steps``) of the dynamics in ``formulation``'s coordinates."""
    if settings.transcription == "collocation":
        return Collocation(formulation, actuation, settings.collocation_degree, settings.collocation_scheme)
    return MultipleShooting(formulation, actuation, settings.integrator_steps)
