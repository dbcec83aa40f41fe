"""Nonlinear model-predictive control of vehicle and arm: ``controller.step(t, state, reference)``.

The optimal-control problem, solved every ``1 / rate`` s on the controller's model (the
body-frame model of Eq. (14), with the current through the relative velocity):

* state ``x = [eta (6, NED m / zyx rad); q (N, rad); zeta = [nu; qdot] (6 + N, body FRD)]``,
  control ``u = [f (thrusts, N); tau_m (joint torques, N m)]`` held over each interval, so
  the thrust allocation is inside the MPC (``tau = [B f; tau_m]``);
* multiple shooting over ``horizon`` intervals of ``step`` s, each ``integrator_steps`` RK4
  steps through the forward dynamics (:mod:`uvms_opt.control.mpc.stage`);
* least-squares tracking of the reference over the horizon (a Ruckig trajectory or a plan):
  vehicle pose, joints, body velocities, end-effector position, the generalized force's
  deviation from the reference's inverse dynamics, and a small thrust regularisation; the
  terminal state weighted ``terminal`` times;
* bounds as in the planner (:class:`uvms_opt.ocp.constraints.PathConstraints`): thrusts
  (failed thrusters at 0) and joint torques as box bounds, joint positions and velocities
  and, with a ``[plan]``, its depth range, roll/pitch limits, manipulability bound and
  keep-out spheres and boxes (linearised at each iterate) on every predicted state after the
  first.

Solution: Gauss-Newton SQP.  Each iteration linearises the shooting map (exact RK4
sensitivities, from the forward dynamics and the Jacobian of the recursive Newton-Euler
algorithm: ``d zeta_dot / dx = -M^-1 d RNEA / dx``, three times cheaper than differentiating
the articulated-body algorithm) and the residuals, condenses the QP onto the controls
(:func:`uvms_opt.control.mpc.condensing.condense`) and solves it with daqp (exact active set)
or proxsuite, the state rows hard or, if that QP is not solved (infeasible, or too thin for
the solver), softened by exact-penalty slacks (:mod:`uvms_opt.control.mpc.state_qp`).  With
``qp_solver = "hpipm"`` the QP stays stage-wise and HPIPM's Riccati interior point solves it
(:mod:`uvms_opt.control.mpc.stagewise`, work linear in the horizon); a QP it does not solve
goes to the condensed path.  The
step's length comes from a filter line search on the tracking cost and the infeasibility
(shooting gaps, state-row violations), and a Levenberg-Marquardt damping, 0 while full steps
are accepted, grows after short steps and failed QPs (:mod:`uvms_opt.control.mpc.acceptance`).
In ``rti`` mode one iteration per period from the previous solution shifted by one period
(the real-time iteration of Diehl et al.), in ``converged`` mode iterations until the step is
below ``tolerance``.  ``solver = "fatrop"`` or ``"ipopt"`` solves the same OCP to
convergence with CasADi's NLP solvers instead (:class:`uvms_opt.control.mpc.nlp.NLPSolver`,
fed by :meth:`MPCController.tracking_ocp`).  The stage functions are generated as C,
compiled once and cached like the model's fast paths; the horizon is a serial map over them.

A failed solve (neither QP solved even at the largest damping, or a non-finite step) keeps
the previous solution shifted by one period, applies its first control and is counted
(``failed_steps``).
"""
from __future__ import annotations

import math
import time

import numpy as np

from uvms_opt.control.mpc.acceptance import Damping, MeritFunctions, accept_step, infeasibility
from uvms_opt.control.mpc.condensing import condense
from uvms_opt.control.mpc.nlp import NLP_ABS_EPS, NLPSolver, TrackingOCP
from uvms_opt.control.mpc.stage import path_function, stage_functions
from uvms_opt.control.mpc.stagewise import build_stagewise
from uvms_opt.control.mpc.state_qp import hard_qp, softened_qp, violation_units
from uvms_opt.control.mpc.stats import MPCStats
from uvms_opt.control.qp import dense_qp
from uvms_opt.control.references import ReferenceTable
from uvms_opt.control.types import Command
from uvms_opt.dynamics import spatial as sp
from uvms_opt.dynamics.actuation import ThrusterActuation
from uvms_opt.dynamics.backend import NUMPY
from uvms_opt.dynamics.codegen import FastFunction, compile_functions
from uvms_opt.dynamics.integrators import rk4_batched, rk4_with_sensitivities
from uvms_opt.errors import ProblemError
from uvms_opt.ocp.constraints import BoxBounds, PathConstraints

__all__ = ["MPCController", "MPCStats"]

#: rad, rad/s, m: state-constraint rows further than this from their bound at the
#: linearisation point are left out of the QP unless its solution violates them (one
#: threshold for every unit: joint limits, joint rates, depth are all O(1) here)
SCREEN_DISTANCE = 0.5
#: a screened-out row counts as violated by the QP's solution beyond this (the QP solvers'
#: own feasibility tolerance)
QP_FEASIBILITY_TOLERANCE = 1e-9
#: daqp and proxsuite take no infinite bound: a bound beyond this is none (ipopt too treats
#: bounds beyond 1e19 as infinite)
INF_BOUND = 1e20
#: daqp's active-set iterations per QP (a few tens are typical; the limit only stops cycling)
DAQP_ITER_LIMIT = 2000
#: proxsuite's absolute tolerance: the SQP step must be as exact as daqp's to compare them
PROXSUITE_EPS_ABS = 1e-9
#: relative tolerance of "a whole number of periods" (the float rounding of 1 / rate and of
#: the solve times)
PERIOD_TOLERANCE = 1e-9


class MPCController:
    """Nonlinear MPC with the step contract of the feedback-linearisation controller.

    ``step(t, state, reference)`` is called every plant control period ``dt``; the OCP is
    solved at ``t = 0, 1/rate, 2/rate, ...`` and the first control held in between.  The
    returned :class:`~uvms_opt.control.types.Command` carries ``thrust`` (N per thruster) and
    ``joint_torque`` (N m) directly (no separate allocation) and ``tau = [B f; tau_m]``.

    Parameters
    ----------
    problem : Problem
        Thrusters, joint limits and (if present) the plan's depth / roll-pitch bounds.
    model : UVMSModel
        The controller's model (may differ from the plant's).
    settings : MPCSettings
    dt : float
        Plant control period (s); ``1 / rate`` must be a multiple of it.
    preview : ReferenceTable
        The reference over time (for the horizon).
    current : (3,) NED m/s
        The current the controller assumes.
    compile : bool
        Compile the stage functions to C (else CasADi's virtual machine evaluates them).

    Attributes
    ----------
    X, U : (N+1, nx), (N, nu) ndarray or None
        The predicted states and controls of the last solve (None before the first).
    d_hat : (nv,) ndarray
        The disturbance estimate (body wrench at CO [N, N m], then joint torques N m).
    stats : MPCStats
    qp_rows : int
        State-constraint rows in the last QP (after screening).
    """

    #: the screening threshold of this controller (see :data:`SCREEN_DISTANCE`)
    SCREEN = SCREEN_DISTANCE

    def __init__(self, problem, model, settings, dt: float, preview: ReferenceTable, current=None,
                 compile: bool = True):
        self.problem, self.model, self.s = problem, model, settings
        self.n, self.nv = model.n_joints, model.nv
        self.nx = 12 + 2 * self.n
        self.actuation = ThrusterActuation.from_problem(problem)
        self.Bmat = self.actuation.B
        self.n_thr = self.Bmat.shape[1]
        self.nu = self.n_thr + self.n
        self.N = settings.horizon
        self.h = settings.interval
        self.period = 1.0 / settings.rate
        self.every = int(round(self.period / dt))
        if self.every < 1 or abs(self.every * dt - self.period) > PERIOD_TOLERANCE * max(1.0, self.period):
            raise ProblemError(str(problem.path), "mpc.rate", f"the MPC period 1/{settings.rate:g} s must be a "
                               f"multiple of the control period {dt:g} s")
        self.dt = float(dt)
        self.preview = preview
        self.current = np.zeros(3) if current is None else np.asarray(current, float)
        # the state bounds: joints always, the plan's depth, attitude, manipulability and
        # keep-out zones with a [plan]
        self.path = PathConstraints(problem, model, problem.plan) if settings.state_constraints else None
        box = self.path.box.clipped(INF_BOUND) if self.path is not None else BoxBounds.empty()
        self.sel, self.lb_x, self.ub_x = box.index, box.lower, box.upper
        self.box = box
        # controls scaled by their largest magnitude (in the residual and in the QP)
        self.u_scale = self.actuation.u_scale
        self._weights()
        self._build_functions(compile)
        # the unit of each state row's violation, in the row order of _state_rows
        unit_c = violation_units(self.lb_c, self.ub_c, INF_BOUND)
        self._row_unit = np.r_[np.ones(self.N * len(self.sel)), np.tile(unit_c, self.N)]
        self._merit = MeritFunctions(self._ode, self._res, self._path, self.h, settings.integrator_steps, self.sel,
                                     self.lb_x, self.ub_x, self.lb_c, self.ub_c, unit_c)
        self.d_hat = np.zeros(self.nv)  # estimated generalized-force disturbance (body wrench at CO, joint N m)
        self._last: tuple[float, np.ndarray, np.ndarray] | None = None  # (t, x0, u0) of the previous solve
        self._shift = 1  # stages the guess moved since the previous solve
        self._x0 = np.zeros(self.nx)  # the last measured state, its angles unwrapped next to the prediction
        self._nlp: NLPSolver | None = None
        self.X: np.ndarray | None = None
        self.U: np.ndarray | None = None
        self.stats = MPCStats()
        self.qp_rows = 0
        self.qp_fallbacks = 0  # stage-wise QPs HPIPM did not solve (the dense path took over)
        self.slack, self.softened, self.step_size = 0.0, False, 1.0  # of the current solve (see MPCStats)
        self.damping = Damping()
        self._merit0 = (math.nan, math.nan)  # (f, theta) at the last linearisation point
        self.k = 0
        self._held: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ set-up helpers
    @property
    def lb_u(self) -> np.ndarray:
        """(nu,) lower bounds of ``u = [f; tau_m]`` (N, N m), failed thrusters at 0."""
        return self.actuation.lb_u

    @property
    def ub_u(self) -> np.ndarray:
        """(nu,) upper bounds of ``u = [f; tau_m]``."""
        return self.actuation.ub_u

    def _weights(self):
        """Square roots of the residual's weights, stage and terminal."""
        w = self.s.weights
        state_w = np.r_[w.eta, w.q, w.zeta, np.full(3, w.end_effector), np.full(3, w.end_effector_rotation)]
        # the controls' residual is (u - u_ff) / u_scale: the scaling goes into the weight
        control_w = np.r_[np.full(self.n_thr, w.thrust), w.joint_torque]
        self.w_stage = np.r_[np.sqrt(state_w), np.sqrt(control_w) / self.u_scale]
        self.w_term = np.sqrt(np.r_[w.terminal * state_w, np.zeros(self.nu)])
        self.nr = len(self.w_stage)

    def _build_functions(self, compile: bool):
        """The stage functions (compiled or not) mapped over the horizon, with their constant
        inputs (current, weights) set."""
        N = self.N
        fns = stage_functions(self.model, self.actuation)
        self._sx = fns
        ode_jac, ode, residual = fns
        path = self._nonlinear_function()
        if compile:
            # -O1: 7 s of compiling against -O3's 12 s, the same speed (0.22 ms per horizon of ode_jac)
            got, self.compiled, _ = compile_functions([ode_jac, ode, residual], "uvms_mpc_stage", optimize="-O1")
            ode_jac, ode, residual = got["mpc_ode_jac"], got["mpc_ode"], got["mpc_residual"]
            if path is not None:  # a library of its own: keep-out zones do not recompile the dynamics
                path = compile_functions([path], "uvms_mpc_path")[0]["mpc_path"]
        else:
            self.compiled = False
        self._path = FastFunction(path.map(N), batch=N) if path is not None else None
        self._sw = None if self.s.qp_solver != "hpipm" else build_stagewise(
            fns, path, self.lb_c, self.ub_c, N=N, nx=self.nx, nu=self.nu, h=self.h, steps=self.s.integrator_steps,
            sel=self.sel, lb_x=self.lb_x, ub_x=self.ub_x, current=self.current, w_stage=self.w_stage,
            w_term=self.w_term, u_scale=self.u_scale, compile=compile)
        self._ode_jac = FastFunction(ode_jac.map(N), batch=N)
        self._ode = FastFunction(ode.map(N), batch=N)
        self._ode1 = FastFunction(ode)  # one state: the disturbance observer's prediction
        self._ode1.inputs[2][:] = self.current
        self._mass = self.model.compiled(compile=compile).mass_matrix if compile else None
        self._res = FastFunction(residual.map(N + 1), batch=N + 1)
        for f in (self._ode_jac, self._ode):
            f.inputs[2][:] = self.current
        self._res.inputs[5][:] = self.current
        self._res.inputs[6][:N] = self.w_stage
        self._res.inputs[6][N] = self.w_term

    def _nonlinear_function(self):
        """:func:`~uvms_opt.control.mpc.stage.path_function` of :attr:`path` (None without
        rows), with ``self.n_c`` rows and their bounds ``self.lb_c``, ``self.ub_c``."""
        path, self.lb_c, self.ub_c = path_function(self.path, self.nx, INF_BOUND)
        self.n_c = len(self.lb_c)
        return path

    def tracking_ocp(self) -> TrackingOCP:
        """This controller's OCP as data for :class:`~uvms_opt.control.mpc.nlp.NLPSolver`
        (the damping's ``|v|`` smoothed by ``NLP_ABS_EPS`` unless the model already is)."""
        fns = self._sx
        if self.model.abs_eps == 0:
            # an interior point with the exact Hessian stalls on |v| v (once differentiable):
            # smooth it (1e-3 m/s, as the planner does)
            fns = stage_functions(self.model.smoothed(NLP_ABS_EPS), self.actuation)
        s = self.s
        nonlinear = self.path.nonlinear if self.path is not None and self.n_c else None
        return TrackingOCP(horizon=self.N, interval=self.h, integrator_steps=s.integrator_steps, nx=self.nx,
                           nu=self.nu, nv=self.nv, ode=fns.ode, residual=fns.residual, current=self.current,
                           w_stage=self.w_stage, w_term=self.w_term, u_scale=self.u_scale, box=self.box,
                           nonlinear=nonlinear, solver=s.solver,
                           tolerance=s.tolerance, max_iterations=s.max_iterations)

    def fail_thruster(self, i: int):
        """Thruster ``i`` is out of service from now on (its thrust bounded to 0)."""
        self.actuation = self.actuation.with_failed(self.actuation.failed | {i})
        if self.U is not None:
            self.U[:, i] = 0.0

    def reset(self):
        self.X = self.U = None
        self.k = 0
        self.d_hat[:] = 0.0
        self._last = None

    def _set_disturbance(self):
        for f in (self._ode_jac, self._ode, self._ode1):
            f.inputs[3][:] = self.d_hat
        self._res.inputs[7][:] = self.d_hat

    def _observe(self, t, x0):
        """Update ``d_hat`` from how the last period's prediction missed the measured ``x0``:
        the generalized force ``M(q) (zeta_meas - zeta_pred) / period`` that explains the
        velocity error, low-pass filtered with ``observer_gain`` (an integral action: the MPC
        is offset-free against constant disturbances and model errors)."""
        if self._last is None or self.s.observer_gain == 0.0:
            return
        t_prev, x_prev, u_prev = self._last
        dt_obs = t - t_prev
        if dt_obs <= 0:
            return
        steps = self.s.integrator_steps * max(1, int(round(dt_obs / self.h)))
        x = rk4_batched(self._ode1, x_prev, u_prev, dt_obs, steps)
        n6 = 6 + self.n
        ez = x0[n6:] - x[n6:]
        q = x0[6:n6]
        M = self._mass(q) if self._mass is not None else np.asarray(self.model.mass_matrix(q), float)
        self.d_hat += self.s.observer_gain * (M @ ez) / dt_obs

    # ------------------------------------------------------------------ the step contract
    def step(self, t: float, state, reference=None) -> Command:
        """The command for the plant state ``state`` at time ``t`` (s); solves the OCP every
        ``1 / rate`` s and holds its first control in between."""
        t0 = time.perf_counter()
        if self.k % self.every == 0 or self._held is None:
            x0 = np.concatenate([state.eta, state.q, state.nu, state.qdot])
            u = self.solve(t, x0)
            f, tm = u[:self.n_thr].copy(), u[self.n_thr:].copy()
            self._held = (f, tm, np.concatenate([self.Bmat @ f, tm]))
        self.k += 1
        f, tm, tau = self._held
        k = min(int(round(t / self.preview.dt)), len(self.preview.P) - 1)
        p, v = self.preview.P[k], self.preview.V[k]
        eta, nu = state.eta, state.nu
        e = np.concatenate([eta[0:3] - p[0:3], sp.wrap_angle(NUMPY, eta[3:6] - p[3:6]), state.q - p[6:]])
        eta_dot = sp.eta_dot(NUMPY, eta, nu)
        ed = np.concatenate([eta_dot - v[:6], state.qdot - v[6:]])
        return Command(tau, e, ed, time.perf_counter() - t0, thrust=f, joint_torque=tm)

    # ------------------------------------------------------------------ the OCP
    def solve(self, t: float, x0: np.ndarray) -> np.ndarray:
        """Solve (rti: one SQP iteration) the OCP from ``x0`` at time ``t``; returns ``u_0``."""
        t0 = time.perf_counter()
        self._observe(t, x0)
        self._set_disturbance()
        Xw, Uw = self._warm(t, x0)
        times = t + self.h * np.arange(self.N + 1)
        P, V, A = self.preview.sample(times)
        self._res.inputs[2][:], self._res.inputs[3][:], self._res.inputs[4][:] = P, V, A
        iters, ok, cost = 0, True, math.nan
        self.slack, self.softened, self.step_size = 0.0, False, 1.0
        max_it = 1 if self.s.mode == "rti" else self.s.max_iterations
        X, U = Xw.copy(), Uw.copy()
        if self.s.solver != "sqp":
            if self._nlp is None:
                self._nlp = NLPSolver(self.tracking_ocp(), self.lb_u, self.ub_u)
            ok, X, U, iters, cost = self._nlp.solve(self._x0, X, U, P, V, A, self.d_hat, self.lb_u, self.ub_u,
                                                    shift=self._shift)
            max_it = 0
        while iters < max_it:
            iters += 1
            step = self._sqp_step(X, U, x0)
            if step is None:
                ok = False
                break
            dX, dU, cost = step
            # the step's size from the line search (1 wherever the linearisation holds)
            self.step_size = a = accept_step(self._merit, X, U, dX, dU, self._x0, current=self._merit0)
            self.damping.update(a)
            X += a * dX
            U += a * dU
            if np.max(np.abs(a * dU)) <= self.s.tolerance * (1.0 + np.max(np.abs(U))):
                break
        if ok:
            self.X, self.U = X, U
        else:  # keep the shifted previous solution (the guess: already in self.X, self.U)
            U = Uw
            if self._nlp is not None:
                self._nlp.lam = None
        self.U = U = np.clip(U, self.lb_u, self.ub_u)
        self.stats.solve_time_s.append(time.perf_counter() - t0)
        self.stats.iterations.append(iters)
        self.stats.failed.append(not ok)
        self.stats.cost.append(cost)
        self.stats.softened.append(self.softened)
        self.stats.slack.append(self.slack)
        self.stats.step_size.append(self.step_size)
        self._last = (t, x0.copy(), np.clip(U[0], self.lb_u, self.ub_u).copy())
        return U[0]

    def _warm(self, t, x0) -> tuple[np.ndarray, np.ndarray]:
        """Initial guess ``(X, U)`` (also kept in ``self.X``, ``self.U``): the previous solution
        shifted to ``t``, or (first call) ``x0`` held with the reference's feedforward
        allocated by least squares.  Sets ``self._x0``, the measured state with its angles
        unwrapped next to the prediction."""
        N, h = self.N, self.h
        if self.X is None or self.U is None or self._last is None:
            self.X = np.tile(x0, (N + 1, 1))
            P, V, A = self.preview.sample(t + h * np.arange(N + 1))
            self._res.inputs[0][:] = self.X
            self._res.inputs[1][:N] = 0.0
            self._res.inputs[2][:], self._res.inputs[3][:], self._res.inputs[4][:] = P, V, A
            self._res.eval()
            self.U = np.clip(self._res.outputs[3][:N], self.lb_u, self.ub_u)
        else:
            shift = (t - self._last[0]) / h
            self._shift = max(1, int(round(shift)))
            if abs(shift - round(shift)) < PERIOD_TOLERANCE:
                s = int(round(shift))
                if s > 0:
                    self.X = np.vstack([self.X[s:], np.repeat(self.X[-1:], min(s, N + 1), axis=0)])[:N + 1]
                    self.U = np.vstack([self.U[s:], np.repeat(self.U[-1:], min(s, N), axis=0)])[:N]
            else:
                tk = np.arange(N + 1) * h
                tn = np.minimum(tk + (t - self._last[0]), tk[-1])
                self.X = np.array([np.interp(tn, tk, c) for c in self.X.T]).T
                iu = np.minimum((tn[:N] / h).astype(int), N - 1)
                self.U = self.U[iu]
        x0 = x0.copy()
        x0[3:6] = self.X[0, 3:6] + sp.wrap_angle(NUMPY, x0[3:6] - self.X[0, 3:6])
        self._x0 = x0
        return self.X, self.U

    def _sqp_step(self, X, U, x0):
        """One Gauss-Newton step at ``(X, U)``: ``(dX, dU, cost)``, or None if no QP is solved.
        With ``qp_solver = "hpipm"`` the stage-wise QP (:mod:`uvms_opt.control.mpc.stagewise`);
        if HPIPM does not solve it, or with a dense solver, the condensed path: the hard QP, else
        the softened one (:mod:`uvms_opt.control.mpc.state_qp`), each again with more damping
        until :data:`~uvms_opt.control.mpc.acceptance.DAMPING_MAX`."""
        if self._sw is not None:
            step = self.solve_stagewise(X, U)
            cv = step.c if self._path is not None else None
            self._merit0 = (step.cost, infeasibility(self._merit, X, X[1:] + step.gap, self._x0, cv))
            if step.dX is not None and step.dU is not None:
                self.qp_rows = self.N * (len(self.sel) + self.n_c)
                return step.dX, step.dU, step.cost
            self.qp_fallbacks += 1
        N = self.N
        lin = self.linearize(X, U)
        H, g, Xs, c = self.condense(lin, self._x0 - X[0])
        lb = np.tile(self.lb_u, N) - U.ravel()
        ub = np.tile(self.ub_u, N) - U.ravel()
        Ac, lbA, ubA = self._state_rows(X, Xs, c)
        # the merit of (X, U) for the line search, from this linearisation (the path rows'
        # values at X[1:] are still in their buffer)
        cv = self._path.outputs[0].reshape(N, self.n_c) if self._path is not None else None
        self._merit0 = (lin["cost"], infeasibility(self._merit, X, X[1:] + lin["d"], self._x0, cv))
        # the QP in the scaled controls z = dU / s
        sc = np.tile(self.u_scale, N)
        Hs, gs, Acs = H * np.outer(sc, sc), g * sc, Ac * sc
        diag = np.diag_indices_from(Hs)
        H0 = Hs[diag].copy()
        while True:  # hard, then softened; then both again more damped (acceptance.Damping)
            Hs[diag] = H0 + self.damping.weight
            z, rows = hard_qp(self.solve_qp, Hs, gs, Acs, lb / sc, ub / sc, lbA, ubA, self.SCREEN,
                              QP_FEASIBILITY_TOLERANCE)
            self.qp_rows = len(rows)
            if z is not None:
                break
            z, self.qp_rows, slack = softened_qp(self.solve_qp, Hs, gs, Acs, lb / sc, ub / sc, lbA, ubA,
                                                 self._row_unit, self.SCREEN, QP_FEASIBILITY_TOLERANCE, INF_BOUND)
            if z is not None:
                self.slack, self.softened = max(self.slack, slack), True
                break
            if not self.damping.raise_():
                return None
        dU = z * sc
        dX = Xs @ dU + c
        return dX, dU.reshape(N, self.nu), lin["cost"]

    def solve_stagewise(self, X, U):
        """The stage-wise QP's step at ``(X, U)``
        (:meth:`uvms_opt.control.mpc.stagewise.StagewiseQP.solve`; preview inputs set).  Tests
        wrap this method of one instance to make HPIPM's solves fail."""
        r = self._res.inputs
        assert self._sw is not None, "qp_solver = 'hpipm' builds the stage-wise QP"
        return self._sw.solve(X, U, self._x0, r[2], r[3], r[4], self.d_hat, self.lb_u, self.ub_u, self.damping.weight)

    def _state_rows(self, X, Xs, c):
        """The state constraints of the predicted states ``x_1..x_N`` as rows on ``dU``:
        ``(A, lower, upper)``; box rows exact, nonlinear rows linearised at ``X``."""
        N = self.N
        if len(self.sel):
            Ac = Xs[1:, self.sel, :].reshape(N * len(self.sel), N * self.nu)
            base = (X[1:, self.sel] + c[1:, self.sel]).ravel()
            lbA = np.tile(self.lb_x, N) - base
            ubA = np.tile(self.ub_x, N) - base
        else:
            Ac, lbA, ubA = np.zeros((0, N * self.nu)), np.zeros(0), np.zeros(0)
        if self._path is not None:  # manipulability, keep-out: linearised at the predicted states
            f = self._path
            f.inputs[0][:] = X[1:]
            f.eval()
            m = self.n_c
            cv = f.outputs[0].reshape(N, m)
            Cx = f.outputs[1].reshape(N, self.nx, m).transpose(0, 2, 1)
            base = (cv + (Cx @ c[1:, :, None])[:, :, 0]).ravel()
            Ac = np.vstack([Ac, (Cx @ Xs[1:]).reshape(N * m, N * self.nu)])
            lbA = np.r_[lbA, np.tile(self.lb_c, N) - base]
            ubA = np.r_[ubA, np.tile(self.ub_c, N) - base]
        return Ac, lbA, ubA

    def linearize(self, X, U) -> dict:
        """The shooting map and the residuals linearised at ``(X, U)`` (preview inputs set):
        ``A`` (N, nx, nx), ``B`` (N, nx, nu), gaps ``d`` (N, nx), residuals ``r`` (N+1, nr)
        with Jacobians ``Jx``, ``Ju``, and ``cost`` = 1/2 sum |r|^2."""
        N, nx, nu = self.N, self.nx, self.nu
        xn, A, Bb = self._rk4_sensitivities(X[:N], U)
        res = self._res
        res.inputs[0][:] = X
        res.inputs[1][:N] = U
        res.inputs[1][N] = U[-1]
        res.eval()
        r = res.outputs[0].copy()
        Jx = res.outputs[1].reshape(N + 1, nx, self.nr).transpose(0, 2, 1).copy()
        Ju = res.outputs[2].reshape(N + 1, nu, self.nr).transpose(0, 2, 1).copy()
        return {"A": A, "B": Bb, "d": xn - X[1:], "r": r, "Jx": Jx, "Ju": Ju, "cost": 0.5 * float(np.sum(r * r))}

    def condense(self, lin, dx0):
        """See :func:`~uvms_opt.control.mpc.condensing.condense` (``lin`` from :meth:`linearize`)."""
        return condense(lin["A"], lin["B"], lin["d"], lin["r"], lin["Jx"], lin["Ju"], dx0)

    def solve_qp(self, H, g, A, lb, ub, lbA, ubA) -> np.ndarray | None:
        """``argmin 1/2 z^T H z + g^T z`` s.t. ``lb <= z <= ub``, ``lbA <= A z <= ubA`` with the
        settings' ``qp_solver`` (:func:`uvms_opt.control.qp.dense_qp`); None if the solver did
        not solve it.  Tests wrap this method of one instance to make its solves fail."""
        solver = "daqp" if self.s.qp_solver == "hpipm" else self.s.qp_solver  # hpipm's dense fallback
        return dense_qp(solver, H, g, A, lb, ub, lbA, ubA,
                        iter_limit=DAQP_ITER_LIMIT, eps_abs=PROXSUITE_EPS_ABS)

    def _rk4_sensitivities(self, X, U):
        """``x_next`` (N, nx) of every interval and its Jacobians A (N, nx, nx), B (N, nx, nu)."""
        return rk4_with_sensitivities(self._ode_jac, X, U, self.h, self.s.integrator_steps)

    def rollout(self, x0, U):
        """States (N+1, nx) from ``x0`` under the controls ``U`` (N, nu) with the MPC's own
        discretisation and disturbance estimate (for tests and diagnostics)."""
        X = np.zeros((self.N + 1, self.nx))
        X[0] = x0
        for k in range(self.N):
            X[k + 1] = rk4_batched(self._ode1, X[k], U[k], self.h, self.s.integrator_steps)
        return X
