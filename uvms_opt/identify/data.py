"""A logged run as inverse-dynamics samples: smoothed states, their derivatives and the wrench.

A run (:class:`~uvms_opt.replay.runs.RunLogs`, read by :func:`load_run`) logs, every logging
period ``T``, the state (``eta`` NED m and zyx Euler rad, ``q``, ``nu`` body FRD m/s and rad/s,
``qdot``) and the wrench the thrusters delivered (body FRD at CO, N and N m), which the plant
then held for one control period ``dt``.  :func:`run_samples` turns them into the inputs of
the regressor (:mod:`uvms_opt.identify.regressor`) on a uniform grid, every ``r``-th logged
sample (:data:`RAW_PER_WINDOW` = 24 grid samples per smoothing window: 50 Hz from a 100 Hz log
for 0.6 s; the smoothed signals hold nothing above ~2 Hz, and the model is evaluated at every
grid time, so a finer grid costs evaluations, not accuracy):

* ``nu`` and ``qdot`` smoothed by a Savitzky-Golay filter (window :data:`SMOOTHING` 0.6 s,
  order 3, on the grid; -3 dB near 1.7 Hz): ``zeta = [nu; qdot]``, and ``zeta_dot`` the 5-point
  central difference of the smoothed ``zeta``: the derivative of the same smoothing (to
  O(dt^4)), so that the acceleration terms of ``tau = Y theta`` see the filter the wrench sees
  (the filter's own derivative, ``deriv=1``, is another filter: with it a 1 s window put 12 %
  into the surge damping on noise-free data; the 3-point difference at 50 Hz ~1 % into the added
  masses of 1.2 rad/s roll and pitch moves);  ``q`` and ``eta`` smoothed the same way (the Euler
  angles unwrapped first, so a heading through +-pi stays smooth).  0.6 s: with velocity noise
  of 5 mm/s, 2.5 mrad/s a 0.3 s window leaves a few per cent of noise bias in the added mass,
  a 1 s one distorts the damping;
* the states as logged at every grid time (``raw_*``): the regressor evaluates the terms
  without acceleration (damping, Coriolis, restoring) there and filters the result, so that
  they pass the filter as the wrench does (a filtered ``|nu| nu`` is not ``|filtered nu|
  filtered nu``: evaluating at smoothed states put 12 % into the pitch linear damping of fast
  pitch moves on noise-free data);
* the wrench: the held samples placed at the middle of their hold (``t_k + dt / 2``) and
  interpolated at the grid times (so a sample time sees the average of the holds around it),
  then smoothed by the same filter, so that both sides of ``tau = Y theta`` pass through the
  same low-pass;
* the first and last half window are dropped (the filter's end fits are the least accurate),
  and only every ``window / PER_WINDOW``-th sample is kept (:data:`PER_WINDOW` = 8 per window,
  ~13 Hz for 0.6 s: neighbouring samples would add rows, not information).

A run shorter than :data:`MIN_WINDOWS` smoothing windows (after the ends are dropped) is
refused in one line; so are runs of another robot, without the ``/effort`` topic, or without
the ``thrust`` field when thruster gains are estimated (:func:`load_run`).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_coeffs, savgol_filter

from uvms_opt.errors import UVMSError
from uvms_opt.identify.bag import read_bag_joint_torque, read_bag_logs
from uvms_opt.replay.logs import LogError
from uvms_opt.replay.runs import RunLogs, read_run_logs
from uvms_opt.replay.smoothing import Smoothing, resample
from uvms_opt.results.format import EFFORT_TOPIC, STATE_TOPIC
from uvms_opt.results.reader import read_run

#: the differentiator of the logged velocities (window s, order; its rate is the log rate)
SMOOTHING = Smoothing(window=0.6, order=3)
#: the fewest smoothing windows a run must span after its ends are dropped
MIN_WINDOWS = 10
#: samples kept per smoothing window (the smoothed signals pass nothing above ~2 Hz)
PER_WINDOW = 8
#: grid samples per smoothing window (the log is read at every r-th sample: its signals pass nothing
#: above ~2 Hz after the smoothing, 40 Hz is plenty and halves the model evaluations at 100 Hz)
RAW_PER_WINDOW = 24
#: samples of the short Savitzky-Golay fit (order 3) whose residual measures the sensor noise
NOISE_WINDOW = 11


@dataclass(frozen=True)
class Samples:
    """One run's inverse-dynamics samples (``n`` grid times, ``N`` joints, ``m`` thrusters).

    Attributes
    ----------
    source : str
        The run file.
    t : (n,) s
    q : (n, N) rad (m for a prismatic joint)
    eta : (n, 6)
        NED m and zyx Euler rad (unwrapped).
    zeta, zeta_dot : (n, 6 + N)
        ``[nu; qdot]`` (body FRD m/s, rad/s; rad/s) and its time derivative.
    wrench : (n, 6)
        The wrench applied on the vehicle, body FRD at CO, N and N m (thrust plus the
        scenario's constant disturbance), filtered like the states.
    thrust : (n, m) or None
        The thrusters' forces (N), filtered likewise, when read.
    joint_torque : (n, N) or None
        The joint torques (N m or N), filtered likewise, when read (arm parameters).
    current : (3,)
        NED water velocity, m/s (constant over the run).
    lag : int
        Samples (as kept) over which the smoothing correlates errors (one window), for the
        standard errors.
    raw_q, raw_eta, raw_zeta : (n_grid, N), (n_grid, 6), (n_grid, 6 + N)
        The states as logged (angles unwrapped) at every grid time, for the terms of the
        inverse dynamics without acceleration, filtered after they are evaluated (see
        :mod:`uvms_opt.identify.regressor`).
    window, order : int
        The Savitzky-Golay filter on the grid (samples, polynomial order).
    keep : slice
        The kept samples among the grid's.
    """

    source: str
    t: np.ndarray
    q: np.ndarray
    eta: np.ndarray
    zeta: np.ndarray
    zeta_dot: np.ndarray
    wrench: np.ndarray
    thrust: np.ndarray | None
    joint_torque: np.ndarray | None
    current: np.ndarray
    lag: int
    raw_q: np.ndarray
    raw_eta: np.ndarray
    raw_zeta: np.ndarray
    window: int
    order: int
    keep: slice

    def __len__(self) -> int:
        return len(self.t)


def read_thrust(path, logs: RunLogs) -> np.ndarray:
    """The ``/effort`` ``thrust`` field (n, m; N per thruster) of a run at the samples of ``logs``.

    Raises
    ------
    UVMSError
        The field is missing, not numbers, or not finite (one line).
    """
    run = read_run(path)
    _, ef = run.sampled_together([STATE_TOPIC, EFFORT_TOPIC])
    try:
        f = np.asarray(ef["thrust"], float)
    except (KeyError, ValueError, TypeError):
        raise LogError(str(path), f"{EFFORT_TOPIC}.thrust", "missing or not numbers (needed for thruster gains)") \
            from None
    if f.ndim != 2 or len(f) < len(logs.joints.t) or not np.all(np.isfinite(f)):
        raise LogError(str(path), f"{EFFORT_TOPIC}.thrust", f"shape {f.shape} or values unusable")
    return f[:len(logs.joints.t)]


def load_joint_torque(path, problem, logs: RunLogs, mapping=None) -> np.ndarray:
    """The joint torques (n, N; N m or N) applied at the samples of ``logs``: the ``/effort``
    ``joint_torque`` field of a run file, or with ``mapping`` the bag's ``JointState`` efforts
    (:func:`uvms_opt.identify.bag.read_bag_joint_torque`), for the joint rows of arm parameters.

    Raises
    ------
    UVMSError
        Missing, not numbers, another joint count (one line).
    """
    if mapping is not None:
        return read_bag_joint_torque(path, problem, mapping, logs.joints.t)
    _, ef = read_run(path).sampled_together([STATE_TOPIC, EFFORT_TOPIC])
    try:
        tq = np.asarray(ef["joint_torque"], float)
    except (KeyError, ValueError, TypeError):
        raise LogError(str(path), f"{EFFORT_TOPIC}.joint_torque", "missing or not numbers (needed for arm "
                                                                  "parameters)") from None
    if tq.ndim != 2 or tq.shape[1] != problem.n_joints or len(tq) < len(logs.joints.t) or \
            not np.all(np.isfinite(tq)):
        raise LogError(str(path), f"{EFFORT_TOPIC}.joint_torque", f"shape {tq.shape} or values unusable")
    return tq[:len(logs.joints.t)]


def load_run(path, problem, thrust: bool = False, mapping=None) -> tuple[RunLogs, np.ndarray | None]:
    """Read a simulation run, or with ``mapping`` (a :class:`~uvms_opt.replay.mapping.BagMapping`)
    a ROS 2 bag (:func:`uvms_opt.identify.bag.read_bag_logs`), for identification with
    ``problem`` (joint count checked).

    Returns
    -------
    logs : RunLogs
    thrust : (n, m) or None
        Per-thruster forces (N), if ``thrust``.

    Raises
    ------
    UVMSError
        One line: not a simulation run, another robot's run, ``/effort`` missing, too short
        (see :func:`~uvms_opt.replay.runs.read_run_logs` and :func:`run_samples`).
    """
    if mapping is not None:
        logs, forces = read_bag_logs(path, problem, mapping)
        return logs, forces if thrust else None
    logs = read_run_logs(path, problem, SMOOTHING)
    f = read_thrust(path, logs) if thrust else None
    if f is not None and f.shape[1] != len(problem.thrusters):
        raise LogError(str(path), f"{EFFORT_TOPIC}.thrust", f"{f.shape[1]} thrusters logged, the problem "
                                                            f"{problem.name} has {len(problem.thrusters)}")
    return logs, f


def noise_level(y: np.ndarray) -> np.ndarray:
    """The white-noise standard deviation (k,) of each column of ``y`` (n, k) sampled uniformly:
    the residual of a :data:`NOISE_WINDOW`-point cubic Savitzky-Golay fit, whose variance is
    ``sigma^2 (1 - h_c)`` for white noise (``h_c`` the fit's centre weight; a signal below a
    tenth of the sampling rate leaves almost nothing in it)."""
    h_c = savgol_coeffs(NOISE_WINDOW, 3)[NOISE_WINDOW // 2]
    r = y - savgol_filter(y, NOISE_WINDOW, 3, axis=0, mode="interp")
    return np.std(r[NOISE_WINDOW:-NOISE_WINDOW], axis=0) / np.sqrt(1.0 - h_c)


def with_more_noise(logs: RunLogs, rng: np.random.Generator) -> RunLogs:
    """``logs`` with white noise of the level :func:`noise_level` measures in them added again to
    the velocities ``nu`` and ``qdot`` (the signals that are differentiated): the second point of
    the noise extrapolation of :func:`uvms_opt.identify.estimate.identify`."""
    def more(y):
        return y + rng.standard_normal(y.shape) * noise_level(y)

    return dataclasses.replace(logs, nu=more(logs.nu), qdot=more(logs.qdot))


def _derivative(y: np.ndarray, dt: float) -> np.ndarray:
    """The time derivative (n, k) of the samples ``y`` (n, k) every ``dt`` s: the 5-point central
    difference, O(dt^4) (the 3-point one is O(dt^2): at 50 Hz it put ~1 % into the added masses of
    1.2 rad/s roll and pitch moves); the 3-point one within two samples of the ends."""
    d = np.gradient(y, dt, axis=0)
    d[2:-2] = (y[:-4] - 8 * y[1:-3] + 8 * y[3:-1] - y[4:]) / (12 * dt)
    return d


def _smooth(y: np.ndarray, n: int, order: int) -> np.ndarray:
    return savgol_filter(y, n, order, axis=0, mode="interp")


def run_samples(logs: RunLogs, thrust: np.ndarray | None = None, smoothing: Smoothing = SMOOTHING,
                joint_torque: np.ndarray | None = None) -> Samples:
    """The samples of one run (see the module docstring).

    Parameters
    ----------
    logs : RunLogs
        The run's logs (possibly with sensor noise added).
    thrust : (n, m), optional
        Per-thruster forces at the samples (N).
    smoothing : Smoothing
        Window (s) and order; the rate is the log rate.
    joint_torque : (n, N), optional
        The joint torques applied from each sample on (N m or N), held like the wrench.

    Raises
    ------
    UVMSError
        The run spans fewer than :data:`MIN_WINDOWS` windows after the ends are dropped.
    """
    t_log = logs.joints.t
    if len(t_log) < 2 * NOISE_WINDOW:
        raise UVMSError(f"{logs.file}: {len(t_log)} samples, too short to identify from")
    n_log = Smoothing(smoothing.window, smoothing.order, 1.0 / logs.log_period).window_samples()
    r = max(1, n_log // RAW_PER_WINDOW)  # the grid: every r-th logged sample
    t, dt = t_log[::r], r * logs.log_period
    n = max(smoothing.order + 2 + (smoothing.order + 1) % 2, (n_log // r) | 1)
    half = n // 2
    if len(t) - 2 * half < MIN_WINDOWS * n:
        raise UVMSError(f"{logs.file}: {len(t_log)} samples over {t_log[-1] - t_log[0]:.3g} s, too short to identify "
                        f"from (at least {MIN_WINDOWS} smoothing windows of {smoothing.window:g} s after the "
                        f"{smoothing.window / 2:g} s at each end, {(MIN_WINDOWS + 1) * smoothing.window:g} s)")
    o = smoothing.order
    eta = logs.pose.eta.copy()
    eta[:, 3:6] = np.unwrap(eta[:, 3:6], axis=0)
    eta = eta[::r]
    q = logs.joints.q[::r]
    vel = np.column_stack([logs.nu, logs.qdot])[::r]
    mid = t_log + logs.control_period / 2  # a held wrench's sample at the middle of its hold
    grid = np.clip(t, mid[0], mid[-1])
    wrench = resample(mid, logs.wrench, grid)
    f = None if thrust is None else _smooth(resample(mid, thrust, grid), n, o)
    tq = None if joint_torque is None else _smooth(resample(mid, joint_torque, grid), n, o)
    stride = max(1, round(n / PER_WINDOW))
    keep = slice(half, len(t) - half, stride)

    def cut(a):
        return None if a is None else a[keep]

    zeta = _smooth(vel, n, o)
    return Samples(logs.file, t[keep], cut(_smooth(q, n, o)), cut(_smooth(eta, n, o)), cut(zeta),
                   cut(_derivative(zeta, dt)), cut(_smooth(wrench, n, o)), cut(f), cut(tq),
                   np.asarray(logs.current, float), -(-n // stride), q, eta, vel, n, o, keep)


__all__ = ["MIN_WINDOWS", "NOISE_WINDOW", "PER_WINDOW", "RAW_PER_WINDOW", "SMOOTHING", "Samples", "load_joint_torque",
           "load_run", "noise_level", "read_thrust", "run_samples", "with_more_noise"]
