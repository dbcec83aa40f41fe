"""Guards written from the mutation runs of the dynamics code (README, "Mutation testing"):
each test kills mutants of ``uvms_opt/dynamics/hydro.py``, ``spatial.py`` or ``integrators.py``
that every other dynamics test let through, by checking the code term by term against
numbers written out here.

Hydrodynamics: the link of ``single_cylinder.toml`` (r = 0.05 m, L = 0.5 m, axis = link x,
centre = centre of mass = (-0.25, 0, 0), so the axis passes through the link frame's origin),
given a first normal axis ``n`` that is not the default one and unequal skin-friction
coefficients, so that every component is told apart.  The cylinder axes are written out:
``a`` (axis), ``n`` (first normal), ``b = a x n`` (second normal).
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from conftest import raw_problem, variant

from uvms_opt.dynamics import hydro
from uvms_opt.dynamics import spatial as sp
from uvms_opt.dynamics.backend import CASADI, NUMPY
from uvms_opt.dynamics.integrators import rk4
from uvms_opt.dynamics.model import UVMSModel

# ---------------------------------------------------------------------- hydro.py
RAW = raw_problem("single_cylinder")
LINK = RAW["manipulator"]["links"][0]
RHO = RAW["environment"]["water_density"]
NU_W = RAW["environment"]["kinematic_viscosity"]
R, L = LINK["cylinder"]["radius"], LINK["cylinder"]["length"]
CENTER = np.array(LINK["cylinder"]["center"], float)
A = np.array([1.0, 0.0, 0.0])  # the file's cylinder axis (link x)
N = np.array([0.0, 0.6, 0.8])  # a first normal that is not the default (z x a = link y)
BN = np.cross(A, N)  # (0, -0.8, 0.6)
SKIN = [0.3, 1.1, 2.0]  # N s/m: axial, along n, along b (all different)
C_AX = 0.9  # axial drag coefficient (not the default 0.82)


def _link(skin=SKIN, normal=True, drag_coefficient=True):
    def edit(raw):
        lk = raw["manipulator"]["links"][0]
        lk["skin_friction"] = list(skin)
        lk["axial_drag_coefficient"] = C_AX
        if normal:
            lk["cylinder"]["normal"] = list(N)
        if not drag_coefficient:
            del lk["drag_coefficient"]
    return variant("single_cylinder", edit).manipulator.links[0]


def _points(lk, drag_model, n_points=3, scale=1.0):
    return hydro.drag_points(lk, RHO, NU_W, drag_model, n_points, scale=scale)


def _translation_wrench(v, cd, skin, c_ax=C_AX):
    """By hand: a pure translation ``v`` (link frame) moves every point of the link at ``v``;
    componentwise in (a, n, b) the force is ``(quad_i |u_i| + D_S,i) u_i`` with
    ``quad = (1/2 rho C_ax pi r^2, 1/2 rho C_D 2 r L, 1/2 rho C_D 2 r L)``, acting at the
    cylinder's centre (the drag points' weighted mean)."""
    u = np.array([A @ v, N @ v, BN @ v])
    quad = np.array([0.5 * RHO * c_ax * math.pi * R**2, 0.5 * RHO * cd * 2 * R * L, 0.5 * RHO * cd * 2 * R * L])
    fc = (quad * np.abs(u) + np.asarray(skin, float)) * u
    f = fc[0] * A + fc[1] * N + fc[2] * BN
    return np.r_[f, np.cross(CENTER, f)]


@pytest.mark.parametrize("drag_model, n_points", [("lumped", 1), ("strip", 3), ("strip", 5)])
@pytest.mark.parametrize("v", [(0.4, -0.3, 0.7), (-0.9, 0.5, 0.2)])
def test_translation_drag_and_skin_friction_by_hand(drag_model, n_points, v):
    """Axial drag, cross-flow drag on the given normal axes and the three skin-friction
    components, for the lumped model and the strip model (whose Gauss weights sum to 1: a
    uniform motion gives the lumped force); the defaults (``abs_eps`` 0) are the exact |u|,
    and ``D(v) v`` of the matrix form is the same wrench."""
    lk = _link()
    v = np.asarray(v, float)
    pts = _points(lk, drag_model, n_points)
    twist = np.r_[v, np.zeros(3)]
    expected = _translation_wrench(v, LINK["drag_coefficient"], SKIN)
    np.testing.assert_allclose(hydro.link_damping_wrench(NUMPY, pts, twist), expected, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(hydro.link_damping_matrix(NUMPY, pts, twist) @ twist, expected, rtol=1e-12, atol=1e-14)
    d, _P = hydro.point_damping(NUMPY, pts[0], twist)
    u = np.array([A @ v, N @ v, BN @ v])
    w0 = 1.0 if drag_model == "lumped" else pts[0].lin[0] / SKIN[0]  # the point's Gauss weight
    quad = np.array([0.5 * RHO * C_AX * math.pi * R**2, 0.5 * RHO * 2 * R * L, 0.5 * RHO * 2 * R * L]) * w0
    np.testing.assert_allclose(d, quad * np.abs(u) + w0 * np.asarray(SKIN), rtol=1e-12)


@pytest.mark.parametrize("drag_model, n_points", [("lumped", 1), ("strip", 4)])
@pytest.mark.parametrize("omega", [1.7, -0.6])
def test_spin_skin_friction_by_hand(drag_model, n_points, omega):
    """Spin about the cylinder axis (through the link origin here, so no point of the axis
    moves): only the skin-friction moment ``D_S,axial r^2 omega`` about the axis remains, in
    the wrench and in the matrix form."""
    lk = _link()
    pts = _points(lk, drag_model, n_points)
    twist = np.r_[np.zeros(3), omega * A]
    expected = np.r_[np.zeros(3), SKIN[0] * R**2 * omega * A]
    np.testing.assert_allclose(hydro.link_damping_wrench(NUMPY, pts, twist), expected, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(hydro.link_damping_matrix(NUMPY, pts, twist) @ twist, expected, rtol=1e-12, atol=1e-15)


def test_default_normal_is_z_cross_axis():
    """Without ``normal`` the first normal is ``z x a`` (link y here): the cross-flow and
    skin-friction components land on (y, z), not on the given (n, b)."""
    lk = _link(normal=False)
    v = np.array([0.1, 0.5, -0.4])
    got = hydro.link_damping_wrench(NUMPY, _points(lk, "lumped"), np.r_[v, np.zeros(3)])
    u = np.array([v[0], v[1], v[2]])  # a = x, n = y, b = z
    quad = np.array([0.5 * RHO * C_AX * math.pi * R**2, 0.5 * RHO * 2 * R * L, 0.5 * RHO * 2 * R * L])
    f = (quad * np.abs(u) + np.asarray(SKIN)) * u
    np.testing.assert_allclose(got, np.r_[f, np.cross(CENTER, f)], rtol=1e-12)
    with_normal = hydro.link_damping_wrench(NUMPY, _points(_link(), "lumped"), np.r_[v, np.zeros(3)])
    assert np.abs(with_normal - got).max() > 1.0  # the given normal matters


@pytest.mark.parametrize("speed, cd", [(3.5, 0.7), (2.9, 1 - 0.6 * 0.09 * 2.4), (1.0, 1.0), (6.0, 0.4)])
def test_reynolds_number_uses_the_diameter(speed, cd):
    """Without a fixed C_D the cross-flow drag follows Table 1 at ``Rn = 2 r |u_n| / nu``;
    in the critical range 2e5-5e5 the C1 fall ``1 - 0.6 s^2 (3 - 2 s)``, ``s = (Rn - 2e5) / 3e5``
    (3.5 m/s: Rn = 3.5e5, s = 1/2, C_D = 0.7)."""
    lk = _link(skin=[0.0, 0.0, 0.0], drag_coefficient=False)
    v = speed * N
    got = hydro.link_damping_wrench(NUMPY, _points(lk, "lumped"), np.r_[v, np.zeros(3)])
    np.testing.assert_allclose(got, _translation_wrench(v, cd, [0.0, 0.0, 0.0]), rtol=1e-10)


def test_link_drag_scales_with_the_damping_scale():
    """``damping_scale`` multiplies every link drag and skin-friction coefficient: the joint's
    drag torque (vehicle held still, no joint friction in the file) doubles exactly."""
    p = variant("single_cylinder", lambda raw: raw["manipulator"]["links"][0].update(skin_friction=list(SKIN)))
    zeta, zero = np.r_[np.zeros(6), 1.3], np.zeros(7)

    def drag_torque(m):
        return m.inverse_dynamics([0.4], np.zeros(6), zeta, zero)[6] - m.inverse_dynamics([0.4], np.zeros(6), zero,
                                                                                          zero)[6]
    base = drag_torque(p.model)
    assert abs(base) > 0.1
    np.testing.assert_allclose(drag_torque(UVMSModel(p, damping_scale=2.0)), 2 * base, rtol=1e-12)


def test_link_added_inertia_about_its_normal_axes():
    """A yaw acceleration of the vehicle turns the link (horizontal, forward, at q = 0) about
    its normal axis y (= body z): the yaw moment from the water is the vehicle's N_r plus the
    link's added inertia about its centre, ``pi rho r^2 L^3 / 12``, plus its transverse added
    mass ``pi rho r^2 L`` at the centre's 0.25 m from the yaw axis (strip theory); a pitch
    acceleration (about the link's other normal z) the same with the vehicle's M_q."""
    p = variant("single_cylinder", lambda raw: None)
    wet, dry_water = p.model, UVMSModel(p, added_mass_scale=0.0)
    a_t = math.pi * RHO * R**2 * L
    d = 0.25  # the link centre's distance from CO, along body x
    for dof, vehicle in ((5, RAW["vehicle"]["added_mass"][5]), (4, RAW["vehicle"]["added_mass"][4])):
        acc = np.zeros(7)
        acc[dof] = 1.0

        def inertial(m, acc=acc):
            return m.inverse_dynamics([0.0], np.zeros(6), np.zeros(7), acc) - m.inverse_dynamics(
                [0.0], np.zeros(6), np.zeros(7), np.zeros(7))
        diff = inertial(wet) - inertial(dry_water)
        np.testing.assert_allclose(diff[dof], vehicle + a_t * L**2 / 12 + a_t * d**2, rtol=1e-12)


@pytest.mark.parametrize("eps", [1e-3, 0.5, 1.0])
def test_smoothed_abs_by_hand(eps):
    """``sqrt(x^2 + eps^2) - eps``: 0 at 0, even, below |x| and above |x| - eps."""
    x = np.array([-3.0, -0.7, -1e-4, 0.0, 2e-3, 0.4, 5.0])
    s = np.asarray(hydro.smooth_abs(NUMPY, x, eps))
    np.testing.assert_allclose(s, np.sqrt(x * x + eps * eps) - eps, rtol=1e-15, atol=1e-16)
    assert s[3] == 0.0 and np.all(s <= np.abs(x)) and np.all(s >= np.abs(x) - eps)
    np.testing.assert_array_equal(hydro.smooth_abs(NUMPY, x, 0.0), np.abs(x))


# ---------------------------------------------------------------------- spatial.py
def test_axis_rotation_about_z_and_x_is_exactly_rot_z_and_rot_x():
    """The documented shortcut: about the axes z and x (the DH joints) ``axis_rotation`` is
    bit for bit ``rot_z`` / ``rot_x`` (Rodrigues' formula differs in the last bits: 1 - (1 -
    cos a) is not cos a), so DH models keep their exact matrices."""
    for a in np.linspace(-7.0, 7.0, 57):
        assert np.array_equal(sp.axis_rotation(NUMPY, [0.0, 0.0, 1.0], a), sp.rot_z(NUMPY, a))
        assert np.array_equal(sp.axis_rotation(NUMPY, [1.0, 0.0, 0.0], a), sp.rot_x(NUMPY, a))


def _orthonormal_right_handed(E):
    np.testing.assert_allclose(E.T @ E, np.eye(3), atol=1e-14)
    assert np.linalg.det(E) == pytest.approx(1.0, abs=1e-14)


def test_rotation_from_axis_by_hand():
    """First column the normalised axis, second the normal made orthogonal to it and
    normalised (Gram-Schmidt), third their cross product; without a normal ``z x axis``, or
    ``x x axis`` once ``|axis_z| >= 0.9`` (0.9 itself included)."""
    E = sp.rotation_from_axis([2.0, 0.0, 0.0])  # not unit
    np.testing.assert_allclose(E, [[1, 0, 0], [0, 1, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(sp.rotation_from_axis([0.0, 0.0, 3.0])[:, 1], [0, -1, 0], atol=1e-15)  # x x z
    for axis in ([0.1, 0.3, 0.95], [0.2, -0.5, 0.4]):  # |z| >= 0.9 and < 0.9, off the xz plane
        x = np.asarray(axis) / np.linalg.norm(axis)
        y = np.cross([1.0, 0.0, 0.0] if abs(x[2]) >= 0.9 else [0.0, 0.0, 1.0], x)
        np.testing.assert_allclose(sp.rotation_from_axis(axis)[:, 1], y / np.linalg.norm(y), atol=1e-15)
    edge = np.array([0.4358898943540674, 0.0, 0.9])  # normalised, its z is exactly 0.9
    assert (edge / np.linalg.norm(edge))[2] == 0.9
    y = np.cross([1.0, 0.0, 0.0], edge / np.linalg.norm(edge))
    np.testing.assert_allclose(sp.rotation_from_axis(edge)[:, 1], y / np.linalg.norm(y), atol=1e-15)
    rng = np.random.default_rng(3)
    for _ in range(20):
        axis, normal = rng.normal(size=3) * 2.0, rng.normal(size=3) * 3.0  # neither unit nor orthogonal
        x = axis / np.linalg.norm(axis)
        yn = normal - (normal @ x) * x
        given, default = sp.rotation_from_axis(axis, normal), sp.rotation_from_axis(axis)
        for E in (given, default):
            _orthonormal_right_handed(E)
            np.testing.assert_allclose(E[:, 0], x, atol=1e-15)
        np.testing.assert_allclose(given[:, 1], yn / np.linalg.norm(yn), atol=1e-14)


@pytest.mark.parametrize("backend", ["numpy", "casadi"])
def test_rotation_to_quaternion_on_ties(backend):
    """Half turns about (x + y), (x + z), (y + z) and (x + y + z): the largest diagonal terms
    of R tie exactly; Shepperd's method must still pick exactly one candidate (the first),
    on numpy and on CasADi (where the pick is a sum of the candidates)."""
    B = NUMPY if backend == "numpy" else CASADI
    for n in ([1, 1, 0], [1, 0, 1], [0, 1, 1], [1, 1, 1]):
        n = np.asarray(n, float) / np.linalg.norm(n)
        R = 2 * np.outer(n, n) - np.eye(3)
        assert np.count_nonzero(np.diag(R) == np.diag(R).max()) >= 2
        q = sp.rotation_to_quaternion(B, R if B is NUMPY else ca.DM(R))
        q = np.asarray(q, float).ravel()
        np.testing.assert_allclose(q, np.r_[0.0, n], atol=1e-15)  # (0, n): w = 0, the first candidate's sign


def test_euler_to_quaternion_of_a_list():
    """Angles (3) or a pose (6) as plain lists: yaw pi/2 is ``[cos pi/4, 0, 0, sin pi/4]``."""
    h = math.sqrt(0.5)
    np.testing.assert_allclose(sp.euler_to_quaternion(NUMPY, [0.0, 0.0, math.pi / 2]), [h, 0, 0, h], atol=1e-16)
    np.testing.assert_allclose(sp.euler_to_quaternion(NUMPY, [1.0, 2.0, 3.0, 0.0, 0.0, math.pi / 2]), [h, 0, 0, h],
                               atol=1e-16)


@pytest.mark.parametrize("theta", [math.pi / 2, -math.pi / 2])
def test_quaternion_to_euler_at_gimbal_lock(theta):
    """Pitch +-pi/2 with roll = yaw = -3 rad: ``2 (w y - z x)`` comes out 1 ulp beyond +-1;
    the clip keeps ``theta`` at +-pi/2 instead of NaN."""
    q = np.asarray(sp.euler_to_quaternion(NUMPY, [-3.0, theta, -3.0]))
    q = q / np.linalg.norm(q)
    assert abs(2 * (q[0] * q[2] - q[3] * q[1])) > 1.0  # the rounding this test is about
    assert float(sp.quaternion_to_euler(NUMPY, q)[1]) == pytest.approx(theta, abs=1e-7)


# ---------------------------------------------------------------------- integrators.py
def test_rk4_default_is_one_classical_step():
    """Without ``steps``, one RK4 step over ``h``, its four stages written out."""
    def f(x, u):
        return np.array([x[1], -math.sin(x[0]) + u])
    x, u, h = np.array([0.7, -0.2]), 0.3, 0.4
    k1 = f(x, u)
    k2 = f(x + h / 2 * k1, u)
    k3 = f(x + h / 2 * k2, u)
    k4 = f(x + h * k3, u)
    np.testing.assert_allclose(rk4(f, x, u, h), x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), rtol=1e-15, atol=1e-16)
