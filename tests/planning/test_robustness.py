"""Robust convergence of the planner from its default guess (issue 16, item 3): tight goal
tolerances (a homotopy on the tolerance), a keep-out box across the whole straight path (a
guess bent around it), free final time, the energy objective (exact |power| by slacks)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import uvms_opt
from uvms_opt.jobs.bench_robust import BOX, CASES, case_settings, format_robustness
from uvms_opt.planning.guess import CLEARANCE_MARGIN
from uvms_opt.planning.planner import Planner


@pytest.fixture(scope="module")
def problem():
    return uvms_opt.load_problem()


def _box_distance(eta, box):
    return np.linalg.norm(np.maximum(np.abs(eta[:, :3] - box.center) - box.half_size, 0.0), axis=1)


def test_guess_goes_around_a_box_across_the_straight_path(problem):
    """The straight line runs through the box; the guess bends around it (every knot clear
    with the margin), starts and ends where the line does, and is unchanged without a box."""
    s = replace(problem.plan, keep_out_box=(BOX,), compile=False)
    pl = Planner(problem, settings=s)
    line, _ = Planner(problem, settings=replace(s, keep_out_box=())).initial_guess()
    X, U = pl.initial_guess()
    assert _box_distance(line, BOX).min() == 0.0  # the line crosses the box
    assert pl._clearance(X[:, :6 + pl.n]).min() >= CLEARANCE_MARGIN
    assert _box_distance(X, BOX).min() >= s.vehicle_radius
    assert np.allclose(X[0], line[0]) and np.allclose(X[-1], line[-1], atol=1e-12)
    assert np.all(U >= pl.lb_u) and np.all(U <= pl.ub_u)


@pytest.mark.slow  # two cold solves of the default plan (50 knots)
def test_tight_goal_tolerances_cost_at_most_half_again_the_iterations(problem):
    """Goal tolerances of 1e-5 (vehicle pose, m and rad; end effector, m): the fatrop phase
    solves the goal loosened to the defaults, ipopt finishes on the tight goal from there, in
    at most 1.5 times the iterations of the default plan, the tight goal met."""
    s = problem.plan
    default = Planner(problem).solve()
    tight_s = case_settings(s, "tight_tolerances")
    assert np.all(tight_s.goal_eta_tolerance == 1e-5) and tight_s.goal_end_effector_tolerance == 1e-5
    pl = Planner(problem, settings=tight_s)
    assert pl.goal.loosened and not Planner(problem, settings=replace(s, compile=False)).goal.loosened
    tight = pl.solve()
    assert tight.converged and tight.stats["max_constraint_violation"] < 1e-8
    assert tight.stats["iterations"] <= 1.5 * default.stats["iterations"], (tight.stats["iterations"],
                                                                           default.stats["iterations"])
    assert np.abs(tight.eta[-1] - s.goal_eta).max() <= 1e-5 + 1e-8
    assert np.linalg.norm(tight.end_effector[-1] - s.goal_end_effector) <= 1e-5 + 1e-8
    # the tighter goal costs a little more effort than the default one
    assert default.stats["objective"] < tight.stats["objective"] < 1.1 * default.stats["objective"]


@pytest.mark.slow  # a cold solve (50 knots)
def test_a_box_across_the_whole_straight_path_converges_from_the_default_guess(problem):
    """From the straight-line guess ipopt took 351 iterations after fatrop failed; from the
    guess bent around the box both phases converge, in under 100 iterations."""
    p = replace(problem, plan=case_settings(problem.plan, "box_across_path"))
    plan = Planner(p).solve()
    assert plan.converged and plan.stats["max_constraint_violation"] < 1e-6
    assert all(ph["converged"] for ph in plan.stats["phases"])
    assert plan.stats["iterations"] < 100, plan.stats["iterations"]
    assert _box_distance(plan.eta, BOX).min() >= p.plan.vehicle_radius - 1e-6


@pytest.mark.slow  # a cold solve (50 knots)
def test_free_final_time_converges_from_the_default_guess(problem):
    s = case_settings(problem.plan, "free_time")
    assert s.free_time and s.weights["time"] == 0.05
    plan = Planner(problem, settings=s).solve()
    assert plan.converged and plan.stats["iterations"] < 60, plan.stats["iterations"]
    assert 1.0 < plan.horizon < problem.plan.horizon


def test_guess_goes_around_a_sphere_on_the_straight_path(problem):
    from uvms_opt.config.plan import KeepOut

    ko = KeepOut(np.array([1.0, 0.0, 0.3]), 0.3)
    pl = Planner(problem, settings=replace(problem.plan, keep_out=(ko,), compile=False))
    X, _ = pl.initial_guess()
    assert pl._clearance(X[:, :6 + pl.n]).min() >= CLEARANCE_MARGIN
    assert np.linalg.norm(X[:, :3] - ko.center, axis=1).min() >= ko.radius + pl.s.vehicle_radius


def _energy_by_hand(plan, B, h):
    """∫ Σ |f_i (B^T nu)_i| + |tau_k qdot_k| dt with each interval's controls at its first knot
    (numpy, from the plan's arrays only)."""
    nu, qd = plan.zeta[:-1, :6], plan.zeta[:-1, 6:]
    return h * float(np.sum(np.abs(plan.thrust * (nu @ B))) + np.sum(np.abs(plan.joint_torque * qd)))


def test_energy_slacks_are_the_exact_absolute_power(problem):
    """The energy objective's stage cost: the slacks enter linearly, the power of each thruster
    is its thrust times its axis speed (B^T nu) and of each joint torque times rate, the slack
    rows are s - p and s + p, and without an energy weight the NLP has no slacks."""
    from uvms_opt.dynamics.actuation import ThrusterActuation
    from uvms_opt.planning.cost import VELOCITY_REGULARISATION, StageCost

    act, n = ThrusterActuation.from_problem(problem), problem.model.n_joints
    ident = lambda x: x  # noqa: E731  (the body formulation: NLP state = physical state)
    c = StageCost({"effort": 0.0, "energy": 2.0, "time": 0.0}, act, n, ident)
    assert c.n_slack == act.n_thrusters + n
    rng = np.random.default_rng(3)
    x, u = rng.normal(size=12 + 2 * n), rng.normal(size=act.n_thrusters + n) * 10
    p = np.r_[u[:act.n_thrusters] * (act.B.T @ x[6 + n:12 + n]), u[act.n_thrusters:] * x[12 + n:]]
    assert np.allclose(np.array(c.power(x, u)).ravel(), p, rtol=1e-14, atol=0)
    s = np.abs(p) + rng.uniform(size=p.size)
    reg = VELOCITY_REGULARISATION * np.sum(x[6 + n:] ** 2)
    assert float(c.cost(x, u, s, 0.3)) == pytest.approx(0.3 * (2.0 * s.sum() + reg), rel=1e-14)
    assert np.allclose(np.array(c.slack(x, u, s)).ravel(), np.r_[s - p, s + p], rtol=1e-14, atol=0)
    assert np.allclose(c.slack_guess(x, u), np.abs(p), rtol=1e-14)
    effort = StageCost({"effort": 1.0, "energy": 0.0, "time": 0.0}, act, n, ident)
    assert effort.n_slack == 0 and effort.slack_guess(x, u).size == 0
    assert effort.slack(x, u, np.zeros(0)).shape == (0, 1)  # no rows
    # both terms, weights below 1: effort is the squares of the controls over their scales
    both = StageCost({"effort": 0.5, "energy": 0.25, "time": 0.0}, act, n, ident)
    assert both.n_slack == act.n_thrusters + n
    effort_by_hand = np.sum((u / act.u_scale) ** 2)
    assert float(both.cost(x, u, s, 0.3)) == pytest.approx(0.3 * (0.5 * effort_by_hand + 0.25 * s.sum() + reg),
                                                           rel=1e-14)
    pl = Planner(problem, settings=replace(problem.plan, compile=False))
    assert pl.opti.nx == (problem.plan.knots + 1) * pl.nx + problem.plan.knots * (pl.nu + pl.transcription.nw)


@pytest.mark.slow  # two cold solves (50 knots) and a warm one
def test_energy_objective_converges_from_the_default_guess(problem):
    """Before the slacks the smoothed |power| (eps 1e-3 W) did not converge in 2 x 500
    iterations.  Now both phases converge in under 300, the objective is the exact energy
    recomputed from the plan's arrays (plus the velocity regularisation) to within the
    constraint violation, it is below the energy
    of the effort-optimal plan, and a warm re-solve takes at most 2 iterations."""
    from uvms_opt.planning.cost import VELOCITY_REGULARISATION

    s = case_settings(problem.plan, "energy")
    assert s.objective == "energy" and s.weights is None
    pl = Planner(problem, settings=s)
    plan = pl.solve()
    st = plan.stats
    assert plan.converged and all(ph["converged"] for ph in st["phases"]), st["phases"]
    assert st["iterations"] < 300, st["iterations"]
    assert st["max_constraint_violation"] < 1e-8
    h = s.horizon / s.knots
    energy = _energy_by_hand(plan, pl.B, h)
    reg = h * VELOCITY_REGULARISATION * float(np.sum(plan.zeta[:-1] ** 2))
    # each slack is at least |power| - the largest violation (ipopt relaxes bounds by 1e-8), and
    # at most |power| + a complementarity gap
    below = h * s.knots * pl.cost.n_slack * st["max_constraint_violation"]
    assert energy + reg - below <= st["objective"] <= (energy + reg) * (1 + 1e-6), (st["objective"], energy + reg)
    effort_plan = Planner(problem).solve()
    assert energy < 0.2 * _energy_by_hand(effort_plan, pl.B, h)  # 0.57 J against 7.24 J
    warm = pl.solve(warm_start=plan)
    assert warm.stats["iterations"] <= 2 and warm.stats["objective"] == pytest.approx(st["objective"], rel=1e-6)


def test_robustness_report_lines():
    """The bench's report names every case, its phases and its ratio to the default plan; an
    unknown case is refused by name."""
    phases = [{"solver": "fatrop", "iterations": 30, "converged": True},
              {"solver": "ipopt", "iterations": 9, "converged": False}]
    r = {"default": {"iterations": 26, "solve_time_s": 1.0, "objective": 0.1, "converged": True, "status": "ok",
                     "phases": []}}
    r.update({k: {"iterations": 39, "solve_time_s": 2.0, "objective": 0.2, "converged": k != "energy",
                  "status": "Maximum_Iterations_Exceeded", "phases": phases} for k in CASES})
    text = format_robustness(r)
    for what in CASES.values():
        assert what in text
    assert "39 it (fatrop 30 + ipopt 9 (failed); 1.5x the default)" in text
    assert text.count("did not converge (Maximum_Iterations_Exceeded)") == 1
    with pytest.raises(KeyError, match="no robustness case 'x'"):
        case_settings(uvms_opt.load_problem().plan, "x")
