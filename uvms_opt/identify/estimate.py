"""Bounded least squares of the vehicle parameters, their standard errors, and the parameters
the data cannot identify.

:func:`identify` solves ``A theta ~ b`` (:class:`uvms_opt.identify.regressor.Regressor`) for the
chosen parameters:

* **weights**: each DOF's rows (N or N m) are divided by that DOF's residual RMS, first of the
  problem's values, then of a first fit (feasible weighted least squares), so forces and
  moments count alike;
* **constraints**: added mass and damping >= 0, thruster gains >= :data:`~uvms_opt.identify.parameters.MIN_GAIN`
  (``scipy.optimize.lsq_linear``, bounded trust-region reflective, on the column-normalised system);
  with off-diagonal added masses M_A >= 0 (positive semi-definite): an indefinite estimate is
  solved again with ``lambda_min(M_A) >= 0`` (:func:`_psd`, SLSQP on the normal equations);
* **standard errors**: the residuals of neighbouring samples are correlated (both sides pass
  through the same smoothing window), so ``sigma^2 (A^T A)^-1`` would understate them; the
  covariance is the sandwich ``(A^T A)^-1 S (A^T A)^-1`` with ``S`` the Newey-West (Bartlett)
  estimate of the long-run covariance of the per-sample scores ``g_t = sum_dof A_t e_t``, lags up
  to one smoothing window, within each run; times ``n / (n - p)``.  A 95 % interval is
  ``estimate +- 1.96 s.e.`` (constraints ignored);
* **identifiability**: a parameter is not identified when its column is zero, when the
  column-normalised regressor of the free parameters is rank-deficient (smallest singular value
  below :data:`RANK_TOL` times the largest: the parameter with the largest weight in the weakest
  direction goes), or when its standard error exceeds :data:`REL_SE_MAX` of its scale
  ``max(|value in the problem|, floor)`` (:func:`~uvms_opt.identify.parameters.floors`): the data
  cannot place it within +-10 % (95 %) **and** its interval holds the problem's value (or its
  standard error exceeds :data:`WEAK_SE_MAX`, or it sits on its bound).  A parameter whose data
  reject the problem's value is kept, however wide its interval: fixed at a wrong value it
  would pull the parameters correlated with it off (the pitch quadratic damping fixed 33 % high
  put the pitch linear damping 6 % off).  The worst is fixed at the problem's value and the
  others refitted, until all left pass; the rule is applied again to the standard errors after
  the noise correction below, which widens them.  Unidentified parameters are named with the reason and
  keep the problem's values; they are never returned as estimates;
* **noise in the regressor**: the accelerations are derivatives of noisy velocities, so the
  regressor holds noise too and least squares shrinks the inertia towards zero (the bias
  ``(m + m_A) var(noise) / var(signal)`` lands on the added mass: a few per cent for velocity
  noise of 1 cm/s).  The estimate is extrapolated to zero noise (SIMEX, Cook & Stefanski 1994,
  linear in the noise variance): with ``theta(1)`` the estimate from the runs with their noise
  added once more (:func:`~uvms_opt.identify.data.with_more_noise`, the level measured in the
  data), ``theta = 2 theta(0) - theta(1)``, averaged over the copies given; the standard error
  adds the copies' spread (variance of their mean);
* **re-linearisation**: with restoring moments (not exactly affine, see
  :mod:`uvms_opt.identify.regressor`) the system is rebuilt at the estimate until the step is
  below 1e-6 of the scale (Gauss-Newton; two passes, the CG term being small).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import lsq_linear, minimize

from uvms_opt.config.problem import Problem
from uvms_opt.errors import UVMSError
from uvms_opt.identify.data import SMOOTHING, Samples, run_samples, with_more_noise
from uvms_opt.identify.parameters import COUPLING, Parameter, floors, problem_with, values
from uvms_opt.identify.regressor import LinearSystem, Regressor
from uvms_opt.replay.smoothing import Smoothing

#: the largest standard error of an identified parameter, as a fraction of its scale
REL_SE_MAX = 0.05
#: the largest standard error (fraction of the scale) of a parameter kept because the data reject the file's value
WEAK_SE_MAX = 0.2
#: the smallest singular value of the column-normalised regressor, relative to the largest
RANK_TOL = 1e-8
#: at most this many linearisations (restoring moments)
MAX_PASSES = 5
Z95 = 1.959963984540054


@dataclass(frozen=True)
class Estimate:
    """One parameter's result: ``value`` is the estimate when ``identified``, else the problem's
    value (``std_error`` NaN, ``reason`` saying why)."""

    parameter: Parameter
    nominal: float
    value: float
    std_error: float
    identified: bool
    reason: str = ""

    def interval(self) -> tuple[float, float]:
        """The 95 % confidence interval (NaN for an unidentified parameter)."""
        return self.value - Z95 * self.std_error, self.value + Z95 * self.std_error


@dataclass(frozen=True)
class Identification:
    """The result of :func:`identify`.

    Attributes
    ----------
    estimates : tuple of Estimate
    problem : Problem
        The input problem with the identified vehicle values (its ``text`` is the input's).
    sources : tuple of str
        The run files.
    samples : int
        Samples used (each six rows).
    rms_nominal, rms_identified : (6,)
        RMS of the vehicle rows' residual (body FRD N, N m) with the problem's and the identified values.
    condition : float
        Condition number of the column-normalised regressor of the identified parameters.
    refinement : uvms_opt.identify.refine.Refinement or None
        The output-error refinement applied to the estimates (:func:`uvms_opt.identify.refine.refine`), if any.
    """

    estimates: tuple[Estimate, ...]
    problem: Problem
    sources: tuple[str, ...]
    samples: int
    rms_nominal: np.ndarray
    rms_identified: np.ndarray
    condition: float
    refinement: Any = None

    @property
    def unidentified(self) -> list[str]:
        """Names of the parameters the data could not identify."""
        return [e.parameter.name for e in self.estimates if not e.identified]

    def value(self, name: str) -> Estimate:
        """The estimate of parameter ``name``."""
        return next(e for e in self.estimates if e.parameter.name == name)

    def summary(self) -> dict:
        """JSON-ready: per parameter, the fit, the runs."""
        rows = []
        for e in self.estimates:
            lo, hi = e.interval()
            rows.append({"name": e.parameter.name, "symbol": e.parameter.symbol, "unit": e.parameter.unit,
                         "nominal": e.nominal, "estimate": e.value if e.identified else None,
                         "value": e.value, "std_error": e.std_error if e.identified else None,
                         "ci95": [lo, hi] if e.identified else None, "identified": e.identified,
                         "reason": e.reason})
        out = {"parameters": rows, "unidentified": self.unidentified, "runs": list(self.sources),
               "samples": self.samples, "condition": self.condition,
               "rms_residual_nominal": [float(x) for x in self.rms_nominal],
               "rms_residual_identified": [float(x) for x in self.rms_identified]}
        if self.refinement is not None:
            out["refinement"] = self.refinement.summary()
        return out


def _row_rms(r: np.ndarray, rows: int = 6) -> np.ndarray:
    """RMS (rows,) of the residual ``r`` (rows n) per DOF."""
    return np.sqrt(np.mean(r.reshape(-1, rows) ** 2, axis=0))


def _hac(A: np.ndarray, e: np.ndarray, runs: np.ndarray, lag: int, rows: int = 6) -> np.ndarray:
    """The Newey-West long-run covariance (p, p) of the per-sample scores of ``A`` (6 n, p) and ``e``."""
    G = (A * e[:, None]).reshape(-1, rows, A.shape[1]).sum(axis=1)
    S = np.zeros((A.shape[1], A.shape[1]))
    for k in np.unique(runs):
        g = G[runs == k]
        S += g.T @ g
        for m in range(1, min(lag, len(g) - 1) + 1):
            w = 1.0 - m / (lag + 1)
            Gm = g[m:].T @ g[:-m]
            S += w * (Gm + Gm.T)
    return S


def _singular(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Singular values of ``A`` (decreasing) and the right singular vectors (columns), from the
    eigen-decomposition of the small Gram matrix ``A^T A`` (``A`` column-normalised: its
    condition is small enough to square; values below ~1e-8 of the largest are only ~0)."""
    ev, V = np.linalg.eigh(A.T @ A)
    return np.sqrt(np.maximum(ev[::-1], 0.0)), V[:, ::-1]


@dataclass
class _Fit:
    theta: np.ndarray
    se: np.ndarray
    weights: np.ndarray
    condition: float


def _fit(sysm: LinearSystem, free: np.ndarray, theta_fixed: np.ndarray, lower: np.ndarray,
         sigma: np.ndarray, lag: int) -> _Fit:
    """Weighted bounded least squares of the free parameters (the others at ``theta_fixed``)."""
    w = np.tile(1.0 / sigma, len(sysm.b) // sysm.rows)
    A = sysm.A[:, free] * w[:, None]
    b = (sysm.b - sysm.A[:, ~free] @ theta_fixed[~free]) * w
    s = np.linalg.norm(A, axis=0)
    As = A / s
    lb = lower[free] * s
    res = lsq_linear(As, b, bounds=(lb, np.full(len(lb), np.inf)), method="trf", lsmr_tol="auto", tol=1e-12)
    x = res.x / s
    theta = theta_fixed.copy()
    theta[free] = x
    e = b - A @ x
    bread = np.linalg.pinv(As.T @ As)  # p x p
    p = int(free.sum())
    cov = bread @ _hac(As, e, sysm.sample_run, lag, sysm.rows) @ bread * (len(b) / max(len(b) - p, 1))
    se = np.full(len(theta), np.nan)
    se[free] = np.sqrt(np.maximum(np.diag(cov), 0.0)) / s
    sv = _singular(As)[0]
    return _Fit(theta, se, w, float(sv[0] / sv[-1]) if sv[-1] > 0 else np.inf)


def _weakest(sysm: LinearSystem, free: np.ndarray, sigma: np.ndarray) -> int | None:
    """The free parameter to drop for rank deficiency (index into all), or None."""
    w = np.tile(1.0 / sigma, len(sysm.b) // sysm.rows)
    A = sysm.A[:, free] * w[:, None]
    s = np.linalg.norm(A, axis=0)
    idx = np.flatnonzero(free)
    if np.any(s == 0):
        return int(idx[int(np.argmin(s))])
    sv, V = _singular(A / s)
    if sv[-1] >= RANK_TOL * sv[0]:
        return None
    return int(idx[int(np.argmax(np.abs(V[:, -1])))])


def _select(sysm, free, reasons, theta_nom, lower, scale, sigma, lag, rel_se_max, names):
    """Fit, dropping unidentifiable parameters one at a time (``free`` and ``reasons`` updated)."""
    while True:
        if not free.any():
            return _Fit(theta_nom.copy(), np.full(len(theta_nom), np.nan), np.ones(1), np.nan)
        k = _weakest(sysm, free, sigma)
        if k is not None:
            col = np.linalg.norm(sysm.A[:, k])
            reasons[k] = ("does not appear in the data (zero regressor column)" if col == 0 else
                          "not separable from the other parameters (regressor rank-deficient)")
            free[k] = False
            continue
        fit = _fit(sysm, free, theta_nom, lower, sigma, lag)
        k = _too_uncertain(fit, free, reasons, theta_nom, lower, scale, rel_se_max, names)
        if k is None:
            return fit


def _too_uncertain(fit, free, reasons, theta_nom, lower, scale, rel_se_max, names) -> int | None:
    """The free parameter of ``fit`` that the identifiability rule drops (``free`` and ``reasons``
    updated), or None: the one with the largest relative standard error above ``rel_se_max``
    among those whose interval holds the problem's value (see the module docstring)."""
    # a parameter whose data reject the file's value stays free however wide its interval: fixed
    # at a wrong value it would pull the parameters correlated with it off (the 0.35 rad pitch
    # moves of the first excitation: the pitch quadratic damping fixed 33 % high put the
    # linear one 6 % off; an unexcited parameter is kept from this by its s.e. relative to
    # linear moves); beyond WEAK_SE_MAX of its scale it goes regardless (an unexcited DOF)
    rel = fit.se / scale
    at_bound = fit.theta <= lower + 1e-9 * scale  # an interval that ignores the bound rejects nothing
    consistent = (np.abs(fit.theta - theta_nom) <= Z95 * fit.se) | (rel > WEAK_SE_MAX) | at_bound
    rel = np.where(free & consistent, rel, -np.inf)
    k = int(np.argmax(rel))
    if not rel[k] > rel_se_max:
        return None
    reasons[k] = (f"standard error {fit.se[k]:.3g} {names[k]} is {100 * rel[k]:.0f} % of its scale "
                  f"{scale[k]:.3g} (more than {100 * rel_se_max:g} %): the runs do not excite it")
    free[k] = False
    return k


def _extrapolated(fit, problem, params, noisier, theta_lin, free, theta_nom, lower, sigma, lag) -> _Fit:
    """``fit`` corrected for the noise in the regressor: ``2 theta(0) - mean_k theta_k(1)``, the
    standard errors grown by the spread of the ``theta_k(1)``."""
    thetas = np.array([_fit(Regressor(problem, params, s).system(theta_lin), free, theta_nom, lower, sigma,
                            lag).theta for s in noisier])
    theta = fit.theta.copy()
    theta[free] = np.maximum(2 * fit.theta[free] - thetas.mean(axis=0)[free], lower[free])
    spread = thetas.var(axis=0, ddof=1) / len(thetas) if len(thetas) > 1 else np.zeros(len(theta))
    return _Fit(theta, np.sqrt(fit.se ** 2 + spread), fit.weights, fit.condition)


def _added_mass(problem, params, theta) -> tuple[np.ndarray, list[tuple[int, int, int]]]:
    """The 6x6 M_A of ``problem`` with the added-mass parameters of ``params`` at ``theta``, and
    ``(parameter index, i, j)`` of each of them."""
    M = np.array(problem.vehicle.added_mass, float)
    where = []
    for k, p in enumerate(params):
        if p.group == "added_mass":
            where.append((k, p.index, p.index))
        elif p.group == COUPLING:
            where.append((k, p.index // 6, p.index % 6))
    for k, i, j in where:
        M[i, j] = M[j, i] = theta[k]
    return M, where


def _psd(problem, params, sysm: LinearSystem, fit: _Fit, free: np.ndarray, lower: np.ndarray) -> _Fit:
    """``fit`` with M_A kept positive semi-definite: when the estimate's smallest eigenvalue is
    negative, the weighted least squares again (same weights) with ``lambda_min(M_A) >= 0`` and the
    bounds (SLSQP on the column-normalised normal equations, from the estimate projected onto
    the cone); the standard errors are the unconstrained ones."""
    M, where = _added_mass(problem, params, fit.theta)
    if not any(params[k].group == COUPLING and free[k] for k, _, _ in where):
        return fit
    if np.linalg.eigvalsh(M)[0] >= -1e-12 * np.abs(M).max():
        return fit
    w = fit.weights  # the rows' weights of the fit
    A = sysm.A[:, free] * w[:, None]
    b = (sysm.b - sysm.A[:, ~free] @ fit.theta[~free]) * w
    sc = np.linalg.norm(A, axis=0)
    As = A / sc
    H, g = As.T @ As, As.T @ b
    idx = np.flatnonzero(free)

    def theta_of(z):
        th = fit.theta.copy()
        th[idx] = z / sc
        return th

    def lam(z):
        ev, V = np.linalg.eigh(_added_mass(problem, params, theta_of(z))[0])
        return ev[0], V[:, 0]

    def lam_grad(z):
        _, v = lam(z)
        grad = np.zeros(len(params))
        for k, i, j in where:
            grad[k] = v[i] * v[j] * (1.0 if i == j else 2.0)
        return grad[idx] / sc

    ev, V = np.linalg.eigh(M)
    Mp = (V * np.maximum(ev, 0.0)) @ V.T
    x0 = fit.theta.copy()
    for k, i, j in where:
        x0[k] = Mp[i, j]
    z0 = np.maximum(x0[idx], lower[idx]) * sc
    bounds = [(lo * c if np.isfinite(lo) else None, None) for lo, c in zip(lower[idx], sc)]
    res = minimize(lambda z: z @ H @ z - 2 * g @ z, z0, jac=lambda z: 2 * (H @ z - g), method="SLSQP",
                   bounds=bounds, constraints=[{"type": "ineq", "fun": lambda z: lam(z)[0], "jac": lam_grad}],
                   options={"maxiter": 200, "ftol": 1e-14})
    return _Fit(theta_of(res.x), fit.se, fit.weights, fit.condition)


def identify(problem, params: Sequence[Parameter], samples: Sequence[Samples], *,
             rel_se_max: float = REL_SE_MAX, noisier: Sequence[Sequence[Samples]] = ()) -> Identification:
    """Estimate ``params`` of ``problem`` from the runs' ``samples`` (see the module docstring).

    Parameters
    ----------
    problem : Problem
        The robot and the parameters' prior values (kept for the unidentified ones).
    params : sequence of Parameter
        From :func:`uvms_opt.identify.parameters.select`.
    samples : sequence of Samples
        One per run (:func:`uvms_opt.identify.data.run_samples`).
    rel_se_max : float
        The largest relative standard error of an identified parameter.
    noisier : sequence of sequences of Samples
        The same runs with their noise added again (:func:`uvms_opt.identify.data.with_more_noise`),
        for the noise extrapolation (see the module docstring); none: no correction.

    Raises
    ------
    UVMSError
        The problem has hydrodynamics off, or fewer rows than parameters.
    """
    if not problem.environment.hydrodynamics:
        raise UVMSError(f"{problem.path or problem.name}: [environment] hydrodynamics = false: the model has no "
                        "added mass, damping or buoyancy to identify")
    params = tuple(params)
    theta_nom = values(problem, params)
    if 6 * sum(len(s) for s in samples) <= len(params):
        raise UVMSError(f"{sum(len(s) for s in samples)} samples, too few for {len(params)} parameters")
    lower = np.array([p.lower for p in params])
    scale = np.maximum(np.abs(theta_nom), floors(problem, params))
    names = [p.unit for p in params]
    lag = max(s.lag for s in samples)
    free = np.ones(len(params), bool)
    reasons = [""] * len(params)
    theta_lin = theta_nom.copy()
    regressor = Regressor(problem, params, samples)
    for _ in range(MAX_PASSES):
        sysm = regressor.system(theta_lin)
        r0 = sysm.b - sysm.A @ theta_nom
        R = sysm.rows
        sigma = np.maximum(_row_rms(r0, R), 1e-9 * (1.0 + _row_rms(sysm.b, R)))
        first = _select(sysm, free.copy(), list(reasons), theta_nom, lower, scale, sigma, lag, rel_se_max, names)
        sigma = np.maximum(_row_rms(sysm.b - sysm.A @ first.theta, R), 1e-12 * (1.0 + _row_rms(sysm.b, R)))
        fit = _select(sysm, free, reasons, theta_nom, lower, scale, sigma, lag, rel_se_max, names)
        step = np.max(np.abs(fit.theta - theta_lin) / scale)
        theta_lin = fit.theta
        if all(p.affine for p, f in zip(params, free) if f) or step < 1e-6:
            break
    while len(noisier) and free.any():
        fit = _extrapolated(fit, problem, params, noisier, theta_lin, free, theta_nom, lower, sigma, lag)
        # the rule once more on the corrected standard errors (the copies' spread widens them)
        if _too_uncertain(fit, free, reasons, theta_nom, lower, scale, rel_se_max, names) is None:
            break
        fit = _select(sysm, free, reasons, theta_nom, lower, scale, sigma, lag, rel_se_max, names)
    fit = _psd(problem, params, sysm, fit, free, lower)
    identified = problem_with(problem, [p for p in params if p.group != "thruster_gain"],
                              np.array([t for p, t in zip(params, fit.theta) if p.group != "thruster_gain"]))
    est = tuple(Estimate(p, float(theta_nom[i]), float(fit.theta[i]) if free[i] else float(theta_nom[i]),
                         float(fit.se[i]) if free[i] else float("nan"), bool(free[i]), reasons[i])
                for i, p in enumerate(params))
    return Identification(est, identified, tuple(s.source for s in samples), sum(len(s) for s in samples),
                          _row_rms(sysm.b - sysm.A @ theta_nom, sysm.rows),
                          _row_rms(sysm.b - sysm.A @ fit.theta, sysm.rows), fit.condition)


def identify_runs(problem, params: Sequence[Parameter], runs: Sequence[tuple], *,
                  smoothing: Smoothing = SMOOTHING, copies: int = 2, seed: int = 0,
                  rel_se_max: float = REL_SE_MAX) -> Identification:
    """:func:`identify` from runs read by :func:`uvms_opt.identify.data.load_run`: each run's
    samples, and ``copies`` noisier copies of them for the noise extrapolation (0: none;
    ``seed`` seeds their noise).

    Parameters
    ----------
    problem : Problem
    params : sequence of Parameter
    runs : sequence of (RunLogs, thrust or None) or (RunLogs, thrust or None, joint torque)
        The joint torques (:func:`uvms_opt.identify.data.load_joint_torque`) when arm
        parameters are estimated.
    smoothing : Smoothing
        Window (s) and order of the differentiator.
    copies, seed : int
    rel_se_max : float
    """
    full = [(r[0], r[1], r[2] if len(r) > 2 else None) for r in runs]
    samples = [run_samples(logs, f, smoothing, tq) for logs, f, tq in full]
    rng = np.random.default_rng(seed)
    noisier = [[run_samples(with_more_noise(logs, rng), f, smoothing, tq) for logs, f, tq in full]
               for _ in range(copies)]
    return identify(problem, params, samples, rel_se_max=rel_se_max, noisier=noisier)


__all__ = ["Estimate", "Identification", "MAX_PASSES", "RANK_TOL", "REL_SE_MAX", "WEAK_SE_MAX", "Z95", "identify",
           "identify_runs"]
