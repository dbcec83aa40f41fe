"""Output-error refinement of an identification: the parameters adjusted so that the model's
predicted motion, not its inverse dynamics, matches the logged runs (``uvms-opt identify
--refine``).

The least squares of :mod:`uvms_opt.identify.estimate` fits the inverse dynamics sample by
sample (an equation error, whose accelerations are differentiated from noisy velocities).  The
refinement fits what the model is used for, the motion, by multiple shooting over the logged
segments (Bock's generalised Gauss-Newton for parameter estimation):

* **segments**: each run is cut into segments of ``horizon`` s.  On each one the vehicle is
  integrated by the replay's predictor (:func:`uvms_opt.replay.predict.step_function`: RK4 of
  the 13-state ``[p; quat; nu]`` under the logged wrench and the prescribed arm motion, Eq. (1)
  of :mod:`uvms_opt.dynamics.prescribed`) from an initial state that is itself unknown: its
  body velocity ``nu_0`` (6, FRD m/s, rad/s) and Euler angles (3, rad) are decision variables of
  the segment (its position, which the dynamics do not depend on, is the logged one).  Fixing the
  initial state at its noisy measurement instead biases the fit: a noisy initial velocity decays
  along the segment like a transient, which the fit explains with a smaller inertia (a test run
  of pure surge put the surge added mass 20 % low that way);
* **residuals**: every sample's predicted minus logged ``nu`` and Euler angles (wrapped), the
  segment's first sample included (it ties the free initial state to its measurement), each
  channel divided by the white-noise level of its log (:func:`uvms_opt.identify.data.noise_level`,
  floored at 1e-3 of the channel's RMS for a noise-free log): the maximum-likelihood fit for
  white measurement noise;
* **the parameters as a symbol**: the vehicle rows of the inverse dynamics are affine in every
  refined parameter (:mod:`uvms_opt.identify.regressor`), so with ``theta`` a CasADi symbol
  ``tau(theta) = tau_0 + sum_i (theta_i - theta_0,i) / h_i (tau_i - tau_0)``, ``tau_i`` the model of
  the problem with parameter ``i`` stepped by ``h_i`` (:func:`~uvms_opt.identify.parameters.problem_with`;
  the model stays the one definition of the dynamics).  The restoring moments, which also move
  the CG, enter by their exact quadratic form (:func:`parametric_acceleration`).  The copies of
  the Newton-Euler expression share all but the terms a parameter touches (``casadi.cse``);
* **Gauss-Newton**: one compiled call per iteration integrates every segment with its
  sensitivities to the initial state and the parameters (the RK4 step's exact Jacobians, the
  forward sensitivity recursion ``S_k+1 = A_k S_k + B_k``; :func:`uvms_opt.dynamics.codegen.compile_functions`,
  interpreted without a compiler); the normal equations are reduced to the parameters by the
  Schur complement of each segment's 9 x 9 block, Levenberg-Marquardt damped, with the
  parameters' lower bounds kept by fixing the ones a step would cross (an active set);
* **standard errors**: ``sigma^2 H^-1`` of the reduced Gauss-Newton matrix ``H`` at the solution,
  ``sigma^2`` the residuals' mean square per degree of freedom (1 when the noise levels are right).

Only the parameters the least squares identified are refined (the others keep the values it
gave them), and only those the vehicle's motion depends on (:data:`GROUPS`): not the joints'
friction and armature (the arm's motion is prescribed by the log), not the thruster gains (no
problem field), not the off-diagonal added masses (whose positive-definiteness the box bounds do
not keep).  The links' drag and added-mass factors (:data:`PRIOR_GROUPS`) are identified by the
least squares mainly from the logged joint torques, which the predicted vehicle motion does not
use: they are refined with their least-squares estimate and standard error as a Gaussian prior
(one more residual block), so that what the joint torques say about them is kept and their
uncertainty passes into the vehicle parameters' standard errors (held fixed at their estimates
instead, the upper arm's C_D 2 % off put a quarter of the excitation test's intervals off the
plant's values).

**Consistency with the least squares** (:func:`consistent`): the output error predicts every
degree of freedom with the whole model, so a parameter the runs did not identify, left at a
wrong file value, corrupts the motion it fits (a pure-surge run, with the other DOFs' file
values 30 % off, drove the surge added mass from 8.24 to 5.76 kg, the plant's being 8.27); the
least squares, row by row, is not touched by it.  Both estimators are consistent when the model
holds, the output error the more precise, so (Hausman's test) each difference is compared with
its standard error ``sqrt(se_ls^2 - se_oe^2)``; beyond the two-sided normal quantile of
:data:`ALPHA` / (2 p) (Bonferroni) the refined values are not kept: the result keeps the least
squares' values and the refinement names the parameters that disagree.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from uvms_opt.dynamics import spatial as sp
from uvms_opt.dynamics.backend import CASADI
from uvms_opt.dynamics.codegen import compile_functions
from uvms_opt.dynamics.model import UVMSModel
from uvms_opt.errors import UVMSError
from uvms_opt.identify.data import noise_level
from uvms_opt.identify.estimate import Identification
from uvms_opt.identify.parameters import Parameter, all_parameters, floors, problem_with, values
from uvms_opt.replay.predict import step_function
from uvms_opt.replay.runs import RunLogs, run_motion

#: s, the default length of a segment
HORIZON_S = 2.0
#: the groups refined with their least-squares estimate as a prior (the joint torques' information)
PRIOR_GROUPS = ("link_drag", "link_added_mass")
#: the parameter groups the refinement adjusts (those the predicted vehicle motion depends on)
GROUPS = ("added_mass", "linear_damping", "quadratic_damping", "restoring", *PRIOR_GROUPS)
#: the family-wise probability of rejecting a consistent refinement (see :func:`consistent`)
ALPHA = 0.01
#: Gauss-Newton iterations at most
MAX_ITERATIONS = 30
#: converged when no parameter moves more than this fraction of its scale
STEP_TOL = 1e-7
NX = 9  # the free initial state of a segment: nu (6), Euler angles (3)


def parametric_acceleration(problem, params: Sequence[Parameter]):
    """``(theta, fn)``: the SX symbol ``theta`` (p,) of ``params`` and the CasADi function
    ``fn(q, eta, nu, qdot, qddot, tau_r, current, R, theta) -> nu_dot`` (6, FRD m/s^2, rad/s^2) of
    Eq. (1) of :mod:`uvms_opt.dynamics.prescribed` with the parameters at ``theta`` and the NED
    water velocity ``current`` (3, m/s), exact (see the module docstring): the vehicle rows of the
    inverse dynamics are affine in each parameter but the restoring moments, which move the CG,
    and quadratic in those jointly (the rigid-body inertia about CO holds ``-m S(r_g)^2``), so
    ``tau(theta) = tau_b + sum_i d_i a_i + 1/2 sum_ij d_i d_j Q_ij`` (``d = theta - theta_b``, the
    problem's values ``theta_b``) with ``a_i`` and ``Q_ij`` from differences of the model at steps
    of the parameters' scales (exact for an affine or quadratic function).  ``eta``'s angles are
    unused (the rotation ``R`` is given)."""
    n = problem.n_joints
    q, eta, nu, qd, qdd = (ca.SX.sym(k, m) for k, m in (("q", n), ("eta", 6), ("nu", 6), ("qdot", n), ("qddot", n)))
    tau, cur, R, a = ca.SX.sym("tau_r", 6), ca.SX.sym("current", 3), ca.SX.sym("R", 3, 3), ca.SX.sym("a", 6)
    theta = ca.SX.sym("theta", len(params))
    zeta, zeta_dot = ca.vertcat(nu, qd), ca.vertcat(a, qdd)
    theta_b = values(problem, params)
    steps = np.maximum(np.abs(theta_b), floors(problem, params))
    cache: dict[tuple, ca.SX] = {}

    def rows(*moves):
        """The vehicle rows with the parameters ``i`` of ``moves = ((i, sign), ...)`` stepped."""
        if moves not in cache:
            th = theta_b.copy()
            for i, sgn in moves:
                th[i] += sgn * steps[i]
            model = UVMSModel(problem_with(problem, params, th))
            cache[moves] = model.inverse_dynamics(q, eta, zeta, zeta_dot, cur, R)[0:6]
        return cache[moves]

    base = rows()
    d = [(theta[i] - theta_b[i]) / steps[i] for i in range(len(params))]
    h = base
    quad = [i for i, p in enumerate(params) if not p.affine]
    for i, p in enumerate(params):
        if p.affine:
            h = h + d[i] * (rows((i, 1)) - base)
        else:
            plus, minus = rows((i, 1)), rows((i, -1))
            h = h + d[i] * (plus - minus) / 2 + d[i] * d[i] * (plus - 2 * base + minus) / 2
    for k, i in enumerate(quad):
        for j in quad[k + 1:]:
            h = h + d[i] * d[j] * (rows((i, 1), (j, 1)) - rows((i, 1)) - rows((j, 1)) + base)
    M = ca.jacobian(h, a)  # the vehicle block M_vv(q; theta): h is affine in the acceleration
    nu_dot = ca.cse(ca.solve(M, tau - ca.substitute(h, a, ca.DM.zeros(6))))
    return theta, ca.Function("oe_acceleration", [q, eta, nu, qd, qdd, tau, cur, R, theta], [nu_dot])


def _quaternion_of_angles(count: int) -> ca.Function:
    """``(quat (4), d quat / d angles (4 x 3))`` of zyx Euler angles (3, rad), mapped over
    ``count`` columns."""
    a = ca.SX.sym("angles", 3)
    quat = sp.euler_to_quaternion(CASADI, a)
    return ca.Function("quat_of_angles", [a], [quat, ca.jacobian(quat, a)]).map(count)


def _observed(x):
    """``[nu; phi, theta, psi]`` (9) of the predictor's state ``x`` (13)."""
    return ca.vertcat(x[7:13], sp.quaternion_to_euler(CASADI, x[3:7]))


def sensitivity_step(problem, params) -> ca.Function:
    """``oe_step(x, S, u, theta, current) -> (x_next, S_next, y, Y)``: one RK4 step of the
    predictor (:func:`uvms_opt.replay.predict.step_function`) in the NED water velocity
    ``current`` (3, m/s) with the parameters ``theta`` of ``params`` symbolic
    (:func:`parametric_acceleration`), its sensitivities ``S`` (13 x (9 + p): to a segment's free
    initial state and to ``theta``) carried along, and the observation ``y = [nu; Euler
    angles]`` (9) of ``x_next`` with its sensitivity ``Y`` (9 x (9 + p)).  It depends on the
    problem and the parameters' names only, so its compiled library is reused for every
    identification of that robot."""
    theta, acc = parametric_acceleration(problem, params)
    cur = ca.SX.sym("current", 3)

    def acceleration(q, eta, nu, qdot, qddot, tau_r, _cur, R):
        return acc(q, eta, nu, qdot, qddot, tau_r, cur, R, theta)

    step = step_function(problem.model, np.zeros(3), acceleration=acceleration, parameters=ca.vertcat(theta, cur))
    x, u = ca.SX.sym("x", 13), ca.SX.sym("u", step.size1_in(1))
    S = ca.SX.sym("S", 13, NX + len(params))
    xn = step(x, u, ca.vertcat(theta, cur))
    Sn = ca.jacobian(xn, x) @ S + ca.horzcat(ca.SX.zeros(13, NX), ca.jacobian(xn, theta))
    z = ca.SX.sym("z", 13)
    obs = ca.Function("observed", [z], [_observed(z), ca.jacobian(_observed(z), z)])
    y, dy = obs(xn)
    return ca.Function("oe_step", [x, S, u, theta, cur], [xn, Sn, y, dy @ Sn],
                       ["x", "S", "u", "theta", "current"], ["x_next", "S_next", "y", "Y"])


@dataclass
class _Segments:
    """One run cut into ``count`` segments of ``L`` samples after the first (``sps`` steps each)."""

    logs: RunLogs
    count: int
    L: int
    sps: int
    U: np.ndarray  # (nu, count * L * sps) the step inputs, segment after segment
    position: np.ndarray  # (count, 3) NED m, each segment's logged initial position
    Y: np.ndarray  # (count, L + 1, 9) logged [nu; Euler angles] (angles unwrapped)
    weight: np.ndarray  # (9,) 1 / the channels' noise levels


def _weights(nu: np.ndarray, ang: np.ndarray) -> np.ndarray:
    """(9,) 1 / the white-noise level of each logged channel, the level floored at 1e-3 of the
    RMS of the linear, angular (``nu``) or angle channels' motion (a noise-free log)."""
    def floor(y):
        return 1e-3 * float(np.sqrt(np.mean((y - y.mean(axis=0)) ** 2))) + 1e-12

    lev = np.r_[noise_level(nu), noise_level(ang)]
    fl = np.r_[[floor(nu[:, 0:3])] * 3, [floor(nu[:, 3:6])] * 3, [floor(ang)] * 3]
    return 1.0 / np.maximum(lev, fl)


def _segments(logs: RunLogs, horizon: float) -> _Segments:
    """``logs`` cut into segments of ``horizon`` s (the last incomplete one dropped)."""
    motion = run_motion(logs)
    n = len(logs.joints.t)
    sps = (len(motion.t) - 1) // 2 // (n - 1)
    L = max(1, int(round(horizon / logs.log_period)))
    starts = list(range(0, n - L, L))
    if not starts:
        raise UVMSError(f"{logs.file}: {(n - 1) * logs.log_period:.3g} s logged, shorter than one "
                        f"output-error segment of {horizon:g} s")
    U_all = motion.inputs()
    U = np.hstack([U_all[:, k0 * sps:(k0 + L) * sps] for k0 in starts])
    ang = np.unwrap(logs.pose.eta[:, 3:6], axis=0)
    obs = np.hstack([logs.nu, ang])
    Y = np.stack([obs[k0:k0 + L + 1] for k0 in starts])
    return _Segments(logs, len(starts), L, sps, U, logs.pose.eta[starts, 0:3], Y, _weights(logs.nu, ang))


class _Shooting:
    """The segments of every run integrated with their sensitivities, one call per run: the
    model's parameters ``params`` at ``theta_full`` but the ``columns`` refined (indices into
    ``params``), whose values :meth:`residuals` takes.  ``prior``, optional: ``(mask, mean,
    sd)`` over the refined parameters, a Gaussian prior on the masked ones, appended to the
    residuals as one more block (one pseudo-segment without a state of its own)."""

    def __init__(self, problem, params, theta_full, columns, segments: Sequence[_Segments], compile: bool = True,
                 prior=None):
        self.segments = tuple(segments)
        self.p = len(params)
        self.theta_full = np.asarray(theta_full, float).copy()
        self.columns = np.asarray(columns, int)
        self.prior = prior
        step = sensitivity_step(problem, params)
        if compile:
            # -O0: 20 s to compile its 12 MB of C against 180 s at -O1, for a step 1.3x slower
            step = compile_functions([step], "uvms_identify_oe", optimize="-O0")[0]["oe_step"]
        self.fns = []
        for seg in self.segments:
            n = seg.L * seg.sps
            acc = step.mapaccum("oe_segment", n, [0, 1], [0, 1])
            x0, S0 = ca.MX.sym("x0", 13), ca.MX.sym("S0", 13, NX + self.p)
            U, th = ca.MX.sym("U", seg.U.shape[0], n), ca.MX.sym("theta", self.p)
            out = acc(x0, S0, U, ca.repmat(th, 1, n), ca.repmat(ca.DM(seg.logs.current), 1, n))
            one = ca.Function("oe_one", [x0, S0, U, th], [out[2], out[3]])
            self.fns.append(one.map(seg.count, "thread", 2))
        self.quats = [_quaternion_of_angles(seg.count) for seg in self.segments]

    def initial_states(self) -> list[np.ndarray]:
        """The segments' logged initial states (count, 9) per run (and the prior's empty one)."""
        return [s.Y[:, 0, :].copy() for s in self.segments] + ([np.zeros((1, NX))] if self.prior else [])

    def residuals(self, theta: np.ndarray, states: Sequence[np.ndarray]):
        """Per run: ``(r (count, m), Jx (count, m, 9), Jt (count, m, k))`` with the refined
        parameters at ``theta`` (k,) and the segments' free initial states ``states[run]``
        (count, 9), ``m = 9 (L + 1)``."""
        full = self.theta_full.copy()
        full[self.columns] = theta
        out = []
        for seg, fn, quat_of, xf in zip(self.segments, self.fns, self.quats, states):
            c, L, sps, d = seg.count, seg.L, seg.sps, NX + self.p
            quat, dquat = (np.array(v) for v in quat_of(xf[:, 6:9].T))  # (4, c), (4, 3 c)
            x0 = np.vstack([seg.position.T, quat, xf[:, 0:6].T])  # 13 x count
            S0 = np.zeros((c, 13, d))
            S0[:, 7:13, 0:6] = np.eye(6)
            S0[:, 3:7, 6:9] = dquat.reshape(4, c, 3).transpose(1, 0, 2)
            S0s = S0.transpose(1, 0, 2).reshape(13, c * d)
            y, Y = fn(x0, S0s, seg.U, full)
            y = np.array(y).reshape(9, c, L * sps).transpose(1, 2, 0)[:, sps - 1::sps]  # (c, L, 9)
            Y = np.array(Y).reshape(9, c, L * sps, d).transpose(1, 2, 0, 3)[:, sps - 1::sps]  # (c, L, 9, d)
            pred = np.concatenate([xf[:, None, :], y], axis=1)  # (c, L + 1, 9)
            J = np.concatenate([np.broadcast_to(np.hstack([np.eye(9), np.zeros((9, self.p))]), (c, 1, 9, d)), Y],
                               axis=1)
            e = pred - seg.Y
            e[:, :, 6:9] = np.arctan2(np.sin(e[:, :, 6:9]), np.cos(e[:, :, 6:9]))
            r = (e * seg.weight).reshape(c, -1)
            J = (J * seg.weight[None, None, :, None]).reshape(c, -1, d)
            out.append((r, J[:, :, :NX], J[:, :, NX + self.columns]))
        if self.prior is not None:
            mask, mean, sd = self.prior
            k = len(theta)
            out.append((np.where(mask, (theta - mean) / sd, 0.0)[None, :], np.zeros((1, k, NX)),
                        np.diag(np.where(mask, 1.0 / sd, 0.0))[None]))
        return out


@dataclass(frozen=True)
class Refinement:
    """What :func:`refine` did: the refined ``parameters`` (names), the cost (sum of squared
    weighted residuals) at the least squares' values with the best initial states
    (``cost_start``) and at the refined ones (``cost``), ``iterations``, ``segments`` of
    ``horizon`` s, ``converged``, ``sigma2`` (the residuals' mean square per degree of freedom)
    ``residual_rms`` (9,: the weighted residual's RMS per channel, ``[nu; angles]``), the refined
    ``values`` and ``std_errors``, and whether they were ``kept`` (else ``reason`` says why and
    the estimates are the least squares')."""

    parameters: tuple[str, ...]
    cost_start: float
    cost: float
    iterations: int
    segments: int
    horizon: float
    converged: bool
    sigma2: float
    residual_rms: tuple[float, ...]
    values: tuple[float, ...]
    std_errors: tuple[float, ...]
    kept: bool
    reason: str = ""

    def summary(self) -> dict:
        """JSON-ready."""
        return {"method": "output error, multiple shooting with free initial states (Gauss-Newton)",
                "parameters": list(self.parameters), "cost_least_squares": self.cost_start,
                "cost_refined": self.cost, "iterations": self.iterations, "segments": self.segments,
                "horizon_s": self.horizon, "converged": self.converged, "sigma2": self.sigma2,
                "residual_rms": list(self.residual_rms), "values": list(self.values),
                "std_errors": list(self.std_errors), "kept": self.kept, "reason": self.reason}


def _reduced(blocks, lam: float):
    """The Gauss-Newton system reduced to the parameters: ``(H (p, p), g (p,), back)`` with
    ``back(dtheta) -> [dx (count, 9) per run]``, from the runs' ``(r, Jx, Jt)`` (each segment's
    initial state eliminated by the Schur complement of its 9 x 9 block); ``lam`` damps the
    diagonal (Levenberg-Marquardt)."""
    p = blocks[0][2].shape[2]
    H, g = np.zeros((p, p)), np.zeros(p)
    keep = []
    for r, Jx, Jt in blocks:
        Hxx = np.einsum("smi,smj->sij", Jx, Jx)
        Hxx = Hxx + (lam * np.einsum("sii->si", Hxx) + 1e-12)[:, :, None] * np.eye(NX)
        Hxt = np.einsum("smi,smj->sij", Jx, Jt)
        Kt = np.linalg.solve(Hxx, Hxt)  # (s, 9, p)
        kg = np.linalg.solve(Hxx, np.einsum("smi,sm->si", Jx, r)[:, :, None])[:, :, 0]
        Htt = np.einsum("smi,smj->ij", Jt, Jt)
        H += Htt + lam * np.diag(np.diag(Htt)) - np.einsum("sji,sjk->ik", Hxt, Kt)
        g += np.einsum("smi,sm->i", Jt, r) - np.einsum("sji,sj->i", Hxt, kg)
        keep.append((Kt, kg))

    def back(dtheta):
        return [-(kg + Kt @ dtheta) for Kt, kg in keep]

    return H, g, back


def _step(blocks, lam, theta, lower, active):
    """The damped Gauss-Newton step ``(dtheta, [dx per run], predicted decrease)`` that keeps
    ``theta + dtheta >= lower``: the parameters ``active`` on their bound, and any the step would
    take below it, are held on the bound and the others solved again (an active set)."""
    H, g, back = _reduced(blocks, lam)
    fixed = active.copy()
    while True:
        d = np.where(fixed, lower - theta, 0.0)
        f = ~fixed
        if f.any():
            d[f] = np.linalg.solve(H[np.ix_(f, f)], -(g[f] + H[np.ix_(f, fixed)] @ d[fixed]))
        below = f & (theta + d < lower)
        if not below.any():
            return d, back(d), float(-(g @ d) - 0.5 * d @ (H @ d))
        fixed |= below


def _cost(blocks) -> float:
    return float(sum(np.sum(r ** 2) for r, _, _ in blocks))


def gauss_newton(shooting: _Shooting, theta: np.ndarray, states: list[np.ndarray], lower: np.ndarray,
                 scale: np.ndarray, max_iterations: int = MAX_ITERATIONS):
    """Minimise the sum of squared residuals of ``shooting`` over the parameters (from ``theta``,
    kept ``>= lower``) and the segments' initial states (from ``states``): ``(theta, states,
    blocks at the solution, iterations, converged, cost at the start)``."""
    blocks = shooting.residuals(theta, states)
    # the initial states first, the parameters held: started at their noisy measurements, the
    # segments' transients would pull a joint step's parameters far off (and into a worse minimum)
    for _ in range(10):
        cost = _cost(blocks)
        dx = [-np.linalg.solve(np.einsum("smi,smj->sij", Jx, Jx) + 1e-12 * np.eye(NX),
                               np.einsum("smi,sm->si", Jx, r)[:, :, None])[:, :, 0] for r, Jx, _ in blocks]
        trial = shooting.residuals(theta, [x + e for x, e in zip(states, dx)])
        if _cost(trial) > cost:
            break
        states, blocks = [x + e for x, e in zip(states, dx)], trial
        if _cost(trial) > (1 - 1e-3) * cost:
            break
    cost = start = _cost(blocks)
    lam, it, converged = 1e-6, 0, False
    active = theta <= lower
    while it < max_iterations:
        it += 1
        d, dx, predicted = _step(blocks, lam, theta, lower, active)
        t_new = np.maximum(theta + d, lower)
        s_new = [x + e for x, e in zip(states, dx)]
        trial = shooting.residuals(t_new, s_new)
        c_new = _cost(trial)
        if c_new <= cost:
            small = np.max(np.abs(d) / scale) < STEP_TOL
            theta, states, blocks, cost = t_new, s_new, trial, c_new
            active = theta <= lower
            lam = max(lam / 10.0, 1e-12)
            if small or predicted <= 1e-12 * cost:
                converged = True
                break
        else:
            lam *= 10.0
            if lam > 1e8:
                break
    return theta, states, blocks, it, converged, start


def _covariance(blocks, runs: int) -> tuple[np.ndarray, float]:
    """``(sigma^2 H^-1 (p, p), sigma^2)``: the parameters' covariance from the undamped reduced
    Gauss-Newton matrix at the solution (a prior block after the ``runs`` data blocks included),
    ``sigma^2`` the data's cost per degree of freedom."""
    H, _, _ = _reduced(blocks, 0.0)
    data = blocks[:runs]
    m = sum(r.size for r, _, _ in data)
    n = sum(r.shape[0] for r, _, _ in data) * NX + H.shape[0]
    sigma2 = _cost(data) / max(m - n, 1)
    return np.linalg.pinv(H) * sigma2, sigma2


def consistent(names, ls_value, ls_se, oe_value, oe_se, alpha: float = ALPHA) -> tuple[bool, str]:
    """Whether the refined values agree with the least squares' (see the module docstring):
    ``(ok, reason)``, the reason naming each parameter whose difference exceeds the bound, with
    its ``z``."""
    from scipy.stats import norm

    d = np.asarray(oe_value) - np.asarray(ls_value)
    ls_se, oe_se = np.asarray(ls_se), np.asarray(oe_se)
    sd = np.sqrt(np.maximum(ls_se ** 2 - oe_se ** 2, 0.1 * ls_se ** 2))  # never below a third of the LS's
    z = d / sd
    bound = float(norm.ppf(1.0 - alpha / (2 * len(d))))
    bad = [f"{n} ({a:.4g} against {b:.4g}, z = {x:.1f})" for n, a, b, x in zip(names, oe_value, ls_value, z)
           if abs(x) > bound]
    if not bad:
        return True, ""
    return False, ("the output error disagrees with the least squares beyond |z| = " f"{bound:.2f}: "
                   + ", ".join(bad) + "; the model's other terms (parameters the runs did not identify, "
                   "at the file's values) do not hold for these runs: kept the least squares")


def refine(ident: Identification, runs: Sequence[RunLogs], *, horizon: float = HORIZON_S,
           max_iterations: int = MAX_ITERATIONS, compile: bool = True) -> Identification:
    """``ident`` with its identified parameters of :data:`GROUPS` refined by output error on
    ``runs`` (see the module docstring): when the Gauss-Newton converged and the refined values
    are consistent with the least squares' (:func:`consistent`), their values and standard errors
    replace the least squares'; the other parameters are unchanged; ``refinement``
    (:class:`Refinement`) says what was done (None: no parameter of :data:`GROUPS` was
    identified).  The runs should be those ``ident`` was fitted to.

    Raises
    ------
    UVMSError
        A run shorter than one segment.
    """
    est = list(ident.estimates)
    idx = [k for k, e in enumerate(est) if e.identified and e.parameter.group in GROUPS]
    if not idx or not runs:
        return ident
    params = [est[k].parameter for k in idx]
    theta = np.array([est[k].value for k in idx])
    # the model of every parameter of GROUPS, based at the file's values: its compiled library is
    # the same for every identification of this robot; the ones not refined held at their values
    every = [p for p in all_parameters(ident.problem) if p.group in GROUPS]
    names_all = [p.name for p in every]
    current = values(ident.problem, every)
    base_values = current.copy()
    for e in est:
        if e.parameter.name in names_all:
            base_values[names_all.index(e.parameter.name)] = e.nominal
    base = problem_with(ident.problem, every, base_values)
    columns = [names_all.index(p.name) for p in params]
    lower = np.array([p.lower for p in params])
    scale = np.maximum(np.abs(theta), floors(base, params))
    segments = [_segments(logs, horizon) for logs in runs]
    mask = np.array([p.group in PRIOR_GROUPS for p in params])
    prior = (mask, theta.copy(), np.array([est[k].std_error for k in idx])) if mask.any() else None
    shooting = _Shooting(base, every, current, columns, segments, compile=compile, prior=prior)
    states = shooting.initial_states()
    theta, states, blocks, total_it, converged, start = gauss_newton(shooting, theta, states, lower, scale,
                                                                     max_iterations)
    cov, sigma2 = _covariance(blocks, len(segments))
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    names = tuple(p.name for p in params)
    ok, why = consistent(names, [est[k].value for k in idx], [est[k].std_error for k in idx], theta, se)
    if not converged:
        why = f"the Gauss-Newton did not converge in {total_it} iterations" + (f"; {why}" if why else
                                                                                ": kept the least squares")
        ok = False
    if ok:
        for j, k in enumerate(idx):
            est[k] = dataclasses.replace(est[k], value=float(theta[j]), std_error=float(se[j]))
    veh = [e for e in est if e.parameter.group != "thruster_gain"]
    new_problem = problem_with(ident.problem, [e.parameter for e in veh], np.array([e.value for e in veh]))
    rms = np.sqrt(np.mean(np.vstack([r.reshape(-1, NX) for r, _, _ in blocks[:len(segments)]]) ** 2, axis=0))
    info = Refinement(names, float(start), _cost(blocks[:len(segments)]), total_it,
                      sum(s.count for s in segments), horizon, converged, sigma2,
                      tuple(float(x) for x in rms), tuple(float(x) for x in theta),
                      tuple(float(x) for x in se), ok, why)
    return dataclasses.replace(ident, estimates=tuple(est), problem=new_problem, refinement=info)


__all__ = ["ALPHA", "GROUPS", "PRIOR_GROUPS", "HORIZON_S", "MAX_ITERATIONS", "Refinement", "consistent",
           "gauss_newton", "parametric_acceleration", "refine", "sensitivity_step"]
