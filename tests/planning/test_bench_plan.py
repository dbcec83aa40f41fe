"""``uvms-opt bench --plan``'s helpers, without Crocoddyl (an optional extra): the cases, the
dry problem, a plan's accuracy against a fine integration, and the report lines."""
from __future__ import annotations

import numpy as np
import pytest

import uvms_opt
from uvms_opt.jobs import bench
from uvms_opt.jobs.bench_crocoddyl import (
    _fine_end_states,
    crocoddyl_available,
    crocoddyl_reference,
    dry_problem,
    plan_accuracy,
)
from uvms_opt.jobs.bench_plan import _cases, format_crocoddyl_reference, format_plan_benchmarks


def test_the_cli_names_stay_in_bench():
    from uvms_opt.jobs import bench_plan

    assert bench.plan_benchmarks is bench_plan.plan_benchmarks
    assert bench.format_plan_benchmarks is bench_plan.format_plan_benchmarks


def test_cases_body_for_every_solver_the_other_formulations_with_the_default():
    cases = _cases((50, 100), ("fatrop", "ipopt"), ("body", "earth_fixed"), "fatrop+ipopt")
    assert [c[0] for c in cases] == ["fatrop_N50", "ipopt_N50", "fatrop_N100", "ipopt_N100",
                                     "fatrop+ipopt_N50_earth_fixed"]
    assert cases[-1][1:] == ("fatrop+ipopt", 50, "earth_fixed")


def test_dry_problem_has_no_water():
    p = uvms_opt.load_problem()
    d = dry_problem(p)
    m = d.model
    assert not d.environment.hydrodynamics and np.all(d.plan.current == 0) and np.all(m.current == 0)
    assert m.vehicle_buoyancy_mass == 0.0
    assert p.plan.horizon == d.plan.horizon and p.plan.knots == d.plan.knots


def test_plan_accuracy_of_an_exact_trajectory():
    """Knots made by a finer integration (400 RK4 steps per interval) of the same model: the
    one-interval error is the fine integrator's own (below 1e-7), the goal errors are read off
    the last knot."""
    p = dry_problem(uvms_opt.load_problem())
    m, s = p.model, p.plan
    n, N, h = m.n_joints, 3, 0.2
    rng = np.random.default_rng(0)
    tau = np.c_[rng.uniform(-5, 5, (N, 6)), rng.uniform(-0.2, 0.2, (N, n))]
    tau[:, 2] -= 100.0  # against the weight (the dry vehicle has no buoyancy)
    X = [np.r_[s.start_eta, s.start_q, np.zeros(m.nv)]]
    for k in range(N):
        X.append(_fine_end_states(m, np.array(X[-1:]), tau[k:k + 1], h, steps=400)[0])
    X = np.array(X)
    ee = np.asarray(m.end_effector_pose(X[-1, 6:6 + n], X[-1, :6])[0]).reshape(-1)
    acc = plan_accuracy(m, s, ee, X, tau, h)
    assert acc["interval_error_m"] < 1e-7 and acc["interval_error_rad"] < 1e-7
    assert acc["goal_vehicle_error"] == pytest.approx(np.abs(X[-1, :6] - s.goal_eta).max())
    assert acc["goal_end_effector_error_m"] == pytest.approx(np.linalg.norm(ee - s.goal_end_effector))
    assert acc["final_speed"] == pytest.approx(np.abs(X[-1, 6 + n:]).max())


def test_without_crocoddyl_the_reference_is_skipped_with_the_reason():
    reason = crocoddyl_available()
    if not reason:
        pytest.skip("Crocoddyl is installed here (the bench extra)")
    r = crocoddyl_reference(uvms_opt.load_problem())
    assert r == {"skipped": reason}
    assert f"skipped ({reason})" in format_crocoddyl_reference(r)
    assert "skipped" in format_plan_benchmarks({"crocoddyl": r})


def test_reference_lines_give_the_ratios_and_each_plans_accuracy():
    row = {"cold_s": 1.0, "cold_iterations": 28, "warm_s": 0.07, "warm_iterations": 1, "replan_s": 0.1,
           "replan_iterations": 3, "goal_vehicle_error": 0.01, "goal_end_effector_error_m": 0.005,
           "final_speed": 0.0, "interval_error_m": 2e-4, "interval_error_rad": 0.016}
    r = {"uvms_opt": row, "crocoddyl": dict(row, cold_s=2.0), "ratio": {"cold": 0.5, "warm": 0.25, "replan": 0.4},
         "knots": 50, "horizon_s": 10.0}
    text = format_crocoddyl_reference(r)
    assert "cold 0.50, warm 0.25, re-plan 0.40" in text
    assert text.count("one interval against a fine integration 2.0e-04 m / 1.6e-02 rad") == 2
