"""Optimal coordinated trajectories of vehicle and arm: the ``[plan]`` problem as a CasADi NLP.

Transcription.  State ``x = [eta (6, NED m / zyx rad); q (N); v (6 + N)]`` (plus the horizon
``T`` as a constant state when the final time is free, so the problem keeps its stage
structure), controls ``u = [f (thrusts, N); tau_m (joint torques, N m)]``, generalized force
``tau = [B f; tau_m]`` with the thruster configuration matrix ``B``
(:class:`uvms_opt.dynamics.actuation.ThrusterActuation`).  The dynamics are those of
Eq. (14) with the current through the relative velocity, written in the coordinates of
``[plan] formulation`` (:mod:`uvms_opt.planning.formulation`): ``"body"``, ``v = zeta =
[nu; qdot]`` and the recursive inverse dynamics, or ``"earth_fixed"``, ``v = xi_dot = J zeta``
and Eq. (19), ``M_e xi_ddot + C_e xi_dot + D_e xi_dot + g_e = J^-T tau``.  Costs and path
constraints are written on the physical state ``[eta; q; zeta]``; the end-effector goal,
waypoints and manipulability are in the earth frame.  Each interval is discretised by
:mod:`uvms_opt.planning.transcription`: direct collocation (default: Radau IIA of degree 2,
or Gauss-Legendre) on the implicit form, or multiple shooting with ``integrator_steps`` RK4
steps.  Variables are declared stage by stage (x0, u0, x1, u1, ..., xN) and every
constraint is placed in its own stage, so that fatrop's structure detection applies.  The
path constraints are :class:`uvms_opt.ocp.constraints.PathConstraints` (shared with the MPC);
every constraint group is labelled for the violation report.  The goal's tolerances are NLP
parameters (:class:`uvms_opt.planning.goal.Goal`).

With collocation the per-knot functions (collocation residual, path constraints, stage
cost) are compiled to C with their first and second derivatives (``compile = true``, cached)
and the NLP is not expanded; otherwise CasADi expands it to SX.

Solvers: ``"fatrop+ipopt"`` (default: fatrop, structure-exploiting, to a loose tolerance
from the cold guess, on the goal with its tolerances widened to at least the defaults, then
ipopt from its primal and dual to ``tolerance`` on the goal asked for), ``"fatrop"`` or
``"ipopt"``, built once per :class:`Planner`.  The cold guess is
:mod:`uvms_opt.planning.guess`'s (a straight line bent around keep-out zones).  Warm
re-solves (from a previous plan's primal and dual) run on a copy of the NLP with
``warm_solver``, started near the central path.  Used by ``uvms-opt plan`` and ``uvms-opt run``.
"""
from __future__ import annotations

import time
from dataclasses import replace

import casadi as ca
import numpy as np

from uvms_opt import signals
from uvms_opt.config.plan import PLAN_SOLVERS
from uvms_opt.dynamics import spatial as sp
from uvms_opt.dynamics.actuation import ThrusterActuation
from uvms_opt.dynamics.backend import NUMPY
from uvms_opt.dynamics.codegen import compile_functions, with_derivatives
from uvms_opt.errors import ProblemError
from uvms_opt.ocp.constraints import ConstraintGroups, PathConstraints, ball
from uvms_opt.planning.cost import StageCost
from uvms_opt.planning.formulation import make_formulation
from uvms_opt.planning.goal import Goal
from uvms_opt.planning.guess import detour, straight_line
from uvms_opt.planning.plan import IncompatibleWarmStart, Plan, PlanFailed
from uvms_opt.planning.transcription import make_transcription

__all__ = ["Planner", "Plan", "PlanFailed", "HYBRID", "HYBRID_TOLERANCE"]

#: ``[plan] solver`` of the two-phase solve, and the tolerance of its fatrop phase
HYBRID = "fatrop+ipopt"
HYBRID_TOLERANCE = 1e-5
#: warm re-solves: barrier parameter floor and bound push / fraction (the previous solution
#: lies on its active bounds; the solvers' defaults would push it off them)
WARM_MU_MIN = 1e-9
WARM_BOUND_PUSH = 1e-9
#: ipopt's barrier update with the energy slacks: their many complementarity pairs, degenerate where
#: a power is 0, make the monotone update stall (the default plan's ipopt phase: 159 iterations,
#: adaptive 22)
SLACK_MU_STRATEGY = "adaptive"
#: solver print level with ``verbose`` (fatrop's and ipopt's iteration log)
VERBOSE_PRINT_LEVEL = 5
#: the violation report lists constraint groups violated by more than this
REPORT_THRESHOLD = 1e-6


class Planner:
    """Builds the NLP of a problem's ``[plan]`` once; :meth:`solve` solves it (cold or warm).

    Parameters
    ----------
    problem : Problem
        With a ``[plan]`` table, or pass ``settings``.
    settings : PlanSettings, optional
        Default: ``problem.plan``.
    solver : "fatrop+ipopt", "fatrop" or "ipopt", optional
        Default: the settings' (``"fatrop+ipopt"`` unless the problem says otherwise).
    knots : int, optional
        Shooting intervals N (default: the settings').
    verbose : bool
        Print the solvers' iteration logs.

    Attributes
    ----------
    model : UVMSModel
        The planning model (the damping's ``|v|`` smoothed by ``abs_eps``).
    actuation : ThrusterActuation
    transcription : Transcription
        :class:`~uvms_opt.planning.transcription.Collocation` or
        :class:`~uvms_opt.planning.transcription.MultipleShooting`.
    path : PathConstraints
    compiled : bool
        The per-knot functions run as compiled C (``compile_reason`` says why not).
    last_stats : dict
        The raw statistics of the last solver run (CasADi's ``Opti.stats()``: return status,
        ``iter_count``, wall times ``t_wall_*`` per function); empty before the first solve.
    """

    def __init__(self, problem, settings=None, solver: str | None = None, knots: int | None = None,
                 verbose: bool = False):
        self.verbose = bool(verbose)
        s = settings if settings is not None else problem.plan
        if s is None:
            raise ProblemError(problem.path, "plan", "the problem has no [plan] table")
        if knots is not None:
            if int(knots) < 2:
                raise ProblemError(problem.path, "plan.knots", f"need at least 2, got {knots}")
            s = replace(s, knots=int(knots))
        if solver is not None:
            if solver not in PLAN_SOLVERS:
                raise ProblemError(problem.path, "plan.solver", f"must be one of {', '.join(PLAN_SOLVERS)}, "
                                   f"got {solver!r}")
            s = replace(s, solver=solver)
        self.problem, self.s = problem, s
        # |v| in the damping smoothed (1e-3 m/s): with the exact |v| v (C1 only) the
        # interior-point iterations stall near the optimum and fatrop and ipopt end apart
        self.model = m = problem.model.smoothed(s.abs_eps)
        self.n, self.nv = m.n_joints, m.nv
        self.actuation = ThrusterActuation.from_problem(problem)
        self.B = self.actuation.B
        self.n_thr = self.actuation.n_thrusters
        self.nphys = 6 + self.n + self.nv
        self.nx = self.nphys + (1 if s.free_time else 0)
        self.nu = self.actuation.n_controls
        self.lb_u, self.ub_u = self.actuation.lb_u, self.actuation.ub_u
        self.last_stats: dict = {}
        self.opti_warm: ca.Opti | None = None
        self._clearance_fn: ca.Function | None = None
        self._build_functions()
        self._build_nlp()

    # ------------------------------------------------------------------ stage functions
    def _build_functions(self):
        m, s, n = self.model, self.s, self.n
        x = ca.SX.sym("x", self.nphys)  # in the formulation's coordinates
        self.formulation = make_formulation(s.formulation, m, s.current)
        self.transcription = make_transcription(s, self.formulation, self.actuation)
        xb = self.formulation.body_state(x)  # [eta; q; zeta]: costs and path constraints
        pe, Re = m.end_effector_pose(x[6:6 + n], x[0:6])
        self.ee = ca.Function("ee", [x], [pe, ca.vec(Re)], ["x"], ["position", "rotation"])
        self.path = PathConstraints(self.problem, m, s)
        # every knot's path constraints as one SX function (one call per knot in the NLP)
        rows = self.path(xb)
        self._path_fn = ca.Function("path_constraints", [x], [ca.vertcat(*[ca.vec(e) for _, e, _, _ in rows])
                                                              if rows else ca.SX(0, 1)], ["x"], ["g"])
        self._path_rows = [(label, e.numel(), lo, hi) for label, e, lo, hi in rows]
        self.weights = s.weights or {k: (1.0 if k == s.objective else 0.0) for k in ("effort", "energy", "time")}
        self.cost = StageCost(self.weights, self.actuation, n, self.formulation.body_state)
        self.L, self._slack_fn = self.cost.cost, self.cost.slack
        # the initial guess's inverse dynamics at every knot in one call (the numpy model takes
        # 4 ms a knot)
        zd = ca.SX.sym("zd", self.nv)
        rnea = m.inverse_dynamics(x[6:6 + n], x[0:6], x[6 + n:], zd, ca.DM(s.current))
        self._guess_rnea = ca.Function("guess_rnea", [x, zd], [rnea]).map(s.knots)
        self.compiled = False
        self.compile_reason = "not requested"
        if s.compile:
            self._compile_stage_functions()

    def _compile_stage_functions(self):
        """The per-knot functions (the transcription's, path constraints, stage cost) with their
        first and second derivatives as C (:func:`uvms_opt.dynamics.codegen.with_derivatives`),
        compiled once at the formulation's ``compile_optimize`` (body ``-O1``, earth-fixed
        ``-O0``: about 20 s of CPU each on the default problem; cached by hash); the NLP is
        then not expanded and CasADi calls the compiled derivatives for the constraint Jacobian
        and the Lagrangian Hessian.  Without a compiler, or with a transcription that is not
        compiled (multiple shooting), the expanded SX NLP is used (``compile_reason`` says
        why)."""
        libs, reason = self.transcription.compilable()
        if not libs:
            self.compile_reason = reason
            return
        # the small problem-specific functions apart from the transcription's library (at the
        # formulation's level too: the earth-fixed ones, through J^-1, take 18 s at -O1)
        libs = libs + [("uvms_plan_stage", [self.L] + ([self._path_fn] if self._path_rows else [])
                        + ([self._slack_fn] if self.cost.n_slack else []), self.formulation.compile_optimize)]
        loaded, reasons = {}, []
        for tag, fns, optimize in libs:
            got, ok, reason = compile_functions(fns, tag, optimize=optimize, derive=with_derivatives)
            reasons.append(reason)
            if not ok:
                self.compile_reason = reason
                return
            loaded.update(got)
        self.compile_reason = "; ".join(reasons)
        self.compiled = True
        self.transcription.use_compiled(loaded)
        self.L = loaded[self.L.name()]
        if self._path_rows:
            self._path_fn = loaded[self._path_fn.name()]
        if self.cost.n_slack:
            self._slack_fn = loaded[self._slack_fn.name()]

    # ------------------------------------------------------------------ NLP
    def _build_nlp(self):
        s, N = self.s, self.s.knots
        opti = self.opti = ca.Opti()
        X, U = [opti.variable(self.nx)], []
        for _ in range(N):
            # controls, then the transcription's stage variables, then the energy slacks
            U.append(opti.variable(self.nu + self.transcription.nw + self.cost.n_slack))
            X.append(opti.variable(self.nx))
        self.X, self.U = X, U
        self.x0 = opti.parameter(self.nphys)
        self.constraints = ConstraintGroups(opti)  # for the violation report
        self.goal = Goal(opti, s, self.ee, self.n)
        wp_knots = self.waypoint_knots()
        J = 0
        for k in range(N):
            J = J + self._interval(k, wp_knots)
        xN = X[N][:self.nphys]
        self._path(N, X[N])
        if N in wp_knots:
            self.constraints.add(*self.waypoint_constraint(xN, wp_knots[N]))
        for c in self.terminal_constraints(xN):
            self.constraints.add(*c)
        if s.free_time:
            J = J + self.weights["time"] * X[N][-1]
        opti.minimize(J)
        self.J = J
        if s.solver == HYBRID:  # fatrop to a loose tolerance; the warm solver finishes
            opti.solver("fatrop", self._solver_options("fatrop", warm=False, tol=max(HYBRID_TOLERANCE, s.tolerance)))
        else:
            opti.solver(s.solver, self._solver_options(s.solver, warm=False))

    def _interval(self, k: int, wp_knots: dict):
        """Interval ``k``'s constraints (dynamics, start or path, control bounds, waypoint), in
        its stage; returns its stage cost."""
        s, X, U, tr, con = self.s, self.X, self.U, self.transcription, self.constraints
        xk = X[k][:self.nphys]
        h = (X[k][-1] if s.free_time else s.horizon) / s.knots
        nw = self.transcription.nw
        uk, wk, sk = U[k][:self.nu], U[k][self.nu:self.nu + nw], U[k][self.nu + nw:]
        # one gap constraint defines all of x_{k+1} (fatrop's structure detection needs it)
        nxt = tr.end_state(xk, wk, uk, h)
        self.opti.subject_to(X[k + 1] == (ca.vertcat(nxt, X[k][-1]) if s.free_time else nxt))
        inner = tr.interior(xk, wk, uk, h)
        if inner is not None:
            self.opti.subject_to(inner == 0)
        if k == 0:
            con.add("start state", xk - self.x0, 0.0, 0.0)
            if s.free_time:
                con.add("horizon", X[0][-1], s.min_horizon, s.max_horizon)
        else:
            self._path(k, X[k])
        con.add(f"thrust and joint torque (interval {k})", uk, self.lb_u, self.ub_u)
        if self.cost.n_slack:
            con.add(f"energy slacks bound |power| (interval {k})", self._slack_fn(xk, uk, sk), 0.0, ca.inf)
        if k in wp_knots:
            con.add(*self.waypoint_constraint(xk, wp_knots[k]))
        return self.L(xk, uk, sk, h)

    def _path(self, k: int, x):
        """The path constraints at knot ``k`` (one call of the per-knot function), by label."""
        v, i = self._path_fn(x[:self.nphys]), 0
        for label, size, lo, hi in self._path_rows:
            self.constraints.add(f"{label} (knot {k})", v[i:i + size], lo, hi)
            i += size

    def _solver_options(self, solver: str, warm: bool, tol: float | None = None) -> dict:
        s = self.s
        tol = s.tolerance if tol is None else tol
        level = VERBOSE_PRINT_LEVEL if self.verbose else 0
        # compiled stage functions cannot be expanded into SX (nor do they need to be)
        common = {"expand": not self.compiled, "print_time": False}
        mu = max(s.tolerance, WARM_MU_MIN)
        push = WARM_BOUND_PUSH
        if solver == "fatrop":
            fo = {"print_level": level, "tol": tol, "max_iter": s.max_iterations}
            if warm:
                fo.update(mu_init=mu, bound_push=push, bound_frac=push)
            return {**common, "structure_detection": "auto", "fatrop": fo}
        io = {"print_level": level, "sb": "yes", "tol": tol, "max_iter": s.max_iterations, "acceptable_iter": 0}
        if self.cost.n_slack:
            io["mu_strategy"] = SLACK_MU_STRATEGY
        if warm:
            io.update(warm_start_init_point="yes", mu_init=mu, warm_start_bound_push=push,
                      warm_start_bound_frac=push, warm_start_mult_bound_push=push,
                      warm_start_slack_bound_push=push, warm_start_slack_bound_frac=push)
        return {**common, "ipopt": io}

    # ------------------------------------------------------------------ constraints
    def terminal_constraints(self, xN):
        """``[(name, expr, lower, upper)]`` of the goal on the final NLP state
        (:meth:`uvms_opt.planning.goal.Goal.constraints`)."""
        return self.goal.constraints(xN)

    def waypoint_constraint(self, x, w):
        """``(name, expr, lower, upper)`` of an end-effector waypoint ``w`` at state ``x``."""
        pe, _ = self.ee(x)
        return (f"end-effector waypoint at {w.t:g} s", *ball(pe, w.position, w.tolerance))

    def waypoint_knots(self) -> dict:
        """Knot index -> EEWaypoint (each waypoint on its nearest knot)."""
        s, N = self.s, self.s.knots
        out: dict = {}
        for w in s.waypoints:
            k = int(round(w.t / s.horizon * N))
            if k in out:
                raise ProblemError(self.problem.path, "plan.waypoints", f"waypoints at {out[k].t:g} s and {w.t:g} s "
                                   f"fall on the same knot ({N} knots over {s.horizon:g} s)")
            out[k] = w
        return out

    # ------------------------------------------------------------------ initial guess
    def initial_guess(self):
        """(X (N+1, nx), U (N, nu)): a Ruckig time-parametrised straight line in eta and q from
        the start to the goal (``goal.eta``, ``goal.q_guess``), bent around the keep-out zones
        it crosses (:mod:`uvms_opt.planning.guess`), with the generalized forces of inverse
        dynamics along it allocated by least squares and clipped to the bounds.  Physical
        states ``[eta; q; zeta]``."""
        s, n, N = self.s, self.n, self.s.knots
        T, P, V = straight_line(s, self.problem.reference, n)
        if s.keep_out or s.keep_out_box:
            P, V = detour(P, V, self._clearance, s.depth)
        X = np.zeros((N + 1, self.nx))
        for k in range(N + 1):
            eta = P[k, :6]
            X[k, :self.nphys] = np.r_[eta, P[k, 6:], sp.nu_from_eta_dot(NUMPY, eta, V[k, :6]), V[k, 6:]]
        if s.free_time:
            X[:, -1] = T
        h = T / N
        Z = X[:, 6 + n:self.nphys]
        tau = np.array(self._guess_rnea(X[:N, :self.nphys].T, ((Z[1:] - Z[:-1]) / h).T)).T
        U = np.clip(np.hstack([tau[:, :6] @ self.actuation.B_pinv.T, tau[:, 6:]]), self.lb_u, self.ub_u)
        return X, U

    def _clearance(self, P: np.ndarray) -> np.ndarray:
        """(K,) the smallest keep-out measure (>= 1 outside every zone: distance over the sum of
        radii for spheres, :meth:`~uvms_opt.ocp.constraints.PathConstraints.box_measure` for
        boxes) of the configurations ``P`` (K, 6 + N)."""
        if self._clearance_fn is None:
            s, path = self.s, self.path
            x = ca.SX.sym("x", self.nphys)
            rows = [ca.sqrt(ca.sum1((path.points(x) - ca.DM(ko.center)) ** 2)).T
                    / ca.DM(ko.radius + path.point_radii) for ko in s.keep_out]
            rows += [path.box_measure(x, bx) for bx in s.keep_out_box]
            self._clearance_fn = ca.Function("clearance", [x], [ca.mmin(ca.vertcat(*rows))])
        states = np.hstack([P, np.zeros((len(P), self.nv))])
        return np.array(self._clearance_fn.map(len(P))(states.T)).reshape(-1)

    # ------------------------------------------------------------------ solve
    def check_warm_start(self, plan: Plan) -> None:
        """Raise :class:`~uvms_opt.planning.plan.IncompatibleWarmStart` unless ``plan`` holds a
        primal and dual solution of this NLP (same variables and constraints)."""
        nx, ng = self.opti.nx, self.opti.ng
        if plan.primal is None:
            have = "no NLP solution"
        elif len(plan.primal) != nx:
            have = f"{len(plan.primal)} NLP variables"
        elif plan.dual is None or len(plan.dual) != ng:
            have, nx = f"{0 if plan.dual is None else len(plan.dual)} NLP constraints", ng
        else:
            return
        raise IncompatibleWarmStart(f"the plan has {have}, this problem's NLP has {nx} (another number of knots, "
                                    f"collocation degree or set of constraints)")

    def solve(self, warm_start: Plan | None = None, progress=None, start_state=None) -> Plan:
        """Solve (cold from :meth:`initial_guess`, or warm from a previous plan: primal and
        dual, the solver started with a small barrier parameter).  ``start_state`` (physical
        state ``[eta; q; nu; qdot]``, default: the settings' start at rest) re-plans from
        elsewhere, e.g. where the vehicle has drifted to.  Returns the plan; raises
        :class:`PlanFailed` (holding the best iterate) if the solver did not converge, and
        :class:`~uvms_opt.planning.plan.IncompatibleWarmStart` for a warm start of another NLP."""
        s = self.s
        x0 = np.r_[s.start_eta, s.start_q, np.zeros(self.nv)] if start_state is None else \
            np.asarray(start_state, float).reshape(self.nphys)
        phases = []
        if warm_start is not None and warm_start.primal is not None:
            self.check_warm_start(warm_start)
            opti, solver = self._warm_opti(), s.warm_solver
            val, st, wall = self._run(opti, x0, (warm_start.primal, warm_start.dual), progress)
        elif s.solver == HYBRID:
            # fatrop (structure-exploiting) takes the cold start to a loose tolerance; the warm
            # solver (ipopt) starts from its primal and dual and converges to `tolerance`
            # (tolerances tighter than the defaults: the fatrop phase on the goal loosened to them)
            val1, st1, wall1 = self._run(self.opti, x0, None, progress, loose=True)
            init = (np.array(val1(self.opti.x)).reshape(-1), np.array(val1(self.opti.lam_g)).reshape(-1))
            opti, solver = self._warm_opti(), s.solver
            val, st, wall2 = self._run(opti, x0, init, progress)
            phases = [{"solver": "fatrop", "iterations": int(st1.get("iter_count", -1)), "solve_time_s": wall1,
                       "converged": bool(st1.get("success", False))},
                      {"solver": s.warm_solver, "iterations": int(st.get("iter_count", -1)), "solve_time_s": wall2,
                       "converged": bool(st.get("success", False))}]
            st = {**st, "iter_count": sum(p["iterations"] for p in phases)}
            wall = wall1 + wall2
        else:
            opti, solver = self.opti, s.solver
            val, st, wall = self._run(opti, x0, None, progress)
        plan = self._extract(val, st, wall, solver, opti)
        if phases:
            plan.stats["phases"] = phases
        if not plan.converged:
            worst = ", ".join(f"{name} ({v:.2g})" for name, v in plan.stats["most_violated"][:3]) or "none"
            raise PlanFailed(f"plan did not converge: {plan.stats['status']}; most violated: {worst}", plan)
        return plan

    def _warm_opti(self) -> ca.Opti:
        """The copy of the NLP whose solver (``warm_solver``) starts near the central path
        (small barrier parameter and bound push), built at its first use."""
        if self.opti_warm is None:
            self.opti_warm = self.opti.copy()
            self.opti_warm.solver(self.s.warm_solver, self._solver_options(self.s.warm_solver, warm=True))
        return self.opti_warm

    def _run(self, opti, x0, init, progress, loose: bool = False):
        """One solver run from the guess (``init`` None: the Ruckig guess) or from ``init =
        (primal, dual)``, with the goal's tolerances (``loose``: widened, see
        :class:`~uvms_opt.planning.goal.Goal`): ``(value function, stats, wall time)``; sets
        :attr:`last_stats`."""
        N, f = self.s.knots, self.formulation
        opti.set_value(self.x0, f.to_nlp(x0))  # the parameter is in the NLP's coordinates
        self.goal.set_tolerances(opti, loose)
        if init is not None:
            opti.set_initial(opti.x, init[0])
            if init[1] is not None:
                opti.set_initial(opti.lam_g, init[1])
        else:
            Xg, Ug = self.initial_guess()
            Xg[:, :self.nphys] = f.to_nlp(Xg[:, :self.nphys])
            for k in range(N + 1):
                opti.set_initial(self.X[k], Xg[k])
            for k in range(N):
                w = self.transcription.guess(Xg[k, :self.nphys], Xg[k + 1, :self.nphys])
                opti.set_initial(self.U[k], np.r_[Ug[k], w, self.cost.slack_guess(Xg[k, :self.nphys], Ug[k])])
            opti.set_initial(opti.lam_g, np.zeros(opti.ng))
        if progress is not None:
            opti.callback(lambda i: progress(i))
        else:
            opti.callback()
        t0 = time.perf_counter()
        try:
            val = opti.solve_limited().value
        except RuntimeError:  # the solver gave up: report its best iterate
            val = opti.debug.value
        signals.raise_if_swallowed()  # a Ctrl-C / SIGTERM the solver caught in its callback
        wall = time.perf_counter() - t0
        try:
            st = opti.stats()
        except RuntimeError:  # the solver did not even start
            st = {"success": False, "return_status": "solver error before the first iteration"}
        self.last_stats = st
        return val, st, wall

    @staticmethod
    def _status(solver: str, st: dict) -> str:
        """The solver's return status; fatrop's codes in words."""
        ok = bool(st.get("success", False))
        status = st.get("return_status", "unknown")
        if solver == "fatrop":
            unified = {"SOLVER_RET_LIMITED": "iteration limit reached", "SOLVER_RET_NAN": "NaN in the evaluation",
                       "SOLVER_RET_INFEASIBLE": "infeasible"}.get(str(st.get("unified_return_status")), None)
            detail = f", {unified})" if unified else ")"
            status = "Solve_Succeeded" if ok else f"fatrop failed (code {status}{detail}"
        return str(status)

    def _extract(self, val, st, wall, solver, opti) -> Plan:
        s, n, N, nphys = self.s, self.n, self.s.knots, self.nphys
        # (one evaluation each: a call of `val` costs about as much for one variable as for all)
        Xv = np.array(val(ca.horzcat(*self.X))).reshape(self.nx, N + 1, order="F").T  # the NLP's coordinates
        Xb = self.formulation.to_physical(Xv[:, :nphys])  # [eta; q; zeta]
        UWv = list(np.array(val(ca.horzcat(*self.U))).reshape(self.U[0].numel(), N, order="F").T)
        Uv = np.array([uw[:self.nu] for uw in UWv])
        T = Xv[0, -1] if s.free_time else s.horizon
        t = np.linspace(0.0, T, N + 1)
        ee = np.array([np.array(self.ee(x[:nphys])[0]).reshape(-1) for x in Xv])
        viol = self.constraints.violations(val)
        max_viol = viol[0][1] if viol else 0.0
        # the dynamics: the RK4 step (multiple shooting) or the collocation residuals
        nw = self.transcription.nw
        gaps = max(self.transcription.defect(Xv[k, :nphys], UWv[k][self.nu:self.nu + nw], Uv[k], T / N,
                                             Xv[k + 1, :nphys]) for k in range(N))
        max_viol = max(max_viol, gaps)
        fe = float(np.linalg.norm(ee[-1] - s.goal_end_effector)) if s.goal_end_effector is not None else float("nan")
        stats = {"status": self._status(solver, st), "converged": bool(st.get("success", False)), "solver": solver,
                 "iterations": int(st.get("iter_count", -1)), "solve_time_s": wall,
                 "objective": float(val(self.J)), "horizon_s": float(T), "knots": N,
                 "max_constraint_violation": max_viol, "dynamics_gap": gaps,
                 "final_end_effector_error_m": fe,
                 "most_violated": [v for v in viol if v[1] > REPORT_THRESHOLD][:5]}
        tau = np.hstack([Uv[:, :self.n_thr] @ self.B.T, Uv[:, self.n_thr:]])
        primal = np.array(val(opti.x)).reshape(-1)
        dual = np.array(val(opti.lam_g)).reshape(-1)
        return Plan(t, Xb[:, :6], Xb[:, 6:6 + n], Xb[:, 6 + n:], ee, Uv[:, :self.n_thr],
                    Uv[:, self.n_thr:], tau, stats, primal, dual)
