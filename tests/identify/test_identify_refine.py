"""The output-error refinement of an identification (uvms_opt.identify.refine, uvms-opt identify
--refine): the parametric model against the model rebuilt at other values, the shooting
residuals against the replay's predictor, its Jacobians against finite differences, the
Schur-reduced Gauss-Newton step against the dense normal equations, and (slow) the refinement of
the noisy excitation run of the plant of tests/identify/identify_helpers.py and its refusal on a
pure-surge run."""
from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from uvms_opt.dynamics import spatial as sp
from uvms_opt.dynamics.backend import NUMPY
from uvms_opt.dynamics.model import UVMSModel
from uvms_opt.dynamics.prescribed import prescribed_acceleration
from uvms_opt.identify import data, estimate, parameters, refine, validate

sys.path.insert(0, str(Path(__file__).parent))
import identify_helpers as H  # noqa: E402


def test_parametric_acceleration_is_the_model_at_other_values():
    """The symbolic-parameter vehicle acceleration equals Eq. (1) of the model rebuilt with the
    parameters at other values (every vehicle parameter moved, the CG by centimetres: the
    quadratic terms of the restoring moments exact), at random states, to 1e-10."""
    problem = H.nominal()
    params = parameters.select(problem, "vehicle")
    theta_sym, fn = refine.parametric_acceleration(problem, params)
    rng = np.random.default_rng(5)
    base = parameters.values(problem, params)
    n = problem.n_joints
    for _ in range(3):
        theta = base * rng.uniform(0.6, 1.4, len(base)) + rng.uniform(-0.5, 0.5, len(base)) * \
            np.array([p.group == "restoring" for p in params])
        model = UVMSModel(parameters.problem_with(problem, params, theta))
        q, qd, qdd = rng.uniform(-1, 1, n), rng.uniform(-0.5, 0.5, n), rng.uniform(-1, 1, n)
        ang = rng.uniform(-0.4, 0.4, 3)
        R = sp.rpy_matrix(NUMPY, *ang)
        nu, tau, cur = rng.uniform(-0.5, 0.5, 6), rng.uniform(-40, 40, 6), rng.uniform(-0.3, 0.3, 3)
        eta = np.r_[0.0, 0.0, 1.0, ang]
        want = prescribed_acceleration(model, q, eta, nu, qd, qdd, tau, cur, rotation=R)
        got = np.array(fn(q, eta, nu, qd, qdd, tau, cur, R, theta)).ravel()
        assert np.allclose(got, want, rtol=0, atol=1e-10 * (1 + np.abs(want).max())), (got, want)
    # and at the problem's own values it is the model itself
    want = prescribed_acceleration(UVMSModel(problem), q, eta, nu, qd, qdd, tau, cur, rotation=R)
    got = np.array(fn(q, eta, nu, qd, qdd, tau, cur, R, base)).ravel()
    assert np.allclose(got, want, rtol=0, atol=1e-12 * (1 + np.abs(want).max()))


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """A 3 s noise-free surge run of the plant (logged at 100 Hz) and the problem file's model."""
    nominal = H.nominal()
    plant = H.plant(H.surge_only(nominal, distance=0.5, duration=3.0))
    path = H.run(plant, tmp_path_factory.mktemp("refine") / "short.mcap")
    logs, _ = data.load_run(path, nominal)
    return nominal, plant, logs


def _shooting(problem, logs, names, horizon=1.0, at=None):
    """The interpreted shooting of ``logs`` with ``problem``'s model, its parameters at the
    values of ``at`` (default: its own), the ``names`` refined."""
    every = [p for p in parameters.all_parameters(problem) if p.group in refine.GROUPS]
    cols = [[p.name for p in every].index(n) for n in names]
    seg = refine._segments(logs, horizon)
    values = parameters.values(problem if at is None else at, every)
    return refine._Shooting(problem, every, values, cols, [seg], compile=False), seg


def test_shooting_residuals_are_the_replay_prediction(short_run):
    """The file's model with the plant's values (every vehicle parameter and the upper arm's
    C_D) and the logged initial states: the weighted residuals are the replay predictor's
    errors with the plant's problem times the channels' weights, to 1e-9 of the weighted scale;
    the initial sample's residual is zero."""
    nominal, plant, logs = short_run
    names = ["added_mass.surge", "quadratic_damping.surge", "restoring.moment_y"]
    sh, seg = _shooting(nominal, logs, names, at=plant)
    theta = parameters.values(plant, parameters.select(plant, ",".join(names)))
    (r, Jx, Jt), = sh.residuals(theta, [seg.Y[:, 0, :].copy()])
    assert r.shape == (seg.count, 9 * (seg.L + 1)) and Jx.shape[2] == 9 and Jt.shape[2] == 3
    e = r.reshape(seg.count, seg.L + 1, 9) / seg.weight
    _, ref, pred = validate.predictions(plant, logs, 1.0)
    k = seg.count * (seg.L + 1)
    assert np.max(np.abs(e[:, :, 0:6].reshape(-1, 6)[:k] - (pred - ref)[:k])) < 1e-9
    assert np.all(e[:, 0, :] == 0)


def test_shooting_jacobians_match_finite_differences(short_run):
    """The sensitivities to the parameters and to a segment's initial velocity and angles are
    the residuals' central differences (relative 1e-5 of each column's size)."""
    nominal, plant, logs = short_run
    names = ["added_mass.surge", "linear_damping.heave", "restoring.moment_x"]
    sh, seg = _shooting(nominal, logs, names, horizon=1.5)
    theta = parameters.values(nominal, parameters.select(nominal, ",".join(names)))
    x = seg.Y[:, 0, :].copy()
    (r, Jx, Jt), = sh.residuals(theta, [x])
    for j, h in ((0, 1e-4 * theta[0]), (1, 1e-4 * max(theta[1], 1.0)), (2, 1e-5)):
        tp, tm = theta.copy(), theta.copy()
        tp[j] += h
        tm[j] -= h
        fd = (sh.residuals(tp, [x])[0][0] - sh.residuals(tm, [x])[0][0]) / (2 * h)
        assert np.max(np.abs(fd - Jt[:, :, j])) < 1e-5 * np.max(np.abs(Jt[:, :, j])), j
    for j in (0, 5, 7):  # surge, yaw rate, pitch angle
        xp, xm = x.copy(), x.copy()
        xp[:, j] += 1e-6
        xm[:, j] -= 1e-6
        fd = (sh.residuals(theta, [xp])[0][0] - sh.residuals(theta, [xm])[0][0]) / 2e-6
        assert np.max(np.abs(fd - Jx[:, :, j])) < 1e-5 * np.max(np.abs(Jx[:, :, j])), j


def _blocks(rng, counts=(3, 4), m=14, p=5):
    return [(rng.standard_normal((c, m)), rng.standard_normal((c, m, refine.NX)), rng.standard_normal((c, m, p)))
            for c in counts]


def _dense(blocks):
    """The stacked Jacobian (all segments' states, then the parameters) and residual."""
    rows = sum(r.size for r, _, _ in blocks)
    nseg = sum(r.shape[0] for r, _, _ in blocks)
    p = blocks[0][2].shape[2]
    J = np.zeros((rows, nseg * refine.NX + p))
    res = np.zeros(rows)
    i = s = 0
    for r, Jx, Jt in blocks:
        for k in range(r.shape[0]):
            m = r.shape[1]
            J[i:i + m, s * refine.NX:(s + 1) * refine.NX] = Jx[k]
            J[i:i + m, nseg * refine.NX:] = Jt[k]
            res[i:i + m] = r[k]
            i += m
            s += 1
    return J, res


def test_reduced_step_equals_the_dense_normal_equations():
    """The Schur-reduced Gauss-Newton step (parameters, then each segment's initial state) is
    the dense normal equations' solution, to 1e-10; damped, it is the damped dense one."""
    rng = np.random.default_rng(2)
    blocks = _blocks(rng)
    J, res = _dense(blocks)
    p = blocks[0][2].shape[2]
    for lam in (0.0, 0.3):
        A = J.T @ J
        A = A + lam * np.diag(np.diag(A))
        want = np.linalg.solve(A, -J.T @ res)
        theta = np.zeros(p)
        d, dx, _ = refine._step(blocks, lam, theta, np.full(p, -np.inf), np.zeros(p, bool))
        got = np.concatenate([*(x.ravel() for x in dx), d])
        assert np.allclose(got, want, rtol=0, atol=1e-10 * np.abs(want).max())


def test_bounded_step_holds_the_bound_and_is_optimal_on_the_rest():
    """A parameter the step would take below its bound is held on it; the others solve the
    normal equations with it held (zero gradient of the Gauss-Newton model), and the held one's
    multiplier pushes into the bound."""
    rng = np.random.default_rng(3)
    blocks = _blocks(rng)
    J, res = _dense(blocks)
    p = blocks[0][2].shape[2]
    free_step, _, _ = refine._step(blocks, 0.0, np.zeros(p), np.full(p, -np.inf), np.zeros(p, bool))
    k = int(np.argmin(free_step))
    assert free_step[k] < 0
    lower = np.full(p, -np.inf)
    lower[k] = free_step[k] / 2  # the unconstrained step crosses it
    d, dx, _ = refine._step(blocks, 0.0, np.zeros(p), lower, np.zeros(p, bool))
    assert d[k] == lower[k] and np.all(d >= lower)
    w = np.concatenate([*(x.ravel() for x in dx), d])
    grad = J.T @ (res + J @ w)
    n_states = w.size - p
    free = np.ones(w.size, bool)
    free[n_states + k] = False
    assert np.max(np.abs(grad[free])) < 1e-9 * np.abs(J.T @ res).max()
    assert grad[n_states + k] > 0  # the model would go further down: the bound holds it


def test_consistency_names_the_parameters_that_disagree():
    """Hausman's comparison: equal or near values pass; a difference of 10 standard errors of
    the difference fails and names the parameter with its z."""
    names = ("a", "b", "c")
    ok, why = refine.consistent(names, [1.0, 2.0, 3.0], [0.1, 0.1, 0.1], [1.02, 2.0, 2.99], [0.01, 0.02, 0.03])
    assert ok and why == ""
    d = 10 * np.sqrt(0.1 ** 2 - 0.01 ** 2)
    ok, why = refine.consistent(names, [1.0, 2.0, 3.0], [0.1, 0.1, 0.1], [1.0, 2.0 + d, 3.0], [0.01, 0.01, 0.01])
    assert not ok and "b (" in why and "z = 10.0" in why and "a (" not in why and "c (" not in why


def test_refine_horizon_must_be_positive(capsys):
    """``--refine-horizon 0``: one line, exit 2, nothing written."""
    from uvms_opt.cli.main import main

    with pytest.raises(SystemExit) as e:
        main(["identify", "bluerov2_heavy_alpha5", "run.mcap", "--refine", "--refine-horizon", "0",
              "--out", "never.toml"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--refine-horizon" in err[-1] and "must be a finite number > 0" in err[-1]
    assert not Path("never.toml").exists()


@pytest.mark.slow
def test_refinement_of_the_excitation_run(tmp_path):
    """From the noisy excitation run's least squares (vehicle parameters and the links' C_D,
    the latter refined with their estimates as a prior): the refinement is kept, every refined
    added mass and quadratic damping within 2 % of the plant's (the least
    squares' bound is 5 %), at least 90 % of the 95 % intervals cover the plant's values, the
    residuals' variance per degree of freedom is that of the stated noise (0.9-1.1), the added
    masses' standard errors below the least squares', and the held-out prediction no worse than
    the least squares' (measured: see the README)."""
    nominal = H.excitation(H.nominal())
    plant = H.plant(nominal)
    run = H.run(plant, tmp_path / "excite.mcap")
    logs, _ = data.load_run(run, nominal)
    tq = data.load_joint_torque(run, nominal, logs)
    logs = H.noisy(logs, 1)
    params = parameters.select(nominal, "vehicle,link_drag")
    ls = estimate.identify_runs(nominal, params, [(logs, None, tq)])
    oe = refine.refine(ls, [logs])
    info = oe.refinement
    assert info.kept and info.converged, info.reason
    assert 0.9 < info.sigma2 < 1.1, info.sigma2
    truth = dict(zip([p.name for p in params], parameters.values(plant, params)))
    covered = []
    for e_ls, e in zip(ls.estimates, oe.estimates):
        if e.parameter.name not in info.parameters:
            assert e == e_ls
            continue
        t = truth[e.parameter.name]
        lo, hi = e.interval()
        covered.append(lo <= t <= hi)
        if e.parameter.group in ("added_mass", "quadratic_damping"):
            assert abs(e.value - t) <= 0.02 * abs(t), (e.parameter.name, e.value, t)
        if e.parameter.group == "added_mass":
            assert e.std_error < e_ls.std_error, e.parameter.name
    assert len(covered) >= 15 and np.mean(covered) >= 0.9, covered
    held_nominal = H.nominal(20.0)
    held, _ = data.load_run(H.run(H.plant(held_nominal), tmp_path / "held.mcap"), held_nominal)
    held = H.noisy(held, 2)

    def err(ident):
        return validate.prediction_error(parameters.problem_with(held_nominal, [e.parameter for e in ident.estimates],
                                                                 [e.value for e in ident.estimates]), held)[0]

    assert err(oe) <= 1.05 * err(ls), (err(oe), err(ls))


@pytest.mark.slow
def test_pure_surge_refinement_is_refused(tmp_path):
    """A pure-surge run leaves the other DOFs at the file's wrong values: the output error
    disagrees with the least squares on the surge terms (within 10 iterations), so the
    refinement is not kept and the estimates are the least squares'."""
    nominal = H.nominal()
    run = H.run(H.plant(H.surge_only(nominal)), tmp_path / "surge.mcap")
    logs, _ = data.load_run(run, nominal)
    logs = H.noisy(logs, 3)
    ls = estimate.identify_runs(nominal, parameters.select(nominal, "vehicle"), [(logs, None)])
    oe = refine.refine(ls, [logs], max_iterations=10)
    assert not oe.refinement.kept and "added_mass.surge" in oe.refinement.reason
    assert oe.estimates == ls.estimates
    assert np.array_equal(oe.problem.vehicle.added_mass, ls.problem.vehicle.added_mass)


def _refinement(ident, kept: bool):
    """A :class:`Refinement` of ``ident``'s identified surge added mass, 1 % up."""
    e = ident.value("added_mass.surge")
    return refine.Refinement(("added_mass.surge",), 2.0, 1.0, 3, 7, 2.0, True, 1.0, (1.0,) * 9,
                             (1.01 * e.value,), (0.1 * e.std_error,), kept, "" if kept else "disagrees: z = 9")


def test_cli_refine_writes_says_and_comments(tmp_path, capsys, monkeypatch):
    """``identify --refine`` calls the refinement with the runs and ``--refine-horizon``; the JSON
    carries it; the written file's comment says "refined by output error" only on the values of
    a refinement that was kept (the refinement itself: the slow tests above)."""
    from uvms_opt.cli.main import main
    from uvms_opt.identify import refine as refine_module

    nominal = H.nominal()
    run = H.run(H.plant(H.surge_only(nominal, distance=0.8, duration=8.0)), tmp_path / "surge.mcap")
    prob = tmp_path / "nominal.toml"
    prob.write_text(nominal.text)
    for kept in (True, False):
        calls = []

        def fake(ident, runs, horizon=refine.HORIZON_S, kept=kept, calls=calls):
            calls.append((len(runs), horizon))
            info = _refinement(ident, kept)
            if not kept:
                return dataclasses.replace(ident, refinement=info)
            est = tuple(dataclasses.replace(e, value=info.values[0]) if e.parameter.name == "added_mass.surge" else e
                        for e in ident.estimates)
            return dataclasses.replace(ident, estimates=est, refinement=info)

        monkeypatch.setattr(refine_module, "refine", fake)
        out = tmp_path / f"new_{kept}.toml"
        assert main(["identify", str(prob), run, "--params", "added_mass.surge,quadratic_damping.surge", "--refine",
                     "--refine-horizon", "1.5", "--json", "--out", str(out)]) == 0
        doc = json.loads(capsys.readouterr().out)
        assert calls == [(1, 1.5)]
        assert doc["refinement"]["kept"] is kept and doc["refinement"]["parameters"] == ["added_mass.surge"]
        line = next(ln for ln in out.read_text().splitlines() if ln.startswith("added_mass"))
        assert ("refined by output error" in line) is kept, line


def test_report_summary_line_of_a_refinement():
    """The report's summary line states the refinement's segments, iterations, sigma^2 and whether
    it was kept (with the reason when not); none without a refinement."""
    from uvms_opt.identify.report import _refinement_lines

    info = refine.Refinement(("added_mass.surge", "linear_damping.surge"), 5.0, 4.0, 4, 44, 2.0, True, 0.997,
                             (1.0,) * 9, (8.27, 10.47), (0.02, 0.13), True)
    (line,) = _refinement_lines({"refinement": info.summary()})
    assert "2 s segments, 44 of them" in line and "of 2 parameters" in line and "4 Gauss-Newton iterations" in line
    assert "sigma^2 0.997" in line and line.endswith("kept")
    bad = dataclasses.replace(info, kept=False, reason="disagrees: added_mass.surge z = 9")
    (line,) = _refinement_lines({"refinement": bad.summary()})
    assert line.endswith("not kept (disagrees: added_mass.surge z = 9)")
    assert _refinement_lines({}) == []
