"""The plant: the full hydrodynamic model integrated with a fixed-step RK4.

State ``x = [p (3, NED m); quat (4, body-to-NED unit quaternion [w, x, y, z]); q (N, rad);
nu (6, body); qdot (N); phase (N, rad, vortex-shedding phases)]``.  The attitude is a unit
quaternion (no Euler singularity); Euler angles are reported.  One :meth:`Simulator.step`
advances one control period (``substeps`` RK4 steps) under a constant command.

Disturbances (each optional, seeded by the scenario): the current (earth frame, constant or
slowly varying; its acceleration terms are neglected), the paper's constant body-frame
disturbance ``sigma_c``, vortex-induced oscillating lift on the links (Table 1 Strouhal
number and lift coefficient), and a plant whose added mass and damping differ from the
controller's model.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from uvms_opt.dynamics import spatial as sp
from uvms_opt.dynamics.backend import CASADI as B
from uvms_opt.dynamics.backend import NUMPY
from uvms_opt.dynamics.codegen import FastFunction, compile_functions
from uvms_opt.dynamics.hydro import RN_CRITICAL_HIGH, RN_CRITICAL_LOW
from uvms_opt.dynamics.integrators import rk4
from uvms_opt.errors import RunFailed

STROUHAL_SUB, STROUHAL_TRANS = 0.2, 0.28  # Table 1
LIFT_SUBCRITICAL_RANGE = (0.3, 0.6)  # Table 1, "[3, 0.6]" read as [0.3, 0.6] (docs/model.md, "Reading the paper")
LIFT_CRITICAL = 0.6

MAX_SPEED = 20.0  # m/s, divergence bounds
MAX_RATE = 50.0  # rad/s
MAX_DISTANCE = 1.0e4  # m


class DivergenceError(RunFailed):
    """The simulation left the sane range: ``t`` (s), ``state`` (name), ``value``."""

    def __init__(self, t: float, state: str, value: float):
        self.t, self.state, self.value = t, state, value
        super().__init__(f"simulation diverged at t = {t:.3f} s: {state} = {value:.4g}")


def vortex_lift(model, q, zeta, eta, current, rotation, phase, lift_coeff):
    """Oscillating lift of vortex shedding on each link (symbolic, CasADi).

    At each link's centre of mass the cross-flow velocity ``u_n`` (normal to the cylinder
    axis, relative to the water) sheds vortices at ``f_v = S_n |u_n| / D``; the lift
    ``1/2 rho C_L D L |u_n| (axis x u_n) cos(phase)`` acts normal to both the flow and the
    axis.  Returns (generalized force (nv), phase rates 2 pi f_v (N)).
    """
    rho = model.problem.environment.water_density
    nu_k = model.problem.environment.kinematic_viscosity
    wrenches, rates = [], []
    for k, ((vr, _), lk) in enumerate(zip(model.link_twists(q, eta, zeta, current, rotation),
                                           model.problem.manipulator.links)):
        E = B.asmat(sp.rotation_from_axis(lk.cylinder.axis))
        c = B.asvec(lk.center_of_mass)  # where the lumped drag acts (not moved by a payload)
        u = E.T @ (vr[0:3] + B.cross(vr[3:6], c))
        un = B.sqrt(u[1] * u[1] + u[2] * u[2] + 1e-12)
        D, L = 2 * lk.cylinder.radius, lk.cylinder.length
        rn = un * D / nu_k
        strouhal = ca.if_else(rn < RN_CRITICAL_HIGH, STROUHAL_SUB, STROUHAL_TRANS)
        amp = 0.5 * rho * lift_coeff[k] * D * L * un * ca.cos(phase[k])
        F = E @ B.vcat([0, -u[2] * amp, u[1] * amp])
        wrenches.append(B.vcat([F, B.cross(c, F)]))
        rates.append(2 * math.pi * strouhal * un / D)
    return model.generalized_force(q, wrenches), B.vcat(rates)


def lift_coefficients(model, rng: np.random.Generator, speed: float) -> np.ndarray:
    """Per-link C_L drawn from Table 1 for the Reynolds number at ``speed`` (m/s)."""
    nu_k = model.problem.environment.kinematic_viscosity
    out = []
    for lk in model.problem.manipulator.links:
        rn = speed * 2 * lk.cylinder.radius / nu_k
        out.append(rng.uniform(*LIFT_SUBCRITICAL_RANGE) if rn < RN_CRITICAL_LOW else LIFT_CRITICAL)
    return np.array(out)


def build_step_function(model, substeps: int, vortex: bool) -> ca.Function:
    """CasADi function ``step(x, tau, current, sigma_c, lift, h) -> x_next``: ``substeps`` RK4
    steps of length ``h / substeps`` with the command held, quaternion renormalised."""
    n, nv = model.n_joints, model.nv
    nx = 7 + n + nv + n
    x = ca.SX.sym("x", nx)
    tau = ca.SX.sym("tau", nv)
    cur = ca.SX.sym("current", 3)
    sig = ca.SX.sym("sigma_c", 6)
    lift = ca.SX.sym("lift", n)
    h = ca.SX.sym("h")

    def f(x, tau):
        p, qt, q = x[0:3], x[3:7], x[7:7 + n]
        zeta, phase = x[7 + n:7 + n + nv], x[7 + n + nv:]
        R = sp.quaternion_to_rotation(B, qt)
        eta = ca.vertcat(p, 0, 0, 0)  # angles unused: the rotation is given
        ext = ca.vertcat(sig, ca.DM.zeros(n))
        if vortex:
            tv, rates = vortex_lift(model, q, zeta, eta, cur, R, phase, lift)
            ext = ext + tv
        else:
            rates = ca.DM.zeros(n)
        zd = model.forward_dynamics(q, eta, zeta, tau + ext, cur, rotation=R)
        return ca.vertcat(R @ zeta[0:3], sp.quaternion_rate(B, qt, zeta[3:6]), zeta[6:], zd, rates)

    def unit_quaternion(x):
        return ca.vertcat(x[0:3], x[3:7] / ca.norm_2(x[3:7]), x[7:])

    xk = rk4(f, x, tau, h, substeps, post=unit_quaternion)
    euler = sp.quaternion_to_euler(B, xk[3:7])
    name = f"plant_rk4_s{substeps}{'_vortex' if vortex else ''}"
    return ca.Function(name, [x, tau, cur, sig, lift, h], [xk, ca.vertcat(xk[0:3], euler)],
                       ["x", "tau", "current", "sigma_c", "lift", "h"], ["x_next", "eta_next"])


@dataclass(slots=True)
class SimState:
    """Plant state at time ``t`` (s): eta (6, NED m / zyx rad), q (N rad), nu (6 body), qdot (N),
    quat (4, [w, x, y, z] body to NED)."""

    t: float
    eta: np.ndarray
    q: np.ndarray
    nu: np.ndarray
    qdot: np.ndarray
    quat: np.ndarray

    @property
    def zeta(self) -> np.ndarray:
        return np.concatenate([self.nu, self.qdot])


class Simulator:
    """Fixed-step RK4 plant with ``simulator.step(command) -> state``.

    Parameters
    ----------
    model : UVMSModel
        The plant model (for parameter mismatch pass ``model.perturbed(...)``).
    dt : float
        Control period (s); the command is held over it.
    substeps : int
        RK4 steps per control period.
    current : callable t -> (3,) NED m/s, or array
        The water velocity over time.
    sigma_c : (6,) body-frame constant disturbance (N, N m).
    vortex_shedding : bool
    seed : int
        Seeds the vortex phases and lift coefficients.
    """

    def __init__(self, model, dt: float, substeps: int = 1, current=None, sigma_c=None,
                 vortex_shedding: bool = False, seed: int = 0, compile: bool = True):
        self.model, self.dt, self.substeps = model, float(dt), int(substeps)
        n = model.n_joints
        self.n = n
        c = model.current if current is None else current
        c0 = None if callable(c) else np.asarray(c, float)
        self.current = c if c0 is None else (lambda t: c0)
        self.sigma_c = np.zeros(6) if sigma_c is None else np.asarray(sigma_c, float)
        rng = np.random.default_rng(seed)
        self.vortex = bool(vortex_shedding)
        self.lift = lift_coefficients(model, rng, 0.5) if self.vortex else np.zeros(n)
        self._phase0 = rng.uniform(0, 2 * np.pi, n) if self.vortex else np.zeros(n)
        fn = build_step_function(model, self.substeps, self.vortex)
        self.function = fn  # the symbolic step (the fused loop step of uvms_opt.sim.fused inlines it)
        if compile:
            fns, self.compiled, _ = compile_functions([fn], fn.name())
            fn = fns[fn.name()]
        else:
            self.compiled = False
        self._step = FastFunction(fn)
        self._x = self._step.inputs[0]
        self.t = 0.0
        # per-state bounds for the divergence check (inf where no bound applies)
        b = np.full(self._x.size, np.inf)
        b[0:3] = MAX_DISTANCE
        b[7 + n:10 + n] = MAX_SPEED
        b[10 + n:13 + n] = MAX_RATE
        b[13 + n:13 + 2 * n] = MAX_RATE
        self.bounds = b  # (nx,) |x| bounds of the divergence check

    def reset(self, eta, q, nu=None, qdot=None, t: float = 0.0) -> SimState:
        """Start from pose ``eta`` and joints ``q`` (at rest unless velocities are given)."""
        n = self.n
        eta = np.asarray(eta, float)
        self._x[0:3] = eta[0:3]
        self._x[3:7] = sp.euler_to_quaternion(NUMPY, eta)
        self._x[7:7 + n] = q
        self._x[7 + n:13 + n] = 0.0 if nu is None else nu
        self._x[13 + n:13 + 2 * n] = 0.0 if qdot is None else qdot
        self._x[13 + 2 * n:] = self._phase0
        self.t = t
        ins = self._step.inputs  # inputs constant over a run
        ins[3][:] = self.sigma_c
        ins[4][:] = self.lift
        ins[5][...] = self.dt
        return self.state()

    def state(self) -> SimState:
        """The current state (a new object with its own arrays)."""
        x, n = self._x, self.n
        qt = x[3:7].copy()
        eta = np.concatenate([x[0:3], sp.quaternion_to_euler(NUMPY, qt)])
        return SimState(self.t, eta, x[7:7 + n].copy(), x[7 + n:13 + n].copy(), x[13 + n:13 + 2 * n].copy(), qt)

    def step(self, command) -> SimState:
        """Advance one control period under the generalized force ``command`` (nv: body wrench
        at CO [N; N m], joint torques N m) and return the new state."""
        ins = self._step.inputs
        ins[1][:] = command
        ins[2][:] = self.current(self.t)
        self._step.eval()
        out = self._step.outputs
        self.advance(out[0])
        x, n = self._x.copy(), self.n  # one copy; the state's arrays are views into it
        return SimState(self.t, out[1].copy(), x[7:7 + n], x[7 + n:13 + n], x[13 + n:13 + 2 * n], x[3:7])

    @property
    def x(self) -> np.ndarray:
        """The state vector (the module docstring's layout; the simulator's own buffer, updated
        in place by every step: copy it to keep it)."""
        return self._x

    def advance(self, x_next, in_range: bool = False) -> None:
        """Take ``x_next`` (the state one period on, computed elsewhere by this plant's step,
        e.g. inside the fused loop step) as the state and check it against :attr:`bounds`,
        unless ``in_range`` says the caller has (``all(|x_next| <= bounds)``, False for NaN).

        Raises
        ------
        DivergenceError
            if the new state left the sane range."""
        self._x[:] = x_next
        self.t += self.dt
        if not in_range:
            self._check()

    def _check(self):
        x, n = self._x, self.n
        if (np.abs(x) <= self.bounds).all():  # NaN compares False: caught here too
            return
        if not np.all(np.isfinite(x)):
            bad = int(np.flatnonzero(~np.isfinite(x))[0])
            raise DivergenceError(self.t, _state_name(bad, n), float(x[bad]))
        checks = ((np.abs(x[7 + n:10 + n]), MAX_SPEED, "nu (linear) [m/s]", 7 + n),
                  (np.abs(x[10 + n:13 + n]), MAX_RATE, "nu (angular) [rad/s]", 10 + n),
                  (np.abs(x[13 + n:13 + 2 * n]), MAX_RATE, "qdot [rad/s]", 13 + n),
                  (np.abs(x[0:3]), MAX_DISTANCE, "position [m]", 0))
        for vals, bound, _what, off in checks:
            if vals.max() > bound:
                i = int(np.argmax(vals))
                raise DivergenceError(self.t, _state_name(off + i, n), float(x[off + i]))


def _state_name(i: int, n: int) -> str:
    names = ["x", "y", "z"] + ["quat.w", "quat.x", "quat.y", "quat.z"] + [f"q[{k}]" for k in range(n)] \
        + ["u", "v", "w", "p", "q", "r"] + [f"qdot[{k}]" for k in range(n)] + [f"phase[{k}]" for k in range(n)]
    return names[i]
