"""A plant of scaled rigid-body masses (``UVMSModel.perturbed(mass_scale=k)``, ``[scenario]
mass_error``): the vehicle's and every link's mass and inertia times ``k``, nothing else.

Analytic identities: without water the mass matrix and the restoring forces are linear in the
masses and inertias (the joint armature, a rotor's reflected inertia, is not a link's mass), so
``M_k = k M_1`` and ``g_k = k g_1``; in water the added mass and the buoyancy do not move, so
``M_k - M_1 = (k - 1) M_dry`` and ``g_k - g_1 = (k - 1) g_dry``.
"""
from __future__ import annotations

import numpy as np
import pytest
from conftest import MODEL_PROBLEMS, assert_close, load_test_problem, random_state

from uvms_opt.config.scenario import Payload
from uvms_opt.dynamics import spatial as sp
from uvms_opt.dynamics.backend import NUMPY
from uvms_opt.dynamics.model import UVMSModel

K = 1.05


def _armature(model) -> np.ndarray:
    """(nv, nv): the joint armature on the joint diagonal of M (not scaled with the masses)."""
    return np.diag(np.r_[np.zeros(6), model.joint_armature])


@pytest.mark.parametrize("name", MODEL_PROBLEMS)
def test_dry_mass_matrix_scales_with_the_masses(name):
    p = load_test_problem(name)
    dry1, dryk = p.model.dry(), p.model.perturbed(mass_scale=K).dry()
    assert dryk.mass_scale == K
    A = _armature(dry1)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, eta, _, _ = random_state(rng, dry1.n_joints)
        assert_close(dryk.mass_matrix(q) - A, K * (dry1.mass_matrix(q) - A), 1e-12, "dry M_k = k M_1")
        assert_close(dryk.restoring_forces(q, eta), K * dry1.restoring_forces(q, eta), 1e-12, "dry g_k = k g_1")


@pytest.mark.parametrize("name", MODEL_PROBLEMS)
def test_wet_mass_matrix_keeps_the_added_mass(name):
    """In water only the rigid-body part grows: ``M_k - M_1 = (k - 1) M_dry`` (the added mass,
    whose link axial term is 10 % of the nominal link mass, is the same in both)."""
    p = load_test_problem(name)
    m1, mk = p.model, p.model.perturbed(mass_scale=K)
    assert m1.hydrodynamics
    dry = m1.dry()
    A = _armature(m1)
    for lc1, lck in zip(m1.links, mk.links):
        np.testing.assert_array_equal(lck.I_a, lc1.I_a)
        assert lck.buoyancy_mass == lc1.buoyancy_mass and lck.mass == K * lc1.mass
    np.testing.assert_array_equal(mk.vehicle_I_a, m1.vehicle_I_a)
    rng = np.random.default_rng(5)
    for _ in range(5):
        q, eta, _, _ = random_state(rng, m1.n_joints)
        assert_close(mk.mass_matrix(q) - m1.mass_matrix(q), (K - 1) * (dry.mass_matrix(q) - A), 1e-10, "M_k - M_1")
        # weight grows, buoyancy stays: the difference is the extra weight alone
        assert_close(mk.restoring_forces(q, eta) - m1.restoring_forces(q, eta),
                     (K - 1) * dry.restoring_forces(q, eta), 1e-10, "g_k - g_1")


def test_restoring_force_on_the_vehicle_by_hand():
    """The force rows of ``g`` at a tilted attitude by hand (Fossen's g(eta), NED z down):
    ``g[0:3] = -(W - B) R(eta)^T e3`` with the whole system's weight ``W = k g sum(m)`` and its
    buoyancy ``B = rho g sum(V)`` unchanged."""
    p = load_test_problem("bluerov2_heavy_alpha5")
    mk = p.model.perturbed(mass_scale=K)
    rho, grav = p.environment.water_density, p.environment.gravity
    links = p.manipulator.links
    W = K * grav * (p.vehicle.mass + sum(lk.mass for lk in links))
    B = rho * grav * (p.vehicle.displaced_volume + sum(lk.displaced_volume for lk in links))
    q = np.array([0.3, 1.2, 2.0, -0.4])
    eta = np.array([0.5, -0.2, 1.0, 0.4, -0.3, 1.1])
    R = sp.rpy_matrix(NUMPY, *eta[3:6])
    np.testing.assert_allclose(mk.restoring_forces(q, eta)[0:3], -(W - B) * R.T @ np.array([0.0, 0.0, 1.0]),
                               rtol=1e-12, atol=1e-12)
    wb1, wbk = p.model.weight_and_buoyancy(), mk.weight_and_buoyancy()
    for part in ("vehicle", "arm"):
        assert wbk[part][0] == pytest.approx(K * wb1[part][0], rel=1e-15) and wbk[part][1] == wb1[part][1]


def test_variants_keep_the_mass_scale():
    p = load_test_problem("bluerov2_heavy_alpha5")
    mk = p.model.perturbed(1.2, 0.8, Payload(0.3, 1e-4), mass_scale=K)
    assert (mk.added_mass_scale, mk.damping_scale, mk.mass_scale) == (1.2, 0.8, K)
    assert mk.smoothed(0.01).mass_scale == K and mk.smoothed(0.01).added_mass_scale == 1.2
    assert mk.dry().mass_scale == K and mk.dry().payload == mk.payload
    # the positional form of existing callers: masses nominal
    assert p.model.perturbed(1.2, 0.8).mass_scale == 1.0 and p.model.perturbed(1.2, 0.8, None).payload is None
    # the payload is not one of the scaled masses: it adds its own mass to the scaled link's
    loaded1, loadedk = p.model.perturbed(payload=Payload(0.3, 0.0)), p.model.perturbed(payload=Payload(0.3, 0.0),
                                                                                     mass_scale=K)
    q = np.array([0.3, 1.2, 2.0, -0.4])
    dry = p.model.dry()
    assert_close(loadedk.mass_matrix(q) - loaded1.mass_matrix(q), (K - 1) * (dry.mass_matrix(q) - _armature(dry)),
                 1e-10, "payload unscaled")


def test_unit_scale_is_the_nominal_model_exactly():
    p = load_test_problem("general_joints")
    one = UVMSModel(p, mass_scale=1.0)
    q, eta, zeta, zeta_dot = random_state(np.random.default_rng(1), one.n_joints)
    np.testing.assert_array_equal(one.mass_matrix(q), p.model.mass_matrix(q))
    np.testing.assert_array_equal(one.inverse_dynamics(q, eta, zeta, zeta_dot),
                                  p.model.inverse_dynamics(q, eta, zeta, zeta_dot))
