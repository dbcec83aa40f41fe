"""Guards written against the surviving mutants of ``mutmut`` on the QP back ends (README,
"Mutation testing"): every box path against the optimum found by enumerating active sets,
dense QPs by hand, the back ends' options, limits and error messages, and the active-set polish."""
from __future__ import annotations

import numpy as np
import pytest

INF = float("inf")



# --------------------------------------------------------------------------- QP back ends
def _box_oracle(H, q, lb, ub):
    """The exact minimiser of 1/2 x'Hx + q'x on lb <= x <= ub by enumerating the active sets
    (each variable free, at its lower or at its upper bound) and keeping the one meeting the
    KKT conditions (H positive definite: exactly one does)."""
    import itertools

    n = len(q)
    for s in itertools.product((-1, 0, 1), repeat=n):
        s = np.array(s)
        x = np.where(s < 0, lb, np.where(s > 0, ub, 0.0))
        free = s == 0
        if free.any():
            x[free] = np.linalg.solve(H[np.ix_(free, free)], -q[free] - H[np.ix_(free, ~free)] @ x[~free])
        grad = H @ x + q
        inside = np.all(x[free] >= lb[free] - 1e-12) and np.all(x[free] <= ub[free] + 1e-12)
        # multipliers: at a lower bound the gradient points inwards (>= 0), at an upper one <= 0
        if inside and np.all(grad[s < 0] >= -1e-12) and np.all(grad[s > 0] <= 1e-12):
            return x
    raise AssertionError("no active set meets the KKT conditions")


def _box_problem(seed=0, n=4):
    rng = np.random.default_rng(seed)
    L = rng.standard_normal((n, n))
    H = L @ L.T + 0.5 * np.eye(n)
    lb, ub = -rng.uniform(0.2, 1.0, n), rng.uniform(0.2, 1.0, n)  # unequal bounds
    return H, lb, ub, rng


def _tol(eps=1e-10, max_iter=4000):
    from types import SimpleNamespace

    return SimpleNamespace(eps_abs=eps, eps_rel=eps, max_iter=max_iter)


BOX_PATHS = [("daqp", "daqp", True), ("proxsuite", "daqp", False), ("osqp", "daqp", False),
             ("qpsolvers", "daqp", True), ("qpsolvers", "proxqp", False), ("qpsolvers", "osqp", False)]


@pytest.mark.parametrize("solver,backend,exact", BOX_PATHS)
def test_every_box_qp_path_meets_the_enumerated_optimum(solver, backend, exact, capfd):
    from uvms_opt.control.qp import box_qp

    H, lb, ub, rng = _box_problem()
    qp = box_qp(solver, H, lb, ub, _tol(), qpsolvers_backend=backend)
    assert qp.exact is exact
    hit_lower = hit_upper = False
    for _ in range(6):  # new q every call: each answer is that q's (warm starts do not leak)
        q = 3 * rng.standard_normal(len(lb))
        x_star = _box_oracle(H, q, lb, ub)
        hit_lower |= bool(np.any(x_star == lb))
        hit_upper |= bool(np.any(x_star == ub))
        x, ok, status, iters = qp.solve(q)
        assert ok is True or ok == True  # noqa: E712  (numpy bool from a comparison)
        assert status in ("optimal", "PROXQP_SOLVED", "solved", "found"), status
        assert isinstance(iters, int)
        if (solver, backend) == ("qpsolvers", "daqp"):
            assert iters == -1  # qpsolvers reports no iteration count for daqp
        else:
            assert iters > 0
        np.testing.assert_allclose(x, x_star, rtol=0, atol=1e-12 if exact else 1e-6)
    assert hit_lower and hit_upper  # both sides of the box were active somewhere
    # and an interior optimum (OSQP's own polishing would print "Polishing not needed" here)
    q = 1e-3 * rng.standard_normal(len(lb))
    x_star = -np.linalg.solve(H, q)
    assert np.all(x_star > lb) and np.all(x_star < ub)
    np.testing.assert_allclose(qp.solve(q)[0], x_star, rtol=0, atol=1e-12 if exact else 1e-6)
    assert capfd.readouterr().out == ""  # the back ends are quiet (OSQP polishing, verbosity off)


def test_daqp_box_qp_accepts_integer_bounds():
    from uvms_opt.control.qp import DaqpBoxQP

    H = np.diag([1.0, 2.0, 4.0])
    x, ok, status, _ = DaqpBoxQP(H, np.array([-1, -1, 0]), np.array([1, 1, 2]), _tol()).solve(
        np.array([-4.0, 1.0, 4.0]))
    assert ok and status == "optimal"
    np.testing.assert_allclose(x, [1.0, -0.5, 0.0], rtol=0, atol=1e-12)  # -q / h clipped


def test_qpsolvers_gets_a_sparse_matrix_where_the_backend_wants_one():
    import warnings

    from qpsolvers.warnings import SparseConversionWarning

    from uvms_opt.control.qp import QpsolversBoxQP

    H, lb, ub, rng = _box_problem()
    for backend in ("osqp", "proxqp", "daqp"):
        with warnings.catch_warnings():
            warnings.simplefilter("error", SparseConversionWarning)
            assert QpsolversBoxQP(H, lb, ub, _tol(), backend).solve(rng.standard_normal(4))[1]


def test_qpsolvers_failure_is_reported_with_a_nan_answer():
    """An empty box (lb > ub): daqp finds no point; the path says so and returns NaNs, not None."""
    from uvms_opt.control.qp import QpsolversBoxQP

    H, lb, ub, _ = _box_problem()
    x, ok, status, iters = QpsolversBoxQP(H, ub, lb, _tol(), "daqp").solve(np.ones(4))
    assert x.shape == (4,) and x.dtype == float and np.all(np.isnan(x))
    assert ok is False and status == "not found" and iters == -1


@pytest.mark.parametrize("backend", ["proxqp", "osqp"])
def test_qpsolvers_backends_honour_the_tolerances_they_are_given(backend):
    """Measured on this badly scaled box QP: at the backends' own defaults the error is 3e-6
    (proxqp) and 0.46 (osqp); at 1e-10 it is below 1e-9."""
    from uvms_opt.control.qp import QpsolversBoxQP

    H = np.diag([1e-2, 1.0, 1e2])
    lb, ub = -np.ones(3), np.ones(3)
    q = np.array([-5e-3, 0.3, -150.0])
    x = QpsolversBoxQP(H, lb, ub, _tol(1e-10, 100000), backend).solve(q)[0]
    np.testing.assert_allclose(x, _box_oracle(H, q, lb, ub), rtol=0, atol=1e-8)


def test_daqp_setup_failure_is_a_one_line_error():
    from uvms_opt.control.qp import DaqpBoxQP, QPError

    with pytest.raises(QPError, match=r"^daqp setup failed \(exit flag -5\)$"):  # -5: nonconvex
        DaqpBoxQP(-np.eye(3), -np.ones(3), np.ones(3), _tol())


def test_daqp_reports_its_iteration_limit():
    from uvms_opt.control.qp import DaqpBoxQP

    H, lb, ub, rng = _box_problem(n=6)
    lb, ub = 0.01 * lb, 0.01 * ub  # a tight box: many bounds active
    qp = DaqpBoxQP(H, lb, ub, _tol(max_iter=1))
    x, ok, status, iters = qp.solve(10 * rng.standard_normal(6))
    assert not ok and status == "iteration_limit"


def test_osqp_warm_start_reuses_the_last_solution():
    """The same q twice: the second solve starts at the answer (measured: 25 iterations
    against 100 cold; without the warm start 75, OSQP keeping only its adapted penalty)."""
    from uvms_opt.control.qp import OsqpBoxQP

    H, lb, ub, rng = _box_problem(1)
    qp = OsqpBoxQP(H, lb, ub, _tol(1e-8))
    q = 3 * rng.standard_normal(4)
    first = qp.solve(q)[3]
    again = qp.solve(q)[3]
    assert again <= first / 2, (first, again)


def test_osqp_honours_the_tolerances_it_is_given():
    """At 1e-10 the answer is the exact optimum to 1e-8; OSQP's own default (1e-3) is far looser."""
    from uvms_opt.control.qp import OsqpBoxQP

    H = np.diag([1e-2, 1.0, 1e2])  # badly scaled: a loose tolerance shows
    lb, ub = -np.ones(3), np.ones(3)
    q = np.array([-5e-3, 0.3, -150.0])
    x, ok, _, _ = OsqpBoxQP(H, lb, ub, _tol(1e-10, 100000)).solve(q)
    np.testing.assert_allclose(x, _box_oracle(H, q, lb, ub), rtol=0, atol=1e-8)


def _without(monkeypatch, module: str) -> None:
    """``importlib.import_module`` as seen by uvms_opt.control.qp, failing for ``module``."""
    import importlib

    from uvms_opt.control import qp as qp_mod

    real = importlib.import_module

    def fake(name, *a):
        if name == module:
            raise ImportError(name)
        return real(name, *a)

    monkeypatch.setattr(qp_mod.importlib, "import_module", fake)


@pytest.mark.parametrize("solver,module", [("proxsuite", "proxsuite"), ("osqp", "osqp"), ("daqp", "daqp"),
                                           ("qpsolvers", "qpsolvers")])
def test_a_missing_box_qp_package_is_named(solver, module, monkeypatch):
    from uvms_opt.control import qp as qp_mod

    _without(monkeypatch, module)
    H, lb, ub, _ = _box_problem()
    with pytest.raises(qp_mod.QPError, match=rf"^solver '{solver}' needs the {module} package "
                                             rf"\(pip install {module}\)$"):
        qp_mod.box_qp(solver, H, lb, ub, _tol())


@pytest.mark.parametrize("solver", ["daqp", "proxsuite"])
def test_a_missing_dense_qp_package_is_named(solver, monkeypatch):
    from uvms_opt.control import qp as qp_mod

    _without(monkeypatch, solver)
    H, lb, ub, _ = _box_problem()
    with pytest.raises(qp_mod.QPError, match=rf"^solver '{solver}' needs the {solver} package "
                                             rf"\(pip install {solver}\)$"):
        qp_mod.dense_qp(solver, H, np.zeros(4), np.zeros((0, 4)), lb, ub, np.zeros(0), np.zeros(0),
                        iter_limit=100, eps_abs=1e-9)


def test_an_unknown_box_qp_solver_is_a_one_line_error():
    from uvms_opt.control.qp import QPError, box_qp

    H, lb, ub, _ = _box_problem()
    with pytest.raises(QPError, match=r"^unknown box-QP solver 'gurobi'$"):
        box_qp("gurobi", H, lb, ub, _tol())


@pytest.mark.parametrize("solver", ["daqp", "proxsuite"])
def test_dense_qp_without_general_rows_is_the_clipped_diagonal_optimum(solver, capfd):
    """Diagonal H and no rows of A: the optimum is -g / h clipped to the box, by hand."""
    from uvms_opt.control.qp import dense_qp

    h, g = np.array([1.0, 2.0, 4.0, 0.5]), np.array([-2.0, 1.0, -0.4, 0.1])
    lb, ub = np.array([-0.5, -0.25, -1.0, -1.0]), np.array([1.0, 1.0, 1.0, 0.1])
    x = dense_qp(solver, np.diag(h), g, np.zeros((0, 4)), lb, ub, np.zeros(0), np.zeros(0),
                 iter_limit=100, eps_abs=1e-12)
    np.testing.assert_allclose(x, [1.0, -0.25, 0.1, -0.2], rtol=0, atol=1e-9)
    assert capfd.readouterr().out == ""


def test_dense_qp_rows_and_bounds_by_hand(capfd):
    """min 1/2 |z|^2 - z_0 - z_1 with z_0 + z_1 <= 1 (the row binds: z = (1/2, 1/2)) and
    z_0 - z_1 >= 0.5 (binds too: z = (3/4, 1/4)); box [-1, 1]^2."""
    from uvms_opt.control.qp import dense_qp

    A = np.array([[1.0, 1.0], [1.0, -1.0]])
    for solver in ("daqp", "proxsuite"):
        z = dense_qp(solver, np.eye(2), np.array([-1.0, -1.0]), A, -np.ones(2), np.ones(2),
                     np.array([-10.0, 0.5]), np.array([1.0, 10.0]), iter_limit=100, eps_abs=1e-12)
        np.testing.assert_allclose(z, [0.75, 0.25], rtol=0, atol=1e-9)
    assert capfd.readouterr().out == ""


def test_dense_daqp_honours_its_iteration_limit():
    from uvms_opt.control.qp import dense_qp

    H, lb, ub, rng = _box_problem(n=6)
    A = rng.standard_normal((4, 6))
    args = (H, 10 * rng.standard_normal(6), A, 0.01 * lb, 0.01 * ub, -0.001 * np.ones(4), 0.001 * np.ones(4))
    assert dense_qp("daqp", *args, iter_limit=1, eps_abs=1e-9) is None
    assert dense_qp("daqp", *args, iter_limit=1000, eps_abs=1e-9) is not None


def _polish_case():
    """Thrust-like bounds (span 60-110 N, lb + ub of either sign) and a request that drives
    several variables onto each side of the box."""
    H, _, _, rng = _box_problem(3, n=5)
    lb = np.array([-50.0, -20.0, -10.0, -40.0, -60.0])
    ub = np.array([50.0, 80.0, 70.0, 30.0, 40.0])
    q = np.array([900.0, -700.0, 40.0, -900.0, 600.0])
    return H, lb, ub, q


def test_polish_certifies_an_optimum_guess_in_one_iteration():
    """One iteration of the active-set polish suffices when the guess already sits on the
    optimum's bounds, exactly or within 1e-7 of the box span inside them (an iterative
    solver's answer): the bounds are read off the guess, and the answer is exact."""
    from uvms_opt.control.qp import ActiveSetPolish

    H, lb, ub, q = _polish_case()
    x_star = _box_oracle(H, q, lb, ub)
    at_lb, at_ub = x_star == lb, x_star == ub
    assert at_lb.sum() == 2 and at_ub.sum() == 2 and (lb + ub < 0)[at_lb].any() and (lb + ub < 0)[at_ub].any()
    polish = ActiveSetPolish(H, lb, ub, 1)
    span = ub - lb
    near = x_star + 1e-7 * span * (at_lb.astype(float) - at_ub.astype(float))  # moved inside the box
    for guess in (x_star, near):
        x, certified = polish(q, guess)
        assert certified
        np.testing.assert_allclose(x, x_star, rtol=0, atol=1e-12)
        assert np.all(x[at_lb] == lb[at_lb]) and np.all(x[at_ub] == ub[at_ub])
    # a guess far from the optimum's bounds is not certified in one iteration, and comes back unchanged
    guess = np.zeros(5)
    x, certified = polish(q, guess)
    assert not certified and x is guess
    # with enough iterations the polish finds the optimum from there
    x, certified = ActiveSetPolish(H, lb, ub, 50)(q, guess)
    assert certified
    np.testing.assert_allclose(x, x_star, rtol=0, atol=1e-12)


def test_polish_of_a_zero_request_is_zero_without_floating_point_warnings():
    import warnings

    from uvms_opt.control.qp import ActiveSetPolish

    H = np.diag([2.0, 1.0, 3.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        x, certified = ActiveSetPolish(H, -np.ones(3), np.ones(3), 5)(np.zeros(3), np.zeros(3))
    assert certified and np.array_equal(x, np.zeros(3))


def test_box_qp_default_qpsolvers_backend_is_daqp():
    from uvms_opt.control.qp import box_qp

    H, lb, ub, rng = _box_problem()
    qp = box_qp("qpsolvers", H, lb, ub, _tol())
    assert qp.exact is True
    q = rng.standard_normal(4)
    x, ok, status, iters = qp.solve(q)
    assert ok and iters == -1  # daqp through qpsolvers reports no iteration count
    np.testing.assert_allclose(x, _box_oracle(H, q, lb, ub), rtol=0, atol=1e-12)


def test_polish_of_an_all_zero_box_is_zero():
    """Every bound zero (e.g. every thruster failed): the only feasible point, certified."""
    from uvms_opt.control.qp import ActiveSetPolish

    H = np.diag([2.0, 1.0, 3.0])
    x, certified = ActiveSetPolish(H, np.zeros(3), np.zeros(3), 5)(np.array([1.0, -2.0, 0.5]), np.zeros(3))
    assert certified and np.array_equal(x, np.zeros(3))
