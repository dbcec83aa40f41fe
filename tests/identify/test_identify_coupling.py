"""The symmetric 6x6 added mass (``--params added_mass_coupling``): the estimate is kept positive
semi-definite, and a plant with off-diagonal added masses is identified."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from uvms_opt.identify import data, estimate, parameters
from uvms_opt.identify.regressor import LinearSystem

sys.path.insert(0, str(Path(__file__).parent))
import identify_helpers as H  # noqa: E402


def test_an_indefinite_estimate_is_projected_by_least_squares():
    """A system whose least-squares M_A is indefinite: the constrained solution is positive
    semi-definite, costs more than the unconstrained one and no more than the eigenvalue-clipped
    estimate (the constraint's own least squares, not a projection)."""
    problem = H.nominal()
    params = parameters.select(problem, "added_mass,added_mass_coupling")
    rng = np.random.default_rng(0)
    p = len(params)
    A = rng.standard_normal((600, p))
    target = np.zeros(p)
    target[:6] = [1.0, 1.0, 1.0, 0.1, 0.1, 0.1]
    target[[i for i, q in enumerate(params) if q.name == "added_mass_coupling.surge_pitch"]] = 0.6  # indefinite
    b = A @ target + 0.01 * rng.standard_normal(600)
    sysm = LinearSystem(A, b, np.zeros(100, int), np.zeros(p), 6)
    free = np.ones(p, bool)
    theta = np.linalg.lstsq(A, b, rcond=None)[0]
    M, _ = estimate._added_mass(problem, params, theta)
    assert np.linalg.eigvalsh(M)[0] < -0.1
    fit = estimate._Fit(theta, np.full(p, 0.01), np.ones(600), 1.0)
    lower = np.array([q.lower for q in params])
    out = estimate._psd(problem, params, sysm, fit, free, lower)
    Mc, _ = estimate._added_mass(problem, params, out.theta)
    assert np.linalg.eigvalsh(Mc)[0] >= -1e-6
    ev, V = np.linalg.eigh(M)
    clipped = theta.copy()
    Mp = (V * np.maximum(ev, 0)) @ V.T
    for k, i, j in estimate._added_mass(problem, params, theta)[1]:
        clipped[k] = Mp[i, j]

    def cost(th):
        return float(np.sum((A @ th - b) ** 2))

    assert cost(theta) < cost(out.theta) <= cost(np.maximum(clipped, lower)) + 1e-9
    assert np.all(out.theta[:6] >= 0)


@pytest.mark.slow
def test_off_diagonal_added_mass_is_identified(tmp_path):
    """A plant with M_A[surge, pitch] = 0.4 kg m and M_A[sway, roll] = -0.3 kg m (and the other
    changes of identify_helpers): from the noise-free excitation run both within 5 %, the
    diagonal within 1 %, the zero couplings within 0.05 of the scale, M_A positive definite."""
    nominal = H.excitation(H.nominal())
    coupling = parameters.select(nominal, "added_mass_coupling.surge_pitch,added_mass_coupling.sway_roll")
    plant = parameters.problem_with(H.plant(nominal), coupling, [0.4, -0.3])
    run = H.run(plant, tmp_path / "coupled.mcap")
    logs, _ = data.load_run(run, nominal)
    params = parameters.select(nominal, "vehicle,added_mass_coupling")
    res = estimate.identify_runs(nominal, params, [(logs, None)], copies=0)
    truth = dict(zip([p.name for p in params], parameters.values(plant, params)))
    scale = dict(zip([p.name for p in params], parameters.floors(nominal, params)))
    for e in res.estimates:
        t = truth[e.parameter.name]
        if e.parameter.group == "added_mass":
            assert e.identified and abs(e.value - t) <= 0.01 * t, (e.parameter.name, e.value, t)
        elif e.parameter.group == parameters.COUPLING:
            tol = 0.05 * abs(t) if t else 0.05 * scale[e.parameter.name]
            assert e.value == 0.0 or abs(e.value - t) <= tol, (e.parameter.name, e.value, t)
    for name in ("added_mass_coupling.surge_pitch", "added_mass_coupling.sway_roll"):
        assert res.value(name).identified
    assert np.linalg.eigvalsh(res.problem.vehicle.added_mass)[0] > 0
