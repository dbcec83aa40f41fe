"""The planner end to end (slow: each cold solve builds the NLP's exact Hessian): fatrop and
ipopt on the default plan, the plan file, tracking it in closed loop, and a failing plan."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import PROBLEMS_DIR, open_loop_end

import uvms_opt
from uvms_opt.planning.planner import Planner
from uvms_opt.results.plan_file import load_plan

pytestmark = pytest.mark.slow
KNOTS = 20  # for the cheaper cases; the default plan itself has 50
EXE = Path(sys.executable).parent / "uvms-opt"


def uvms(*args):
    return subprocess.run([str(EXE), *args], capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def fatrop_plan(tmp_path_factory):
    out = tmp_path_factory.mktemp("plan") / "plan.mcap"
    r = uvms("plan", "--solver", "fatrop", "--json", "--out", str(out))  # the default plan, 50 knots
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout), out


def test_fatrop_and_ipopt_reach_the_same_optimum(fatrop_plan):
    stats, out = fatrop_plan
    assert stats["converged"] and stats["solver"] == "fatrop"
    ipopt = Planner(uvms_opt.load_problem(), solver="ipopt").solve()
    assert ipopt.converged
    rel = abs(ipopt.stats["objective"] - stats["objective"]) / abs(stats["objective"])
    assert rel < 1e-4, (ipopt.stats["objective"], stats["objective"])


def test_plan_respects_bounds_and_reaches_the_goal(fatrop_plan):
    stats, out = fatrop_plan
    p = uvms_opt.load_problem()
    plan = load_plan(out)
    s = p.plan
    assert stats["max_constraint_violation"] < 1e-6
    lo = np.array([t.min_thrust for t in p.thrusters])
    hi = np.array([t.max_thrust for t in p.thrusters])
    assert np.all(plan.thrust >= lo - 1e-6) and np.all(plan.thrust <= hi + 1e-6)
    mt = np.array([lk.joint.max_torque for lk in p.manipulator.links])
    assert np.all(np.abs(plan.joint_torque) <= mt + 1e-6)
    ql = np.array([lk.joint.lower for lk in p.manipulator.links])
    qh = np.array([lk.joint.upper for lk in p.manipulator.links])
    assert np.all(plan.q >= ql - 1e-6) and np.all(plan.q <= qh + 1e-6)
    assert np.all(np.abs(plan.eta[:, 3:5]) <= s.roll_pitch_limit + 1e-6)
    # the goal: vehicle 2 m forward, end effector at its goal point, at rest
    assert np.all(np.abs(plan.eta[-1] - s.goal_eta) <= s.goal_eta_tolerance + 1e-6)
    assert np.linalg.norm(plan.end_effector[-1] - s.goal_end_effector) <= s.goal_end_effector_tolerance + 1e-6
    assert plan.eta[-1, 0] - plan.eta[0, 0] == pytest.approx(2.0, abs=0.02)
    assert np.abs(plan.zeta[-1]).max() < 1e-6
    # the effort is consistent with the thrusts: tau = [B f; tau_m]
    from uvms_opt.control.allocation import configuration_matrix
    B = configuration_matrix(p.thrusters)
    assert np.allclose(plan.tau[:, :6], plan.thrust @ B.T, atol=1e-9)


def test_open_loop_resimulation_ends_at_the_planned_state(fatrop_plan):
    """The plan's controls, held over each interval, applied open loop to the simulator (RK4,
    1 ms, the planner's model) end within 1 cm / 0.01 rad of the plan's final state; with the
    exact |v| of the plant model as well."""
    p = uvms_opt.load_problem()
    plan = load_plan(fatrop_plan[1])
    for model in (p.model.smoothed(p.plan.abs_eps), p.model):
        st = open_loop_end(model, plan, p.plan.current)
        assert np.abs(st.eta[:3] - plan.eta[-1, :3]).max() < 0.01
        assert np.abs(st.eta[3:] - plan.eta[-1, 3:]).max() < 0.01
        assert np.abs(st.q - plan.q[-1]).max() < 0.01


def test_simulate_tracks_the_plan(fatrop_plan, tmp_path):
    _, out = fatrop_plan
    r = uvms("simulate", "--plan", str(out), "--json", "--out", str(tmp_path / "track.mcap"))
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["reference"] == "plan" and s["rms_end_effector_error_m"] < 0.01


def test_impossible_goal_fails_with_status_3_and_a_reason(tmp_path):
    text = (PROBLEMS_DIR / "bluerov2_heavy_alpha5.toml").read_text()
    old = "end_effector = [2.40, -0.08, 0.70]"
    assert text.count(old) == 1
    f = tmp_path / "far.toml"
    f.write_text(text.replace(old, "end_effector = [6.0, 0.0, 0.70]").replace(
        'integrator_steps = 2            # RK4 steps per shooting interval',
        'integrator_steps = 2\nmax_iterations = 15'))
    out = tmp_path / "far.mcap"
    r = uvms("plan", str(f), "--knots", str(KNOTS), "--out", str(out))
    assert r.returncode == 3, r.stderr
    line = r.stderr.strip().splitlines()[-1]
    assert "did not converge" in line and "goal end-effector position" in line and "Traceback" not in r.stderr
    plan = load_plan(out)  # the best iterate is written, marked as not converged
    assert plan.stats["converged"] is False and len(plan.t) == KNOTS + 1


def test_minimum_time_is_shorter_than_the_fixed_horizon():
    """Free final time with time in the objective: the optimal horizon is shorter than the
    fixed 10 s of the default plan (and inside its bounds)."""
    import dataclasses

    p = uvms_opt.load_problem()
    s = dataclasses.replace(p.plan, free_time=True, min_horizon=1.0, max_horizon=20.0,
                            weights={"effort": 1.0, "energy": 0.0, "time": 0.05})
    plan = Planner(p, settings=s, knots=KNOTS).solve()
    assert plan.converged
    assert 1.0 < plan.horizon < p.plan.horizon - 1.0, plan.horizon
    assert np.allclose(np.diff(plan.t), plan.horizon / KNOTS)
    assert np.linalg.norm(plan.end_effector[-1] - s.goal_end_effector) <= s.goal_end_effector_tolerance + 1e-6


def test_plan_goes_around_a_keep_out_box():
    """A box across half of the straight path of the default plan (20 knots, ipopt): the plan
    converges and keeps the vehicle's sphere out of it at every knot."""
    import dataclasses as dc

    from uvms_opt.config.plan import KeepOutBox

    p = uvms_opt.load_problem()
    c, h = np.array([1.0, 0.4, 0.15]), np.array([0.1, 0.2, 0.1])
    p = dc.replace(p, plan=dc.replace(p.plan, keep_out_box=(KeepOutBox(c, h),)))
    plan = Planner(p, solver="ipopt", knots=KNOTS).solve()
    assert plan.converged and plan.stats["max_constraint_violation"] < 1e-6
    d = np.linalg.norm(np.maximum(np.abs(plan.eta[:, :3] - c) - h, 0.0), axis=1)
    assert d.min() >= p.plan.vehicle_radius - 1e-6
    # without the box the straight path would have come closer than that
    free = Planner(uvms_opt.load_problem(), solver="ipopt", knots=KNOTS).solve()
    assert np.linalg.norm(np.maximum(np.abs(free.eta[:, :3] - c) - h, 0.0), axis=1).min() < p.plan.vehicle_radius


def test_mpc_with_a_perfect_model_tracks_the_plan_within_5mm(fatrop_plan):
    """Issue 5's first check on a real plan: the planner's default plan (fatrop, 50 knots)
    tracked by the MPC with plant = model and no disturbance."""
    import dataclasses as dc

    from uvms_opt.sim.closed_loop import simulate

    _, out = fatrop_plan
    p = uvms_opt.load_problem()
    sc = dc.replace(p.scenario, added_mass_error=0.0, damping_error=0.0, vortex_shedding=False,
                    sigma_c=np.zeros(6), current_variation=0.0)
    s = simulate(dc.replace(p, scenario=sc), controller="mpc", plan=load_plan(out))
    assert s["status"] == "finished" and s["reference"] == "plan" and s["failed_steps"] == 0
    assert s["rms_end_effector_error_m"] < 0.005, s
    assert s["command_bound_violation"] <= 1e-9
