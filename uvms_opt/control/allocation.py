"""Thrust allocation: the body wrench request to thruster forces, and arm torque saturation.

Each control step the vehicle controller asks for a body wrench ``tau_r`` (body frame FRD,
origin CO: force N, moment N m) and the arm controller for joint torques ``tau_m`` (N m).
:class:`Allocator` turns them into commands that the actuators can deliver:

* thrusts ``f`` (N, one per thruster) from the box-constrained least-squares QP

  .. math::

     \\min_f \\; \\|B f - \\tau_r\\|^2_W + \\epsilon \\|f\\|^2
     \\quad \\text{s.t.} \\quad f_{\\min} \\le f \\le f_{\\max},

  with :math:`B` the configuration matrix of the working thrusters (from
  :class:`~uvms_opt.dynamics.actuation.ThrusterActuation`), :math:`W` a
  diagonal wrench weight (:func:`default_weights`) and :math:`\\epsilon` a small
  regularisation.  The regularisation makes the Hessian :math:`B^T W B + \\epsilon I`
  positive definite, so the optimum is unique: among the allocations that produce the
  same wrench it picks the one of least thrust.  A request beyond the thrusters' reach
  gives the saturated allocation whose wrench is closest to the request (in the W norm);
  ``Allocation.residual`` says what is missing.

* joint torques by saturation, ``clip(tau_m, -max_torque, max_torque)``.  This is the
  exact solution of :math:`\\min \\|\\tau - \\tau_m\\|^2` s.t. :math:`|\\tau_k| \\le
  \\tau_{k,\\max}`: the problem is separable per joint and a 1-D convex quadratic on an
  interval is minimised by clipping its unconstrained minimiser.  No QP solver is needed.

Accuracy
--------
Because :math:`B` (6 x n, n > 6) has a null space, the Hessian has n - 6 eigenvalues equal
to :math:`\\epsilon` (1e-6), and an iterative solver's dual-residual tolerance ``tol``
becomes an error of up to ``tol / epsilon`` in the thrusts.  Measured on the BlueROV2
Heavy with ``eps_abs = 1e-9``: OSQP up to 1e-3 N off, proxsuite up to 15 N off, both
reporting success (proxsuite's residuals do not check the signs of the bound
multipliers; one "solved" answer had a multiplier of the wrong sign).  ``eps_abs =
1e-12`` brings both within 1e-6 N but costs about 3 ms per solve.  So the iterative
solvers (proxsuite, OSQP) only find the active set, and an exact *polish* follows: the
KKT system is solved on that active set, the bounds and the multiplier signs are
checked, and the active set is corrected (primal-dual active set iterations) until the
KKT conditions hold to rounding error.  An allocation with ``status == "solved"`` is
then certified optimal (to about 1e-8 N, the rounding floor of this conditioning).
daqp is an exact dual active-set solver; it is not polished by default.  The QP back ends
and the polish are in :mod:`uvms_opt.control.qp`.
"""
from __future__ import annotations

import math
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from uvms_opt.config.scenario import ALLOCATION_SOLVERS as SOLVERS
from uvms_opt.config.scenario import AllocationSettings
from uvms_opt.config.scenario import AllocationSolver as SolverName
from uvms_opt.config.table import field_default
from uvms_opt.control.qp import EXACT_QPSOLVERS_BACKENDS, ActiveSetPolish, QPError, box_qp, require
from uvms_opt.dynamics.actuation import ThrusterActuation, configuration_matrix
from uvms_opt.errors import UVMSError

AllocationStatus = Literal["solved", "inaccurate", "failed", "no_thrusters"]

#: Default epsilon of the ``epsilon ||f||^2`` term (dimensionless, like the force weights): the
#: ``[allocation] regularization`` default of problem files.
DEFAULT_REGULARIZATION: float = field_default(AllocationSettings, "regularization")
#: A thrust this close to a bound (N) counts as saturated.
SATURATION_TOLERANCE = 1e-9
class AllocationError(UVMSError, ValueError):
    """Invalid allocator configuration or request (a ``ValueError`` with a one-line message)."""


@dataclass(frozen=True)
class QPSettings:
    """Solver settings of :class:`Allocator`.

    The defaults were measured on the BlueROV2 Heavy (8 thrusters): with polishing every
    path matches the exact optimum to better than 1e-8 N.
    """

    eps_abs: float = 1e-9
    """Absolute termination tolerance of proxsuite and OSQP (their ``eps_abs``)."""
    eps_rel: float = 0.0
    """Relative termination tolerance of proxsuite and OSQP (their ``eps_rel``)."""
    max_iter: int = 4000
    """Iteration limit of the QP solver."""
    polish: bool | None = None
    """Exact active-set polish after the solve (see the module notes).  ``None``: on for the
    iterative solvers (proxsuite, OSQP, qpsolvers backends other than daqp, quadprog and
    qpOASES), off for the exact ones.  A solve the solver does not report as optimal is
    always polished."""
    polish_max_iter: int = 20
    """Active-set corrections the polish may make before it gives up (status ``"inaccurate"``)."""
    unconstrained_shortcut: bool = True
    """First try the unconstrained optimum ``(B'WB + eps I)^-1 B'W tau_r`` (a precomputed
    matrix product); when it lies strictly inside the bounds it is the exact solution of the
    QP (all multipliers zero) and the solver is not called.  Off: every step goes through the
    QP solver."""

    def __post_init__(self):
        for name in ("eps_abs", "eps_rel"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
                raise AllocationError(f"QPSettings.{name} must be a finite number >= 0, got {v!r}")
        for name in ("max_iter", "polish_max_iter"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise AllocationError(f"QPSettings.{name} must be a positive integer, got {v!r}")


@dataclass(slots=True)
class Allocation:
    """One allocation step.  Vectors are body frame FRD about CO where they are wrenches."""

    thrust: np.ndarray
    """(n,) force of every thruster along its direction, N (0 for failed thrusters)."""
    joint_torque: np.ndarray
    """(N,) saturated joint torques, N m."""
    wrench: np.ndarray
    """(6,) achieved body wrench ``B @ thrust``: force N, moment N m."""
    residual: np.ndarray
    """(6,) ``tau_r - wrench``: the part of the request the thrusters cannot produce."""
    saturated: bool
    """Some working thruster within 1e-9 N of a thrust bound, or a joint torque clipped."""
    status: AllocationStatus
    """``"solved"``: optimal (certified by the KKT check when polished); ``"inaccurate"``:
    the solver's answer clipped to the bounds, not certified; ``"failed"``: the solver gave
    no usable answer and ``thrust`` is the clipped unconstrained optimum; ``"no_thrusters"``:
    every thruster has failed."""
    solver_status: str
    """The QP solver's own status, for diagnosis."""
    iterations: int
    """Iterations of the QP solver (-1 where the solver does not report them)."""
    solve_time_s: float
    """Wall-clock time of the QP update, solve and polish, s."""

    @property
    def success(self) -> bool:
        """True when ``status == "solved"``."""
        return self.status == "solved"


# --------------------------------------------------------------------------- geometry
def default_weights(thrusters) -> np.ndarray:
    """Default wrench weights :math:`W` = diag(1, 1, 1, 1/L^2, 1/L^2, 1/L^2).

    ``L`` is a characteristic lever arm, the largest thruster distance from CO (m).
    Weighting moments by 1/L^2 makes a moment error of ``L`` N m cost as much as a force
    error of 1 N, so that N and N m are comparable.  When every thruster sits at CO
    (``L = 0``, no thruster makes a moment) ``L = 1`` m is used.

    Returns
    -------
    w : (6,) ndarray
        Weights of [X, Y, Z] (dimensionless) and [K, M, N] (1/m^2): the objective
        ``||B f - tau_r||^2_W`` is in N^2.
    """
    L = max(float(np.linalg.norm(t.position)) for t in thrusters)
    L = L if L > 0 else 1.0
    return np.array([1.0, 1.0, 1.0, 1.0 / L**2, 1.0 / L**2, 1.0 / L**2])


# --------------------------------------------------------------------------- allocator
class Allocator:
    """Persistent, warm-started thrust allocator (one QP per control step).

    Solves ``min ||B f - tau_r||^2_W + eps ||f||^2`` s.t. ``min_thrust <= f <= max_thrust``
    for the working thrusters and saturates the joint torques (see the module notes).
    Failed thrusters are removed from the QP (their columns of B) and held at 0 N.

    Parameters
    ----------
    problem : Problem
        Supplies the thrusters (position, direction in the body frame FRD, thrust bounds
        in N) and the joint torque limits (N m).
    solver : {"proxsuite", "osqp", "daqp", "qpsolvers"}
        QP path.  proxsuite (dense ProxQP), osqp and daqp keep one solver object that is
        updated and warm-started each step; "qpsolvers" calls ``qpsolvers`` with
        ``qpsolvers_backend`` and rebuilds the solver on every call.
    weights : (6,) array_like, optional
        Diagonal wrench weights W of [X, Y, Z, K, M, N], >= 0; with the objective in N^2
        the force weights are dimensionless and the moment weights in 1/m^2.  Default
        :func:`default_weights` (1 for forces, 1/L^2 for moments).
    regularization : float
        epsilon > 0 of the ``epsilon ||f||^2`` term, dimensionless (default 1e-6).
    failed : iterable of int
        Indices of thrusters that have failed (held at 0 N).
    qpsolvers_backend : str
        Backend for ``solver="qpsolvers"``, one of ``qpsolvers.available_solvers``.
    settings : QPSettings, optional
        Tolerances, iteration limits and polishing.

    Raises
    ------
    AllocationError
        (a ``ValueError``) for an unknown solver or backend, bad weights, a non-positive
        regularization or a thruster index out of range.

    Examples
    --------
    >>> alloc = Allocator(load_problem("bluerov2_heavy_alpha5"), "daqp")
    >>> a = alloc.allocate([20.0, 0, 5.0, 0, 0, 1.0], [1.0, 0, 0, 0])
    >>> a.status, a.saturated
    ('solved', False)
    >>> alloc.fail_thruster(0)                # T1 lost: the other seven take over
    """

    def __init__(self, problem, solver: SolverName = "proxsuite", weights=None,
                 regularization: float = DEFAULT_REGULARIZATION, failed: Iterable[int] = (),
                 qpsolvers_backend: str = "daqp", settings: QPSettings | None = None):
        if solver not in SOLVERS:
            raise AllocationError(f"unknown solver {solver!r}; choose one of {', '.join(map(repr, SOLVERS))}")
        if solver == "qpsolvers":
            try:
                qpsolvers = require("qpsolvers", "qpsolvers")
            except QPError as e:
                raise AllocationError(str(e)) from None
            if qpsolvers_backend not in qpsolvers.available_solvers:
                raise AllocationError(f"qpsolvers backend {qpsolvers_backend!r} is not available; choose one of "
                                      f"{', '.join(map(repr, qpsolvers.available_solvers))}")
        self.problem = problem
        self.solver: str = solver
        self.qpsolvers_backend = qpsolvers_backend
        self.settings = settings if settings is not None else QPSettings()
        thrusters = problem.thrusters
        self.n_thrusters = len(thrusters)
        self.weights = self._weights(weights, thrusters)
        if isinstance(regularization, bool) or not isinstance(regularization, (int, float)) \
                or not np.isfinite(regularization) or regularization <= 0:
            raise AllocationError(f"regularization must be a finite number > 0, got {regularization!r}")
        self.regularization = float(regularization)
        try:
            failed = list(failed)
        except TypeError:
            raise AllocationError(f"failed must be an iterable of thruster indices, got {failed!r}") from None
        nominal = ThrusterActuation.from_problem(problem)
        try:
            act = nominal.with_failed(frozenset(nominal.check_index(i) for i in failed))
        except ValueError as e:
            raise AllocationError(str(e)) from None
        #: (6, n) configuration matrix of all thrusters, body frame FRD about CO.
        self.configuration_matrix = act.B
        #: (n,) nominal thrust limits, N.
        self.min_thrust, self.max_thrust = act.min_thrust, act.max_thrust
        #: (N,) joint torque limits, N m.
        self.max_torque = act.max_torque
        self._build(act)

    # ------------------------------------------------------------------ configuration
    @staticmethod
    def _weights(weights, thrusters) -> np.ndarray:
        if weights is None:
            return default_weights(thrusters)
        try:
            w = np.array(weights, dtype=float)
        except (TypeError, ValueError):
            raise AllocationError(f"weights must be 6 numbers, got {weights!r}") from None
        if w.shape != (6,):
            raise AllocationError(f"weights must have shape (6,), got {w.shape}")
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise AllocationError(f"weights must be finite and >= 0, got {w.tolist()}")
        return w

    def _index(self, i) -> int:
        try:
            return self.actuation.check_index(i)
        except ValueError as e:
            raise AllocationError(str(e)) from None

    @property
    def actuation(self) -> ThrusterActuation:
        """The thrusters (geometry, bounds, failed ones) and joint torque limits in use."""
        return self._actuation

    @property
    def failed(self) -> tuple[int, ...]:
        """Indices of the failed thrusters, ascending."""
        return tuple(sorted(self._actuation.failed))

    @property
    def active(self) -> tuple[int, ...]:
        """Indices of the working thrusters, ascending."""
        return tuple(int(i) for i in self._active)

    @property
    def rank(self) -> int:
        """Rank of the working thrusters' configuration matrix (6: every DOF controllable):
        :attr:`ThrusterActuation.rank <uvms_opt.dynamics.actuation.ThrusterActuation.rank>`."""
        return self._actuation.rank

    def fail_thruster(self, i: int) -> None:
        """Mark thruster ``i`` failed (held at 0 N); the others re-allocate from the next step."""
        i = self._index(i)
        act = self._actuation
        if i not in act.failed:
            self._build(act.with_failed(act.failed | {i}))

    def restore_thruster(self, i: int) -> None:
        """Return thruster ``i`` to service."""
        i = self._index(i)
        act = self._actuation
        if i in act.failed:
            self._build(act.with_failed(act.failed - {i}))

    def _build(self, act: ThrusterActuation) -> None:
        """Set up the QP of the working thrusters of ``act`` (failed columns removed) and its
        solver; the allocator changes only once the new solver is ready."""
        active = np.array(act.active, dtype=int)
        Ba = act.B[:, active]
        w, n, s = self.weights, len(active), self.settings
        # 0.5 f'Hf + q'f is half the objective: H = B'WB + eps I, q = -B'W tau_r
        H = Ba.T @ (w[:, None] * Ba) + self.regularization * np.eye(n)
        H = 0.5 * (H + H.T)
        lb, ub = act.lb_u[active], act.ub_u[active]
        backend = polisher = None
        if n:
            polisher = ActiveSetPolish(H, lb, ub, s.polish_max_iter)
            try:
                backend = box_qp(self.solver, H, lb, ub, s, self.qpsolvers_backend)
            except QPError as e:
                raise AllocationError(str(e)) from None
        self._actuation, self._active, self._H, self._BtW = act, active, H, Ba.T * w
        self._K = np.linalg.solve(H, Ba.T * w) if n else np.zeros((0, 6))
        shortcut = n == self.n_thrusters and n and self.settings.unconstrained_shortcut
        self._lb, self._ub = lb, ub
        self._fast = self._build_fast() if shortcut else None
        self._lb_sat, self._ub_sat = lb + SATURATION_TOLERANCE, ub - SATURATION_TOLERANCE
        self._backend, self._polisher = backend, polisher
        self._polish = backend is not None and ((not backend.exact) if s.polish is None else s.polish)

    # ------------------------------------------------------------------ step
    def allocate(self, tau_r, tau_m=None) -> Allocation:
        """Allocate one control step.

        Parameters
        ----------
        tau_r : (6,) array_like
            Requested body wrench [X, Y, Z, K, M, N], body frame FRD about CO: N, N m.
        tau_m : (N,) array_like, optional
            Requested joint torques, N m (default zeros).

        Returns
        -------
        Allocation
            Thrusts within their bounds (always, whatever the status), saturated joint
            torques, the achieved wrench and the residual.
        """
        tau_r = self._vector(tau_r, 6, "tau_r")
        mt = self.max_torque
        if tau_m is not None:
            tau_m = self._vector(tau_m, len(mt), "tau_m")
        if self._fast is not None:
            # hot path (compiled): the unconstrained optimum, used when it lies inside the bounds
            t0 = time.perf_counter()
            f = self._fast
            f.inputs[0][:] = tau_r
            f.inputs[1][:] = 0.0 if tau_m is None else tau_m
            f.eval()
            o = f.outputs
            if o[4][0] > 0.5:
                return Allocation(o[0].copy(), o[1].copy(), o[2].copy(), o[3].copy(), bool(o[5][0] > 0.5), "solved",
                                  "unconstrained", 0, time.perf_counter() - t0)
        thrust = np.zeros(self.n_thrusters)
        status: AllocationStatus
        t0 = time.perf_counter()
        if self._backend is None:
            status, solver_status, iters, sat = "no_thrusters", "no_thrusters", 0, False
        elif self._fast is None and self.settings.unconstrained_shortcut and self._inside(xu := self._K @ tau_r):
            # (with all thrusters working the compiled shortcut above has already decided)
            thrust[self._active] = xu
            status, solver_status, iters, sat = "solved", "unconstrained", 0, False
        else:
            lb, ub = self._lb, self._ub
            q = -(self._BtW @ tau_r)
            x, ok, solver_status, iters = self._backend.solve(q)
            usable = x.shape == lb.shape and bool(np.isfinite(x).all())
            if not usable:
                # start from the unconstrained optimum, clipped
                x = np.minimum(np.maximum(np.linalg.solve(self._H, -q), lb), ub)
            if self._polish or not ok or not usable:
                assert self._polisher is not None  # set up with the back end
                xp, certified = self._polisher(q, x)
                if certified:
                    x, status = xp, "solved"
                else:
                    x, status = np.minimum(np.maximum(x, lb), ub), "inaccurate" if usable else "failed"
            else:
                x, status = np.minimum(np.maximum(x, lb), ub), "solved"
            thrust[self._active] = x
            sat = bool((x <= self._lb_sat).any() or (x >= self._ub_sat).any())
        solve_time = time.perf_counter() - t0
        if tau_m is None:
            joint = np.zeros(len(mt))
        else:
            # Separable box-constrained least squares: clipping is its exact solution.
            joint = np.minimum(np.maximum(tau_m, -mt), mt)
            sat = sat or bool((np.abs(tau_m) > mt).any())
        wrench = self.configuration_matrix @ thrust
        return Allocation(thrust=thrust, joint_torque=joint, wrench=wrench, residual=tau_r - wrench, saturated=sat,
                          status=status, solver_status=solver_status, iterations=iters, solve_time_s=solve_time)

    @property
    def has_shortcut(self) -> bool:
        """True when the compiled unconstrained shortcut is in use (every thruster working and
        ``QPSettings.unconstrained_shortcut``): :meth:`shortcut_expressions` is then valid."""
        return self._fast is not None

    def shortcut_expressions(self, tau_r, tau_m) -> tuple:
        """The unconstrained shortcut (see ``QPSettings``) on CasADi SX columns ``tau_r`` (6)
        and ``tau_m`` (N): ``(thrust, joint_torque, wrench, residual, inside, joint_clipped)``,
        ``inside`` 1 when every thrust lies strictly inside its bounds (then ``thrust`` is the
        exact QP optimum), ``joint_clipped`` 1 when a joint torque was saturated.  With every
        thruster working only (the shortcut's bounds are those of all thrusters)."""
        import casadi as ca

        lb, ub = self._lb, self._ub
        x = ca.DM(self._K) @ tau_r
        inside = 1
        for i in range(x.numel()):
            inside = inside * (x[i] > lb[i] + SATURATION_TOLERANCE) * (x[i] < ub[i] - SATURATION_TOLERANCE)
        mt = ca.DM(self.max_torque)
        joint = ca.fmin(ca.fmax(tau_m, -mt), mt)
        clipped = ca.mmax(ca.fabs(joint - tau_m)) > 0
        wrench = ca.DM(self.configuration_matrix) @ x
        return x, joint, wrench, tau_r - wrench, inside, clipped

    def _build_fast(self):
        """The unconstrained shortcut as one compiled function (:meth:`shortcut_expressions`):
        ``(tau_r, tau_m) -> (thrust, joint_torque, wrench, residual, inside, joint_clipped)``."""
        import casadi as ca

        from uvms_opt.dynamics.codegen import FastFunction, compile_functions

        tr, tm = ca.SX.sym("tau_r", 6), ca.SX.sym("tau_m", len(self.max_torque))
        fn = ca.Function("allocation_shortcut", [tr, tm], list(self.shortcut_expressions(tr, tm)))
        fns, _, _ = compile_functions([fn], "allocation_shortcut")  # cached by a hash of the C code
        return FastFunction(fns[fn.name()])

    def _inside(self, x) -> bool:
        return bool(((x > self._lb_sat) & (x < self._ub_sat)).all())

    @staticmethod
    def _vector(v, n: int, name: str) -> np.ndarray:
        if type(v) is np.ndarray and v.shape == (n,) and v.dtype == np.float64:  # hot path
            if np.isfinite(v).all():
                return v
            raise AllocationError(f"{name} must be finite (no nan or inf)")
        try:
            a = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            raise AllocationError(f"{name} must be {n} numbers, got {type(v).__name__}") from None
        if a.shape != (n,):
            raise AllocationError(f"{name} must have shape ({n},), got {a.shape}")
        if not np.isfinite(a).all():
            raise AllocationError(f"{name} must be finite (no nan or inf)")
        return a

    def __repr__(self) -> str:
        backend = f"/{self.qpsolvers_backend}" if self.solver == "qpsolvers" else ""
        return (f"Allocator({self.problem.name!r}, solver={self.solver!r}{backend}, "
                f"thrusters={len(self._active)}/{self.n_thrusters}, failed={list(self.failed)})")


__all__ = ["Allocation", "AllocationError", "AllocationStatus", "Allocator", "DEFAULT_REGULARIZATION",
           "EXACT_QPSOLVERS_BACKENDS", "QPSettings", "SATURATION_TOLERANCE", "SOLVERS", "SolverName",
           "configuration_matrix", "default_weights"]
