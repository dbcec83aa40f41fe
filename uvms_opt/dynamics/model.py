"""The underwater vehicle-manipulator model of Schjølberg & Fossen (1994).

Conventions (as in the paper): earth frame NED, vehicle body frame FRD with origin CO;
``eta = [x, y, z, phi, theta, psi]`` (earth frame, m and rad, zyx Euler angles);
``nu = [u, v, w, p, q, r]`` (body frame, m/s and rad/s); ``q`` joint coordinates (rad, m for a prismatic joint);
``zeta = [nu; qdot]`` of length ``nv = 6 + N``; generalized forces ``tau = [tau_r; tau_m]``
(body-frame wrench on the vehicle at CO [N; N m], then joint torques N m).
A ``current`` is the earth-frame (NED) water velocity (m/s, 3), assumed constant and
irrotational; ``None`` means the problem's.

Every public method runs on numpy arrays (returns numpy) and on CasADi SX/MX symbols
(returns CasADi expressions): the same code, see :mod:`uvms_opt.dynamics.backend`.

Formulation.  Each body k (vehicle k = 0, links 1..N) has a body twist ``v_k = J_k(q) zeta``
in its own frame and a 6x6 generalized inertia ``I_k = I_RB,k + I_A,k`` about its frame
origin.  With the water moving at ``V_c``, the velocity relative to the water is
``zeta_r = zeta - zeta_c`` with ``zeta_c = [R^T V_c; 0; 0]`` (a uniform current is a pure
translation, so every link's relative twist is ``J_k zeta_r``).  Rigid-body loads act on
absolute motion, added mass (Kirchhoff's equations, which contain the Munk moment),
drag and skin friction on relative motion (Fossen 2021, Ch. 10).  Because the rigid-body
equations are Galilean invariant, the whole model is

    M(q) zeta_r_dot + C(q, zeta_r) zeta_r + D(q, zeta_r) zeta_r + g(q, eta) = tau,
    zeta_r_dot = zeta_dot + [w x (R^T V_c); 0; 0],

which is Eq. (14) of the paper with the current in (without current ``zeta_r = zeta``).
``C`` uses the factorisation of docs/model.md ("The closed form, Eq. (14)"), so ``Mdot - 2C`` is
skew-symmetric (Section 2.4).

This module holds the model's constants, the loads and the recursive algorithms (RNEA, ABA);
the closed form's assembly is in :mod:`uvms_opt.dynamics.closed_form`, the kinematics and the
earth-fixed model of Eq. (19) in :mod:`uvms_opt.dynamics.kinematics`, the links' load-time
constants in :mod:`uvms_opt.dynamics.links`.
"""
from __future__ import annotations

import dataclasses
from functools import cached_property

import numpy as np

from uvms_opt.dynamics import closed_form, hydro, kinematics
from uvms_opt.dynamics import spatial as sp
from uvms_opt.dynamics.backend import NUMPY, backend_for
from uvms_opt.dynamics.kinematics import EarthFrameModel
from uvms_opt.dynamics.links import link_constants, with_payload

_E3 = np.array([0.0, 0.0, 1.0])


def _body_wrench(B, I_rb, I_a, v, vr, a, ar):
    """Rigid-body and added-mass wrench ``I_rb a + v x* (I_rb v) + I_a a_r + v_r x* (I_a v_r)``
    (6, body axes about its frame origin) of a body moving at ``v`` (absolute) and ``v_r``
    (relative to the water) with accelerations ``a`` (None: without the ``I_rb a`` term) and
    ``a_r``."""
    f = sp.cross_force(B, v, I_rb @ v)
    f = f if a is None else I_rb @ a + f
    return f + I_a @ ar + sp.cross_force(B, vr, I_a @ vr)


class UVMSModel:
    """Dynamics and kinematics of a vehicle carrying a serial arm (see the module docstring).

    Parameters
    ----------
    problem : uvms_opt.config.problem.Problem
        The validated problem; the model is immutable and depends on nothing else.
    """

    def __init__(self, problem, added_mass_scale: float = 1.0, damping_scale: float = 1.0,
                 abs_eps: float = 0.0, payload=None, *, mass_scale: float = 1.0):
        """``added_mass_scale`` and ``damping_scale`` multiply every added-mass and every
        damping/drag coefficient (vehicle and links), ``mass_scale`` the vehicle's and every
        link's rigid-body mass and inertia (not their displaced volumes, added mass or centres):
        a perturbed plant for mismatch studies.
        ``abs_eps`` > 0 replaces ``|v|`` in the quadratic damping and drag by
        ``sqrt(v^2 + eps^2) - eps`` (m/s, rad/s): a twice-differentiable model for optimizers.
        ``payload`` (a :class:`uvms_opt.config.scenario.Payload`, optional): a point mass with a
        displaced volume rigidly attached at the end-effector point (see :func:`with_payload`)."""
        self.problem, self.payload, self.abs_eps = problem, payload, float(abs_eps)
        self.added_mass_scale, self.damping_scale = ka, kd = float(added_mass_scale), float(damping_scale)
        self.mass_scale = km = float(mass_scale)
        env, veh, man = problem.environment, problem.vehicle, problem.manipulator
        self.n_joints = len(man.links)
        self.nv = 6 + self.n_joints
        self.hydrodynamics = bool(env.hydrodynamics)
        wet = self.hydrodynamics
        rho, self.gravity = env.water_density, env.gravity
        self.current = np.asarray(env.current, float) if wet else np.zeros(3)
        # vehicle
        self.vehicle_mass = km * veh.mass
        self.vehicle_I_rb = sp.rigid_inertia(NUMPY, self.vehicle_mass, veh.center_of_gravity, km * veh.inertia)
        self.vehicle_I_a = ka * veh.added_mass if wet else np.zeros((6, 6))
        self.vehicle_D_lin = kd * veh.linear_damping if wet else np.zeros((6, 6))
        self.vehicle_D_quad = kd * veh.quadratic_damping if wet else np.zeros(6)
        self.vehicle_cog = np.asarray(veh.center_of_gravity, float)
        self.vehicle_cob = np.asarray(veh.center_of_buoyancy, float)
        self.vehicle_buoyancy_mass = rho * veh.displaced_volume if wet else 0.0
        # manipulator
        self.base_R = sp.rpy_matrix(NUMPY, *man.base.rpy)
        self.base_p = np.asarray(man.base.position, float)
        self.ee_R = sp.rpy_matrix(NUMPY, *man.end_effector.rpy)
        self.ee_p = np.asarray(man.end_effector.position, float)
        links = [link_constants(lk, env, man, ka, kd, km) for lk in man.links]
        if payload is not None:
            links[-1] = with_payload(links[-1], payload.mass, rho * payload.volume if wet else 0.0, self.ee_p)
        self.links = tuple(links)
        self.joint_armature = np.array([lk.joint.armature for lk in man.links])
        self.joint_damping = np.array([lk.joint.damping for lk in man.links])
        self.task = man.task
        self.task_rows = [("x", "y", "z", "wx", "wy", "wz").index(t) for t in man.task]

    # ------------------------------------------------------------------ variants
    def perturbed(self, added_mass_scale: float = 1.0, damping_scale: float = 1.0, payload=None, *,
                  mass_scale: float = 1.0) -> UVMSModel:
        """The same problem with scaled added mass, damping and rigid-body masses and an optional
        end-effector payload (see ``__init__``): a plant that differs from the controller's model."""
        return UVMSModel(self.problem, added_mass_scale, damping_scale, self.abs_eps, payload, mass_scale=mass_scale)

    def smoothed(self, abs_eps: float) -> UVMSModel:
        """The same model with ``|v|`` smoothed (see ``__init__``), for optimizers."""
        return UVMSModel(self.problem, self.added_mass_scale, self.damping_scale, abs_eps, self.payload,
                         mass_scale=self.mass_scale)

    def dry(self) -> UVMSModel:
        """The same system with every water effect off (no added mass, damping, drag,
        buoyancy or current), its masses scaled alike: the rigid multibody system Pinocchio computes."""
        p = self.problem
        env = dataclasses.replace(p.environment, hydrodynamics=False, current=np.zeros(3))
        return UVMSModel(dataclasses.replace(p, environment=env), payload=self.payload, mass_scale=self.mass_scale)

    # ------------------------------------------------------------------ helpers
    def _current(self, current):
        return self.current if current is None else current

    def _inputs(self, *args):
        B = backend_for(*args)
        return B, [None if a is None else B.asvec(a) for a in args]

    def _link_transforms(self, B, q):
        """Parent-to-child rotation and position of every link frame: the vehicle body for
        link 1 (through the base frame {0}), frame {k-1} for link k, by the link's joint
        placement ``T(pre) Motion(axis, q + offset) T(post)``."""
        out = []
        for k, lc in enumerate(self.links):
            x = q[k] + lc.offset
            if lc.prismatic:
                Rm, pm = B.asmat(np.eye(3)), B.asvec(lc.axis) * x
            else:
                Rm, pm = sp.axis_rotation(B, lc.axis, x), B.zeros(3)
            R = Rm @ B.asmat(lc.R_post)
            p = pm + Rm @ B.asvec(lc.p_post)
            R_pre, p_pre = (lc.R_pre, lc.p_pre) if k else (self.base_R @ lc.R_pre, self.base_p + self.base_R @ lc.p_pre)
            if not np.array_equal(R_pre, np.eye(3)):
                R, p = B.asmat(R_pre) @ R, B.asmat(R_pre) @ p
            if np.any(p_pre):
                p = B.asvec(p_pre) + p
            out.append((R, p))
        return out

    def _outward(self, B, q, R=None):
        """The outward pass over the links k = 0..N-1 (link frames {1}..{N}), base to tip: yields
        ``(k, lc, X, S, Rpc, Rk)`` with the link's constants ``lc``, the 6x6 motion transform
        ``X`` from its parent frame, its joint motion subspace ``S`` (6, own frame), the
        parent-to-child rotation ``Rpc`` and, given the body-to-NED rotation ``R``, its axes in
        NED ``Rk`` (else None)."""
        Rk = R
        for k, ((Rpc, ppc), lc) in enumerate(zip(self._link_transforms(B, q), self.links)):
            Rk = None if Rk is None else Rk @ Rpc
            yield k, lc, sp.motion_transform(B, Rpc, ppc), B.asvec(lc.S), Rpc, Rk

    def link_poses(self, q, eta=None):
        """Rotation and origin of the manipulator base frame {0} and of each link frame {1}..{N}
        (N + 1 pairs ``(R, p)``, base first).

        Without ``eta``: in the vehicle body frame (FRD), ``R`` the frame's axes in body
        coordinates, ``p`` its origin from CO (m).  With ``eta`` (6: NED m, zyx Euler rad): in the
        NED earth frame, ``R`` the frame's axes in NED, ``p`` its origin (NED, m).
        """
        B, (q, eta) = self._inputs(q, eta)
        poses = [(B.asmat(self.base_R), B.asvec(self.base_p))]
        Rc, pc = B.eye(3), B.zeros(3)
        for R, p in self._link_transforms(B, q):
            pc = pc + Rc @ p
            Rc = Rc @ R
            poses.append((Rc, pc))
        if eta is None:
            return poses
        Re = sp.rpy_matrix(B, eta[3], eta[4], eta[5])
        return [(Re @ R, eta[0:3] + Re @ p) for R, p in poses]

    def _external_wrench(self, B, R_earth_k, mass, com, buoy_mass, cob):
        """Weight at the centre of gravity plus buoyancy at the centre of buoyancy, as a wrench
        on the body about its frame origin (body axes); NED z is down."""
        gk = R_earth_k.T @ B.asvec(_E3 * self.gravity)
        fw, fb = mass * gk, -buoy_mass * gk
        com, cob = B.asvec(com), B.asvec(cob)
        return B.vcat([fw + fb, B.cross(com, fw) + B.cross(cob, fb)])

    def _vehicle_damping_wrench(self, B, nu_r):
        d = B.asvec(self.vehicle_D_quad) * hydro.smooth_abs(B, nu_r, self.abs_eps)
        return B.asmat(self.vehicle_D_lin) @ nu_r + d * nu_r

    def _vehicle_damping_matrix(self, B, nu_r):
        d = B.asvec(self.vehicle_D_quad) * hydro.smooth_abs(B, nu_r, self.abs_eps)
        return B.asmat(self.vehicle_D_lin) + B.diag(d)

    def _vehicle_loads(self, B, R, v0, v0r, a0, a0r):
        """The vehicle's wrench (6, body frame at CO): rigid body and added mass
        (:func:`_body_wrench`), damping on the relative velocity ``v0r``, minus weight and
        buoyancy; ``a0`` None leaves out ``I_rb a0`` (the bias of the ABA)."""
        return (_body_wrench(B, B.asmat(self.vehicle_I_rb), B.asmat(self.vehicle_I_a), v0, v0r, a0, a0r)
                + self._vehicle_damping_wrench(B, v0r)
                - self._external_wrench(B, R, self.vehicle_mass, self.vehicle_cog,
                                        self.vehicle_buoyancy_mass, self.vehicle_cob))

    def _link_loads(self, B, lc, Rk, v, vr, a, ar):
        """Link ``lc``'s wrench (6, own frame about its origin): rigid body and added mass, minus
        weight and buoyancy (axes ``Rk`` in NED), plus drag and skin friction on ``vr``."""
        f = (_body_wrench(B, B.asmat(lc.I_rb), B.asmat(lc.I_a), v, vr, a, ar)
             - self._external_wrench(B, Rk, lc.mass, lc.com, lc.buoyancy_mass, lc.cob))
        if lc.drag:
            f = f + hydro.link_damping_wrench(B, lc.drag, vr, self.abs_eps)
        return f

    # ------------------------------------------------------------------ recursive algorithms
    def _rotation(self, B, eta, rotation):
        """Body-to-earth rotation: from eta's zyx Euler angles, or the one given (e.g. from a
        unit quaternion, as the simulator integrates it)."""
        return sp.rpy_matrix(B, eta[3], eta[4], eta[5]) if rotation is None else B.asmat(rotation)
    def inverse_dynamics(self, q, eta, zeta, zeta_dot, current=None, rotation=None):
        """Generalized forces ``tau`` (nv) for the motion ``zeta_dot`` (recursive Newton-Euler).

        Eqs. (4)-(8) and (22)-(27) of the paper in spatial-vector form, with the vehicle
        velocity as the base velocity (Section 2.3) and the loads of Section 2.2: added mass
        through Kirchhoff's equations (Munk moment included once), drag and skin friction on
        the velocity relative to the water, weight and buoyancy.  Rigid-body terms use the
        absolute motion, hydrodynamic terms the relative motion.

        Parameters: q (N,) rad; eta (6,) earth; zeta (nv,) [nu body; qdot]; zeta_dot (nv,)
        body-frame derivatives; current (3,) NED m/s; rotation (3, 3) optional body-to-earth
        rotation used instead of the one of eta's Euler angles.  Returns tau (nv,).
        """
        tau, _ = self._rnea(q, eta, zeta, zeta_dot, current, rotation)
        return tau

    def interaction_wrench(self, q, eta, zeta, zeta_dot, current=None):
        """The arm's part ``sigma`` (6, body frame at CO, [N; N m]) of the vehicle equation,
        Eqs. (11)-(13): the force and moment the vehicle transmits through the manipulator base
        to move and hold the arm (the arm acts on the vehicle with ``-sigma``), so that
        ``tau_r = (vehicle-alone terms) + sigma``."""
        _, sigma = self._rnea(q, eta, zeta, zeta_dot, current, None)
        return sigma

    def _rnea(self, q, eta, zeta, zeta_dot, current, rotation):
        B, (q, eta, zeta, zeta_dot, Vc) = self._inputs(q, eta, zeta, zeta_dot, self._current(current))
        n = self.n_joints
        R = self._rotation(B, eta, rotation)
        qd, qdd = zeta[6:], zeta_dot[6:]
        # vehicle
        uc = R.T @ Vc
        v0, a0 = zeta[0:6], zeta_dot[0:6]
        v0r = v0 - B.vcat([uc, B.zeros(3)])
        a0r = a0 + B.vcat([B.cross(v0[3:6], uc), B.zeros(3)])
        f0 = self._vehicle_loads(B, R, v0, v0r, a0, a0r)
        # outward: link twists and accelerations, absolute and relative
        Xs, fs = [], []
        v, a, vr, ar = v0, a0, v0r, a0r
        for k, lc, X, S, _, Rk in self._outward(B, q, R):
            Sq = S * qd[k]
            v = X @ v + Sq
            a = X @ a + S * qdd[k] + sp.cross_motion(B, v, Sq)
            vr = X @ vr + Sq
            ar = X @ ar + S * qdd[k] + sp.cross_motion(B, vr, Sq)
            Xs.append(X)
            fs.append(self._link_loads(B, lc, Rk, v, vr, a, ar))
        # inward: force passed from link k to its parent, joint torques (Eq. 8)
        taus = [None] * n
        for k in range(n - 1, -1, -1):
            # joint armature (reflected rotor inertia) and viscous joint friction act on q alone
            taus[k] = (B.dot(B.asvec(self.links[k].S), fs[k]) + self.joint_armature[k] * qdd[k]
                       + self.joint_damping[k] * qd[k])
            fp = Xs[k].T @ fs[k]
            if k > 0:
                fs[k - 1] = fs[k - 1] + fp
            else:
                sigma = fp
        tau_r = f0 + sigma
        return B.vcat([tau_r] + [B.vcat([t]) for t in taus]), sigma

    def forward_dynamics(self, q, eta, zeta, tau, current=None, rotation=None):
        """Generalized accelerations ``zeta_dot`` (nv) under ``tau`` (articulated-body algorithm).

        Featherstone's floating-base ABA with each body's inertia ``I_RB + I_A`` and the
        velocity-dependent, hydrodynamic and restoring loads as bias wrenches; only a 6x6
        system is solved, at the vehicle.  Same arguments as :meth:`inverse_dynamics`.
        """
        B, (q, eta, zeta, tau, Vc) = self._inputs(q, eta, zeta, tau, self._current(current))
        n = self.n_joints
        R = self._rotation(B, eta, rotation)
        qd = zeta[6:]
        uc = R.T @ Vc
        v0 = zeta[0:6]
        v0r = v0 - B.vcat([uc, B.zeros(3)])
        IA = [B.asmat(self.vehicle_I_rb) + B.asmat(self.vehicle_I_a)]
        pA = [self._vehicle_loads(B, R, v0, v0r, None, B.vcat([B.cross(v0[3:6], uc), B.zeros(3)]))]
        Xs, Ss, cs = [], [], []
        v, vr = v0, v0r
        for k, lc, X, S, _, Rk in self._outward(B, q, R):
            Sq = S * qd[k]
            v = X @ v + Sq
            vr = X @ vr + Sq
            c = sp.cross_motion(B, v, Sq)  # equals the relative one: v - vr is a pure translation
            uck = Rk.T @ Vc
            delta = B.vcat([B.cross(v[3:6], uck), B.zeros(3)])  # relative minus absolute acceleration
            Xs.append(X)
            Ss.append(S)
            cs.append(c)
            IA.append(B.asmat(lc.I_rb) + B.asmat(lc.I_a))
            pA.append(self._link_loads(B, lc, Rk, v, vr, None, delta))
        # inward: articulated inertias
        Us, ds, us = [None] * n, [None] * n, [None] * n
        for k in range(n - 1, -1, -1):
            S = Ss[k]
            I_art = IA[k + 1]
            U = I_art @ S
            d = B.dot(S, U) + self.joint_armature[k]
            u = tau[6 + k] - B.dot(S, pA[k + 1]) - self.joint_damping[k] * qd[k]
            Ia = I_art - B.outer(U, U) / d
            pa = pA[k + 1] + Ia @ cs[k] + U * (u / d)
            X = Xs[k]
            IA[k] = IA[k] + X.T @ Ia @ X
            pA[k] = pA[k] + X.T @ pa
            Us[k], ds[k], us[k] = U, d, u
        a0 = B.solve(IA[0], tau[0:6] - pA[0])
        qdds = []
        a = a0
        for k in range(n):
            a = Xs[k] @ a + cs[k]
            qdd = (us[k] - B.dot(Us[k], a)) / ds[k]
            a = a + Ss[k] * qdd
            qdds.append(qdd)
        return B.vcat([a0] + [B.vcat([x]) for x in qdds])

    def link_twists(self, q, eta, zeta, current=None, rotation=None):
        """Per link k = 1..N: ``(v_r, R)``, its twist relative to the water (6, link frame k,
        [m/s; rad/s]) and its rotation (link axes in NED)."""
        B, (q, eta, zeta, Vc) = self._inputs(q, eta, zeta, self._current(current))
        R = self._rotation(B, eta, rotation)
        vr = zeta[0:6] - B.vcat([R.T @ Vc, B.zeros(3)])
        out = []
        for k, _, X, S, _, Rk in self._outward(B, q, R):
            vr = X @ vr + S * zeta[6 + k]
            out.append((vr, Rk))
        return out

    def generalized_force(self, q, wrenches):
        """``sum_k J_k^T w_k`` (nv): the generalized force of external wrenches ``w_k`` (6 each,
        [N; N m] about the origin of link frame k, link axes) acting on links 1..N."""
        B, (q,) = self._inputs(q)
        Xs = [X for _, _, X, _, _, _ in self._outward(B, q)]
        taus = [None] * self.n_joints
        f = B.zeros(6)
        for k in range(self.n_joints - 1, -1, -1):
            f = f + B.asvec(wrenches[k])
            taus[k] = B.dot(B.asvec(self.links[k].S), f)
            f = Xs[k].T @ f
        return B.vcat([f] + [B.vcat([t]) for t in taus])

    # ------------------------------------------------------------------ closed form, Eq. (14)
    def mass_matrix(self, q):
        """M(q) (nv x nv), rigid-body plus added inertia: ``sum_k J_k^T I_k J_k``. Symmetric
        positive definite."""
        B, (q,) = self._inputs(q)
        return closed_form.mass_matrix(self, B, q)

    def coriolis_matrix(self, q, zeta, eta=None, current=None):
        """C(q, zeta) (nv x nv): ``sum_k J_k^T (I_k Jdot_k + B(I_k v_k) J_k)``, Coriolis,
        centripetal and Munk terms of rigid body and added mass (Fossen's m2c form for the
        vehicle).  ``Mdot - 2C`` is skew-symmetric.

        ``zeta`` is the velocity relative to the water.  If ``eta`` is given together with a
        nonzero current, ``zeta`` is taken as absolute and converted with
        :meth:`relative_velocity` first.
        """
        B, (q, zeta) = self._inputs(q, zeta)
        return closed_form.coriolis_matrix(self, B, q, self._maybe_relative(B, zeta, eta, current))

    def damping_matrix(self, q, zeta, eta=None, current=None):
        """D(q, zeta) (nv x nv): vehicle ``D_lin + diag(D_q |nu_r|)`` plus, per link,
        ``J_k^T D_k(v_k) J_k`` from skin friction and quadratic drag (lumped at the centre of
        mass, or strip theory).  Symmetric positive semi-definite.  ``zeta`` relative to the
        water (see :meth:`coriolis_matrix` for ``eta``/``current``)."""
        B, (q, zeta) = self._inputs(q, zeta)
        return closed_form.damping_matrix(self, B, q, self._maybe_relative(B, zeta, eta, current))

    def restoring_forces(self, q, eta):
        """g(q, eta) (nv): generalized weight and buoyancy forces (minus the generalized
        external force of gravity and buoyancy, as Fossen's g(eta))."""
        B, (q, eta) = self._inputs(q, eta)
        return closed_form.restoring_forces(self, B, q, eta)

    def current_velocity(self, eta, current=None):
        """``zeta_c = [R(eta)^T V_c; 0; 0]`` (nv): the generalized velocity of the water."""
        B, (eta, Vc) = self._inputs(eta, self._current(current))
        R = sp.rpy_matrix(B, eta[3], eta[4], eta[5])
        return B.vcat([R.T @ Vc, B.zeros(3 + self.n_joints)])

    def relative_velocity(self, eta, zeta, current=None):
        """``zeta_r = zeta - zeta_c`` (nv), the velocity relative to the water."""
        B, (eta, zeta) = self._inputs(eta, zeta)
        return zeta - self.current_velocity(eta, current)

    def relative_acceleration(self, eta, zeta, zeta_dot, current=None):
        """``zeta_r_dot = zeta_dot + [w x (R^T V_c); 0; 0]`` (constant current)."""
        B, (eta, zeta, zeta_dot) = self._inputs(eta, zeta, zeta_dot)
        uc = self.current_velocity(eta, current)[0:3]
        return zeta_dot + B.vcat([B.cross(zeta[3:6], uc), B.zeros(3 + self.n_joints)])

    def _maybe_relative(self, B, zeta, eta, current):
        if eta is None:
            return zeta
        return zeta - self.current_velocity(eta, current)

    def bias_forces(self, q, eta, zeta, current=None, rotation=None):
        """n(q, eta, zeta) (nv) with ``tau = M(q) zeta_dot + n``: everything but inertia
        (Coriolis, centripetal, Munk, damping, restoring and current terms).  Recursive."""
        B, (zeta,) = self._inputs(zeta)
        return self.inverse_dynamics(q, eta, zeta, 0 * zeta, current, rotation)

    # ------------------------------------------------------------------ kinematics, Eqs. (15)-(19)
    def end_effector_pose(self, q, eta):
        """End-effector position (3, NED, m) and rotation (3x3, tool axes in NED)."""
        B, (q, eta) = self._inputs(q, eta)
        R = sp.rpy_matrix(B, eta[3], eta[4], eta[5])
        Rn, pn = self.link_poses(q)[-1]
        pe = pn + Rn @ B.asvec(self.ee_p)
        return eta[0:3] + R @ pe, R @ (Rn @ B.asmat(self.ee_R))

    def jacobians(self, q, eta, zeta=None):
        """``J_R`` (6x6), ``J_1`` (6x6), ``J_2`` (6xN) of Eqs. (15)-(16): ``eta_dot = J_R nu``,
        ``x_e_dot = J_1 nu + J_2 qdot`` (earth-frame end-effector linear and angular velocity,
        all 6 rows).  With ``zeta`` also their time derivatives: returns
        ``(J_R, J_1, J_2, J_R_dot, J_1_dot, J_2_dot)``."""
        return kinematics.jacobians(self, q, eta, zeta)

    def task_selection(self):
        """The N x 6 selection of the task rows of the end-effector velocity (numpy)."""
        return kinematics.task_selection(self.task_rows)

    def earth_frame(self, q, eta, zeta, current=None) -> EarthFrameModel:
        """The earth-fixed model of Eq. (19) at this state (see :class:`EarthFrameModel`).

        ``J = [[J_R, 0], [S J_1, S J_2]]`` with ``S`` the task selection (all 6 rows for a
        6-joint arm, ``manipulator.task`` for fewer joints; more than 6 joints is not supported
        here), ``M_e = J^-T M J^-1``, ``C_e = J^-T (C - M J^-1 Jdot) J^-1``, ``D_e = J^-T D J^-1``,
        ``g_e = J^-T g`` (the paper's ``D_e xi`` read as ``D_e xi_dot``).
        """
        return kinematics.earth_frame(self, q, eta, zeta, current)

    # ------------------------------------------------------------------ simulation
    def state_derivative(self, x, tau, current=None):
        """``x_dot`` for ``x = [eta; q; nu; qdot]`` (12 + 2N): ``eta_dot = J_R(eta) nu``,
        ``q_dot``, then forward dynamics.  Euler angles; the simulator integrates a quaternion."""
        B, (x, tau) = self._inputs(x, tau)
        n = self.n_joints
        eta, q, zeta = x[0:6], x[6:6 + n], x[6 + n:]
        return B.vcat([sp.eta_dot(B, eta, zeta[0:6]), zeta[6:], self.forward_dynamics(q, eta, zeta, tau, current)])

    # ------------------------------------------------------------------ compiled fast paths
    @cached_property
    def functions(self):
        """Named CasADi SX functions of the hot paths (see :mod:`uvms_opt.dynamics.codegen`)."""
        from uvms_opt.dynamics.codegen import build_functions

        return build_functions(self)

    def compiled(self, **kw):
        """Compiled fast paths (C code generated, compiled, cached on disk by model hash; without
        a compiler the interpreted functions, with a logged warning), see
        :class:`uvms_opt.dynamics.codegen.CompiledModel`."""
        from uvms_opt.dynamics.codegen import CompiledModel

        key = tuple(sorted(kw.items()))
        cache = self.__dict__.setdefault("_compiled_cache", {})
        if key not in cache:
            cache[key] = CompiledModel(self, **kw)
        return cache[key]

    # ------------------------------------------------------------------ summaries
    def weight_and_buoyancy(self):
        """(weight N, buoyancy N) of the vehicle alone and of the arm."""
        g = self.gravity
        wv = self.vehicle_mass * g
        bv = self.vehicle_buoyancy_mass * g
        wa = sum(lc.mass for lc in self.links) * g
        ba = sum(lc.buoyancy_mass for lc in self.links) * g
        return {"vehicle": (wv, bv), "arm": (wa, ba)}


__all__ = ["UVMSModel", "EarthFrameModel", "with_payload"]
