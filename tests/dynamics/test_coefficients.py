"""Coefficient guards: the model's loads against the numbers of the problem file, read from
its text (``tomllib``), not from the model's attributes.

The algorithms of the model cross-check each other (RNEA = closed form = ABA), but they
share the hydrodynamic constants, so a wrong coefficient passes every cross-check.  Each test
here isolates one coefficient by a difference of two models that differ only in it (so the
arm's own loads cancel) and compares with the formula of the paper or of Fossen written out
here with the file's numbers.
"""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from conftest import random_state, raw_problem

from uvms_opt.config.problem import parse_problem

NAME = "bluerov2_heavy_alpha5"
RAW = raw_problem(NAME)
V = RAW["vehicle"]
RHO = RAW["environment"]["water_density"]
G = RAW["environment"]["gravity"]
Q0 = np.array(RAW["scenario"]["initial"]["q"], float)
ETA0 = np.zeros(6)


def _model(edit=None):
    raw = copy.deepcopy(RAW)
    if edit is not None:
        edit(raw)
    return parse_problem(raw, file=f"{NAME}(coefficients)").model


def _no_vehicle_damping(raw):
    raw["vehicle"]["linear_damping"] = [0.0] * 6
    raw["vehicle"]["quadratic_damping"] = [0.0] * 6


def _no_vehicle_added_mass(raw):
    raw["vehicle"]["added_mass"] = [0.0] * 6


def _tau(m, zeta, zeta_dot, current=None):
    return m.inverse_dynamics(Q0, ETA0, zeta, zeta_dot, current=current)


def _inertial(m, a):
    """The part of ``tau`` that a pure acceleration ``a`` from rest adds (weight removed)."""
    return _tau(m, np.zeros_like(a), a) - _tau(m, np.zeros_like(a), np.zeros_like(a))


@pytest.mark.parametrize("dof", [0, 1, 2, 5], ids=["surge", "sway", "heave", "yaw"])
@pytest.mark.parametrize("speed", [0.3, -0.7])
def test_vehicle_damping_at_constant_speed(dof, speed):
    """At a constant speed in one DOF the vehicle's damping is ``(D_lin + D_quad |s|) s``:
    the difference between the model and the same model without vehicle damping (the arm's
    drag, Coriolis and weight cancel) is exactly that, in that DOF only."""
    zeta = np.zeros(6 + len(Q0))
    zeta[dof] = speed
    diff = _tau(_model(), zeta, np.zeros_like(zeta)) - _tau(_model(_no_vehicle_damping), zeta, np.zeros_like(zeta))
    expected = np.zeros_like(zeta)
    expected[dof] = V["linear_damping"][dof] * speed + V["quadratic_damping"][dof] * abs(speed) * speed
    np.testing.assert_allclose(diff, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("dof", range(6), ids=["u", "v", "w", "p", "q", "r"])
def test_vehicle_added_mass_under_pure_acceleration(dof):
    """At rest, a unit acceleration in one DOF needs the added mass of that DOF more force,
    and nothing elsewhere (the file's diagonal added mass)."""
    a = np.zeros(6 + len(Q0))
    a[dof] = 1.0
    diff = _inertial(_model(), a) - _inertial(_model(_no_vehicle_added_mass), a)
    expected = np.zeros_like(a)
    expected[dof] = V["added_mass"][dof]
    np.testing.assert_allclose(diff, expected, rtol=1e-12, atol=1e-12)


def test_vehicle_rigid_mass_under_pure_acceleration():
    """Doubling the vehicle's mass and inertia (CG at CO in the file) adds ``m`` to the force
    of a unit linear acceleration and ``I_ii`` to the moment of a unit angular one."""
    assert V["center_of_gravity"] == [0.0, 0.0, 0.0]

    def heavier(raw):
        raw["vehicle"]["mass"] = 2 * V["mass"]
        raw["vehicle"]["inertia"] = [2 * x for x in V["inertia"]]
    zero = np.zeros(6 + len(Q0))
    for dof in range(6):
        a = zero.copy()
        a[dof] = 1.0
        diff = _inertial(_model(heavier), a) - _inertial(_model(), a)
        expected = zero.copy()
        expected[dof] = V["mass"] if dof < 3 else V["inertia"][dof - 3]
        np.testing.assert_allclose(diff, expected, rtol=1e-12, atol=1e-12)


def _link_axis_in_body(m, k):
    """Link k's cylinder axis in the body frame at ``Q0`` (unit)."""
    R, _p = m.link_poses(Q0)[k + 1]
    return R @ np.asarray(RAW["manipulator"]["links"][k]["cylinder"]["axis"], float)


@pytest.mark.parametrize("k", [1, 3])
def test_link_axial_added_mass(k):
    """A link accelerated along its cylinder axis (the vehicle accelerating along it, the arm
    locked): adding ``dm`` to the link's mass adds ``dm + 0.1 dm`` to the force along the
    axis -- its rigid mass and the axial added mass, 10 % of the link's mass (Sec. 2.2 of
    the paper; docs/model.md)."""
    dm = 0.5

    def heavier(raw):
        raw["manipulator"]["links"][k]["mass"] += dm
    m = _model()
    e = _link_axis_in_body(m, k)
    a = np.r_[e, np.zeros(3 + len(Q0))]
    diff = _inertial(_model(heavier), a) - _inertial(m, a)
    np.testing.assert_allclose(diff[:3] @ e, 1.1 * dm, rtol=1e-12)


def _link_normal_in_body(m, k):
    """A unit vector normal to link k's cylinder axis, in the body frame at ``Q0``."""
    e = _link_axis_in_body(m, k)
    n = np.cross(e, [0.0, 0.0, 1.0] if abs(e[2]) < 0.9 else [1.0, 0.0, 0.0])
    return n / np.linalg.norm(n)


@pytest.mark.parametrize("k", [1, 3])
@pytest.mark.parametrize("s", [1.3, 0.4])
def test_link_added_mass_scale_by_hand(k, s):
    """``added_mass_scale = s`` on link k scales its whole added-mass tensor: a link accelerated
    along its cylinder axis (the vehicle accelerating, the arm locked) needs ``(s - 1)`` times
    the axial added mass ``0.1 m_k`` more force along the axis, accelerated across it ``(s - 1)``
    times the transverse ``pi rho r^2 L`` more (Sec. 2.2 of the paper, with the file's mass,
    radius and length), and nothing off those directions."""
    lk = RAW["manipulator"]["links"][k]
    r, length = lk["cylinder"]["radius"], lk["cylinder"]["length"]

    def scaled(raw):
        raw["manipulator"]["links"][k]["added_mass_scale"] = s
    m, ms = _model(), _model(scaled)
    assert ms.problem.manipulator.links[k].added_mass_scale == s
    for direction, added in ((_link_axis_in_body(m, k), 0.1 * lk["mass"]),
                             (_link_normal_in_body(m, k), math.pi * RHO * r**2 * length)):
        a = np.r_[direction, np.zeros(3 + len(Q0))]
        diff = _inertial(ms, a) - _inertial(m, a)
        np.testing.assert_allclose(diff[:3], (s - 1) * added * direction, rtol=1e-12, atol=1e-14)


def test_link_added_mass_scale_is_affine_and_composes():
    """The mass matrix and the inverse dynamics are affine in a link's ``added_mass_scale``
    (``M(2) - M(1) = M(1) - M(0)``, the scale 0 set past the parser's > 0 check), the link's
    added mass is exactly ``s`` times the file's, and a plant's model-wide factor multiplies it
    (``UVMSModel(p, ka)``: ``ka s``); the other links' added mass and every rigid-body inertia
    stay."""
    import dataclasses

    from uvms_opt.dynamics.model import UVMSModel

    base = parse_problem(copy.deepcopy(RAW), file=f"{NAME}(coefficients)")
    k = 1

    def with_scale(s):
        man = base.manipulator
        links = list(man.links)
        links[k] = dataclasses.replace(links[k], added_mass_scale=s)
        return dataclasses.replace(base, manipulator=dataclasses.replace(man, links=tuple(links)))
    M = {s: UVMSModel(with_scale(s)).mass_matrix(Q0) for s in (0.0, 0.5, 1.0, 1.5, 2.0)}
    scale = np.abs(M[1.0]).max()
    assert np.abs(M[2.0] - M[1.0] - (M[1.0] - M[0.0])).max() <= 1e-12 * scale
    assert np.abs(M[1.5] - M[1.0] - (M[1.0] - M[0.5])).max() <= 1e-12 * scale
    assert np.abs(M[2.0] - M[1.0]).max() > 1e-3 * scale  # the link's added mass is not negligible
    # the inverse dynamics too (Munk terms v_r x* (I_a v_r) included): what identification needs
    rng = np.random.default_rng(4)
    models = {s: UVMSModel(with_scale(s)) for s in (0.0, 1.0, 2.0)}
    for _ in range(3):
        q, eta, zeta, zeta_dot = random_state(rng, len(Q0))
        Vc = rng.uniform(-0.3, 0.3, 3)
        tau = {s: m.inverse_dynamics(q, eta, zeta, zeta_dot, current=Vc) for s, m in models.items()}
        assert np.abs(tau[2.0] - tau[1.0] - (tau[1.0] - tau[0.0])).max() <= 1e-12 * np.abs(tau[1.0]).max()
        assert np.abs(tau[2.0] - tau[1.0]).max() > 1e-6 * np.abs(tau[1.0]).max()
    nominal = UVMSModel(base)
    for ka, s in ((1.0, 1.3), (0.8, 1.3), (1.25, 0.5)):
        m = UVMSModel(with_scale(s), added_mass_scale=ka)
        for j, (lc, lc0) in enumerate(zip(m.links, nominal.links)):
            np.testing.assert_allclose(lc.I_a, ka * (s if j == k else 1.0) * lc0.I_a, rtol=1e-15, atol=0)
            np.testing.assert_array_equal(lc.I_rb, lc0.I_rb)


@pytest.mark.parametrize("k", [1, 3])
def test_link_axial_drag(k):
    """A link moving along its cylinder axis at speed ``s`` (the vehicle translating along it,
    the arm locked) feels the axial drag ``1/2 rho C_ax pi r^2 s |s|`` against the motion: the
    force it adds to the vehicle's, with the file's radius and the file's (default) axial
    coefficient, and nothing from the cross-flow term."""
    s = 0.8
    lk = RAW["manipulator"]["links"][k]
    c_ax = lk.get("axial_drag_coefficient", 0.82)  # problems/README.md: Hoerner's 0.82 by default

    def no_axial(raw):
        raw["manipulator"]["links"][k]["axial_drag_coefficient"] = 0.0
    m = _model()
    e = _link_axis_in_body(m, k)
    zeta = np.r_[s * e, np.zeros(3 + len(Q0))]
    zero = np.zeros_like(zeta)
    diff = _tau(m, zeta, zero) - _tau(_model(no_axial), zeta, zero)
    r = lk["cylinder"]["radius"]
    expected = 0.5 * RHO * c_ax * math.pi * r**2 * s * abs(s)
    np.testing.assert_allclose(diff[:3], expected * e, rtol=1e-12, atol=1e-15)


def test_current_direction_by_hand():
    """A vehicle held still in a current needs a force against the current (the water drags it
    along); without the arm's drag and the vehicle's restoring forces that force is exactly
    ``-(X_u + X_u|u| |V|) V`` for a current along the body x axis; a free vehicle accelerates
    along the current."""
    Vc = np.array([0.4, 0.0, 0.0])  # NED north = body x at zero attitude
    zero = np.zeros(6 + len(Q0))
    m, m0 = _model(), _model(_no_vehicle_damping)
    hold = _tau(m, zero, zero, current=Vc) - _tau(m0, zero, zero, current=Vc)
    u = Vc[0]
    np.testing.assert_allclose(hold[:3], [-(V["linear_damping"][0] * u + V["quadratic_damping"][0] * u * u), 0, 0],
                               rtol=1e-12, atol=1e-12)
    # the full model: holding force against the current, free acceleration along it
    assert _tau(m, zero, zero, current=Vc)[0] - _tau(m, zero, zero)[0] < 0
    free = m.forward_dynamics(Q0, ETA0, zero, m.restoring_forces(Q0, ETA0), current=Vc)
    assert free[0] > 0.1 and abs(free[1]) < 0.2 * free[0]


def test_weight_and_buoyancy_by_hand():
    """At rest and level, the vertical restoring force is ``-(W - B)`` of vehicle and links
    from the file's masses and volumes (the links' volumes default to their cylinders'):
    Fossen's ``g(eta)``, so holding a heavy vehicle needs a force up (NED -z)."""
    m = _model()
    links = RAW["manipulator"]["links"]
    vols = [lk.get("displaced_volume", math.pi * lk["cylinder"]["radius"] ** 2 * lk["cylinder"]["length"])
            for lk in links]
    mass = V["mass"] + sum(lk["mass"] for lk in links)
    vol = V["displaced_volume"] + sum(vols)
    g = m.restoring_forces(Q0, ETA0)
    np.testing.assert_allclose(g[2], -(mass - RHO * vol) * G, rtol=1e-12)
    np.testing.assert_allclose(g[:2], 0.0, atol=1e-12)
