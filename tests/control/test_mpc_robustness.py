"""The MPC on the keep-out box of ``test_mpc.py`` under perturbed problems, and the two
mechanisms that keep it from running away: the softened QP (``control/mpc/state_qp.py``) and
the step acceptance with its adaptive damping (``control/mpc/acceptance.py``).

The scenario is ``problems/campaigns/keep_out_box_robustness.toml`` (the default problem, a
box across its first leg, 5 s): the audit's 0.1 % changes that flipped it (vehicle mass
x 1.001: the box reached; link axial added mass 10 % -> 10.01 %: a divergence), and corners of
the campaign's +-5 % ranges (plant added mass, damping, current; masses of the whole problem).
"""
from __future__ import annotations

import dataclasses as dc

import numpy as np
import pytest
from conftest import PROBLEMS_DIR

import uvms_opt
from uvms_opt.control.mpc import MPCController, acceptance
from uvms_opt.control.mpc.state_qp import hard_qp, softened_qp
from uvms_opt.control.qp import dense_qp
from uvms_opt.control.references import ReferenceTable, WaypointReference
from uvms_opt.dynamics import hydro
from uvms_opt.results.reader import read_run
from uvms_opt.sim.closed_loop import simulate
from uvms_opt.sweep.runner import apply_sample, keep_out_penetration

CAMPAIGN = PROBLEMS_DIR / "campaigns" / "keep_out_box_robustness.toml"
#: m, the keep-out tolerance of test_mpc.py (the vehicle sphere may graze the box by 2 mm)
HOLD = 2e-3


@pytest.fixture(scope="module")
def keep_out():
    return uvms_opt.load_problem(CAMPAIGN)


def sample(problem, **inputs) -> dict:
    """A campaign sample at the scenario's own values, with ``inputs`` changed."""
    sc = problem.scenario
    s = {"index": 0, "seed": sc.seed, "duration_s": sc.duration,
         "current_speed_m_s": float(np.hypot(*sc.current[:2])), "current_direction_rad": 0.0,
         "added_mass_scale": 1.0 + sc.added_mass_error, "damping_scale": 1.0 + sc.damping_error,
         "payload_mass_kg": 0.0, "payload_volume_m3": 0.0, "failed_thrusters": [], "failure_times_s": []}
    s.update(inputs)
    return s


def run(problem, tmp_path, new_model: bool = False, **inputs) -> tuple[dict, float]:
    """The MPC's summary and :func:`keep_out_penetration` (m) of one run of the sample.

    The plant runs in CasADi's virtual machine, as the campaign's sweep runs it (``[sweep]
    compile = false``: the plant differs from sample to sample; 0.3 s more per 5 s run than its
    C code, which takes 5 s to compile).  ``new_model``: the controller's model is one the test
    changed (mass or added mass), whose C code would be compiled for this one run (about 20 s
    of compiler against 2 s more in the virtual machine), so its stage functions run there too:
    the same functions as their C code, the same run to rounding (measured on the nominal run:
    the penetrations agree to 4e-12 m)."""
    out = tmp_path / "run.mcap"
    s = simulate(apply_sample(problem, sample(problem, **inputs)), controller="mpc", out=out,
                 compile=not new_model, compile_plant=False)
    st = read_run(out).topic("/state")
    return s, keep_out_penetration(problem, st["eta"], st["q"])


def scaled_masses(problem, k: float):
    """The problem with the vehicle's and every link's mass and inertia times ``k`` (controller
    and plant alike, as the audit's change of the file)."""
    v = dc.replace(problem.vehicle, mass=k * problem.vehicle.mass, inertia=k * np.asarray(problem.vehicle.inertia))
    links = tuple(dc.replace(lk, mass=k * lk.mass, inertia=k * np.asarray(lk.inertia))
                  for lk in problem.manipulator.links)
    return dc.replace(problem, vehicle=v, manipulator=dc.replace(problem.manipulator, links=links))


def assert_holds(s, depth):
    assert s["status"] == "finished"
    assert s["failed_steps"] == 0, s["failed_steps"]
    assert depth < HOLD, depth


@pytest.mark.slow  # three 5 s MPC runs (~5 s each), two on changed models (interpreted: ~2 s more each)
def test_the_audits_tiny_changes_neither_diverge_nor_reach_the_box(keep_out, tmp_path, monkeypatch):
    """Before the step acceptance these flipped the run: vehicle mass x 1.001 ended 0.326 m from
    the box (0.348 m needed), axial added mass 10.01 % diverged at 3.684 s (qdot[0] = 50 rad/s).
    Now each holds the box and stays within 1 mm of the nominal run's clearance."""
    s, nominal = run(keep_out, tmp_path)
    assert_holds(s, nominal)
    heavier = dc.replace(keep_out, vehicle=dc.replace(keep_out.vehicle, mass=1.001 * keep_out.vehicle.mass))
    s, depth = run(heavier, tmp_path, new_model=True)
    assert_holds(s, depth)
    assert abs(depth - nominal) < 1e-3, (depth, nominal)
    real = hydro.cylinder_added_mass

    def axial_10_01(link_mass, rho, radius, length):
        Ma = real(link_mass, rho, radius, length)
        Ma[0, 0] = 0.1001 * link_mass
        return Ma

    monkeypatch.setattr(hydro, "cylinder_added_mass", axial_10_01)
    s, depth = run(dc.replace(keep_out), tmp_path, new_model=True)  # a new Problem: its model is built with the change
    assert_holds(s, depth)
    assert abs(depth - nominal) < 1e-3, (depth, nominal)


@pytest.mark.slow  # four 5 s MPC runs (~5 s each), two on changed models (interpreted: ~2 s more each)
@pytest.mark.parametrize("case", ["plant+5%", "plant-5%", "masses+5%", "masses-5%"])
def test_the_campaigns_corners_hold_the_keep_out_box(keep_out, tmp_path, case):
    """Corners of the +-5 % campaign: the plant's added mass, damping and current speed all up
    (or all down) 5 % with the heading 0.05 rad off, and every mass and inertia of the problem
    5 % up or down."""
    sc = keep_out.scenario
    sign = 1.0 if case.endswith("+5%") else -1.0
    if case.startswith("plant"):
        s, depth = run(keep_out, tmp_path, added_mass_scale=(1 + sc.added_mass_error) * (1 + 0.05 * sign),
                       damping_scale=(1 + sc.damping_error) * (1 - 0.05 * sign),
                       current_speed_m_s=0.2 * (1 + 0.05 * sign), current_direction_rad=0.05 * sign)
    else:
        s, depth = run(scaled_masses(keep_out, 1 + 0.05 * sign), tmp_path, new_model=True)
    assert_holds(s, depth)


# --------------------------------------------------------------------------- the mechanisms
def _daqp(H, g, A, lb, ub, lbA, ubA):
    return dense_qp("daqp", H, g, A, lb, ub, lbA, ubA, iter_limit=2000, eps_abs=1e-9)


def test_an_infeasible_qp_gives_the_least_violating_step_and_a_feasible_one_its_own():
    """Two rows that contradict each other (z_0 + z_1 <= -1 and >= 1): the hard QP fails, the
    softened one splits the violation between them at the least total (1 + 1... = 2 units
    over the pair), inside the variables' box; on a feasible QP the softened step is the hard
    step (the penalty is exact)."""
    H, g = np.diag([2.0, 1.0]), np.array([-1.0, 0.5])
    lb, ub = -np.ones(2), np.ones(2)
    A = np.array([[1.0, 1.0], [1.0, 1.0], [1.0, -1.0]])
    lbA, ubA = np.array([-1e20, 1.0, -0.2]), np.array([-1.0, 1e20, 0.2])
    unit = np.array([1.0, 1.0, 0.5])
    z, _ = hard_qp(_daqp, H, g, A, lb, ub, lbA, ubA, 0.5, 1e-9)
    assert z is None
    z, _, slack = softened_qp(_daqp, H, g, A, lb, ub, lbA, ubA, unit, 0.5, 1e-9, 1e20)
    assert z is not None and np.all(np.abs(z) <= 1 + 1e-9)
    v = A @ z
    assert (v[0] + 1) + (1 - v[1]) == pytest.approx(2.0, abs=1e-6)  # total violation: the least possible
    assert -0.2 - 1e-9 <= v[2] <= 0.2 + 1e-9  # the satisfiable row still holds
    assert 0 < slack <= 2.0 + 1e-6
    feasible = (np.array([-1e20, -1e20, -0.2]), np.array([0.3, 1e20, 0.2]))
    z_hard, _ = hard_qp(_daqp, H, g, A, lb, ub, *feasible, 0.5, 1e-9)
    z_soft, _, slack = softened_qp(_daqp, H, g, A, lb, ub, *feasible, unit, 0.5, 1e-9, 1e20)
    assert np.abs(z_soft - z_hard).max() < 1e-7 and slack < 1e-9


def _at_rest(p):
    """The MPC of problem ``p`` on its waypoint reference, and its start state at rest."""
    sc = p.scenario
    dt = 1.0 / sc.control_rate
    ref = WaypointReference(sc.initial_eta, sc.initial_q, sc.waypoints, p.reference, dt)
    ctrl = MPCController(p, p.model, p.mpc, dt, ReferenceTable.from_stepper(ref, 2000, dt), current=sc.current)
    return ctrl, np.r_[sc.initial_eta, sc.initial_q, np.zeros(6 + ctrl.n)]


def test_a_measured_state_past_a_bound_gives_a_bounded_softened_step(keep_out):
    """The vehicle measured 0.1 m above the plan's depth range (z = -1.1 m NED, at rest): the
    thrusters cannot bring it back within one 0.05 s interval, so the hard QP is infeasible
    (before: a failed solve, the stale previous controls applied).  The step is the softened
    QP's: finite, controls within their bounds, the first predicted depth past the bound by less
    than the measured one (the recorded slack), and back inside the range later in the horizon."""
    p = keep_out
    ctrl, x0 = _at_rest(p)
    top = p.plan.depth[0]
    x0[2] = top - 0.1
    ctrl.solve(0.0, x0)
    assert not ctrl.stats.failed[-1] and ctrl.stats.softened[-1]
    assert np.all(np.isfinite(ctrl.U)) and np.all(ctrl.U >= ctrl.lb_u - 1e-9) and np.all(ctrl.U <= ctrl.ub_u + 1e-9)
    assert 0 < ctrl.stats.slack[-1] < 0.1  # the QP's x_1 is past the bound, but less than x_0 is
    assert 0 < top - ctrl.X[1, 2] <= 0.1  # the iterate (after the line search) too
    assert ctrl.X[-1, 2] >= top  # and pushed back down within the horizon


def test_a_step_that_opens_the_gaps_is_shortened_and_raises_the_damping(keep_out):
    """From a trajectory consistent with the model (no gaps), a step that changes the controls
    without the states opens the multiple-shooting gaps and is cut back by the line search; the
    first real-time iteration from rest is taken whole.  The damping rises after a short step and falls back to 0 after
    full ones."""
    p = keep_out
    ctrl, x0 = _at_rest(p)
    ctrl.solve(0.0, x0)
    U = ctrl.U.copy()
    X = ctrl.rollout(x0, U)
    dU = 0.5 * (ctrl.ub_u - ctrl.lb_u) * np.random.default_rng(3).uniform(-1, 1, U.shape)
    assert acceptance.accept_step(ctrl._merit, X, U, np.zeros_like(X), dU, x0) < 1.0
    assert ctrl.stats.step_size == [1.0]  # the first real-time iteration from rest: the full step
    d = acceptance.Damping()
    d.update(0.25)
    assert d.weight == acceptance.DAMPING_MIN
    d.update(0.125)
    assert d.weight == acceptance.DAMPING_MIN * acceptance.DAMPING_UP
    d.update(1.0)
    d.update(1.0)
    assert d.weight == 0.0
