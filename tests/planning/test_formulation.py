"""``[plan] formulation``: the body form (Eq. (14), velocities zeta) and the earth-fixed form
(Eq. (19), velocities xi_dot = J zeta) describe the same motion, and plans in either reach the
same optimum up to the discretisation."""
from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
from conftest import MODEL_PROBLEMS, load_test_problem, open_loop_end, random_state

import uvms_opt
from uvms_opt.dynamics.actuation import ThrusterActuation
from uvms_opt.planning.formulation import BodyFormulation, EarthFixedFormulation, make_formulation
from uvms_opt.planning.planner import Planner
from uvms_opt.planning.transcription import MultipleShooting


@pytest.fixture(scope="module")
def problem():
    return uvms_opt.load_problem()


def _state(problem, seed=0):
    m = problem.model
    rng = np.random.default_rng(seed)
    return np.r_[0.1, -0.2, 1.0, 0.05, -0.03, 0.3, problem.scenario.initial_q, rng.uniform(-0.2, 0.2, m.nv)]


@pytest.mark.parametrize("current", [np.zeros(3), np.array([0.2, -0.1, 0.05])])
def test_earth_fixed_residual_vanishes_on_the_forward_model(problem, current):
    """At a state moving under a force (forward dynamics of the body model), ``xi_ddot`` is the
    time derivative of ``xi_dot = J zeta`` along the motion (the chain rule through the map
    ``[eta; q; zeta] -> [eta; q; xi_dot]``, independent of the model's ``J_dot``), and
    Eq. (19) holds with it: the literal ``C_e xi_dot + D_e xi_dot + g_e`` without current,
    the complete bias with one."""
    m = problem.model.smoothed(problem.plan.abs_eps)
    ef = EarthFixedFormulation(m, current)
    xb = _state(problem)
    rng = np.random.default_rng(1)
    tau = np.r_[rng.uniform(-20, 20, 6), rng.uniform(-0.5, 0.5, m.n_joints)]
    xs = ca.SX.sym("xb", len(xb))
    xb_dot = m.state_derivative(xs, ca.DM(tau), ca.DM(current))
    xi_rate = ca.Function("r", [xs], [ca.jtimes(ef.state_from_body(xs), xs, xb_dot)])
    x = ef.to_nlp(xb)
    v_dot = np.array(xi_rate(xb)).reshape(-1)[6 + m.n_joints:]
    res = np.array(ca.Function("res", [], [ef.residual(ca.DM(x), ca.DM(v_dot), ca.DM(tau))])()["o0"]).reshape(-1)
    assert np.abs(res).max() < 1e-9 * max(1.0, np.abs(tau).max())
    # the forward form of the same equations, and the kinematics
    acc = np.array(ca.Function("a", [], [ef.acceleration(ca.DM(x), ca.DM(tau))])()["o0"]).reshape(-1)
    assert np.allclose(acc, v_dot, atol=1e-9)
    rate = np.array(ca.Function("p", [], [ef.position_rate(ca.DM(x))])()["o0"]).reshape(-1)
    assert np.allclose(rate, np.array(xi_rate(xb)).reshape(-1)[:6 + m.n_joints], atol=1e-12)


@pytest.mark.parametrize("name", MODEL_PROBLEMS)
@pytest.mark.parametrize("current", [np.zeros(3), np.array([0.3, -0.2, 0.1])])
def test_factored_residual_equals_the_literal_eq_19(name, current):
    """The NLP's residual ``J^-T (RNEA(q, eta, J^-1 xi_dot, J^-1 (xi_ddot - Jdot zeta)) - tau)``
    is Eq. (19) as written, ``M_e xi_ddot + C_e xi_dot + D_e xi_dot + g_e - J^-T tau`` (the
    complete bias ``n_e`` with a current), as SX functions evaluated at random states, rates
    and forces: the same values to rounding."""
    m = load_test_problem(name).model
    if m.n_joints > 6:
        pytest.skip("the earth-fixed form needs N <= 6")
    ef = EarthFixedFormulation(m, current)
    x, v_dot, tau = ca.SX.sym("x", 6 + m.n_joints + m.nv), ca.SX.sym("v_dot", m.nv), ca.SX.sym("tau", m.nv)
    both = ca.Function("both", [x, v_dot, tau], [ef.residual(x, v_dot, tau), ef.residual_literal(x, v_dot, tau)])
    rng = np.random.default_rng(7)
    for _ in range(10):
        q, eta, zeta, _zeta_dot = random_state(rng, m.n_joints)
        x_k = ef.to_nlp(np.r_[eta, q, zeta])
        fast, literal = (np.array(r).reshape(-1) for r in both(x_k, rng.uniform(-2, 2, m.nv),
                                                                 rng.uniform(-50, 50, m.nv)))
        assert np.abs(fast - literal).max() <= 1e-9 * max(1.0, np.abs(literal).max())


def test_coordinates_round_trip(problem):
    m = problem.model
    for name in ("body", "earth_fixed"):
        f = make_formulation(name, m, problem.plan.current)
        X = np.array([_state(problem, seed) for seed in range(3)])
        assert np.allclose(f.to_physical(f.to_nlp(X)), X, atol=1e-12)
        assert np.allclose(f.to_physical(f.to_nlp(X[0])), X[0], atol=1e-12)
    assert np.array_equal(BodyFormulation(m, None).to_nlp(X), X)


def test_earth_fixed_rk4_step_matches_the_body_step(problem):
    """Multiple shooting in either coordinates: the same RK4 step of 10 ms (2 sub-steps) ends
    at the same physical state to the integrator's accuracy."""
    m = problem.model.smoothed(problem.plan.abs_eps)
    act = ThrusterActuation.from_problem(problem)
    xb = _state(problem)
    u = np.r_[np.full(act.n_thrusters, 2.0), np.zeros(m.n_joints)]
    ends = []
    for name in ("body", "earth_fixed"):
        f = make_formulation(name, m, problem.plan.current)
        step = MultipleShooting(f, act, 2).step
        ends.append(f.to_physical(np.array(step(f.to_nlp(xb), u, 0.01)).reshape(-1)))
    assert np.abs(ends[0] - ends[1]).max() < 1e-6


def _both(problem, settings):
    plans = {}
    for f in ("body", "earth_fixed"):
        pl = Planner(problem, settings=replace(settings, formulation=f))
        plans[f] = (pl, pl.solve())
    return plans


def _assert_same_optimum(plans, obj_rel, pos, ang):
    """Same local optimum: the gap between the two discretisations of one continuous problem
    (Radau IIA of order 3 on h = 0.2 s) is below the open-loop accuracy of each plan (1 cm /
    0.01 rad, ``test_open_loop_resimulation_ends_at_the_planned_state``)."""
    (_, a), (_, b) = plans["body"], plans["earth_fixed"]
    assert a.converged and b.converged
    assert b.stats["max_constraint_violation"] < 1e-6
    assert b.stats["objective"] == pytest.approx(a.stats["objective"], rel=obj_rel)
    assert np.abs(a.eta[:, :3] - b.eta[:, :3]).max() < pos
    assert np.abs(a.eta[:, 3:] - b.eta[:, 3:]).max() < ang
    assert np.abs(a.q - b.q).max() < ang
    assert np.abs(a.end_effector - b.end_effector).max() < pos


@pytest.fixture(scope="module")
def default_plans(problem):
    """The default plan in both formulations (two cold solves, 50 knots)."""
    return _both(problem, problem.plan)


def _gaps(plans):
    """(objective relative, vehicle position m, joints rad) between the two formulations."""
    (_, a), (_, b) = plans["body"], plans["earth_fixed"]
    return (abs(a.stats["objective"] - b.stats["objective"]) / a.stats["objective"],
            np.abs(a.eta[:, :3] - b.eta[:, :3]).max(), np.abs(a.q - b.q).max())


@pytest.mark.slow  # two cold solves of the default plan (50 knots) and a warm one
def test_earth_fixed_and_body_reach_the_same_optimum_on_the_default_plan(problem, default_plans):
    plans = default_plans
    _assert_same_optimum(plans, 1e-3, 5e-3, 0.01)
    pl, plan = plans["earth_fixed"]
    s = problem.plan
    assert np.all(np.abs(plan.eta[-1] - s.goal_eta) <= s.goal_eta_tolerance + 1e-6)
    assert np.linalg.norm(plan.end_effector[-1] - s.goal_end_effector) <= s.goal_end_effector_tolerance + 1e-6
    assert np.abs(plan.zeta[-1]).max() < 1e-6
    # open loop on the simulator (the planner's model): within 1 cm / 0.01 rad of the plan
    st = open_loop_end(pl.model, plan, s.current)
    assert np.abs(st.eta[:3] - plan.eta[-1, :3]).max() < 0.01
    assert np.abs(st.eta[3:] - plan.eta[-1, 3:]).max() < 0.01
    assert np.abs(st.q - plan.q[-1]).max() < 0.01
    # a warm re-solve of the same problem converges at once
    warm = pl.solve(warm_start=plan)
    assert warm.converged and warm.stats["iterations"] <= 2
    assert warm.stats["objective"] == pytest.approx(plan.stats["objective"], rel=1e-6)


@pytest.mark.slow  # two cold solves (50 knots)
def test_earth_fixed_and_body_reach_the_same_optimum_on_a_second_plan(problem):
    """The vehicle 1.5 m forward and 0.3 m to starboard in 8 s, the end effector 0.4 m
    ahead of it."""
    s = problem.plan
    goal = s.goal_eta + np.array([-0.5, 0.3, 0.0, 0.0, 0.0, 0.0])
    second = replace(s, horizon=8.0, goal_eta=goal, goal_end_effector=s.goal_end_effector + goal[:3] - s.goal_eta[:3])
    _assert_same_optimum(_both(problem, second), 1e-3, 5e-3, 0.01)


@pytest.mark.slow  # two cold solves at 100 knots (and the 50-knot pair of the fixture)
def test_the_formulations_gap_falls_at_the_schemes_order_as_the_knots_double(problem, default_plans):
    """The two plans are one continuous optimum discretised in two sets of coordinates: their gap
    is the discretisation error, which Radau IIA of degree 2 (order 3 at the knots) divides by
    about 2^3 = 8 when the intervals halve.  Measured: objective 2.4e-4 -> 3.3e-5 (7.1x),
    vehicle position 0.57 -> 0.10 mm (5.5x), joints 8.3e-3 -> 1.3e-3 rad (6.5x).  A gap from
    a modelling difference between the forms would not fall."""
    assert problem.plan.collocation_scheme == "radau" and problem.plan.collocation_degree == 2
    coarse = _gaps(default_plans)
    fine = _gaps(_both(problem, replace(problem.plan, knots=2 * problem.plan.knots)))
    ratios = [c / f for c, f in zip(coarse, fine)]
    assert min(ratios) > 4.0, (coarse, fine)  # first order would give 2, second 4
    assert fine[0] < 5e-5, fine
