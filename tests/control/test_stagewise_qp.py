"""The stage-wise QP path of the MPC (``qp_solver = "hpipm"``): HPIPM's binding against the
condensed QP solved by daqp and against the KKT system of its active set, with sides of bounds
masked out or far away; the compiled stage functions against the numpy sensitivities; the
MPC's stage-wise step against its condensed step with thrust, state and path rows active, with
unequal bounds and a failed thruster; the dense fallback when HPIPM fails; and the closed loop
against the dense path."""
from __future__ import annotations

import dataclasses as dc

import numpy as np
import pytest
from test_mpc import controller, moving_guess, sparse_gauss_newton

import uvms_opt
from uvms_opt.control.hpipm import OcpQP
from uvms_opt.control.mpc.stagewise import StepData, interval_function
from uvms_opt.control.qp import dense_qp
from uvms_opt.sim.closed_loop import simulate


@pytest.fixture(scope="module")
def problem():
    return uvms_opt.load_problem()


def random_ocp(seed: int = 1, N: int = 5, nx: int = 3, nu: int = 2):
    """A least-squares OCP QP with ``x_0`` given: dynamics, residual Jacobians, a bound on
    ``x[1]``, one general row on each ``x_k`` (k >= 1) and control bounds.  Feasible by
    construction (``u = 0`` lies strictly inside: the state bounds are 0.05 and the rows 0.1
    around its trajectory) and tight enough that the residuals push several of each to their
    bounds."""
    rng = np.random.default_rng(seed)
    o = dict(N=N, nx=nx, nu=nu, A=rng.normal(size=(N, nx, nx)) * 0.6, B=rng.normal(size=(N, nx, nu)),
             b=rng.normal(size=(N, nx)) * 0.3, Jx=rng.normal(size=(N + 1, 5, nx)),
             Ju=rng.normal(size=(N + 1, 5, nu)), r=rng.normal(size=(N + 1, 5)) * 2,
             C=rng.normal(size=(N + 1, 1, nx)), x0=rng.normal(size=nx) * 0.3, lbu=-0.1, ubu=0.15)
    xbar = [o["x0"]]
    for k in range(N):
        xbar.append(o["A"][k] @ xbar[-1] + o["b"][k])
    xbar = np.array(xbar)
    cbar = np.einsum("kj,kj->k", o["C"][:, 0], xbar)
    o.update(lbx=xbar[:, 1] - 0.05, ubx=xbar[:, 1] + 0.05, lg=cbar - 0.1, ug=cbar + 0.1)
    return o


def hpipm_qp(o, shim: bool = True, lg_mask: float = 1.0, masks: dict | None = None, **options) -> OcpQP:
    """The OCP in an :class:`OcpQP` (``options``: its keywords, ``tol`` 1e-10 unless given),
    ``x_0`` eliminated into stage 0, solved; through the compiled one-call shim, or
    (``shim=False``) HPIPM's setters called one by one from Python; the general rows' lower sides
    masked out with ``lg_mask = 0``, and any mask set to a value at every stage by ``masks``
    (e.g. ``{"ubu_mask": 0.0}``).  ``solve()``'s result is checked against ``status``."""
    N, nx, nu = o["N"], o["nx"], o["nu"]
    qp = OcpQP([0] + [nx] * N, [nu] * N + [0], [0] + [1] * N, [nu] * N + [0], [0] + [1] * N,
               **{"tol": 1e-10, **options})
    assert qp._fast is not None, "the shim compiled"
    if not shim:
        qp._fast = None
    qp.lg_mask[1:] = lg_mask
    for name, value in (masks or {}).items():
        getattr(qp, name)[:] = value
    for k in range(N + 1):
        Jx, Ju, r = o["Jx"][k], o["Ju"][k], o["r"][k]
        S = Ju.T @ Jx
        if k < N:
            qp.B[k] = o["B"][k].T
            qp.R[k], qp.r[k] = Ju.T @ Ju, Ju.T @ r
            qp.idxbu[k], qp.lbu[k], qp.ubu[k] = np.arange(nu), o["lbu"], o["ubu"]
        if k == 0:
            qp.b[0] = o["A"][0] @ o["x0"] + o["b"][0]
            qp.r[0] += S @ o["x0"]
            continue
        if k < N:
            qp.A[k], qp.b[k], qp.S[k] = o["A"][k].T, o["b"][k], S.T
        qp.Q[k], qp.q[k] = Jx.T @ Jx, Jx.T @ r
        qp.idxbx[k], qp.lbx[k], qp.ubx[k] = [1], o["lbx"][k], o["ubx"][k]
        qp.C[k], qp.lg[k], qp.ug[k] = o["C"][k].T, o["lg"][k], o["ug"][k]
    solved = qp.solve()
    assert solved == (qp.status == 0) and qp.iterations > 0, (solved, qp.status, qp.iterations)
    return qp


def hpipm_solution(o, shim: bool = True):
    """``(U (N, nu), X (N+1, nx))`` of the OCP by HPIPM (:func:`hpipm_qp`), which solved it."""
    qp = hpipm_qp(o, shim)
    assert qp.status == 0, qp.status
    return qp.u[:o["N"]].copy(), qp.x.copy()


def daqp_solution(o):
    """``(z (N nu,), rows @ z, lo, hi, X (N+1, nx))``: the condensed OCP solved by daqp, its rows'
    values and bounds and the states."""
    N, nu = o["N"], o["nu"]
    H, g, rows, lo, hi, Xs, c = condensed(o)
    z = dense_qp("daqp", H, g, rows, np.full(N * nu, o["lbu"]), np.full(N * nu, o["ubu"]), lo, hi,
                 iter_limit=1000, eps_abs=1e-12)
    return z, rows @ z, lo, hi, np.einsum("kij,j->ki", Xs, z) + c


def condensed(o):
    """The same OCP condensed onto the controls: ``(H, g, rows, lo, hi, Xs, c)`` with the
    states ``x_k = Xs[k] U + c[k]`` and the state and general rows on ``U``."""
    N, nx, nu = o["N"], o["nx"], o["nu"]
    Xs, c = np.zeros((N + 1, nx, N * nu)), np.zeros((N + 1, nx))
    c[0] = o["x0"]
    for k in range(N):
        Xs[k + 1] = o["A"][k] @ Xs[k]
        Xs[k + 1][:, k * nu:(k + 1) * nu] += o["B"][k]
        c[k + 1] = o["A"][k] @ c[k] + o["b"][k]
    H, g = np.zeros((N * nu, N * nu)), np.zeros(N * nu)
    for k in range(N + 1):
        J = o["Jx"][k] @ Xs[k]
        if k < N:
            J[:, k * nu:(k + 1) * nu] += o["Ju"][k]
        H += J.T @ J
        g += J.T @ (o["r"][k] + o["Jx"][k] @ c[k])
    rows, lo, hi = [], [], []
    for k in range(1, N + 1):
        rows += [Xs[k][1], (o["C"][k] @ Xs[k])[0]]
        lo += [o["lbx"][k] - c[k][1], o["lg"][k] - (o["C"][k] @ c[k])[0]]
        hi += [o["ubx"][k] - c[k][1], o["ug"][k] - (o["C"][k] @ c[k])[0]]
    return H, g, np.array(rows), np.array(lo), np.array(hi), Xs, c


def test_hpipm_equals_the_condensed_qp_and_its_active_set_kkt_system():
    o = random_ocp()
    N, nu = o["N"], o["nu"]
    U, X = hpipm_solution(o)
    U_py, X_py = hpipm_solution(o, shim=False)
    np.testing.assert_array_equal(U, U_py)  # the same solver on the same data
    np.testing.assert_array_equal(X, X_py)
    a, b = hpipm_qp(o), hpipm_qp(o, shim=False)
    assert (a.status, a.iterations) == (b.status, b.iterations) == (0, a.iterations)
    H, g, rows, _, _, _, _ = condensed(o)
    z, v, lo, hi, Xd = daqp_solution(o)
    assert np.abs(U.ravel() - z).max() < 1e-9
    assert np.abs(X[1:] - Xd[1:]).max() < 1e-9
    # the KKT system with daqp's active set as equalities: H z + g + E^T lam = 0, E z = e
    at_lo = np.isclose(z, o["lbu"], atol=1e-9)
    at_hi = np.isclose(z, o["ubu"], atol=1e-9)
    r_lo, r_hi = np.isclose(v, lo, atol=1e-9), np.isclose(v, hi, atol=1e-9)
    n_act = int(at_lo.sum() + at_hi.sum() + r_lo.sum() + r_hi.sum())
    assert at_lo.sum() + at_hi.sum() >= 2 and r_lo.sum() + r_hi.sum() >= 1, "bounds and rows active"
    eye = np.eye(N * nu)
    E = np.vstack([eye[at_lo | at_hi], rows[r_lo | r_hi]])
    e = np.r_[np.where(at_lo, o["lbu"], o["ubu"])[at_lo | at_hi], np.where(r_lo, lo, hi)[r_lo | r_hi]]
    K = np.block([[H, E.T], [E, np.zeros((n_act, n_act))]])
    z_kkt = np.linalg.solve(K, np.r_[-g, e])[:N * nu]
    assert np.abs(U.ravel() - z_kkt).max() < 1e-9


def test_a_side_far_away_or_masked_out_lets_hpipm_meet_the_active_set_exactly():
    """The MPC's settings (tolerance 1e-8, complementarity 1e-12) with the general rows' lower
    sides 1e8 away (a stand-in for "no bound", as the MPC's is): HPIPM's multiplier floor
    ``lam_min`` (1e-16 in ``balance``) holds ``lam t >= 1e-8`` there, so it runs to its iteration
    limit; with those sides masked out, or its floor lowered to 1e-30, it meets the active set
    and equals daqp to 1e-9."""
    o = random_ocp()
    o["lg"] = o["lg"] - 1e8
    z, v, lo, hi, Xd = daqp_solution(o)
    assert np.sum(np.isclose(v, hi, atol=1e-9)[1::2]) >= 1, "an upper side of a general row active"
    mpc = dict(mode="balance", tol=1e-8, tol_comp=1e-12)
    assert hpipm_qp(o, **mpc).status == 1, "the far side holds the complementarity up"
    limited = hpipm_qp(o, shim=False, **mpc)  # the same status through the setters called from Python
    assert (limited.status, limited.iterations) == (1, 50)
    N = o["N"]
    for qp in (hpipm_qp(o, lg_mask=0.0, **mpc), hpipm_qp(o, lam_min=1e-30, **mpc)):
        assert qp.status == 0
        assert np.abs(qp.u[:N].ravel() - z).max() < 1e-9 and np.abs(qp.x[1:] - Xd[1:]).max() < 1e-9


@pytest.mark.parametrize("side", ["lower", "upper"])
def test_a_masked_side_is_dropped_at_every_stage(side):
    """One side of every control bound, state bound and general row masked out, at every stage,
    and set where it would make the QP infeasible if it held: HPIPM (shim and Python setters)
    equals daqp with that side 1e20 away."""
    o = random_ocp()
    N, far = o["N"], 1e20
    names = ("lbu", "lbx", "lg") if side == "lower" else ("ubu", "ubx", "ug")
    other = {"lbu": "ubu", "lbx": "ubx", "lg": "ug", "ubu": "lbu", "ubx": "lbx", "ug": "lg"}
    sign = -1.0 if side == "lower" else 1.0
    z, _, _, _, Xd = daqp_solution({**o, **{n: o[n] + sign * far for n in names}})
    cut = {**o, **{n: o[other[n]] - sign * 1.0 for n in names}}  # beyond the other side
    for shim in (True, False):
        qp = hpipm_qp(cut, shim=shim, masks={f"{n}_mask": 0.0 for n in names})
        assert qp.status == 0
        assert np.abs(qp.u[:N].ravel() - z).max() < 1e-9 and np.abs(qp.x[1:] - Xd[1:]).max() < 1e-9


@pytest.mark.parametrize("steps", [1, 2])
def test_interval_function_equals_the_numpy_rk4_sensitivities(problem, steps):
    ctrl = controller(problem, horizon=3, integrator_steps=steps)
    X, U = moving_guess(ctrl)
    xn, A, B = ctrl._rk4_sensitivities(X[:-1], U)
    f = interval_function(ctrl._sx.ode_jac, steps, ctrl.nx, ctrl.nu)
    for k in range(ctrl.N):
        x1, Ak, Bk = (np.asarray(v) for v in f(X[k], U[k], ctrl.current, ctrl.d_hat, ctrl.h))
        assert np.abs(x1.ravel() - xn[k]).max() < 1e-12 * (1 + np.abs(xn[k]).max())
        assert np.abs(Ak - A[k]).max() < 1e-10 * (1 + np.abs(A[k]).max())
        assert np.abs(Bk - B[k]).max() < 1e-10 * (1 + np.abs(B[k]).max())


def steps_of(p, qp: str, horizon: int = 8, shift_joint_limit: bool = False):
    """The MPC's first SQP step with ``qp_solver = qp`` at :func:`moving_guess`'s point, from a
    measured state 1 cm off ``X[0]``: ``(ctrl, X, U, dX, dU)``.  ``shift_joint_limit`` puts
    joint 1's upper limit 2 mrad above the guess's largest angle, so that its row is active."""
    if shift_joint_limit:
        probe = controller(p, horizon=horizon)
        X, _ = moving_guess(probe)
        links = list(p.manipulator.links)
        j = links[1].joint
        links[1] = dc.replace(links[1], joint=dc.replace(j, upper=float(X[1:, 7].max()) + 2e-3))
        p = dc.replace(p, manipulator=dc.replace(p.manipulator, links=tuple(links)))
    ctrl = controller(p, qp_solver=qp, horizon=horizon)
    X, U = moving_guess(ctrl)
    ctrl._x0 = X[0] + 0.01
    dX, dU, _ = ctrl._sqp_step(X, U, ctrl._x0)
    return ctrl, X, U, dX, dU


def path_rows(ctrl, X, dX, tol, E, e):
    """Append to ``E``, ``e`` the path rows (linearised at ``X[1:]``) that ``dX`` holds at a bound."""
    N, nx = ctrl.N, ctrl.nx
    f = ctrl._path
    f.inputs[0][:] = X[1:]
    f.eval()
    cv = f.outputs[0].reshape(N, ctrl.n_c)
    Cx = f.outputs[1].reshape(N, nx, ctrl.n_c).transpose(0, 2, 1)
    for k in range(1, N + 1):
        v = cv[k - 1] + Cx[k - 1] @ dX[k]
        for i in range(ctrl.n_c):
            for b in (ctrl.lb_c[i], ctrl.ub_c[i]):
                if abs(v[i] - b) < tol * (1 + abs(b)):
                    row = np.zeros(len(E[0]))
                    row[k * nx:(k + 1) * nx] = Cx[k - 1][i]
                    E.append(row)
                    e.append(b - cv[k - 1][i])


def kkt_with_active_set(ctrl, X, U, dX, dU, tol: float = 1e-7):
    """``(dX, dU, n_active)``: the Gauss-Newton QP at ``(X, U)`` in its sparse form (all of
    ``dx_0..dx_N, du_0..du_N-1``), with the bounds and rows that ``(dX, dU)`` holds at their
    bounds (within ``tol``) as equalities, solved by one dense KKT solve: an oracle that
    neither condenses nor iterates."""
    N, nx, nu = ctrl.N, ctrl.nx, ctrl.nu
    nX, nU = (N + 1) * nx, N * nu
    J, r, E0, e0 = sparse_gauss_newton(ctrl, ctrl.linearize(X, U), ctrl._x0 - X[0])
    eye = np.eye(nX + nU)
    E, e = list(E0), list(e0)
    n_dyn = len(e)
    for k in range(N):
        for i in range(nu):
            for b in (ctrl.lb_u[i], ctrl.ub_u[i]):
                if abs(U[k, i] + dU[k, i] - b) < tol * (1 + abs(b)):
                    E.append(eye[nX + k * nu + i])
                    e.append(b - U[k, i])
    for k in range(1, N + 1):
        for j, lo, hi in zip(ctrl.sel, ctrl.lb_x, ctrl.ub_x):
            for b in (lo, hi):
                if abs(X[k, j] + dX[k, j] - b) < tol * (1 + abs(b)):
                    E.append(eye[k * nx + j])
                    e.append(b - X[k, j])
    path_rows(ctrl, X, dX, tol, E, e)
    E_, e_ = np.array(E), np.array(e)
    H = J.T @ J
    H[nX:, nX:] += ctrl.damping.weight * np.diag(np.tile(1 / ctrl.u_scale**2, N))
    K = np.block([[H, E_.T], [E_, np.zeros((len(e_), len(e_)))]])
    sol = np.linalg.solve(K, np.r_[-J.T @ r, e_])
    return sol[:nX].reshape(N + 1, nx), sol[nX:nX + nU].reshape(N, nu), len(e_) - n_dyn


@pytest.mark.parametrize("limit", [6.0, 3.0, 10.0])
def test_stagewise_step_equals_the_condensed_step_and_the_kkt_system_with_rows_active(problem, limit):
    """Thrusts limited to ``limit`` N and joint 1's upper limit in reach (56 bounds and rows
    active at 6 N, 68 at 3 N, 50 at 10 N): the stage-wise step against the condensed one
    (daqp, exact active set) and both against the sparse KKT system of that active set, to
    1e-9 relative.  daqp meets the KKT solution to ~1e-12, HPIPM to ~1e-12 (its
    complementarity tolerance is 1e-12; at 1e-8 it was 1e-8..4e-7 off)."""
    ths = tuple(dc.replace(t, max_thrust=limit, min_thrust=-limit) for t in problem.thrusters)
    p = dc.replace(problem, thrusters=ths)
    c_d, X, U, dX_d, dU_d = steps_of(p, "daqp", shift_joint_limit=True)
    c_h, _, _, dX_h, dU_h = steps_of(p, "hpipm", shift_joint_limit=True)
    assert c_h.qp_fallbacks == 0 and c_h.n_c >= 1, "HPIPM solved it, with the path rows in it"
    assert np.any(np.isclose(np.abs(U + dU_d)[:, :8], limit)), "a thrust limit is active"
    assert np.any(np.isclose((X + dX_d)[1:, 7], c_d.ub_x[list(c_d.sel).index(7)], atol=1e-9)), "joint limit active"
    kX, kU, n_active = kkt_with_active_set(c_d, X, U, dX_d, dU_d)
    assert n_active >= 10
    su, sx = 1 + np.abs(kU).max(), 1 + np.abs(kX).max()
    assert np.abs(dU_d - kU).max() < 1e-9 * su and np.abs(dX_d - kX).max() < 1e-9 * sx
    assert np.abs(dU_h - kU).max() < 1e-9 * su and np.abs(dX_h - kX).max() < 1e-9 * sx
    assert np.abs(dU_h - dU_d).max() < 1e-9 * su and np.abs(dX_h - dX_d).max() < 1e-9 * sx


def test_unequal_bounds_and_a_failed_middle_thruster_on_the_stagewise_path(problem):
    hi = np.array([8.0, 3.0, 6.0, 4.0, 5.0, 2.5, 7.0, 3.5])
    lo = -np.array([6.0, 2.0, 5.0, 3.0, 4.0, 1.5, 2.0, 3.0])
    ths = tuple(dc.replace(t, max_thrust=h, min_thrust=lw, failed=(i == 3))
                for i, (t, h, lw) in enumerate(zip(problem.thrusters, hi, lo)))
    p = dc.replace(problem, thrusters=ths)
    c_h, _, U, _, dU_h = steps_of(p, "hpipm")
    _, _, _, _, dU_d = steps_of(p, "daqp")
    assert c_h.qp_fallbacks == 0
    f = (U + dU_h)[:, :8]
    want_lo, want_hi = np.where(np.arange(8) == 3, 0.0, lo), np.where(np.arange(8) == 3, 0.0, hi)
    assert np.all(f >= want_lo - 1e-9) and np.all(f <= want_hi + 1e-9)
    assert np.all(np.abs(f[:, 3]) <= 1e-9)
    assert np.abs(dU_h - dU_d).max() < 1e-9 * (1 + np.abs(dU_d).max())


def test_a_failed_hpipm_solve_falls_back_to_the_condensed_step(problem):
    ths = tuple(dc.replace(t, max_thrust=3.0, min_thrust=-3.0) for t in problem.thrusters)
    p = dc.replace(problem, thrusters=ths)
    ctrl = controller(p, qp_solver="hpipm", horizon=8)
    real = ctrl.solve_stagewise

    def failing(X, U):
        s = real(X, U)
        return StepData(None, None, s.cost, s.gap, s.c, s.iterations, 1)

    ctrl.solve_stagewise = failing
    X, U = moving_guess(ctrl)
    ctrl._x0 = X[0] + 0.01
    _, dU, _ = ctrl._sqp_step(X, U, ctrl._x0)
    assert ctrl.qp_fallbacks == 1
    _, _, _, _, dU_d = steps_of(p, "daqp")
    assert np.abs(dU - dU_d).max() <= 1e-12 * (1 + np.abs(dU_d).max())  # the same dense QP


def test_closed_loop_on_the_default_scenario_equals_the_dense_path(problem):
    """The default scenario (current, model errors, vortex shedding) for 3 s: the stage-wise
    path tracks as the condensed one does, to far below the tracking error itself (measured:
    RMS and maximum 3e-17 m and 7e-17 m apart, the energy 4e-16 relative)."""
    runs = {qp: simulate(dc.replace(problem, mpc=dc.replace(problem.mpc, qp_solver=qp)), controller="mpc",
                         duration=3.0) for qp in ("hpipm", "daqp")}
    h, d = runs["hpipm"], runs["daqp"]
    for r in (h, d):
        assert r["status"] == "finished" and r["failed_steps"] == 0 and r["command_bound_violation"] <= 1e-9
    assert abs(h["rms_end_effector_error_m"] - d["rms_end_effector_error_m"]) < 1e-12
    assert abs(h["max_end_effector_error_m"] - d["max_end_effector_error_m"]) < 1e-12
    assert abs(h["thruster_energy_J"] - d["thruster_energy_J"]) < 1e-10 * d["thruster_energy_J"]


def test_compiled_and_interpreted_stagewise_data_agree(problem):
    """The stage-wise QP from the generated C and from CasADi's virtual machine: the same
    step (the C compiler changes the rounding only)."""
    from uvms_opt.control.mpc import MPCController

    a = controller(problem, qp_solver="hpipm", horizon=4)
    b = MPCController(problem, problem.model, dc.replace(problem.mpc, qp_solver="hpipm", horizon=4), a.dt,
                      a.preview, current=problem.scenario.current, compile=False)
    X, U = moving_guess(a)
    b._res.inputs[2][:], b._res.inputs[3][:], b._res.inputs[4][:] = (x.copy() for x in a._res.inputs[2:5])
    a._x0 = b._x0 = X[0] + 0.01
    sa, sb = a.solve_stagewise(X, U), b.solve_stagewise(X, U)
    assert sa.dU is not None and sb.dU is not None
    assert abs(sa.cost - sb.cost) < 1e-10 * (1 + sa.cost)
    assert np.abs(sa.gap - sb.gap).max() < 1e-10
    assert np.abs(sa.dU - sb.dU).max() < 1e-8 * (1 + np.abs(sa.dU).max())


def test_at_100_hz_the_stagewise_mpc_tracks_better_than_at_20_hz(problem):
    """``[mpc] rate = 100`` (interval 0.01 s, N = 20) on the default scenario: every update
    solved, no command out of bounds, and the end effector tracked more closely than at the
    default 20 Hz (its real-time factor is a benchmark figure: ``uvms-opt bench``)."""
    runs = {rate: simulate(dc.replace(problem, mpc=dc.replace(problem.mpc, qp_solver="hpipm", rate=rate)),
                           controller="mpc", duration=2.0) for rate in (20.0, 100.0)}
    fast, slow = runs[100.0], runs[20.0]
    assert fast["status"] == "finished" and fast["failed_steps"] == 0 and fast["command_bound_violation"] <= 1e-9
    assert fast["solver_steps"] == 200 and fast["mpc_step_s"] == 0.01
    assert fast["rms_end_effector_error_m"] < slow["rms_end_effector_error_m"]
    assert fast["max_end_effector_error_m"] < slow["max_end_effector_error_m"]
