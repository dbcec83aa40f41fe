"""Guards written from the mutation run of ``uvms_opt/control/allocation.py`` (README,
"Mutation testing"): the paths and fields that every other allocation test let through --
the fallbacks when the QP solver gives up, the joint torques and the saturation flag off the
compiled shortcut, the fields of the shortcut and no-thruster results, the configuration's
validation and its messages.  Expected thrusts are the unconstrained optimum
``(B'WB + eps I)^-1 B'W tau`` written out here from the allocator's public matrices.
"""
from __future__ import annotations

import sys
import types

import numpy as np
import pytest
import qpsolvers

import uvms_opt
from uvms_opt.control.allocation import SOLVERS, AllocationError, Allocator, QPSettings, default_weights

pytestmark = pytest.mark.filterwarnings("ignore:The default value of raise_error:PendingDeprecationWarning")

SMALL = np.array([8.0, -5.0, 3.0, 0.4, -0.3, 0.6])  # well inside the thrust bounds
LARGE = np.array([150.0, -150.0, 100.0, 30.0, -20.0, 40.0])  # saturates several thrusters


@pytest.fixture(scope="module")
def problem():
    return uvms_opt.load_problem("bluerov2_heavy_alpha5")


def _unconstrained(alloc, tau, active=None):
    """(n,) the weighted least-squares optimum on the ``active`` thrusters (0 elsewhere)."""
    cols = np.arange(alloc.n_thrusters) if active is None else np.asarray(active)
    B, w = alloc.configuration_matrix[:, cols], alloc.weights
    H = B.T @ (w[:, None] * B) + alloc.regularization * np.eye(len(cols))
    f = np.zeros(alloc.n_thrusters)
    f[cols] = np.linalg.solve(H, B.T @ (w * tau))
    return f


def _max_torque(problem):
    return np.array([lk.joint.max_torque for lk in problem.manipulator.links])


# ---------------------------------------------------------------------- results and their fields
def test_shortcut_result_fields(problem):
    """A request inside the bounds: the compiled shortcut's exact optimum, labelled as such."""
    alloc = Allocator(problem, "daqp")
    a = alloc.allocate(SMALL)
    assert (a.status, a.solver_status, a.iterations, a.saturated) == ("solved", "unconstrained", 0, False)
    assert 0.0 <= a.solve_time_s < 1.0
    np.testing.assert_allclose(a.thrust, _unconstrained(alloc, SMALL), rtol=1e-9, atol=1e-12)


def test_shortcut_with_a_failed_thruster_and_joint_torques(problem):
    """With a thruster failed (no compiled shortcut) the Python shortcut gives the optimum of
    the others; the joint torques are clipped to their limits off the compiled path too, a
    torque exactly at its limit is not a saturation, one beyond it is."""
    alloc = Allocator(problem, "daqp", failed=[3])
    mt = _max_torque(problem)
    a = alloc.allocate(SMALL, mt.copy())
    assert (a.status, a.solver_status, a.iterations, a.saturated) == ("solved", "unconstrained", 0, False)
    np.testing.assert_allclose(a.thrust, _unconstrained(alloc, SMALL, alloc.active), rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(a.joint_torque, mt)
    b = alloc.allocate(SMALL, [20.0, -20.0, 1.0, -0.3])
    np.testing.assert_array_equal(b.joint_torque, [9.0, -9.0, 1.0, -0.3])
    assert b.saturated is True
    c = alloc.allocate(SMALL)
    assert c.joint_torque.shape == (4,) and np.all(c.joint_torque == 0) and c.saturated is False


def test_qp_path_joint_torques(problem):
    """A saturated request (the QP path): joint torques clipped, the saturation flag set by
    the thrusts and by the torques; without torques, zeros."""
    alloc = Allocator(problem, "daqp")
    a = alloc.allocate(LARGE, [20.0, -20.0, 1.0, -0.3])
    assert a.status == "solved" and a.solver_status != "unconstrained" and a.saturated is True
    np.testing.assert_array_equal(a.joint_torque, [9.0, -9.0, 1.0, -0.3])
    b = alloc.allocate(LARGE)
    assert b.joint_torque.shape == (4,) and np.all(b.joint_torque == 0)
    assert isinstance(b.solver_status, str) and b.solver_status


def test_no_thrusters_result_fields(problem):
    a = Allocator(problem, "daqp", failed=range(8)).allocate(SMALL)
    assert (a.status, a.solver_status, a.iterations, a.saturated) == ("no_thrusters", "no_thrusters", 0, False)


@pytest.mark.parametrize("side", ["upper", "lower"])
def test_optimum_a_hair_beyond_a_bound_is_not_taken_by_the_shortcut(problem, side):
    """Unconstrained optima within +-3e-9 N of a thrust bound (the 1e-9 N saturation
    tolerance and the rounding of the optimum are of that size): the shortcut never returns
    one beyond the bound, the thrusts stay within their bounds exactly."""
    alloc = Allocator(problem, "daqp")
    f = _unconstrained(alloc, SMALL)
    i = int(np.argmax(np.abs(f)))
    bound = alloc.max_thrust[i] if (side == "upper") == (f[i] > 0) else alloc.min_thrust[i]
    for d in np.linspace(-3e-9, 3e-9, 61):
        tau = SMALL * ((bound + np.sign(bound) * d) / f[i])  # the optimum is linear in tau
        a = alloc.allocate(tau)
        assert np.all(a.thrust <= alloc.max_thrust) and np.all(a.thrust >= alloc.min_thrust), d


# ---------------------------------------------------------------------- when the QP solver gives up
def test_unusable_solver_answer_falls_back_to_the_clipped_unconstrained_optimum(problem):
    """qpsolvers' daqp stopped after one iteration returns no point, and one polishing step
    cannot certify: status "failed", the thrusts the clipped unconstrained optimum."""
    alloc = Allocator(problem, "qpsolvers", qpsolvers_backend="daqp",
                      settings=QPSettings(max_iter=1, polish_max_iter=1, unconstrained_shortcut=False))
    a = alloc.allocate(LARGE)
    assert a.status == "failed" and not a.success
    expected = np.minimum(np.maximum(_unconstrained(alloc, LARGE), alloc.min_thrust), alloc.max_thrust)
    np.testing.assert_allclose(a.thrust, expected, rtol=1e-8, atol=1e-9)  # H has a condition number ~1e6


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_unconverged_solver_answer_is_clipped_and_called_inaccurate(problem, solver):
    alloc = Allocator(problem, solver, settings=QPSettings(max_iter=1, polish_max_iter=1, unconstrained_shortcut=False))
    a = alloc.allocate(LARGE)
    assert a.status == "inaccurate"
    assert np.all(a.thrust <= alloc.max_thrust) and np.all(a.thrust >= alloc.min_thrust)


@pytest.mark.parametrize("backend", [b for b in ("proxqp", "osqp") if b in qpsolvers.available_solvers])
def test_qpsolvers_runs_the_backend_asked_for(problem, backend):
    """proxqp and osqp report their iterations through qpsolvers (daqp, the default, does not)."""
    a = Allocator(problem, "qpsolvers", qpsolvers_backend=backend,
                  settings=QPSettings(unconstrained_shortcut=False)).allocate(LARGE)
    assert a.status == "solved" and a.iterations >= 1


# ---------------------------------------------------------------------- configuration
def test_custom_weights_are_accepted_and_used(problem):
    """Weights below 1 and a zero weight are valid; the optimum is the one they weight."""
    w = [1.0, 2.0, 0.5, 0.0, 4.0, 0.25]
    alloc = Allocator(problem, "daqp", weights=w)
    np.testing.assert_array_equal(alloc.weights, w)
    np.testing.assert_allclose(alloc.allocate(SMALL).thrust, _unconstrained(alloc, SMALL), rtol=1e-9, atol=1e-12)


def test_default_weights_by_hand():
    """1 for forces, 1/L^2 for moments with L the largest thruster distance from CO; L = 1 m
    when every thruster sits at CO."""
    t = [types.SimpleNamespace(position=p) for p in ([0.3, 0.4, 0.0], [0.0, 0.0, -1.2])]
    np.testing.assert_allclose(default_weights(t), [1, 1, 1, 1 / 1.44, 1 / 1.44, 1 / 1.44], rtol=1e-15)
    at_co = [types.SimpleNamespace(position=[0.0, 0.0, 0.0])] * 2
    np.testing.assert_array_equal(default_weights(at_co), np.ones(6))


@pytest.mark.parametrize("kwargs", [{"eps_abs": True}, {"eps_rel": "0.1"}, {"max_iter": True},
                                    {"polish_max_iter": True}, {"max_iter": 2.0}])
def test_bad_qp_settings(kwargs):
    with pytest.raises(AllocationError, match=next(iter(kwargs))):
        QPSettings(**kwargs)


def test_one_iteration_is_a_valid_setting():
    s = QPSettings(max_iter=1, polish_max_iter=1)
    assert (s.max_iter, s.polish_max_iter) == (1, 1)


@pytest.mark.parametrize("reg", [True, np.inf, np.nan, "1e-6"])
def test_bad_regularization(problem, reg):
    with pytest.raises(AllocationError, match="regularization must be a finite number > 0"):
        Allocator(problem, "daqp", regularization=reg)


def test_choices_are_listed_one_line(problem):
    with pytest.raises(AllocationError) as e:
        Allocator(problem, "gurobi")
    assert ", ".join(map(repr, SOLVERS)) in str(e.value)
    with pytest.raises(AllocationError) as e:
        Allocator(problem, "qpsolvers", qpsolvers_backend="nosuchsolver")
    assert ", ".join(map(repr, qpsolvers.available_solvers)) in str(e.value)


@pytest.mark.parametrize("solver, module", [("qpsolvers", "qpsolvers"), ("daqp", "daqp")])
def test_a_missing_solver_package_is_named(problem, monkeypatch, solver, module):
    monkeypatch.setitem(sys.modules, module, None)  # import fails as if not installed
    with pytest.raises(AllocationError) as e:
        Allocator(problem, solver)
    assert str(e.value) == f"solver {solver!r} needs the {module} package (pip install {module})"


def test_bad_request_messages(problem):
    alloc = Allocator(problem, "daqp")
    with pytest.raises(AllocationError, match=r"^tau_r must be finite \(no nan or inf\)$"):
        alloc.allocate(np.array([0.0, 0.0, np.inf, 0.0, 0.0, 0.0]))  # the hot path: a float64 array
    with pytest.raises(AllocationError, match=r"^tau_r must be 6 numbers, got list$"):
        alloc.allocate(["x"] * 6)


def test_repr(problem):
    expected = "Allocator('bluerov2_heavy_alpha5', solver='daqp', thrusters=8/8, failed=[])"
    assert repr(Allocator(problem, "daqp")) == expected
    a = Allocator(problem, "qpsolvers", qpsolvers_backend="osqp", failed=[2])
    assert repr(a) == "Allocator('bluerov2_heavy_alpha5', solver='qpsolvers'/osqp, thrusters=7/8, failed=[2])"
