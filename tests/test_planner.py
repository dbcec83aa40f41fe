"""The planner's transcription against the model: the implicit (inverse-dynamics) collocation
residual vanishes on a trajectory of the forward model, and the RK4 shooting step equals the
simulator's integration."""
from __future__ import annotations

import numpy as np
import pytest

import uvms_opt
from uvms_opt.planner import Planner


@pytest.fixture(scope="module")
def planner():
    return Planner(uvms_opt.load_problem(), knots=4)


def _fine_trajectory(m, x0, tau, current, T, steps=4000):
    """RK4 on the Euler-angle state [eta; q; zeta] with a held generalized force."""
    f = m.compiled().state_derivative
    dt = T / steps
    xs, x = [x0.copy()], x0.copy()
    for _ in range(steps):
        k1 = f(x, tau, current)
        k2 = f(x + 0.5 * dt * k1, tau, current)
        k3 = f(x + 0.5 * dt * k2, tau, current)
        k4 = f(x + dt * k3, tau, current)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        xs.append(x)
    return np.array(xs), dt


def test_collocation_step_converges_to_the_true_solution(planner):
    """Solve one interval's implicit collocation equations (Newton) for a held force: the end
    state approaches the fine integration of the forward model at high order in h (the
    implicit RNEA form and the forward dynamics describe the same motion).  The light, heavily
    damped Alpha 5 links have time constants of a few 10 ms, so the asymptotic order shows
    only for h of that size."""
    import casadi as ca

    p, m = planner.problem, planner.model
    n = m.n_joints
    rng = np.random.default_rng(0)
    x0 = np.r_[0.1, -0.2, 1.0, 0.05, -0.03, 0.3, p.scenario.initial_q, rng.uniform(-0.2, 0.2, m.nv)]
    u = np.r_[rng.uniform(-10, 10, planner.n_thr), rng.uniform(-0.3, 0.3, n)]
    tau = np.r_[planner.B @ u[:planner.n_thr], u[planner.n_thr:]]
    errs = []
    for h in (0.025, 0.0125):
        W = ca.MX.sym("W", planner.d * planner.nphys)
        res = planner.Col(ca.DM(x0), W, ca.DM(u), h)
        rf = ca.rootfinder("rf", "newton", ca.Function("r", [W], [res]), {"abstol": 1e-12})
        w0 = np.tile(x0, planner.d)
        wsol = np.array(rf(w0)).ravel()
        end = np.array(planner.Xend(x0, wsol)).ravel()
        xs, _ = _fine_trajectory(m, x0, tau, planner.s.current, h, steps=2000)
        errs.append(np.abs(end - xs[-1]).max())
        assert np.abs(np.array(planner.Col(x0, wsol, u, h))).max() < 1e-9
    assert errs[1] < 2e-5, errs
    assert errs[0] / errs[1] > 16, errs  # at least 4th order (Radau d = 3 is 5th, Legendre 6th)


def test_rk4_step_matches_fine_integration(planner):
    p, m = planner.problem, planner.model
    n = m.n_joints
    x0 = np.r_[0.0, 0.0, 1.0, 0.0, 0.0, 0.2, p.scenario.initial_q, np.full(m.nv, 0.05)]
    u = np.r_[np.full(planner.n_thr, 2.0), np.zeros(n)]
    tau = np.r_[planner.B @ u[:planner.n_thr], u[planner.n_thr:]]
    # two RK4 substeps of 5 ms against 1000 steps of 10 us (the links' fast modes need small steps)
    xs, _ = _fine_trajectory(m, x0, tau, planner.s.current, 0.01, steps=1000)
    step = np.array(planner.F(x0, u, 0.01)).ravel()
    assert np.abs(step - xs[-1]).max() < 1e-7


def test_initial_guess_respects_bounds_and_starts_at_the_start(planner):
    X, U = planner.initial_guess()
    s = planner.s
    assert np.allclose(X[0, :6], s.start_eta) and np.allclose(X[0, 6:6 + planner.n], s.start_q)
    assert np.allclose(X[-1, :6], s.goal_eta)
    assert np.all(U >= planner.lb_u - 1e-12) and np.all(U <= planner.ub_u + 1e-12)
