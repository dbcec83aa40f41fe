"""Guards written against the surviving mutants of ``mutmut`` on the references and the
feedback linearisation (README, "Mutation testing"): the references against hand-computed
values and scipy's spline, the law's outputs against their definitions."""
from __future__ import annotations

import numpy as np
import pytest

from uvms_opt.control.fbl import FeedbackLinearization
from uvms_opt.control.references import WaypointReference
from uvms_opt.control.types import Reference

INF = float("inf")



# --------------------------------------------------------------------------- references
def _limits(n, v=1.0, a=1.0, j=10.0):
    from uvms_opt.config.scenario import ReferenceLimits

    return ReferenceLimits(np.full(n, v), np.full(n, a), np.full(n, j))


def _poses_until_finished(ref, steps=500):
    """``[eta, q]`` of each step of ``ref`` until it is finished (at most ``steps``)."""
    P = []
    for _ in range(steps):
        r = ref.step()
        P.append(np.r_[r.eta, r.q])
        if ref.finished:
            break
    return P


def test_waypoint_reference_holds_each_waypoint_for_its_hold_time():
    """dt = 10 ms, hold 50 ms: the reference sits on the first waypoint for the step that
    reaches it and five more, then moves on and finishes on the second, at rest."""
    from uvms_opt.config.scenario import Waypoint

    w0 = Waypoint(np.full(6, 0.01), np.full(1, 0.01), hold=0.05)
    w1 = Waypoint(np.zeros(6), np.array([-0.02]))
    ref = WaypointReference(np.zeros(6), np.zeros(1), [w0, w1], _limits(7), 0.01)
    assert not ref.finished and ref.segment == 0
    P = _poses_until_finished(ref)
    P = np.array(P)
    on0 = np.abs(P - np.r_[w0.eta, w0.q]).max(axis=1) < 1e-9
    first = int(np.argmax(on0))
    assert on0.sum() == 6 and on0[first:first + 6].all()  # contiguous: 1 + hold / dt samples
    assert ref.finished and ref.segment == 2
    np.testing.assert_allclose(P[-1], np.r_[w1.eta, w1.q], atol=1e-9)
    # finished: the pose stays, the rates are zero
    r = ref.step()
    np.testing.assert_allclose(np.r_[r.eta, r.q], P[-1], atol=0)
    assert not np.any(r.eta_dot) and not np.any(r.qdot) and not np.any(r.eta_ddot) and not np.any(r.qddot)


def test_waypoint_reference_without_hold_goes_straight_on():
    from uvms_opt.config.scenario import Waypoint

    w0 = Waypoint(np.full(6, 0.01), np.full(1, 0.01))
    ref = WaypointReference(np.zeros(6), np.zeros(1), [w0, Waypoint(np.zeros(6), np.zeros(1))], _limits(7), 0.01)
    P = _poses_until_finished(ref)
    on0 = np.abs(np.array(P) - 0.01).max(axis=1) < 1e-9
    assert ref.finished and on0.sum() == 1


def test_waypoint_reference_without_waypoints_is_finished_at_its_start():
    ref = WaypointReference(np.arange(6.0), np.array([0.5, -0.5]), [], _limits(8), 0.01)
    assert ref.finished
    r = ref.step()
    np.testing.assert_array_equal(r.eta, np.arange(6.0))
    np.testing.assert_array_equal(r.q, [0.5, -0.5])
    assert r.eta.shape == (6,) and r.q.shape == (2,)
    assert not np.any(r.eta_dot) and not np.any(r.qddot)
    assert ref.current() is r  # the same object each time


def test_waypoint_reference_reports_a_failed_segment():
    from types import SimpleNamespace

    from ruckig import Result

    from uvms_opt.config.scenario import Waypoint
    from uvms_opt.errors import UVMSError

    ref = WaypointReference(np.zeros(6), np.zeros(1), [Waypoint(np.ones(6), np.ones(1))], _limits(7), 0.01)
    ref.otg = SimpleNamespace(update=lambda inp, out: Result.ErrorExecutionTimeCalculation)
    with pytest.raises(UVMSError, match=r"^reference: Ruckig cannot reach waypoint 0 within the \[reference\] "
                                        r"limits \(.*ErrorExecutionTimeCalculation.*\)$"):
        ref.step()


def _cubic(t):
    """Seven cubic polynomials (columns) with their first and second derivatives."""
    c = np.array([[1.0, -2.0, 0.5, 0.25], [0.0, 1.0, 0.0, -1.0], [2.0, 0.0, 3.0, 0.0], [-1.0, 0.5, 0.5, 0.5],
                  [0.3, 0.0, 0.0, 0.0], [0.0, 0.0, -2.0, 1.0], [1.0, 1.0, 1.0, 1.0]]).T  # rows: t^0..t^3
    p = c[0] + c[1] * t + c[2] * t**2 + c[3] * t**3
    v = c[1] + 2 * c[2] * t + 3 * c[3] * t**2
    a = 2 * c[2] + 6 * c[3] * t
    return p, v, a


def _plan_reference(dt=None):
    from uvms_opt.control.references import PlanReference

    T = np.array([0.5, 0.8, 1.7, 2.0])  # unequal intervals
    P, V = np.array([_cubic(t)[0] for t in T]), np.array([_cubic(t)[1] for t in T])
    return PlanReference(T, P, V, dt=dt), T, P, V


@pytest.mark.parametrize("t", [0.5, 0.6, 0.8, 1.0, 1.3, 1.69, 1.9, 1.999])
def test_plan_reference_reproduces_a_cubic_exactly(t):
    """Cubic Hermite interpolation through values and slopes of a cubic is the cubic itself."""
    ref, *_ = _plan_reference()
    r = ref(t)
    p, v, a = _cubic(t)
    np.testing.assert_allclose(np.r_[r.eta, r.q], p, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.r_[r.eta_dot, r.qdot], v, rtol=0, atol=1e-11)
    np.testing.assert_allclose(np.r_[r.eta_ddot, r.qddot], a, rtol=0, atol=1e-10)
    assert r.eta.shape == (6,) and r.q.shape == (1,)


def test_plan_reference_holds_its_ends():
    ref, T, P, V = _plan_reference()
    before, first = ref(0.0), ref(T[0])
    for x, y in zip(before.stacked(), first.stacked()):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_allclose(first.stacked()[1], V[0], atol=1e-12)  # the first knot's rate, not rest
    for t in (T[-1], T[-1] + 5.0):
        p, v, a = ref(t).stacked()
        np.testing.assert_allclose(p, P[-1], rtol=0, atol=1e-12)
        assert not np.any(v) and not np.any(a)  # at rest from the last knot on


def test_plan_reference_steps_at_its_period():
    ref, *_ = _plan_reference(dt=0.25)
    for k in range(10):
        got = ref.step().stacked()
        want = ref(k * 0.25).stacked()
        for x, y in zip(got, want):
            np.testing.assert_array_equal(x, y)
    bare, *_ = _plan_reference()
    with pytest.raises(ValueError, match=r"^PlanReference.step needs the period dt$"):
        bare.step()


def _table(K=4, n=7):
    from uvms_opt.control.references import ReferenceTable

    P = np.arange(K * n, dtype=float).reshape(K, n)
    return ReferenceTable(P, P + 100.0, P + 1000.0, 0.1), P


def test_reference_table_samples_the_nearest_row_and_rests_past_the_end():
    tab, P = _table()
    times = np.array([-0.2, 0.0, 0.04, 0.06, 0.149, 0.151, 0.3, 0.34, 0.36, 1.0])
    Ps, Vs, As = tab.sample(times)
    rows = [0, 0, 0, 1, 1, 2, 3, 3, 3, 3]
    np.testing.assert_array_equal(Ps, P[rows])
    past = np.array([False] * 7 + [False, True, True])  # 0.36 rounds to row 4, past the last (3)
    np.testing.assert_array_equal(Vs[~past], P[rows][~past] + 100.0)
    np.testing.assert_array_equal(As[~past], P[rows][~past] + 1000.0)
    assert not np.any(Vs[past]) and not np.any(As[past])
    # sampling leaves the table as it was
    np.testing.assert_array_equal(tab.V, P + 100.0)
    np.testing.assert_array_equal(tab.A, P + 1000.0)


def test_reference_table_steps_through_its_rows_then_rests():
    tab, P = _table()
    for k in range(4):
        p, v, a = tab.step().stacked()
        np.testing.assert_array_equal(p, P[k])
        np.testing.assert_array_equal(v, P[k] + 100.0)  # the last row keeps its rates
        np.testing.assert_array_equal(a, P[k] + 1000.0)
    for _ in range(2):
        r = tab.step()
        np.testing.assert_array_equal(r.stacked()[0], P[3])
        np.testing.assert_array_equal(r.eta, P[3, :6])
        np.testing.assert_array_equal(r.q, P[3, 6:])
        assert not np.any(r.stacked()[1]) and not np.any(r.stacked()[2])
        assert not np.any(r.eta_dot) and not np.any(r.qddot)
    np.testing.assert_array_equal(tab.V, P + 100.0)  # resting does not write into the table


def test_reference_table_from_a_stepper_holds_its_samples():
    from uvms_opt.control.references import ReferenceTable

    ref, *_ = _plan_reference(dt=0.2)
    tab = ReferenceTable.from_stepper(ref, 9, 0.2)
    assert tab.dt == 0.2 and tab.P.shape == (9, 7) and tab.V.shape == (9, 7) and tab.A.shape == (9, 7)
    fresh, *_ = _plan_reference()
    for k in range(9):
        p, v, a = fresh(0.2 * k).stacked()
        np.testing.assert_array_equal(tab.P[k], p)
        np.testing.assert_array_equal(tab.V[k], v)
        np.testing.assert_array_equal(tab.A[k], a)
    # a stepper that updates its buffers in place (the Ruckig filter): every row its own
    from uvms_opt.config.scenario import Waypoint

    wp = WaypointReference(np.zeros(6), np.zeros(1), [Waypoint(np.ones(6), np.ones(1))], _limits(7), 0.01)
    tab = ReferenceTable.from_stepper(wp, 50, 0.01)
    assert np.all(np.diff(tab.P[:, 0]) > 0)


# --------------------------------------------------------------------------- feedback linearisation
def _pose_rate(eta, nu):
    """``eta_dot = J_R(eta) nu`` written out (zyx Euler angles, scipy's rotation)."""
    from scipy.spatial.transform import Rotation

    phi, th = eta[3], eta[4]
    R = Rotation.from_euler("ZYX", [eta[5], eta[4], eta[3]]).as_matrix()
    T = np.array([[1, np.sin(phi) * np.tan(th), np.cos(phi) * np.tan(th)], [0, np.cos(phi), -np.sin(phi)],
                  [0, np.sin(phi) / np.cos(th), np.cos(phi) / np.cos(th)]])
    return np.r_[R @ nu[:3], T @ nu[3:]]


def _pose_acceleration(eta, nu, nu_dot, h=1e-6):
    """``eta_ddot = d/dt (J_R(eta) nu)`` by a central difference along the motion."""
    ed = _pose_rate(eta, nu)
    return (_pose_rate(eta + h * ed, nu + h * nu_dot) - _pose_rate(eta - h * ed, nu - h * nu_dot)) / (2 * h)


def _gains(n, base):
    """Gains that differ per DOF and per loop (a swapped gain shows)."""
    from uvms_opt.config.scenario import PIDGains

    k = np.arange(1.0, n + 1)
    return PIDGains(base * (1 + 0.1 * k), base * (0.5 + 0.05 * k), base * (0.3 + 0.02 * k))


def _fbl(name, kind, damping=0.0, current=None, compile=False):
    import uvms_opt
    from uvms_opt.config.scenario import ControllerSettings

    p = uvms_opt.load_problem(name)
    n = p.model.n_joints
    s = ControllerSettings(kind, _gains(6, 10.0), _gains(n, 40.0), _gains(n, 25.0), task_damping=damping)
    return p.model, FeedbackLinearization(p.model, s, 0.01, current=current, compile=compile)


def _designed_gains(n, kind):
    g1, g2 = _gains(6, 10.0), _gains(n, 40.0 if kind == "fbl" else 25.0)
    return np.r_[g1.kp, g2.kp], np.r_[g1.kd, g2.kd], np.r_[g1.ki, g2.ki]


def _state(n, rng):
    from types import SimpleNamespace

    return SimpleNamespace(eta=np.r_[rng.uniform(-1, 1, 3), rng.uniform(-0.4, 0.4, 3)],
                           nu=rng.uniform(-0.3, 0.3, 6), q=rng.uniform(-1, 1, n), qdot=rng.uniform(-0.3, 0.3, n))


@pytest.mark.parametrize("current", [None, np.array([0.3, -0.2, 0.1])])
def test_joint_law_makes_the_model_accelerate_as_designed(current):
    """The plant (the controller's model, its current) driven by tau accelerates as
    ``a = a_d - Kp e - Kd e_dot - Ki int e``, pose rows through ``eta_ddot``; the errors are
    ``[eta - eta_d (angles wrapped); q - q_d]`` and their rates; the integral is ``dt e``."""
    model, ctrl = _fbl("bluerov2_heavy_alpha5", "fbl", current=current)
    n = model.n_joints
    rng = np.random.default_rng(3)
    st = _state(n, rng)
    st.eta[5] = 3.1  # the reference's yaw is -3.1: the error is 6.2 - 2 pi, not 6.2
    ref = Reference(np.r_[st.eta[:5] + rng.uniform(-0.2, 0.2, 5), -3.1], rng.uniform(-0.3, 0.3, 6),
                    rng.uniform(-1, 1, 6), st.q + rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n),
                    rng.uniform(-1, 1, n))
    e_want = np.r_[st.eta[:5] - ref.eta[:5], 6.2 - 2 * np.pi, st.q - ref.q]
    ed_want = np.r_[_pose_rate(st.eta, st.nu) - ref.eta_dot, st.qdot - ref.qdot]
    cur = np.zeros(3) if current is None else current
    kp, kd, ki = _designed_gains(n, "fbl")
    for k in range(2):  # the second step has an integral term
        integ = ctrl.integral.copy()
        cmd = ctrl.step(0.0, st, ref)
        np.testing.assert_allclose(cmd.error, e_want, rtol=0, atol=1e-12)
        np.testing.assert_allclose(cmd.error_rate, ed_want, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ctrl.integral, (k + 1) * 0.01 * e_want, rtol=0, atol=1e-14)
        a = np.r_[ref.eta_ddot, ref.qddot] - kp * e_want - kd * ed_want - ki * integ
        zd = np.asarray(model.forward_dynamics(st.q, st.eta, np.r_[st.nu, st.qdot], cmd.tau, cur)).reshape(-1)
        np.testing.assert_allclose(zd[6:], a[6:], rtol=0, atol=1e-8)
        np.testing.assert_allclose(_pose_acceleration(st.eta, st.nu, zd[:6]), a[:6], rtol=0, atol=1e-6)
        assert 0.0 < cmd.compute_time_s < 1.0
    ctrl.reset()
    assert not np.any(ctrl.integral)


def test_task_law_errors_are_the_end_effector_pose_errors():
    model, ctrl = _fbl("bluerov2_heavy_alpha5", "fbl_task")
    n = model.n_joints
    rng = np.random.default_rng(5)
    st = _state(n, rng)
    st.nu[:] = 0.0
    st.qdot[:] = 0.0
    qd = st.q + np.array([0.1, -0.2, 0.15, 0.05])
    ref = Reference(st.eta.copy(), np.zeros(6), np.zeros(6), qd, np.zeros(n), np.zeros(n))
    cmd = ctrl.step(0.0, st, ref)
    pe, Re = (np.asarray(x) for x in model.end_effector_pose(st.q, st.eta))
    pd, Rd = (np.asarray(x) for x in model.end_effector_pose(qd, st.eta))
    E = Re @ Rd.T
    rot = 0.5 * np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
    want = np.asarray(model.task_selection()) @ np.r_[pe.reshape(-1) - pd.reshape(-1), rot]
    assert len(cmd.error) == 6 + n and len(ctrl.parameters) == 5  # kp, kd, ki, current, damping
    for got, want_gain in zip(ctrl.parameters[:3], _designed_gains(n, "fbl_task")):
        np.testing.assert_array_equal(got, want_gain)  # the task loop's gains, not the joints'
    np.testing.assert_allclose(cmd.error[:6], 0.0, atol=1e-14)
    np.testing.assert_allclose(cmd.error[6:], want, rtol=0, atol=1e-12)
    assert np.abs(want).max() > 0.01
    np.testing.assert_allclose(cmd.error_rate, 0.0, atol=1e-12)  # at rest on a reference at rest


def _commanded_acceleration(model, ctrl, st, ref):
    """``M^-1 (tau - n)`` of the law's force (no current)."""
    ctrl.reset()
    tau = ctrl.step(0.0, st, ref).tau
    z = np.r_[st.nu, st.qdot]
    n = np.asarray(model.inverse_dynamics(st.q, st.eta, z, np.zeros(len(z)), np.zeros(3))).reshape(-1)
    return np.linalg.solve(np.asarray(model.mass_matrix(st.q)), tau - n)


def test_task_law_damping_is_tikhonov_with_lambda_squared():
    """``zeta_dot = (J^T J + lam^2 I)^-1 J^T b``: its norm falls as lam grows, for large lam it
    is ``J^T b / lam^2`` (doubling lam quarters it) and points with the exact solution
    ``J^-1 b`` (their inner product is ``|b|^2 / lam^2 > 0``)."""
    model, ctrl = _fbl("bluerov2_heavy_alpha5", "fbl_task", damping=0.5)
    assert float(ctrl.parameters[4][0]) == 0.5  # the settings' damping is the law's
    rng = np.random.default_rng(11)
    st = _state(model.n_joints, rng)
    n = model.n_joints
    ref = Reference(st.eta + 0.1, np.full(6, 0.05), np.zeros(6), st.q + 0.2, np.zeros(n), np.zeros(n))
    acc = {}
    for lam in (0.0, 0.5, 2.0, 1e3, 2e3):
        ctrl.parameters[4][...] = lam
        acc[lam] = _commanded_acceleration(model, ctrl, st, ref)
    norms = [np.linalg.norm(acc[lam]) for lam in (0.0, 0.5, 2.0, 1e3)]
    assert norms[0] > norms[1] > norms[2] > norms[3]
    ratio = np.linalg.norm(acc[1e3]) / np.linalg.norm(acc[2e3])
    assert ratio == pytest.approx(4.0, rel=1e-3)
    assert acc[1e3] @ acc[0.0] > 0 and acc[0.5] @ acc[0.0] > 0


def test_fbl_task_refuses_more_than_six_joints_only():
    from types import SimpleNamespace

    from uvms_opt.config.scenario import ControllerSettings

    seven = SimpleNamespace(n_joints=7)
    msg = r"^controller.type: fbl_task needs at most 6 joints \(no redundancy resolution yet\)$"
    with pytest.raises(ValueError, match=msg):
        FeedbackLinearization(seven, ControllerSettings("fbl_task"), 0.01)
    try:  # type fbl is not refused (this stand-in model then fails on its first missing attribute)
        FeedbackLinearization(seven, ControllerSettings("fbl"), 0.01)
    except AttributeError:
        pass
    _fbl("rov_6dof_arm", "fbl_task")  # six joints: accepted


def test_the_law_is_compiled_by_default(tmp_path, monkeypatch):
    """The module's promise "one compiled CasADi function per controller": a fresh cache gains
    the law's library (and no library without compilation)."""
    monkeypatch.setenv("UVMS_OPT_CACHE", str(tmp_path / "off"))
    _fbl("single_cylinder", "fbl", compile=False)
    assert not (tmp_path / "off").exists() or not list((tmp_path / "off").glob("fbl_joint_law_*.so"))
    monkeypatch.setenv("UVMS_OPT_CACHE", str(tmp_path / "on"))
    import uvms_opt
    from uvms_opt.config.scenario import ControllerSettings

    p = uvms_opt.load_problem("single_cylinder")
    FeedbackLinearization(p.model, ControllerSettings("fbl", _gains(6, 10.0), _gains(1, 40.0), None), 0.01)
    assert len(list((tmp_path / "on").glob("fbl_joint_law_*.so"))) == 1


def test_the_symbolic_law_is_the_one_the_controller_steps():
    """``controller.function`` (inlined by the fused loop step) gives the step's force and errors
    for the controller's inputs and :attr:`parameters`."""
    for kind in ("fbl", "fbl_task"):
        model, ctrl = _fbl("bluerov2_heavy_alpha5", kind, damping=0.2, current=np.array([0.1, 0.2, -0.1]))
        n = model.n_joints
        st = _state(n, np.random.default_rng(2))
        ref = Reference(st.eta + 0.05, np.full(6, 0.1), np.full(6, -0.2), st.q - 0.1, np.full(n, 0.1), np.zeros(n))
        ctrl.integral[:] = 0.01
        args = [st.q, st.eta, np.r_[st.nu, st.qdot], *ref.stacked(), ctrl.integral.copy(), *ctrl.parameters]
        out = ctrl.function(*args)
        cmd = ctrl.step(0.0, st, ref)
        for want, got in zip(out, (cmd.tau, cmd.error, cmd.error_rate)):
            np.testing.assert_allclose(got, np.asarray(want).reshape(-1), rtol=1e-12, atol=1e-12)


def test_plan_reference_is_scipys_cubic_hermite_spline_piece_by_piece():
    """Knot data that no single cubic fits: each interval is its own piece (scipy's
    CubicHermiteSpline, right-continuous at the knots as the reference is: the second
    derivative jumps there, and the piece starting at a knot is the one used)."""
    from scipy.interpolate import CubicHermiteSpline

    from uvms_opt.control.references import PlanReference

    rng = np.random.default_rng(4)
    T = np.array([0.0, 0.3, 1.0, 1.2, 2.0])
    P, V = rng.standard_normal((5, 7)), rng.standard_normal((5, 7))
    ref, spline = PlanReference(T, P, V), CubicHermiteSpline(T, P, V)
    for t in [0.0, 0.1, 0.3, 0.5, 1.0, 1.1, 1.2, 1.7, 1.99]:
        p, v, a = ref(t).stacked()
        np.testing.assert_allclose(p, spline(t), rtol=0, atol=1e-12)
        np.testing.assert_allclose(v, spline(t, 1), rtol=0, atol=1e-11)
        np.testing.assert_allclose(a, spline(t, 2), rtol=0, atol=1e-10)


