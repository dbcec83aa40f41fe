"""The regressor of the vehicle rows of the inverse dynamics, built from the model itself.

For the vehicle parameters ``theta`` of :mod:`uvms_opt.identify.parameters` the first six rows of
the inverse dynamics (Eq. (14) of Schjølberg & Fossen 1994, the wrench on the vehicle at CO in
body FRD axes, :meth:`~uvms_opt.dynamics.model.UVMSModel.inverse_dynamics`) are

    tau_r(q, eta, zeta, zeta_dot; theta) = c + Y(q, eta, zeta, zeta_dot) theta,

affine in the added-mass diagonal (``M_A a_r + v_r x* (M_A v_r)``, Kirchhoff's equations), the
linear and quadratic damping (``D_lin nu_r + D_q |nu_r| nu_r``) and ``W - B`` (the restoring
force); the restoring moments ``W r_g - B r_b`` also move the CG, and the rigid-body inertia
about CO holds ``m S(r_g)`` (linear) and the parallel-axis term ``-m S(r_g)^2`` (quadratic, a
few 1e-3 kg m^2 for a CG 2 cm off).  The columns of ``Y`` are taken as differences of the model
with edited problems (:func:`~uvms_opt.identify.parameters.problem_with`), so the model stays the
single definition of the dynamics and no second, hand-written regressor can drift from it:

* an affine parameter: ``(tau(theta0 + h e_i) - tau(theta0)) / h``, exact (up to rounding) for
  any step ``h`` (here its size: ``max(|theta0_i|, floor_i)``);
* a restoring moment: the central difference ``(tau(theta0 + h e_i) - tau(theta0 - h e_i)) / 2h``,
  exact for a function quadratic in it: ``Y`` is then the exact Jacobian at ``theta0``, and
  :func:`uvms_opt.identify.estimate.identify` re-linearises at the estimate (Gauss-Newton).

Each ``tau`` is evaluated as the data are filtered (:mod:`uvms_opt.identify.data`): the
acceleration part ``ID(x_s, zeta_dot_s) - ID(x_s, 0)`` at the smoothed states and accelerations
of the kept samples (``M(q) zeta_dot`` is linear in the acceleration: the filter commutes with
it up to the slow change of ``M(q)``), plus the rest ``ID(x, 0)`` evaluated at the states as
logged at every grid time and then passed through the same Savitzky-Golay filter as the wrench.
Each edited model's vehicle rows are one CasADi SX function mapped over all these points (about
60 ms to build and 25 us per point).  The thruster gains enter on the other side: the applied
wrench is ``sigma + sum_j k_j b_j f_j`` (``b_j`` the thruster's column of the configuration
matrix, ``f_j`` its logged force, ``sigma`` the rest of the logged wrench), so with gains the
system is ``[Y, -b_j f_j] [theta; k] = sigma - c``, else ``Y theta = wrench - c``.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.signal import savgol_filter

from uvms_opt.dynamics.actuation import ThrusterActuation
from uvms_opt.dynamics.model import UVMSModel
from uvms_opt.identify.data import Samples
from uvms_opt.identify.parameters import Parameter, floors, needs_joint_rows, problem_with


@dataclass(frozen=True)
class LinearSystem:
    """``A theta ~ b`` (rows sample-major: row ``rows i + dof``, body FRD N or N m; then the
    joints' N m or N when arm parameters are estimated).

    Attributes
    ----------
    A : (6 n, p)
    b : (6 n,)
    sample_run : (n,) int
        The run of each sample (0-based, the order of the samples given).
    theta0 : (p,)
        The linearisation point (the exact system for affine parameters).
    rows : int
        Rows per sample: 6 (the vehicle's), or ``6 + N`` with the joints'.
    """

    A: np.ndarray
    b: np.ndarray
    sample_run: np.ndarray
    theta0: np.ndarray
    rows: int = 6


def _vehicle_rows(model, n_samples: int, rows: int = 6) -> ca.Function:
    """The first ``rows`` rows of the inverse dynamics (6: the vehicle's; ``6 + N``: with the
    joints'), mapped over ``n_samples`` columns."""
    n, nv = model.n_joints, model.nv
    q, eta, cur = ca.SX.sym("q", n), ca.SX.sym("eta", 6), ca.SX.sym("current", 3)
    z, zd = ca.SX.sym("zeta", nv), ca.SX.sym("zeta_dot", nv)
    f = ca.Function("vehicle_rows", [q, eta, z, zd, cur], [model.inverse_dynamics(q, eta, z, zd, cur)[0:rows]])
    return f.map(n_samples)


class _Evaluator:
    """``tau_r`` (n, 6) of a problem at every kept sample of ``samples`` (stacked in order): the
    acceleration part ``ID(x_s, zeta_dot) - ID(x_s, 0)`` at the smoothed states, plus the rest
    ``ID(x, 0)`` evaluated at every logged state and then filtered (see the module docstring)."""

    def __init__(self, samples: Sequence[Samples], rows: int = 6):
        self.samples, self.rows = tuple(samples), rows
        smooth = [np.vstack([getattr(s, k) for s in samples]).T for k in ("q", "eta", "zeta", "zeta_dot")]
        current = np.vstack([np.tile(s.current, (len(s), 1)) for s in samples]).T
        self.n = smooth[0].shape[1]
        # columns: the kept samples with their acceleration, the same at rest, then every logged state at rest
        raw = [np.vstack([getattr(s, k) for s in samples]).T for k in ("raw_q", "raw_eta", "raw_zeta")]
        raw_current = np.vstack([np.tile(s.current, (len(s.raw_q), 1)) for s in samples]).T
        self.m = raw[0].shape[1]
        self.args = [np.hstack([smooth[0], smooth[0], raw[0]]), np.hstack([smooth[1], smooth[1], raw[1]]),
                     np.hstack([smooth[2], smooth[2], raw[2]]),
                     np.hstack([smooth[3], np.zeros_like(smooth[3]), np.zeros((smooth[3].shape[0], self.m))]),
                     np.hstack([current, current, raw_current])]

    def __call__(self, problem) -> np.ndarray:
        out = np.array(_vehicle_rows(UVMSModel(problem), 2 * self.n + self.m, self.rows)(*self.args)).T
        acc = out[:self.n] - out[self.n:2 * self.n]
        rest, k = [], 2 * self.n
        for s in self.samples:
            r = out[k:k + len(s.raw_q)]
            k += len(s.raw_q)
            rest.append(savgol_filter(r, s.window, s.order, axis=0, mode="interp")[s.keep])
        return acc + np.vstack(rest)


class Regressor:
    """The system ``A theta ~ b`` of ``samples`` for ``params`` of ``problem`` (see the module
    docstring); :meth:`system` linearises it at a point, reusing the columns of the affine
    parameters (they do not depend on the point: the vehicle rows hold no product of two
    parameters but through the CG).

    Parameters
    ----------
    problem : Problem
        The robot; parameters not in ``params`` keep their values from it.
    params : sequence of Parameter
    samples : sequence of Samples
        With ``thrust`` when thruster gains are among ``params``.
    """

    def __init__(self, problem, params: Sequence[Parameter], samples: Sequence[Samples]):
        self.problem, self.params = problem, tuple(params)
        self.rows = 6 + problem.n_joints if needs_joint_rows(self.params) else 6
        self.tau = _Evaluator(samples, self.rows)
        self.vehicle = [i for i, p in enumerate(self.params) if p.group != "thruster_gain"]
        self.sample_run = np.concatenate([np.full(len(s), k) for k, s in enumerate(samples)])
        self._affine: dict[int, np.ndarray] = {}
        wrench = np.vstack([s.wrench for s in samples])
        if self.rows > 6:
            if any(s.joint_torque is None for s in samples):
                raise ValueError("arm parameters need the samples' joint torques (load_joint_torque)")
            wrench = np.hstack([wrench, np.vstack([s.joint_torque for s in samples if s.joint_torque is not None])])
        self.rhs = wrench
        gains = [i for i, p in enumerate(self.params) if p.group == "thruster_gain"]
        if gains:
            Bt = ThrusterActuation.from_problem(problem).B
            if any(s.thrust is None for s in samples):
                raise ValueError("thruster gains need the samples' thrust (load_run(..., thrust=True))")
            f = np.vstack([s.thrust for s in samples if s.thrust is not None])
            pad = np.zeros((len(f), self.rows - 6))
            self.rhs = wrench - np.hstack([f @ Bt.T, pad])  # the logged wrench less the thrusters' part
            for i in gains:
                j = self.params[i].index
                self._affine[i] = -np.hstack([f[:, j:j + 1] * Bt[:, j], pad]).ravel()

    def system(self, theta0: np.ndarray) -> LinearSystem:
        """The system linearised at the values ``theta0`` (p,) of the parameters."""
        theta0 = np.asarray(theta0, float)
        params, vehicle = self.params, self.vehicle
        vp = [params[i] for i in vehicle]
        th_v = theta0[vehicle]

        def tau(th):
            return self.tau(problem_with(self.problem, vp, th))

        base = tau(th_v)
        steps = np.maximum(np.abs(theta0), floors(self.problem, params))
        cols = dict(self._affine)
        for k, i in enumerate(vehicle):
            if i in cols:
                continue
            e = np.zeros(len(vp))
            e[k] = steps[i]
            if params[i].affine:
                cols[i] = self._affine[i] = ((tau(th_v + e) - base) / steps[i]).ravel()
            else:
                cols[i] = ((tau(th_v + e) - tau(th_v - e)) / (2 * steps[i])).ravel()
        A = np.column_stack([cols[i] for i in range(len(params))])
        c = base.ravel() - A[:, vehicle] @ th_v
        return LinearSystem(A, self.rhs.ravel() - c, self.sample_run, theta0, self.rows)


__all__ = ["LinearSystem", "Regressor"]
