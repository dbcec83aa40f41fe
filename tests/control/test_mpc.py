"""Nonlinear MPC: its linearisation and QP against independent computations, closed-loop
tracking with a perfect model, the thrust-limit comparison with feedback linearisation, warm
starts, solver failures, settings errors and the command line."""
from __future__ import annotations

import dataclasses as dc
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import PROBLEMS_DIR

import uvms_opt
from uvms_opt.control.mpc import MPCController
from uvms_opt.control.references import ReferenceTable, WaypointReference
from uvms_opt.errors import ProblemError
from uvms_opt.sim.closed_loop import simulate
from uvms_opt.sim.plant import Simulator

DEFAULT = (PROBLEMS_DIR / "bluerov2_heavy_alpha5.toml").read_text()


@pytest.fixture(scope="module")
def problem():
    return uvms_opt.load_problem()


def ideal(problem):
    """The default problem with the plant equal to the controller's model: no added-mass or
    damping error, no vortex shedding, no sigma_c disturbance, a constant known current."""
    sc = dc.replace(problem.scenario, added_mass_error=0.0, damping_error=0.0, vortex_shedding=False,
                    sigma_c=np.zeros(len(problem.scenario.sigma_c)), current_variation=0.0)
    return dc.replace(problem, scenario=sc)


def controller(problem, **settings):
    sc = problem.scenario
    dt = 1.0 / sc.control_rate
    ref = WaypointReference(sc.initial_eta, sc.initial_q, sc.waypoints, problem.reference, dt)
    table = ReferenceTable.from_stepper(ref, 6000, dt)
    return MPCController(problem, problem.model, dc.replace(problem.mpc, **settings), dt, table,
                         current=sc.current)


def fail_next_qp(ctrl):
    """Make the QPs of the next solve of ``ctrl`` fail: ``solve_qp`` returns None for every QP
    of that solve (the hard QP, its softened retry and the more damped retries alike)."""
    n = len(ctrl.stats.failed)  # the solve in progress or the next one appends the n-th record

    def fail(*args):
        if len(ctrl.stats.failed) > n:  # that solve is over: back to the method
            del ctrl.solve_qp
            return ctrl.solve_qp(*args)
        return None

    ctrl.solve_qp = fail


def moving_guess(ctrl, t=2.0):
    """A linearisation point away from rest: the reference's states at the horizon's times
    (the predicted trajectory of a running MPC looks like this)."""
    P, V, _ = ctrl.preview.sample(t + ctrl.h * np.arange(ctrl.N + 1))
    X = np.zeros((ctrl.N + 1, ctrl.nx))
    X[:, :6 + ctrl.n] = P
    X[:, 6 + ctrl.n:6 + ctrl.n + 6] = 0.1 * V[:, :6]
    X[:, 12 + ctrl.n:] = V[:, 6:]
    rng = np.random.default_rng(1)
    U = np.clip(rng.normal(0, 5, (ctrl.N, ctrl.nu)), ctrl.lb_u, ctrl.ub_u)
    U[:, ctrl.n_thr:] *= 0.05
    times = t + ctrl.h * np.arange(ctrl.N + 1)
    ctrl._res.inputs[2][:], ctrl._res.inputs[3][:], ctrl._res.inputs[4][:] = ctrl.preview.sample(times)
    return X, U


def test_rk4_sensitivities_match_finite_differences(problem):
    ctrl = controller(problem, horizon=3)
    X, U = moving_guess(ctrl)
    xn, A, B = ctrl._rk4_sensitivities(X[:-1], U)
    eps = 1e-6
    for k in range(ctrl.N):
        Afd = np.zeros_like(A[k])
        for i in range(ctrl.nx):
            Xp, Xm = X[:-1].copy(), X[:-1].copy()
            Xp[k, i] += eps
            Xm[k, i] -= eps
            Afd[:, i] = (ctrl._rk4_sensitivities(Xp, U)[0][k] - ctrl._rk4_sensitivities(Xm, U)[0][k]) / (2 * eps)
        Bfd = np.zeros_like(B[k])
        for i in range(ctrl.nu):
            Up, Um = U.copy(), U.copy()
            Up[k, i] += eps
            Um[k, i] -= eps
            Bfd[:, i] = (ctrl._rk4_sensitivities(X[:-1], Up)[0][k]
                         - ctrl._rk4_sensitivities(X[:-1], Um)[0][k]) / (2 * eps)
        assert np.abs(A[k] - Afd).max() < 1e-6 * (1 + np.abs(A[k]).max())
        assert np.abs(B[k] - Bfd).max() < 1e-6 * (1 + np.abs(B[k]).max())


def test_shooting_map_converges_to_the_simulator(problem):
    """The MPC's prediction (RK4 of the Euler-angle model, ``integrator_steps`` per 0.05 s
    interval) against the plant simulator (quaternion attitude, 1 kHz RK4) under the same
    held controls: close, and converging as the MPC's steps shrink."""
    p = ideal(problem)
    sc = p.scenario
    sim = Simulator(p.model, 1e-3, 1, current=lambda t: np.asarray(sc.current), seed=0)
    state = sim.reset(sc.initial_eta, sc.initial_q)
    x0 = np.r_[state.eta, state.q, state.nu, state.qdot]
    ctrl = controller(p)
    ctrl.solve(0.0, x0)
    U = ctrl.U.copy()
    every = int(round(ctrl.h / 1e-3))
    truth = []
    for k in range(ctrl.N):
        tau = np.r_[ctrl.Bmat @ U[k, :ctrl.n_thr], U[k, ctrl.n_thr:]]
        for _ in range(every):
            state = sim.step(tau)
        truth.append(np.r_[state.eta, state.q, state.nu, state.qdot])
    truth = np.array(truth)
    err = {}
    for m in (1, 2):
        c = controller(p, integrator_steps=m)
        err[m] = np.abs(c.rollout(x0, U)[1:] - truth).max()
    assert err[1] < 1e-3
    # better than second order (2^2 = 4); not the full 2^4 of RK4: the quadratic damping
    # |v| v is only once differentiable where a velocity crosses zero (measured: 6.4)
    assert err[2] < err[1] / 4


def sparse_gauss_newton(ctrl, lin, dx0):
    """The Gauss-Newton QP of the linearisation ``lin`` in its sparse form, on
    ``(dx_0..dx_N, du_0..du_N-1)``: ``(J, r, E, e)`` for ``min 1/2 |r + J w|^2`` s.t. ``E w = e``
    (``dx_0 = dx0`` and the shooting map's linearisation)."""
    N, nx, nu, nr = ctrl.N, ctrl.nx, ctrl.nu, ctrl.nr
    nX, nU = (N + 1) * nx, N * nu
    J = np.zeros(((N + 1) * nr, nX + nU))
    for k in range(N + 1):
        J[k * nr:(k + 1) * nr, k * nx:(k + 1) * nx] = lin["Jx"][k]
        if k < N:
            J[k * nr:(k + 1) * nr, nX + k * nu:nX + (k + 1) * nu] = lin["Ju"][k]
    E = np.zeros(((N + 1) * nx, nX + nU))
    e = np.zeros((N + 1) * nx)
    E[:nx, :nx] = np.eye(nx)
    e[:nx] = dx0
    for k in range(N):
        rows = slice((k + 1) * nx, (k + 2) * nx)
        E[rows, (k + 1) * nx:(k + 2) * nx] = np.eye(nx)
        E[rows, k * nx:(k + 1) * nx] = -lin["A"][k]
        E[rows, nX + k * nu:nX + (k + 1) * nu] = -lin["B"][k]
        e[rows] = lin["d"][k]
    return J, lin["r"].ravel(), E, e


def _kkt_step(ctrl, lin, dx0):
    """The unconstrained Gauss-Newton step from the sparse KKT system in (dx_0..dx_N, du_0..du_N-1)."""
    nX = (ctrl.N + 1) * ctrl.nx
    J, r, E, e = sparse_gauss_newton(ctrl, lin, dx0)
    K = np.block([[J.T @ J, E.T], [E, np.zeros((E.shape[0], E.shape[0]))]])
    sol = np.linalg.solve(K, np.r_[-J.T @ r, e])
    return sol[:nX].reshape(ctrl.N + 1, ctrl.nx), sol[nX:nX + ctrl.N * ctrl.nu]


def test_condensed_qp_equals_the_sparse_kkt_solution(problem):
    ctrl = controller(problem, horizon=6)
    X, U = moving_guess(ctrl)
    lin = ctrl.linearize(X, U)
    dx0 = np.random.default_rng(2).normal(0, 0.01, ctrl.nx)
    H, g, Xs, c = ctrl.condense(lin, dx0)
    assert np.allclose(H, H.T, rtol=0, atol=1e-9 * np.abs(H).max())
    du = np.linalg.solve(H, -g)
    dX_kkt, du_kkt = _kkt_step(ctrl, lin, dx0)
    assert np.abs(du - du_kkt).max() < 1e-7 * (1 + np.abs(du_kkt).max())
    dX = np.einsum("kij,j->ki", Xs, du) + c
    assert np.abs(dX - dX_kkt).max() < 1e-7 * (1 + np.abs(dX_kkt).max())


def test_daqp_and_proxsuite_give_the_same_constrained_step(problem):
    """A step with active bounds (thrusts limited to 3 N): the exact active-set QP (daqp)
    against the proximal interior QP (proxsuite)."""
    ths = tuple(dc.replace(t, max_thrust=3.0, min_thrust=-3.0) for t in problem.thrusters)
    p = dc.replace(problem, thrusters=ths)
    steps = {}
    for qp in ("daqp", "proxsuite"):
        ctrl = controller(p, qp_solver=qp, horizon=8)
        X, U = moving_guess(ctrl)
        ctrl._x0 = X[0].copy()
        dX, dU, _ = ctrl._sqp_step(X, U, X[0])
        steps[qp] = (dU, U)
    dU, U = steps["daqp"]
    assert np.any(np.isclose(np.abs(U + dU)[:, :8], 3.0)), "the limit is active"
    assert np.abs(steps["daqp"][0] - steps["proxsuite"][0]).max() < 1e-5 * (1 + np.abs(dU).max())


def test_unequal_bounds_and_a_failed_middle_thruster_reach_the_qp(problem):
    """Every thruster its own bounds, thruster 3 failed: the MPC's control bounds are each
    thruster's own (0 for the failed one), and a constrained step of both QP solvers keeps
    every thrust within its own bounds with some of them active (a bound applied to the wrong
    thruster, or the failed one moving, fails here; the shipped problems' equal bounds hide it)."""
    hi = np.array([8.0, 3.0, 6.0, 4.0, 5.0, 2.5, 7.0, 3.5])
    lo = -np.array([6.0, 2.0, 5.0, 3.0, 4.0, 1.5, 2.0, 3.0])
    ths = tuple(dc.replace(t, max_thrust=h, min_thrust=lw, failed=(i == 3))
                for i, (t, h, lw) in enumerate(zip(problem.thrusters, hi, lo)))
    p = dc.replace(problem, thrusters=ths)
    want_lo, want_hi = np.where(np.arange(8) == 3, 0.0, lo), np.where(np.arange(8) == 3, 0.0, hi)
    steps = {}
    for qp in ("daqp", "proxsuite"):
        ctrl = controller(p, qp_solver=qp, horizon=8)
        np.testing.assert_array_equal(ctrl.lb_u[:8], want_lo)
        np.testing.assert_array_equal(ctrl.ub_u[:8], want_hi)
        X, U = moving_guess(ctrl)
        ctrl._x0 = X[0].copy()
        _, dU, _ = ctrl._sqp_step(X, U, X[0])
        f = (U + dU)[:, :8]
        assert np.all(f >= want_lo - 1e-6) and np.all(f <= want_hi + 1e-6)
        assert np.all(np.abs(f[:, 3]) <= 1e-6)
        steps[qp] = f
    at_bound = np.isclose(steps["daqp"], want_lo, atol=1e-6) | np.isclose(steps["daqp"], want_hi, atol=1e-6)
    assert np.any(at_bound[:, np.arange(8) != 3]), "some working thruster's bound is active"
    assert np.abs(steps["daqp"] - steps["proxsuite"]).max() < 1e-4


def test_compiled_and_interpreted_stage_functions_agree(problem):
    a = controller(problem, horizon=4)
    X, U = moving_guess(a)
    b = MPCController(problem, problem.model, dc.replace(problem.mpc, horizon=4), a.dt, a.preview,
                      current=problem.scenario.current, compile=False)
    assert a.compiled and not b.compiled
    b._res.inputs[2][:], b._res.inputs[3][:], b._res.inputs[4][:] = (x.copy() for x in a._res.inputs[2:5])
    la, lb = a.linearize(X, U), b.linearize(X, U)
    for key in ("A", "B", "d", "r", "Jx", "Ju"):
        assert np.allclose(la[key], lb[key], rtol=1e-10, atol=1e-10), key


def test_perfect_model_tracks_within_5mm(problem):
    """No disturbance, plant = model: real-time iterations at 20 Hz track the jerk-limited
    reference (feasible: within the thrust and joint limits) with end-effector RMS < 5 mm."""
    p = ideal(problem)
    s = simulate(p, controller="mpc", duration=8.0)
    assert s["status"] == "finished" and s["failed_steps"] == 0
    assert s["rms_end_effector_error_m"] < 0.005, s
    assert s["command_bound_violation"] <= 1e-9
    assert s["solver_steps"] == 8.0 * p.mpc.rate


@pytest.fixture(scope="module")
def thrust_limited(problem):
    """The default scenario (current, model mismatch, vortex shedding) with every thruster
    limited to +-20 N: the waypoints' first leg asks for more than that."""
    ths = tuple(dc.replace(t, max_thrust=20.0, min_thrust=-20.0) for t in problem.thrusters)
    p = dc.replace(problem, thrusters=ths)
    return {c: simulate(p, controller=c, duration=8.0) for c in ("fbl", "mpc")}


def test_under_a_thrust_limit_mpc_respects_it_and_tracks_at_least_as_well(thrust_limited):
    fbl, mpc = thrust_limited["fbl"], thrust_limited["mpc"]
    assert fbl["thrust_saturation_fraction"] > 0.05, fbl  # FBL asks for more than there is
    assert fbl["residual_wrench_max"] > 1.0  # ... and does not get it
    assert mpc["command_bound_violation"] <= 1e-9  # MPC never asks for more
    assert mpc["failed_steps"] == 0
    assert mpc["rms_end_effector_error_m"] <= fbl["rms_end_effector_error_m"]
    assert mpc["rms_position_error_m"] <= fbl["rms_position_error_m"]
    assert mpc["max_end_effector_error_m"] <= fbl["max_end_effector_error_m"]


def test_warm_start_needs_fewer_iterations_than_a_cold_start(problem):
    """Converged mode, the same OCP one period on: from the shifted previous solution
    (primal warm start) against from the held state (cold)."""
    p = ideal(problem)
    warm = controller(p, mode="converged", tolerance=1e-8)
    cold = controller(p, mode="converged", tolerance=1e-8)
    sc = p.scenario
    sim = Simulator(p.model, warm.dt, 1, current=lambda t: np.asarray(sc.current), seed=0)
    state = sim.reset(sc.initial_eta, sc.initial_q)
    k_every = warm.every
    its_warm, its_cold = [], []
    for k in range(20 * k_every):
        cmd = warm.step(k * warm.dt, state)
        if k % k_every == 0 and k > 0:
            its_warm.append(warm.stats.iterations[-1])
            cold.reset()
            cold.d_hat[:] = warm.d_hat  # the same OCP: the same disturbance estimate
            cold.solve(k * warm.dt, np.r_[state.eta, state.q, state.nu, state.qdot])
            its_cold.append(cold.stats.iterations[-1])
            assert np.allclose(cold.U[0], warm.U[0], atol=1e-4 * np.abs(warm.U[0]).max())  # same optimum
        state = sim.step(np.r_[warm.Bmat @ cmd.thrust, cmd.joint_torque])
    assert np.mean(its_warm) < np.mean(its_cold), (its_warm, its_cold)
    assert max(its_warm) < warm.s.max_iterations


def test_a_failed_solve_is_survived_and_counted(problem, monkeypatch):
    p = ideal(problem)
    real = MPCController.solve
    calls = {"n": 0}

    def flaky(self, t, x0):
        calls["n"] += 1
        if calls["n"] in (20, 21, 40):
            fail_next_qp(self)  # the QP of this solve "fails"
        return real(self, t, x0)

    monkeypatch.setattr(MPCController, "solve", flaky)
    s = simulate(p, controller="mpc", duration=3.0)
    assert s["status"] == "finished"
    assert s["failed_steps"] == 3
    assert s["rms_end_effector_error_m"] < 0.005


def test_failed_solve_keeps_the_shifted_previous_solution(problem):
    ctrl = controller(ideal(problem))
    x0 = np.r_[problem.scenario.initial_eta, problem.scenario.initial_q, np.zeros(10)]
    ctrl.solve(0.0, x0)
    U_prev = ctrl.U.copy()
    fail_next_qp(ctrl)
    u0 = ctrl.solve(ctrl.period, x0)
    assert ctrl.stats.failed[-1]
    assert np.allclose(u0, np.clip(U_prev[1], ctrl.lb_u, ctrl.ub_u))


@pytest.mark.parametrize("old,new,field", [
    ('[plan]\n', '[mpc]\nmode = "rti"\nsolver = "fatrop"\n\n[plan]\n', "mpc.solver"),
    ('[plan]\n', '[mpc]\nhorizon = 0\n\n[plan]\n', "mpc.horizon"),
    ('[plan]\n', '[mpc]\nrate = -1\n\n[plan]\n', "mpc.rate"),
    ('[plan]\n', '[mpc]\nrate = 30.0\n\n[plan]\n', "mpc.rate"),  # 1/30 s is not a whole number of ms
    ('[plan]\n', '[mpc]\nweights = { eta = [1, 2] }\n\n[plan]\n', "mpc.weights.eta"),
    ('[plan]\n', '[mpc]\nhorizn = 10\n\n[plan]\n', "mpc.horizn"),
    ('[plan.bounds]\n', '[[plan.keep_out_box]]\ncenter = [1, 0, 0]\nhalf_size = [0.1, 0, 0.1]\n\n[plan.bounds]\n',
     "plan.keep_out_box[0].half_size"),
    ('[plan.goal]\n', 'warm_solver = "osqp"\n\n[plan.goal]\n', "plan.warm_solver"),
    ('[plan.goal]\n', 'compile = "yes"\n\n[plan.goal]\n', "plan.compile"),
])
def test_bad_mpc_settings_name_the_field(tmp_path, old, new, field):
    assert DEFAULT.count(old) == 1
    f = tmp_path / "p.toml"
    f.write_text(DEFAULT.replace(old, new))
    with pytest.raises(ProblemError) as e:
        uvms_opt.load_problem(f)
    assert e.value.field == field and "\n" not in str(e.value)


def test_cli_simulate_mpc(tmp_path):
    exe = Path(sys.executable).parent / "uvms-opt"
    r = subprocess.run([str(exe), "simulate", "--controller", "mpc", "--duration", "1", "--json", "--out",
                        str(tmp_path / "m.mcap")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["controller"] == "mpc" and s["failed_steps"] == 0
    for k in ("solver_step_ms_median", "solver_step_ms_p95", "solver_step_ms_max"):
        assert 0 < s[k] < 1000
    assert (tmp_path / "m.mcap").exists()


def test_scalar_eta_dot_matches_the_model_kinematics(problem):
    from uvms_opt.dynamics.backend import NUMPY
    from uvms_opt.dynamics.spatial import eta_dot

    rng = np.random.default_rng(3)
    for _ in range(20):
        eta = np.r_[rng.normal(size=3), rng.uniform(-1.2, 1.2, 3)]
        nu = rng.normal(size=6)
        x = np.r_[eta, np.zeros(problem.n_joints), nu, np.zeros(problem.n_joints)]
        ref = np.asarray(problem.model.state_derivative(x, np.zeros(problem.model.nv)), float).ravel()[:6]
        assert np.allclose(eta_dot(NUMPY, eta, nu), ref, atol=1e-12)


def test_screened_state_constraints_give_the_full_qp_step(problem):
    """With joint 1 limited to +-0.05 rad while the reference turns it further, the QP with
    only the rows near their bounds (re-solved with any row its solution violates) gives
    the step of the QP with every row."""
    links = list(problem.manipulator.links)
    links[0] = dc.replace(links[0], joint=dc.replace(links[0].joint, lower=-0.05, upper=0.05))
    p = dc.replace(problem, manipulator=dc.replace(problem.manipulator, links=tuple(links)))
    steps = {}
    for screen in (MPCController.SCREEN, np.inf):
        ctrl = controller(p)
        ctrl.SCREEN = screen
        X, U = moving_guess(ctrl, t=3.0)
        X[:, 6] = np.linspace(0.0, 0.04, ctrl.N + 1)  # the prediction heads for the limit
        ctrl._x0 = X[0].copy()
        dX, dU, _ = ctrl._sqp_step(X, U, X[0])
        steps[screen] = (dX, dU, ctrl.qp_rows)
    (dX, dU, rows), (dX_all, dU_all, rows_all) = steps[MPCController.SCREEN], steps[np.inf]
    assert rows < rows_all
    assert np.max(X[1:, 6] + dX[1:, 6]) == pytest.approx(0.05, abs=1e-7)  # the limit is active
    assert np.abs(dU - dU_all).max() < 1e-6 * (1 + np.abs(dU_all).max())
    assert np.abs(dX - dX_all).max() < 1e-6 * (1 + np.abs(dX_all).max())


def test_cli_compare_json_has_one_entry_per_controller_on_the_same_scenario(tmp_path):
    exe = Path(sys.executable).parent / "uvms-opt"
    r = subprocess.run([str(exe), "compare", "--duration", "2", "--json", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert set(s) == {"fbl", "mpc"}
    for c, v in s.items():
        assert v["controller"] == c and v["status"] == "finished"
        for k in ("rms_end_effector_error_m", "thrust_saturation_fraction", "thruster_energy_J", "real_time_factor",
                  "solver_step_ms_median", "solver_step_ms_p95", "solver_step_ms_max", "failed_steps"):
            assert k in v, (c, k)
        assert (tmp_path / f"{c}.mcap").exists()
    # the same scenario: current, duration and seed-driven disturbances identical
    assert s["fbl"]["current_ned_m_s"] == s["mpc"]["current_ned_m_s"]
    assert s["fbl"]["simulated_s"] == s["mpc"]["simulated_s"] == 2.0
    r = subprocess.run([str(exe), "compare", "--controllers", "fbl", "pid"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "pid" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow
def test_converged_sqp_and_ipopt_reach_the_same_optimum(problem):
    """Converged mode on one OCP (away from the reference, N = 5, the damping's |v| smoothed
    as the NLP path does): the Gauss-Newton SQP with the condensed QP against ipopt with the
    exact Hessian on CasADi's NLP of the same transcription.  The smoothed model's stage
    functions run in CasADi's virtual machine (their C code, compiled for this test alone, took
    20 s; the same functions, evaluated to rounding, for a comparison at 1e-7)."""
    from uvms_opt.control.mpc.nlp import NLP_ABS_EPS

    sc = problem.scenario
    x0 = np.r_[sc.initial_eta, sc.initial_q, np.zeros(10)]
    x0[0] += 0.05
    x0[6] += 0.05
    out = {}
    for solver in ("sqp", "ipopt"):
        c = controller(problem, horizon=5, mode="converged", solver=solver, tolerance=1e-10, max_iterations=200)
        c = MPCController(problem, problem.model.smoothed(NLP_ABS_EPS), c.s, c.dt, c.preview, current=sc.current,
                          compile=False)
        u0 = c.solve(1.0, x0).copy()
        assert not c.stats.failed[-1]
        out[solver] = (u0, c.stats.cost[-1], c.U.copy())
    (u_s, J_s, U_s), (u_i, J_i, U_i) = out["sqp"], out["ipopt"]
    assert J_s == pytest.approx(J_i, rel=1e-7)
    assert np.abs(U_s - U_i).max() < 1e-4 * np.abs(U_i).max()
    assert np.array_equal(u_s, U_s[0]) and np.array_equal(u_i, U_i[0])


def test_mpc_keeps_out_of_a_plan_keep_out_sphere_that_fbl_goes_through(problem, tmp_path):
    """A keep-out sphere of the [plan] on the waypoints' first leg: FBL (which knows no bounds)
    passes through it; the MPC's linearised keep-out rows hold the vehicle (a sphere of
    vehicle_radius) outside, to the discretisation between its 0.05 s knots."""
    from uvms_opt.config.plan import KeepOut
    from uvms_opt.results.reader import read_run

    c = np.array([1.0, 0.0, 0.25])
    p = dc.replace(problem, plan=dc.replace(problem.plan, keep_out=(KeepOut(c, 0.15),)))
    need = 0.15 + p.plan.vehicle_radius
    dist = {}
    for ctrl in ("fbl", "mpc"):
        s = simulate(p, controller=ctrl, duration=5.0, out=tmp_path / f"{ctrl}.mcap")
        assert s["status"] == "finished"
        eta = read_run(tmp_path / f"{ctrl}.mcap").topic("/state")["eta"]
        dist[ctrl] = np.linalg.norm(eta[:, :3] - c, axis=1).min()
    assert dist["fbl"] < 0.1
    assert dist["mpc"] > need - 2e-3, dist


def test_disturbance_observer_recovers_a_constant_body_wrench(problem):
    """Plant = model except a constant body wrench sigma_c (the paper's disturbance): the
    observer's estimate converges to it, and the joints' estimate to zero."""
    sigma = np.array([5.0, -3.0, 2.0, 0.5, -0.4, 0.3])
    p = ideal(problem)
    p = dc.replace(p, scenario=dc.replace(p.scenario, sigma_c=sigma))
    sc = p.scenario
    ctrl = controller(p)
    sim = Simulator(p.model, ctrl.dt, sc.substeps, current=lambda t: np.asarray(sc.current), sigma_c=sigma, seed=0)
    state = sim.reset(sc.initial_eta, sc.initial_q)
    for k in range(6000):
        cmd = ctrl.step(k * ctrl.dt, state)
        state = sim.step(np.r_[ctrl.Bmat @ cmd.thrust, cmd.joint_torque])
    assert np.abs(ctrl.d_hat[:6] - sigma).max() < 0.02 * np.abs(sigma).max(), ctrl.d_hat
    assert np.abs(ctrl.d_hat[6:]).max() < 0.02


@pytest.mark.slow  # 6 s: two 8 s closed-loop MPC runs
def test_disturbance_observer_removes_the_offset_under_model_mismatch(problem):
    """The default scenario (current, +20 % added mass, -20 % damping, vortex lift, sigma_c):
    with the observer (integral action) the vehicle's RMS position and attitude errors are
    less than half of those without (measured 0.23 mm vs 1.45 mm over 20 s)."""
    runs = {g: simulate(dc.replace(problem, mpc=dc.replace(problem.mpc, observer_gain=g)), controller="mpc",
                        duration=8.0) for g in (0.0, 0.3)}
    off, on = runs[0.0], runs[0.3]
    assert on["rms_position_error_m"] < 0.5 * off["rms_position_error_m"], (on, off)
    assert on["rms_attitude_error_rad"] < 0.5 * off["rms_attitude_error_rad"]
    assert on["rms_end_effector_error_m"] <= off["rms_end_effector_error_m"]


def _box_distance(p, c, h):
    """Euclidean distance from points p (k, 3) to the box c +- h (0 inside)."""
    return np.linalg.norm(np.maximum(np.abs(p - c) - h, 0.0), axis=1)


def test_box_keep_out_measure_contains_the_grown_box(problem):
    """The smooth box constraint: every point of the box grown by the point's radius has
    measure <= 1 (the corners exactly 1), so measure >= 1 implies clearance; a point 16 %
    beyond a grown face has measure >= 1 (at most 15 % conservative)."""
    import casadi as ca

    from uvms_opt.config.plan import KeepOutBox
    from uvms_opt.ocp.constraints import PathConstraints

    box = KeepOutBox(np.array([1.0, -0.5, 2.0]), np.array([0.3, 0.2, 0.1]))
    pc = PathConstraints(problem, problem.model, dc.replace(problem.plan, keep_out_box=(box,)))
    x = ca.SX.sym("x", 12 + 2 * problem.n_joints)
    f = ca.Function("m", [x], [pc.box_measure(x, box)[0]])  # the vehicle's point (radius vehicle_radius)
    r = problem.plan.vehicle_radius
    grown = box.half_size + r
    rng = np.random.default_rng(4)

    def at(p):
        return float(f(np.r_[p, np.zeros(3), np.zeros(problem.n_joints), np.zeros(6 + problem.n_joints)]))

    for _ in range(200):
        assert at(box.center + rng.uniform(-1, 1, 3) * grown) <= 1.0 + 1e-12
    for s in np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T:
        assert at(box.center + s * grown) == pytest.approx(1.0, rel=1e-12)
    for i in range(3):
        e = np.zeros(3)
        e[i] = 1.16 * grown[i]
        assert at(box.center + e) >= 1.0 and at(box.center - e) >= 1.0


def test_mpc_keeps_the_vehicle_out_of_a_plan_keep_out_box(problem, tmp_path):
    from uvms_opt.config.plan import KeepOutBox
    from uvms_opt.results.reader import read_run

    c, h = np.array([1.0, 0.0, 0.25]), np.array([0.1, 0.3, 0.1])
    p = dc.replace(problem, plan=dc.replace(problem.plan, keep_out_box=(KeepOutBox(c, h),)))
    r = p.plan.vehicle_radius
    dist = {}
    for ctrl in ("fbl", "mpc"):
        simulate(p, controller=ctrl, duration=5.0, out=tmp_path / f"{ctrl}.mcap")
        eta = read_run(tmp_path / f"{ctrl}.mcap").topic("/state")["eta"]
        dist[ctrl] = _box_distance(eta[:, :3], c, h).min()
    assert dist["fbl"] == 0.0  # FBL drives through the box
    assert dist["mpc"] > r - 2e-3, dist


def test_nlp_duals_shift_one_stage(problem):
    """The NLP path's multipliers warm start: each stage's gap, control-bound and state-bound
    rows take the next stage's values; the start constraint and the last stage keep theirs."""
    from uvms_opt.control.mpc.nlp import NLPSolver

    c = controller(problem, horizon=4, mode="converged", solver="ipopt")
    nlp = NLPSolver(c.tracking_ocp(), c.lb_u, c.ub_u)
    ng = nlp.opti.ng
    lam = np.arange(ng, dtype=float)
    out = nlp.shift_duals(lam)
    b = nlp.blocks
    for k in range(len(b) - 1):
        assert np.array_equal(out[b[k][0]], lam[b[k + 1][0]])  # gaps
        assert np.array_equal(out[b[k][1]], lam[b[k + 1][1]])  # control bounds
        if k > 0:
            assert np.array_equal(out[b[k][2]], lam[b[k + 1][2]])  # state bounds
    assert np.array_equal(out[b[-1][2]], lam[nlp.final_state_rows])
    assert np.array_equal(out[b[-1][0]], lam[b[-1][0]]) and np.array_equal(out[b[-1][1]], lam[b[-1][1]])
    rows = np.concatenate([np.r_[g, u, s] for g, u, s in b] + [nlp.final_state_rows])
    start = np.setdiff1d(np.arange(ng), rows)
    assert len(start) == c.nx and np.array_equal(out[start], lam[start])  # x0 == measured


def test_mpc_run_file_has_one_message_per_solve(problem, tmp_path, monkeypatch):
    from uvms_opt.results.reader import read_run

    real = MPCController.solve
    calls = {"n": 0}

    def flaky(self, t, x0):
        calls["n"] += 1
        if calls["n"] == 5:
            fail_next_qp(self)
        return real(self, t, x0)

    monkeypatch.setattr(MPCController, "solve", flaky)
    s = simulate(problem, controller="mpc", duration=1.0, out=tmp_path / "m.mcap")
    m = read_run(tmp_path / "m.mcap").topic("/mpc")
    assert len(m["solve_ms"]) == s["solver_steps"] == 20
    assert np.median(m["solve_ms"]) == pytest.approx(s["solver_step_ms_median"], rel=1e-9)
    assert m["failed"].sum() == s["failed_steps"] == 1 and m["failed"][4] == 1.0
    assert m["disturbance"].shape == (20, problem.model.nv) and np.all(np.isfinite(m["disturbance"]))
    assert np.allclose(np.diff(m.t), 1.0 / problem.mpc.rate)


def test_report_of_an_mpc_run_plots_its_solves(problem, tmp_path):
    from uvms_opt.results.reader import read_run
    from uvms_opt.results.report import load_result, report

    simulate(problem, controller="mpc", duration=1.0, out=tmp_path / "m.mcap")
    simulate(problem, controller="fbl", duration=1.0, out=tmp_path / "f.mcap")
    r = load_result(tmp_path / "m.mcap")
    m = read_run(tmp_path / "m.mcap").topic("/mpc")
    assert np.array_equal(r.solves[0], m.t) and np.array_equal(r.solves[1], m["solve_ms"])
    assert load_result(tmp_path / "f.mcap").solves is None
    files = [p.name for p in report([tmp_path / "f.mcap", tmp_path / "m.mcap"], tmp_path / "rep")]
    assert "timing.png" in files
