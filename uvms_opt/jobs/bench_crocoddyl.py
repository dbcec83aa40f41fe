"""``uvms-opt bench --plan``'s peer reference: the dry default plan solved by Crocoddyl.

The "dry equivalent" of the default plan is the same rigid multibody (Pinocchio's model of
:mod:`uvms_opt.testing.oracle`: free-flyer vehicle, the arm's joints, gravity, no water),
the same thrusters and joint torques with their bounds, horizon, knots, start and Ruckig
guess, and the same running cost (effort ``sum (u / u_scale)^2`` and the regularisation
``1e-2 |zeta|^2``, times the interval).  Crocoddyl's BoxFDDP with RK4 on each interval keeps
only the control bounds exactly; the goal (vehicle pose, end-effector position, rest) is a
terminal penalty of weight :data:`GOAL_WEIGHT`, and the state bounds (joint limits, roll and
pitch, manipulability) are absent.  Each plan's goal errors and its one-interval accuracy
against a fine RK4 integration of the same model are reported with its times.

Needs the optional ``bench`` extra (``crocoddyl`` 3.2.1 with ``pin`` 4.0.0; with ``pin``
4.1.0 Crocoddyl 3.2.1 crashes): without it :func:`crocoddyl_reference` says so.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

#: weight of the terminal penalties that stand in for the hard goal
GOAL_WEIGHT = 1e6
#: RK4 sub-steps per interval of the fine integration behind the one-interval accuracy
FINE_STEPS = 200
#: the re-plan's start: moved by 2 cm in x and z, -2 cm in y and 0.01 rad in yaw (as uvms_opt's)
REPLAN_OFFSET = np.array([0.02, -0.02, 0.01, 0.0, 0.0, 0.01])

__all__ = ["dry_problem", "crocoddyl_available", "crocoddyl_reference", "plan_accuracy"]


def dry_problem(problem):
    """The problem with every water effect off (hydrodynamics, buoyancy, current), also in its
    ``[plan]``: the rigid multibody system Pinocchio (and Crocoddyl) compute."""
    env = dataclasses.replace(problem.environment, hydrodynamics=False, current=np.zeros(3))
    plan = None if problem.plan is None else dataclasses.replace(problem.plan, current=np.zeros(3))
    return dataclasses.replace(problem, environment=env, plan=plan)


def crocoddyl_available() -> str:
    """``""`` if Crocoddyl and a Pinocchio it works with import, else the reason."""
    try:
        import crocoddyl  # noqa: F401
        import pinocchio
    except ImportError as e:
        return f"not installed ({e.name}); pip install 'uvms-opt[bench]'"
    if not pinocchio.__version__.startswith("4.0."):
        return f"pin {pinocchio.__version__}: crocoddyl 3.2.1 needs pin 4.0.x (it crashes with 4.1)"
    return ""


def _fine_end_states(model, X, tau, h: float, steps: int = FINE_STEPS) -> np.ndarray:
    """(N, nx) the states after each interval from ``X[k]`` ((N, nx) physical) under the held
    ``tau[k]``, by ``steps`` RK4 steps of the model's state derivative."""
    import casadi as ca

    nx = X.shape[1]
    x, t = ca.SX.sym("x", nx), ca.SX.sym("t", model.nv)
    f = ca.Function("f", [x, t], [model.state_derivative(x, t, np.zeros(3))]).map(len(X))
    dt = h / steps
    x, T = X.T.copy(), tau.T
    for _ in range(steps):
        k1 = np.array(f(x, T))
        k2 = np.array(f(x + 0.5 * dt * k1, T))
        k3 = np.array(f(x + 0.5 * dt * k2, T))
        k4 = np.array(f(x + dt * k3, T))
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x.T


def plan_accuracy(model, settings, ee, X, tau, h: float) -> dict:
    """Goal errors and one-interval accuracy of a plan: ``X`` (N+1, nx) physical states
    ``[eta; q; zeta]`` at the knots, ``tau`` (N, nv) the generalized force held on each
    interval, ``ee`` (3,) the final end-effector position (NED m).  The accuracy is the
    largest difference between a knot and the fine integration from the knot before it
    (m for positions, rad for angles and joints)."""
    n = model.n_joints
    fine = _fine_end_states(model, X[:-1], tau, h)
    err = np.abs(fine - X[1:])
    return {"goal_vehicle_error": float(np.abs(X[-1, :6] - settings.goal_eta).max()),
            "goal_end_effector_error_m": float(np.linalg.norm(ee - settings.goal_end_effector)),
            "final_speed": float(np.abs(X[-1, 6 + n:]).max()),
            "interval_error_m": float(err[:, :3].max()),
            "interval_error_rad": float(err[:, 3:6 + n].max())}


def _pin_state(X, n):
    """Pinocchio states ``[p; quaternion (x, y, z, w); q; nu; qdot]`` of physical states."""
    from uvms_opt.testing.oracle import pinocchio_configuration

    return [np.r_[pinocchio_configuration(x[:6], x[6:6 + n]), x[6 + n:]] for x in X]


def _physical(xs, n):
    """Physical states ``[eta; q; zeta]`` (K, nx) of Pinocchio states (scipy's zyx angles)."""
    from scipy.spatial.transform import Rotation

    out = []
    for x in xs:
        x = np.asarray(x)
        yaw, pitch, roll = Rotation.from_quat(x[3:7]).as_euler("ZYX")
        out.append(np.r_[x[:3], roll, pitch, yaw, x[7:7 + n], x[7 + n:]])
    return np.array(out)


class _CrocoddylPlan:
    """The dry default plan as a Crocoddyl shooting problem (see the module docstring)."""

    def __init__(self, problem, planner):
        import crocoddyl
        import pinocchio as pin

        from uvms_opt.planning.cost import VELOCITY_REGULARISATION
        from uvms_opt.testing.oracle import frame_placement, pinocchio_model, rpy_rotation

        s, self.n = planner.s, planner.n
        pm = pinocchio_model(problem)
        pm.names[1] = "root_joint"  # ActuationModelFloatingBaseThrusters looks the base up by this name
        last = problem.manipulator.links[-1]
        ee_placement = frame_placement(last.placement.post) * frame_placement(problem.manipulator.end_effector)
        self.ee_id = pm.addFrame(pin.Frame("end_effector", pm.njoints - 1, ee_placement, pin.FrameType.OP_FRAME))
        self.base_id = pm.addFrame(pin.Frame("vehicle", 1, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
        self.pm, self.pd = pm, pm.createData()
        x_start = np.r_[s.start_eta, s.start_q, np.zeros(planner.nv)]
        if np.abs(self._end_effector(_pin_state(x_start[None, :], self.n)[0])
                  - np.asarray(planner.model.end_effector_pose(s.start_q, s.start_eta)[0]).reshape(-1)).max() > 1e-9:
            raise RuntimeError("the Pinocchio end-effector frame differs from uvms_opt's")
        state = crocoddyl.StateMultibody(pm)
        thrusters = []
        for t in problem.thrusters:  # the thrust acts along the thruster frame's z axis
            d = np.asarray(t.direction, float)
            a = np.eye(3)[0] if abs(d[0]) < 0.9 else np.eye(3)[1]
            ex = np.cross(a, d) / np.linalg.norm(np.cross(a, d))
            R = np.c_[ex, np.cross(d, ex), d]  # right-handed, z along d
            thrusters.append(crocoddyl.Thruster(pin.SE3(R, np.asarray(t.position, float)), 0.0,
                                                crocoddyl.ThrusterType.CW, t.min_thrust, t.max_thrust))
        act = crocoddyl.ActuationModelFloatingBaseThrusters(state, thrusters)
        if not np.allclose(act.Wthrust[:6, :len(thrusters)], planner.B, atol=1e-12):
            raise RuntimeError("Crocoddyl's thruster matrix differs from uvms_opt's B")
        nu, nv = act.nu, pm.nv
        lb, ub = planner.lb_u, planner.ub_u
        # running cost h (sum (u / u_scale)^2 + 1e-2 |zeta|^2); Crocoddyl's quadratic is 0.5 r^T W r
        running = crocoddyl.CostModelSum(state, nu)
        running.addCost("effort", crocoddyl.CostModelResidual(
            state, crocoddyl.ActivationModelWeightedQuad(2.0 / np.asarray(planner.actuation.u_scale) ** 2),
            crocoddyl.ResidualModelControl(state, nu)), 1.0)
        wv = np.r_[np.zeros(nv), np.full(nv, 2.0 * VELOCITY_REGULARISATION)]
        running.addCost("velocity", crocoddyl.CostModelResidual(state, crocoddyl.ActivationModelWeightedQuad(wv),
                                                                crocoddyl.ResidualModelState(state, state.zero(), nu)),
                        1.0)
        terminal = crocoddyl.CostModelSum(state, nu)
        goal = pin.SE3(rpy_rotation(s.goal_eta[3:]), np.asarray(s.goal_eta[:3], float))
        terminal.addCost("vehicle pose", crocoddyl.CostModelResidual(
            state, crocoddyl.ResidualModelFramePlacement(state, self.base_id, goal, nu)), GOAL_WEIGHT)
        terminal.addCost("end effector", crocoddyl.CostModelResidual(
            state, crocoddyl.ResidualModelFrameTranslation(state, self.ee_id, np.asarray(s.goal_end_effector), nu)),
            GOAL_WEIGHT)
        terminal.addCost("rest", crocoddyl.CostModelResidual(
            state, crocoddyl.ActivationModelWeightedQuad(np.r_[np.zeros(nv), np.ones(nv)]),
            crocoddyl.ResidualModelState(state, state.zero(), nu)), GOAL_WEIGHT)
        h = s.horizon / s.knots
        self.h = h

        def integrated(costs, dt):
            dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, act, costs)
            m = crocoddyl.IntegratedActionModelRK(dam, crocoddyl.RKType.four, dt)
            m.u_lb, m.u_ub = lb, ub
            return m

        X, U = planner.initial_guess()  # the same Ruckig guess as uvms_opt's cold solve
        self.x0 = _pin_state(X[:1, :planner.nphys], self.n)[0]
        self.guess_xs = _pin_state(X[:, :planner.nphys], self.n)
        self.guess_us = [np.asarray(u, float) for u in U]
        self.problem = crocoddyl.ShootingProblem(self.x0, [integrated(running, h)] * s.knots,
                                                 integrated(terminal, 0.0))
        self.problem.nthreads = 1  # one core, as uvms_opt's solvers
        self.solver = crocoddyl.SolverBoxFDDP(self.problem)  # its default stopping threshold
        self.max_iterations = s.max_iterations
        self.W = np.asarray(act.Wthrust)

    def solve(self, xs, us, x0=None) -> tuple[float, int, bool]:
        """One solve from ``(xs, us)`` (from ``x0``, default the start): ``(wall s, iterations,
        converged)``."""
        self.problem.x0 = self.x0 if x0 is None else x0
        xs = [self.problem.x0] + list(xs[1:])
        t0 = time.perf_counter()
        ok = self.solver.solve(xs, us, self.max_iterations, False)
        return time.perf_counter() - t0, int(self.solver.iter), bool(ok)

    def solution(self):
        """(X physical (N+1, nx), tau (N, nv), final end-effector position)."""
        X = _physical(self.solver.xs, self.n)
        tau = np.array([self.W @ np.asarray(u) for u in self.solver.us])
        return X, tau, self._end_effector(np.asarray(self.solver.xs[-1]))

    def _end_effector(self, x) -> np.ndarray:
        """NED m, the end-effector position of a Pinocchio state."""
        import pinocchio as pin

        pin.framesForwardKinematics(self.pm, self.pd, x[:self.pm.nq])
        return np.array(self.pd.oMf[self.ee_id].translation)


def crocoddyl_reference(problem, repeats: int = 3, progress=None) -> dict:
    """The dry default plan by Crocoddyl's BoxFDDP (RK4) and by uvms_opt's planner (its
    default solver): per solver the medians of ``repeats`` cold solves (Ruckig guess), warm
    re-solves and re-plans from a moved start, each plan's accuracy (:func:`plan_accuracy`)
    and the ratios uvms_opt / Crocoddyl.  ``{"skipped": reason}`` without Crocoddyl."""
    reason = crocoddyl_available()
    if reason:
        return {"skipped": reason}
    from uvms_opt.planning.planner import Planner

    say = progress or (lambda s: None)
    dry = dry_problem(problem)
    say("plan, dry default plan, uvms_opt")
    pl = Planner(dry)
    s = pl.s
    moved = np.r_[s.start_eta + REPLAN_OFFSET, s.start_q, np.zeros(pl.nv)]
    first = pl.solve()
    pl.solve(warm_start=first)  # builds the warm solver
    cold = [pl.solve() for _ in range(repeats)]
    warm = [pl.solve(warm_start=cold[-1]) for _ in range(repeats)]
    replan = [pl.solve(warm_start=cold[-1], start_state=moved) for _ in range(repeats)]
    plan = cold[-1]
    h = s.horizon / s.knots
    X = np.hstack([plan.eta, plan.q, plan.zeta])
    ours = {"cold_s": _median(p.stats["solve_time_s"] for p in cold),
            "cold_iterations": int(_median(p.stats["iterations"] for p in cold)),
            "warm_s": _median(p.stats["solve_time_s"] for p in warm),
            "warm_iterations": int(_median(p.stats["iterations"] for p in warm)),
            "replan_s": _median(p.stats["solve_time_s"] for p in replan),
            "replan_iterations": int(_median(p.stats["iterations"] for p in replan)),
            "objective": plan.stats["objective"], "max_constraint_violation": plan.stats["max_constraint_violation"],
            **plan_accuracy(pl.model, s, plan.end_effector[-1], X, plan.tau, h)}
    say("plan, dry default plan, Crocoddyl BoxFDDP")
    cp = _CrocoddylPlan(dry, pl)
    cp.solve(cp.guess_xs, cp.guess_us)  # the first solve allocates
    runs = [cp.solve(cp.guess_xs, cp.guess_us) for _ in range(repeats)]
    xs, us = list(cp.solver.xs), list(cp.solver.us)
    Xc, tau_c, ee_c = cp.solution()
    acc = plan_accuracy(pl.model, s, ee_c, Xc, tau_c, cp.h)
    cost = float(cp.solver.cost)
    warm_runs = [cp.solve(xs, us) for _ in range(repeats)]
    x_moved = _pin_state(moved[None, :], pl.n)[0]
    replan_runs = [cp.solve(xs, us, x_moved) for _ in range(repeats)]
    theirs = {"cold_s": _median(r[0] for r in runs), "cold_iterations": int(_median(r[1] for r in runs)),
              "warm_s": _median(r[0] for r in warm_runs), "warm_iterations": int(_median(r[1] for r in warm_runs)),
              "replan_s": _median(r[0] for r in replan_runs),
              "replan_iterations": int(_median(r[1] for r in replan_runs)),
              "converged": all(r[2] for r in runs), "cost_with_penalties": cost,
              "stopping_threshold": float(cp.solver.th_stop), **acc}
    ratios = {k: ours[f"{k}_s"] / theirs[f"{k}_s"] for k in ("cold", "warm", "replan")}
    return {"uvms_opt": ours, "crocoddyl": theirs, "ratio": ratios, "knots": s.knots, "horizon_s": s.horizon}


def _median(values) -> float:
    return float(np.median(list(values)))
