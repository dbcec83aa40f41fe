"""Guards written against the surviving mutants of ``mutmut`` on the MPC code (README,
"Mutation testing"): the step acceptance and damping on tiny hand-made problems whose merit is
known in closed form, and the condensed QP against the cost it stands for (evaluated by rolling
the dynamics out)."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from uvms_opt.control.mpc import acceptance as acc
from uvms_opt.control.mpc.condensing import condense
from uvms_opt.dynamics.codegen import FastFunction

INF = float("inf")




# --------------------------------------------------------------------------- acceptance
def _merit_functions(N, *, gain=1.0, ref=2.0, u_ref=0.0, u_weight=0.0, ub_x=INF, lb_x=-INF, h=1.0, steps=1,
                     path=None, lb_c=-INF, ub_c=INF, unit_c=1.0, residual=None):
    """A scalar problem: ``x' = gain u``, residual ``[x - ref; u_weight (u - u_ref)]`` (or
    ``residual(x, u)``), one box row on x (the state's only entry), optionally nonlinear rows
    ``path(x)`` with bounds and units (scalars or one per row)."""
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    ode = ca.Function("ode", [x, u], [gain * u])
    r = ca.vertcat(x - ref, u_weight * (u - u_ref)) if residual is None else residual(x, u)
    res = ca.Function("res", [x, u], [r])
    p = None
    if path is not None:
        p = FastFunction(ca.Function("path", [x], [path(x)]).map(N), batch=N)
    sel = np.array([0]) if (np.isfinite(ub_x) or np.isfinite(lb_x)) else np.zeros(0, int)
    return acc.MeritFunctions(FastFunction(ode.map(N), batch=N), FastFunction(res.map(N + 1), batch=N + 1), p, h,
                              steps, sel, np.array([lb_x]), np.array([ub_x]), np.atleast_1d(lb_c), np.atleast_1d(ub_c),
                              np.atleast_1d(unit_c))


def _col(*v):
    return np.array(v, float)[:, None]


def test_merit_is_the_tracking_cost_and_the_l1_infeasibility_by_hand():
    """x' = 2u over h = 0.5 s (RK4 exact: x + u); f and theta written out by hand."""
    m = _merit_functions(3, gain=2.0, ref=1.0, u_ref=1.0, u_weight=3.0, h=0.5, steps=2, ub_x=1.5, lb_x=-0.25)
    X, U, x0 = _col(0.5, 1.0, 4.0, -1.0), _col(0.25, 1.0, 2.0), np.array([0.0])
    f, th = acc.merit(m, X, U, x0)
    # residuals: x - 1 at the four knots; 3 (u - 1) at the three controls and the last one repeated
    rx, ru = np.array([-0.5, 0.0, 3.0, -2.0]), 3 * (np.array([0.25, 1.0, 2.0, 2.0]) - 1.0)
    assert f == pytest.approx(0.5 * (rx @ rx + ru @ ru), rel=1e-14)
    # gaps X_k + 2 h U_k - X_k+1: 0.5 + 0.25 - 1, 1 + 1 - 4, 4 + 2 + 1
    gaps = abs(0.75 - 1.0) + abs(2.0 - 4.0) + abs(6.0 + 1.0)
    box = (4.0 - 1.5) + (-0.25 + 1.0)  # X_0 = 0.5 is the measured knot: not a box row
    assert th == pytest.approx(0.5 + gaps + box, rel=1e-14)


def test_the_repeated_last_control_enters_the_terminal_residual():
    m = _merit_functions(3, gain=0.0, ref=0.0, u_weight=1.0)
    X, U = np.zeros((4, 1)), _col(1.0, 2.0, 5.0)
    f, th = acc.merit(m, X, U, np.zeros(1))
    assert f == pytest.approx(0.5 * (1 + 4 + 25 + 25), rel=1e-14)
    assert th == 0.0


def test_infeasibility_counts_both_box_sides_and_the_scaled_path_rows():
    m = _merit_functions(2, path=lambda x: ca.vertcat(x * x), lb_c=1.0, ub_c=4.0, unit_c=0.5, ub_x=3.0, lb_x=0.0)
    X, xn, x0 = _col(9.0, -1.0, 3.5), _col(-1.0, 4.0), np.array([7.0])
    c = np.array([[0.25], [9.0]])  # below by 0.75, above by 5
    th = acc.infeasibility(m, X, xn, x0, c)
    assert th == pytest.approx(2.0 + (0.0 + 0.5) + (1.0 + 0.5) + (0.75 + 5.0) / 0.5, rel=1e-14)
    # without rows: the gaps only
    m0 = _merit_functions(2)
    assert acc.infeasibility(m0, X, xn, x0, None) == pytest.approx(2.0 + 0.0 + 0.5, rel=1e-14)


def test_merit_evaluates_the_path_rows_at_the_predicted_knots():
    m = _merit_functions(2, path=lambda x: x * x, lb_c=0.0, ub_c=1.0, unit_c=2.0, gain=0.0)
    X = _col(5.0, 2.0, 3.0)  # gaps 3 and 1; rows 4 and 9 above 1 by 3 and 8 (X_0 is no row)
    f, th = acc.merit(m, X, np.zeros((2, 1)), np.array([5.0]))
    assert th == pytest.approx(3.0 + 1.0 + (3.0 + 8.0) / 2.0, rel=1e-14)
    assert f == pytest.approx(0.5 * ((5 - 2) ** 2 + 0 + 1), rel=1e-14)


def test_backtracking_takes_the_largest_feasible_halving():
    """From a feasible point a step to x = 4 crosses the bound x <= 1; the quarter step lands on it."""
    m = _merit_functions(1, ub_x=1.0)
    X, U, x0 = np.zeros((2, 1)), np.zeros((1, 1)), np.zeros(1)
    assert acc.accept_step(m, X, U, _col(0.0, 4.0), _col(4.0), x0) == 0.25
    assert acc.accept_step(m, X, U, _col(0.0, 2.0), _col(2.0), x0) == 0.5
    assert acc.accept_step(m, X, U, _col(0.0, 1.0), _col(1.0), x0) == 1.0


def test_a_step_that_only_worsens_ends_at_the_smallest_step():
    m = _merit_functions(1)
    X, U, x0 = _col(0.0, 1.0), np.zeros((1, 1)), np.zeros(1)  # gap 1
    assert acc.accept_step(m, X, U, _col(0.0, 8.0), np.zeros((1, 1)), x0) == 0.5**acc.STEP_HALVINGS
    # and a step that closes the gap is taken whole
    assert acc.accept_step(m, X, U, _col(0.0, -1.0), np.zeros((1, 1)), x0) == 1.0


def test_the_zero_step_is_accepted_only_at_a_feasible_point():
    m = _merit_functions(1)
    z = np.zeros((1, 1))
    # feasible (theta = 0): f and theta unchanged satisfy f <= f0 and theta <= THETA_FEASIBLE
    assert acc.accept_step(m, np.zeros((2, 1)), z, np.zeros((2, 1)), z, np.zeros(1)) == 1.0
    # infeasible (theta = 1): no reduction of theta or f, rejected down to the smallest step
    assert acc.accept_step(m, _col(0.0, 1.0), z, np.zeros((2, 1)), z, np.zeros(1)) == 0.5**acc.STEP_HALVINGS


def test_feasible_point_rejects_trials_that_raise_f_or_leave_feasibility():
    z = np.zeros((1, 1))
    m = _merit_functions(1, ref=0.0)
    # x stays feasible and consistent, but f grows (x moves away from 0): never accepted
    assert acc.accept_step(m, np.zeros((2, 1)), z, _col(0.0, 1.0), _col(1.0), np.zeros(1)) == 0.5**5
    # f would fall (x towards 2) but the trial opens a gap: never accepted from a feasible point
    m2 = _merit_functions(1, ref=2.0)
    assert acc.accept_step(m2, np.zeros((2, 1)), z, _col(0.0, 1.0), z, np.zeros(1)) == 0.5**5


def test_filter_margin_on_theta():
    """From theta0 = 1: a reduction of theta by 2e-5 (f rising) passes the margin, 0.5e-5 does not."""
    z = np.zeros((1, 1))
    m = _merit_functions(1, ref=-10.0)
    x0 = np.zeros(1)
    X = _col(0.0, 1.0)  # gap 1 (x' = 0 as U = 0)
    assert acc.accept_step(m, X, z, _col(0.0, -2e-5), z, x0) == 1.0
    # theta 1 - 0.5e-5 alpha and f rising: neither condition at any step
    m_up = _merit_functions(1, ref=10.0)
    assert acc.accept_step(m_up, X, z, _col(0.0, -0.5e-5), z, x0) == 0.5**5


def test_filter_margin_on_f_with_theta_unchanged():
    """x' = 0: a step in U alone leaves the gaps (theta0 = 1000) exactly unchanged; it is taken
    when f falls by more than FILTER_MARGIN theta0 = 0.01, not when it falls by less."""
    m = _merit_functions(1, gain=0.0, ref=0.0, u_ref=5.0, u_weight=1.0)
    X, U, x0 = _col(0.0, 1000.0), np.zeros((1, 1)), np.zeros(1)
    f0, th0 = acc.merit(m, X, U, x0)
    assert th0 == 1000.0 and f0 == pytest.approx(0.5 * (1000.0**2 + 2 * 25.0))
    # U -> 1: f falls by 2 (25 - 16, twice, halved) >> 0.01
    assert acc.accept_step(m, X, U, np.zeros((2, 1)), _col(1.0), x0) == 1.0
    # U -> 1e-4: f falls by about 1e-3 < 0.01 at every step size
    assert acc.accept_step(m, X, U, np.zeros((2, 1)), _col(1e-4), x0) == 0.5**5
    # with x' = u the same step changes the gap: taken where it closes, rejected where it
    # opens although f falls by 2
    m_g = _merit_functions(1, gain=1.0, ref=0.0, u_ref=5.0, u_weight=1.0)
    assert acc.accept_step(m_g, X, U, np.zeros((2, 1)), _col(1.0), x0) == 1.0  # theta falls by 1: taken
    assert acc.accept_step(m_g, _col(0.0, -1000.0), U, np.zeros((2, 1)), _col(1.0), x0) == 0.5**5


def test_a_non_finite_trial_is_skipped_not_taken():
    """sqrt(3 - x) is NaN at the full step (x = 4): the half step (x = 2, feasible, f lower) is taken."""
    m = _merit_functions(1, path=lambda x: ca.sqrt(3.0 - x), ref=2.0)
    X, U, x0 = np.zeros((2, 1)), np.zeros((1, 1)), np.zeros(1)
    assert acc.accept_step(m, X, U, _col(0.0, 4.0), _col(4.0), x0) == 0.5


def test_two_path_rows_are_read_per_knot_with_their_own_bounds_and_units():
    """Rows ``[x; 2 x]`` at the knots x = 1, 3 with bounds ``[0, 2]`` and ``[0, 1]``, units 1 and 4:
    violations (0 + 1) / 1 and (1 + 5) / 4."""
    m = _merit_functions(2, gain=0.0, path=lambda x: ca.vertcat(x, 2 * x), lb_c=np.array([0.0, 0.0]),
                         ub_c=np.array([2.0, 1.0]), unit_c=np.array([1.0, 4.0]))
    X = _col(1.0, 1.0, 3.0)  # gaps 0 and 2
    f, th = acc.merit(m, X, np.zeros((2, 1)), np.array([1.0]))
    assert th == pytest.approx(2.0 + 1.0 + 6.0 / 4.0, rel=1e-14)


def test_a_trial_with_a_non_finite_cost_is_skipped_even_if_theta_falls():
    """From theta0 = 1 the full step closes the gap but its residual sqrt(3 - x) is NaN at
    x = 4; the half step (x = 2.5, theta 0.5) is taken."""
    m = _merit_functions(1, residual=lambda x, u: ca.vertcat(ca.sqrt(3.0 - x), 0 * u))
    X, U, x0 = _col(0.0, 1.0), np.zeros((1, 1)), np.zeros(1)
    assert acc.accept_step(m, X, U, _col(0.0, 3.0), _col(4.0), x0) == 0.5


def test_filter_thresholds_are_inclusive():
    """theta0 exactly THETA_FEASIBLE counts as feasible; a trial theta of exactly
    (1 - FILTER_MARGIN) theta0, or exactly THETA_FEASIBLE from a feasible point, is acceptable."""
    z = np.zeros((1, 1))
    # gain 0: theta = |X_0 - X_1| exactly
    m = _merit_functions(1, gain=0.0, ref=10.0)
    X = _col(0.0, acc.THETA_FEASIBLE)
    assert acc.accept_step(m, X, z, np.zeros((2, 1)), z, np.zeros(1)) == 1.0  # feasible: f unchanged is fine
    m_up = _merit_functions(1, gain=0.0, ref=10.0)  # moving x_1 down raises f: only theta can pass
    X = _col(0.0, 1.0)
    assert acc.accept_step(m_up, X, z, _col(0.0, -acc.FILTER_MARGIN), z, np.zeros(1)) == 1.0
    m_down = _merit_functions(1, gain=0.0, ref=1.0)  # moving x_1 up lowers f
    assert acc.accept_step(m_down, np.zeros((2, 1)), z, _col(0.0, acc.THETA_FEASIBLE), z, np.zeros(1)) == 1.0


def test_filter_margin_scales_with_theta0():
    """From theta0 = 4, theta 3.96 (1 % less) with f rising passes; 3.99999 (2.5e-6 relative) does not."""
    z = np.zeros((1, 1))
    m = _merit_functions(1, gain=0.0, ref=10.0)
    X = _col(0.0, 4.0)
    assert acc.accept_step(m, X, z, _col(0.0, -0.04), z, np.zeros(1)) == 1.0
    assert acc.accept_step(m, X, z, _col(0.0, -1e-5), z, np.zeros(1)) == 0.5**5


def test_a_given_current_merit_is_used_instead_of_recomputed():
    m = _merit_functions(1)
    X, U, x0 = _col(0.0, 1.0), np.zeros((1, 1)), np.zeros(1)
    dX = _col(0.0, 8.0)  # worsens: rejected against the true merit (f0, 1)
    cur = acc.merit(m, X, U, x0)
    assert acc.accept_step(m, X, U, dX, np.zeros((1, 1)), x0, current=cur) == 0.5**5
    # against a (claimed) much worse current point the full step is acceptable
    assert acc.accept_step(m, X, U, dX, np.zeros((1, 1)), x0, current=(1e9, 1e9)) == 1.0


def test_damping_rises_from_its_minimum_by_its_factor_to_its_cap():
    d = acc.Damping()
    assert d.weight == 0.0
    seen = []
    while d.raise_():
        seen.append(d.weight)
    assert seen == [100.0, 1000.0, 1e4, 1e5, 1e6]
    assert d.weight == 1e6 and d.raise_() is False and d.weight == 1e6
    d.weight = 5e5
    assert d.raise_() is True and d.weight == 1e6  # capped, not 5e6


def test_damping_update_by_step_size():
    d = acc.Damping()
    d.update(1.0)
    assert d.weight == 0.0  # full steps keep it off
    d.update(0.25)
    assert d.weight == 100.0  # a short step raises it from 0 to DAMPING_MIN
    d.update(0.5)
    assert d.weight == 100.0  # 0.5 <= alpha < 1: unchanged
    d.update(0.75)
    assert d.weight == 100.0
    d.update(0.499)
    assert d.weight == 1000.0
    d.update(1.0)
    assert d.weight == 100.0  # a full step lowers it by DAMPING_DOWN
    d.update(1.0)
    assert d.weight == 0.0  # below DAMPING_MIN it switches off
    d.weight = 999.0
    d.update(1.0)
    assert d.weight == 0.0  # 99.9 < DAMPING_MIN


# --------------------------------------------------------------------------- condensing
def _rollout_cost(Aa, Bb, d, r, Jx, Ju, dx0, dU):
    """The least-squares cost and the states along the dynamics, step by step (no condensing)."""
    N, nu = Bb.shape[0], Bb.shape[2]
    dx, xs, cost = dx0.copy(), [dx0.copy()], 0.0
    for k in range(N):
        du = dU[k * nu:(k + 1) * nu]
        e = r[k] + Jx[k] @ dx + Ju[k] @ du
        cost += 0.5 * e @ e
        dx = Aa[k] @ dx + Bb[k] @ du + d[k]
        xs.append(dx.copy())
    e = r[N] + Jx[N] @ dx  # the terminal residual has no control
    return cost + 0.5 * e @ e, np.array(xs)


@pytest.mark.parametrize("N,nx,nu,nr", [(1, 2, 1, 3), (4, 3, 2, 4)])
def test_condensed_qp_is_the_cost_along_the_dynamics(N, nx, nu, nr):
    rng = np.random.default_rng(N)
    Aa, Bb = rng.standard_normal((N, nx, nx)), rng.standard_normal((N, nx, nu))
    d, r = rng.standard_normal((N, nx)), rng.standard_normal((N + 1, nr))
    Jx, Ju = rng.standard_normal((N + 1, nr, nx)), rng.standard_normal((N + 1, nr, nu))
    dx0 = rng.standard_normal(nx)
    H, g, Xs, c = condense(Aa, Bb, d, r, Jx, Ju, dx0)
    n = N * nu
    assert H.shape == (n, n) and g.shape == (n,) and Xs.shape == (N + 1, nx, n) and c.shape == (N + 1, nx)
    J0, x_free = _rollout_cost(Aa, Bb, d, r, Jx, Ju, dx0, np.zeros(n))
    np.testing.assert_allclose(c, x_free, rtol=0, atol=1e-12)
    E = np.eye(n)
    Jp = np.array([_rollout_cost(Aa, Bb, d, r, Jx, Ju, dx0, E[i])[0] for i in range(n)])
    Jm = np.array([_rollout_cost(Aa, Bb, d, r, Jx, Ju, dx0, -E[i])[0] for i in range(n)])
    # the cost is quadratic: J(+-e_i) = J0 +- g_i + H_ii / 2, J(e_i + e_j) gives H_ij
    np.testing.assert_allclose(g, (Jp - Jm) / 2, rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.diag(H), Jp + Jm - 2 * J0, rtol=0, atol=1e-10)
    for i in range(n):
        for j in range(n):
            if i != j:
                Jij = _rollout_cost(Aa, Bb, d, r, Jx, Ju, dx0, E[i] + E[j])[0]
                assert H[i, j] == pytest.approx(Jij - Jp[i] - Jp[j] + J0, abs=1e-10)
    for i in range(n):  # the state deviations are affine in dU with slopes Xs
        xs = _rollout_cost(Aa, Bb, d, r, Jx, Ju, dx0, E[i])[1]
        np.testing.assert_allclose(Xs[:, :, i], xs - x_free, rtol=0, atol=1e-12)
    # the terminal control Jacobian is unused
    Ju2 = Ju.copy()
    Ju2[N] = 1e3
    H2, g2, _, _ = condense(Aa, Bb, d, r, Jx, Ju2, dx0)
    assert np.array_equal(H2, H) and np.array_equal(g2, g)


