"""Replaying a uvms_opt simulation run: the run file's logged arm motion and thrust in, the
vehicle's predicted motion against the simulated one out (``uvms-opt replay PROBLEM --run RUN``).

A run file (kind ``simulation``, written by :func:`uvms_opt.sim.closed_loop.simulate`) logs
at the scenario's ``log_rate``, every ``log_every = round(control_rate / log_rate)``-th control
period: ``/state`` (``eta`` NED m and zyx Euler rad, ``q`` rad, ``nu`` body FRD m/s and rad/s,
``qdot`` rad/s, the plant's state at the start of the period) and ``/effort``
(``wrench_allocated``: the body FRD wrench at CO [N; N m] that the thrusters delivered, which
the plant held over the period that follows).  :func:`read_run_logs` reads them into the
structures of a CSV trial (:class:`~uvms_opt.replay.logs.JointLog` of ``q``,
:class:`~uvms_opt.replay.logs.PoseLog` of ``eta``, the "measured" pose) and the run's own
(:class:`RunLogs`: ``qdot``, ``nu``, the wrench, the scenario's current and what the replay
does not model).  :func:`replay_run` then replays it as a trial
(:func:`~uvms_opt.replay.trial.replay_motion`):

* the arm: ``q`` and ``qdot`` as logged, linearly interpolated onto the integrator's half-step
  grid, and ``qddot`` the Savitzky-Golay first derivative of the logged ``qdot``
  (:mod:`uvms_opt.replay.smoothing`, window 0.3 s, order 3).  A simulated arm's rates are
  exact, so they are used rather than differentiated from ``q`` as a CSV trial's are: the
  vehicle's reaction follows mostly the arm's momentum, i.e. ``qdot`` (on the test runs below
  the coupled prediction's RMS errors are ~2e-6 rad and ~4e-6 m this way, ~5e-5 rad and ~4e-5 m
  with the CSV path's smoothing of ``q``);
* the grid: ``2 j`` points per logging period, ``j`` the fewest that make the integrator's step
  ``h = period / j`` at most :data:`MAX_STEP` s, so that every logging time is a step boundary;
* the thrust: ``tau_r = wrench_allocated + sigma_c`` (the scenario's constant body-frame
  disturbance, which the plant adds to the thrust).  When every control period is logged
  (``log_every == 1``) the logged samples are exactly the held wrenches: a zero-order hold,
  averaged over each step (:func:`held_average`; exact, since the holds change at step
  boundaries).  Otherwise the wrenches of the periods between two samples are not in the file;
  they are estimated by linear interpolation of the samples placed at the middle of their
  hold periods (``t_k + dt / 2``, ``dt = 1 / control_rate``): holding each logged sample for the
  whole logging period instead would lag the command by half of it (on a 4 s run of a 1 kHz
  loop logged at 100 Hz the hold gives RMS errors of 3e-4 rad and 2 mm, the interpolation
  2e-6 rad and 4 um);
* the current: the scenario's base current (a constant NED velocity; a ``current_variation``
  is not replayed and is listed in ``unmodelled``);
* the initial state: the logged state at the first sample (``eta``, its quaternion, ``nu``).

The replay's truth test (tests/replay/test_replay_runs.py): a run of the default problem
without model errors, disturbances or current variation, replayed with the same problem,
reproduces the simulated vehicle motion to RMS errors of ~2e-6 rad and ~3e-6 m over 3 s;
coupling off is worse by over three orders of magnitude.

A file that cannot be replayed raises a one-line error: not a simulation run (a plan file, a
replay's output, another kind), its stored problem unreadable, ``/state`` or ``/effort``
missing, a joint count other than the problem's (a run of another robot), samples not one
logging period apart, non-finite values, fewer samples than :data:`MIN_WINDOWS` smoothing
windows.  A truncated file (its writer killed, :attr:`RunData.truncated
<uvms_opt.results.reader.RunData>`) is replayed up to its last complete sample
(``truncated`` is then set) or, with too little left, refused saying it is truncated.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.signal import savgol_filter

from uvms_opt.config.problem import parse_problem_text
from uvms_opt.dynamics import spatial as sp
from uvms_opt.dynamics.backend import NUMPY
from uvms_opt.errors import UVMSError
from uvms_opt.replay import frames
from uvms_opt.replay.logs import JointLog, LogError, PoseLog
from uvms_opt.replay.predict import ArmMotion, Predictor
from uvms_opt.replay.smoothing import Smoothing, resample
from uvms_opt.replay.trial import MIN_WINDOWS, TrialResult, replay_motion
from uvms_opt.results.format import EFFORT_TOPIC, REPLAY_MEASURED_TOPIC, STATE_TOPIC
from uvms_opt.results.reader import read_run

#: s, the longest integrator step of a run's replay
MAX_STEP = 0.01
#: s, how far the logged times may be from whole logging periods (the file stores integer ns)
TIME_TOL = 1e-6
WRENCH_FIELD = "wrench_allocated"
#: the differentiator of the logged ``qdot`` (window s, order; its rate follows the run: :func:`run_smoothing`)
SMOOTHING = Smoothing()


@dataclass(frozen=True)
class RunLogs:
    """A simulation run read for a replay (see the module docstring).

    Attributes
    ----------
    file : str
    joints : JointLog
        The logged joint positions ``q`` (n, N; rad or m) at the sample times (n,; s).
    pose : PoseLog
        The simulated vehicle pose (NED/FRD) at the same times: the "measurement".
    qdot : (n, N)
        Logged joint rates, rad/s (m/s).
    nu : (n, 6)
        Logged vehicle body velocity, FRD m/s and rad/s.
    wrench : (n, 6)
        Body FRD wrench at CO, N and N m, applied from each sample on: the allocated thrust
        wrench plus the scenario's ``sigma_c``.
    control_period, log_period : float
        s.
    current : (3,)
        The scenario's NED water velocity, m/s.
    truncated : bool
        The file was never finished; these are its complete samples.
    problem_name : str
        The name of the problem stored in the run.
    unmodelled : tuple of str
        What the run's plant has that the replay does not model (model errors, payload, vortex
        shedding, current variation), one phrase each.
    status : str
        The run's summary ``status`` (``"finished"``, ``"diverged: ..."``; ``""`` if none).
    """

    file: str
    joints: JointLog
    pose: PoseLog
    qdot: np.ndarray
    nu: np.ndarray
    wrench: np.ndarray
    control_period: float
    log_period: float
    current: np.ndarray
    truncated: bool
    problem_name: str
    unmodelled: tuple[str, ...]
    status: str

    @property
    def log_every(self) -> int:
        """Control periods per logging period."""
        return max(1, int(round(self.log_period / self.control_period)))


def _unmodelled(sc) -> tuple[str, ...]:
    out = []
    if sc.added_mass_error != 0:
        out.append(f"plant added mass x {1 + sc.added_mass_error:g}")
    if sc.damping_error != 0:
        out.append(f"plant damping x {1 + sc.damping_error:g}")
    if sc.mass_error != 0:
        out.append(f"plant mass x {1 + sc.mass_error:g}")
    if sc.payload is not None:
        out.append("end-effector payload")
    if sc.vortex_shedding:
        out.append("vortex shedding")
    if sc.current_variation != 0:
        out.append(f"current variation of {sc.current_variation:g} m/s (the base current is used)")
    return tuple(out)


def _checked_run(path):
    """``(run, scenario, problem name)`` of a simulation run file, else a one-line error."""
    file = str(path)
    run = read_run(path)
    kind = run.metadata.get("run", {}).get("kind")
    if kind is None and run.truncated:
        raise run.missing("metadata record")
    if REPLAY_MEASURED_TOPIC in run.topics:
        raise LogError(file, "", "a replay of a logged trial (uvms-opt replay), not a simulation run")
    if kind == "plan":
        raise LogError(file, "", "a plan file (kind 'plan'), not a simulation run: replay the run of "
                                 "'uvms-opt simulate --out RUN.mcap' (a plan has no measured motion)")
    if kind != "simulation":
        raise LogError(file, "", f"not a uvms_opt simulation run (kind {kind!r})")
    if not run.problem_text:
        raise run.missing("problem record")
    try:
        stored = parse_problem_text(run.problem_text, file=f"{file}[problem]")
    except UVMSError as e:
        raise LogError(file, "", f"the problem stored in the run cannot be read: {e}") from None
    for topic in (STATE_TOPIC, EFFORT_TOPIC):
        if topic not in run.topics:
            raise run.missing(f"{topic} topic") if run.truncated else LogError(file, topic, "missing")
    return run, stored.scenario, stored.name


def _field(td, name: str, file: str, width: int | None = None) -> np.ndarray:
    try:
        a = np.asarray(td[name], float)
    except (KeyError, ValueError, TypeError):
        raise LogError(file, f"{td.topic}.{name}", "missing or not numbers") from None
    if a.ndim != 2 or (width is not None and a.shape[1] != width):
        raise LogError(file, f"{td.topic}.{name}", f"shape {a.shape}, expected (samples, {width or 'N'})")
    if not np.all(np.isfinite(a)):
        i = int(np.argmin(np.isfinite(a).all(axis=1)))
        raise LogError(file, f"{td.topic}.{name}", f"sample {i} at {td.t[i]:.6g} s: not finite")
    return a


def _check_times(file: str, t: np.ndarray, period: float, window: float, truncated: bool) -> None:
    if len(t) < 2 or t[-1] - t[0] < MIN_WINDOWS * window:
        span = t[-1] - t[0] if len(t) else 0.0
        why = "truncated (never finished by its writer, or cut short): " if truncated else ""
        raise LogError(file, STATE_TOPIC, f"{why}{len(t)} samples over {span:.3g} s, less than {MIN_WINDOWS} "
                                          f"smoothing windows ({MIN_WINDOWS * window:g} s)")
    bad = np.abs(np.diff(t) - period) > TIME_TOL
    if np.any(bad):
        i = int(np.argmax(bad))
        raise LogError(file, STATE_TOPIC, f"sample {i + 1} at {t[i + 1]:.6g} s follows {t[i]:.6g} s: not one "
                                          f"logging period ({period:.6g} s) later")


def read_run_logs(path, problem, smoothing: Smoothing = SMOOTHING) -> RunLogs:
    """Read a simulation run file for a replay with ``problem`` (see the module docstring).

    Parameters
    ----------
    path : path
        The run file (MCAP, kind ``simulation``).
    problem : Problem
        The robot replayed; its joint count must be the run's.
    smoothing : Smoothing
        Only its ``window`` is used here (the shortest run is :data:`MIN_WINDOWS` windows).

    Raises
    ------
    UVMSError
        (:class:`~uvms_opt.replay.logs.LogError` or
        :class:`~uvms_opt.results.format.ResultFileError`), one line: see the module docstring.
    """
    file = str(path)
    run, sc, name = _checked_run(path)
    st, ef = run.sampled_together([STATE_TOPIC, EFFORT_TOPIC])
    n = problem.n_joints
    q = _field(st, "q", file)
    if q.shape[1] != n:
        raise LogError(file, f"{STATE_TOPIC}.q", f"{q.shape[1]} joints logged (problem {name}), the problem "
                                                 f"{problem.name} has {n}: a run of another robot?")
    eta, nu, qdot = _field(st, "eta", file, 6), _field(st, "nu", file, 6), _field(st, "qdot", file, n)
    wrench = _field(ef, WRENCH_FIELD, file, 6) + np.asarray(sc.sigma_c, float)
    control_period = 1.0 / sc.control_rate
    log_period = max(1, int(round(sc.control_rate / sc.log_rate))) * control_period
    t = st.t
    _check_times(file, t, log_period, smoothing.window, run.truncated)
    R = frames.euler_rotations(eta[:, 3:6])
    pose = PoseLog(file, t, eta[:, 0:3].copy(), R, eta, len(t), 0)
    return RunLogs(file, JointLog(file, t, q), pose, qdot, nu, wrench, control_period, log_period,
                   np.asarray(sc.current, float), run.truncated, name, _unmodelled(sc),
                   str(run.summary.get("status", "")))


def run_smoothing(log_period: float, smoothing: Smoothing = SMOOTHING) -> Smoothing:
    """``smoothing`` on the grid of a run logged every ``log_period`` s: ``2 j`` points per
    period, ``j = ceil(log_period / MAX_STEP)`` (the integrator's step ``log_period / j``)."""
    j = max(1, math.ceil(log_period / MAX_STEP - 1e-9))
    return Smoothing(smoothing.window, smoothing.order, 2 * j / log_period)


def held_average(t: np.ndarray, w: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Averages (m, k) over the intervals ``[edges[i], edges[i + 1]]`` (m + 1 increasing, s) of
    the zero-order hold of ``w`` (n, k): ``w[i]`` from ``t[i]`` to ``t[i + 1]`` (the last held
    on; before ``t[0]``, ``w[0]``)."""
    t, w = np.asarray(t, float), np.asarray(w, float)
    F = np.vstack([np.zeros(w.shape[1]), np.cumsum(w[:-1] * np.diff(t)[:, None], axis=0)])  # integral at t[i]
    k = np.clip(np.searchsorted(t, edges, side="right") - 1, 0, len(t) - 1)
    Fe = F[k] + w[k] * (edges - t[k])[:, None]
    return np.diff(Fe, axis=0) / np.diff(edges)[:, None]


def run_motion(logs: RunLogs, smoothing: Smoothing = SMOOTHING) -> ArmMotion:
    """The prescribed arm motion and wrench of a run on its replay grid (times from the first
    sample; see the module docstring)."""
    sm = run_smoothing(logs.log_period, smoothing)
    t = logs.joints.t
    dt = 1.0 / sm.rate
    m = int(np.floor((t[-1] - t[0]) / dt + 1e-9)) + 1
    m = m if m % 2 else m - 1
    grid = t[0] + dt * np.arange(m)
    qdot = resample(t, logs.qdot, grid)
    qddot = savgol_filter(qdot, sm.window_samples(), sm.order, deriv=1, delta=dt, axis=0, mode="interp")
    if logs.log_every == 1:
        k = np.clip(np.searchsorted(t, grid + 1e-9, side="right") - 1, 0, len(t) - 1)
        tau, hold = logs.wrench[k], held_average(t, logs.wrench, grid[::2])
    else:
        tau, hold = resample(t + logs.control_period / 2, logs.wrench, grid), None
    return ArmMotion(grid - t[0], resample(t, logs.joints.q, grid), qdot, qddot, tau, hold)


def replay_run(problem, path, *, name: str | None = None, smoothing: Smoothing = SMOOTHING) -> TrialResult:
    """Replay a simulation run with ``problem`` (see the module docstring).

    Parameters
    ----------
    problem : Problem
        The robot; its model integrates the vehicle (the run's joint count).
    path : path
        The run file.
    name : str, optional
        The trial's name (default: the file's stem).
    smoothing : Smoothing
        Window and order of the differentiator of ``qdot`` (its rate follows the run's).

    Returns
    -------
    TrialResult
        Its ``summary`` as :func:`~uvms_opt.replay.trial.replay_trial`'s (``pose_samples``: the
        run's samples compared), with ``run``, ``run_problem``, ``log_rate_hz``,
        ``control_rate_hz``, ``wrench`` (``"zero-order hold"`` or ``"interpolated"``),
        ``current_ned_m_s``, ``truncated``, ``run_status`` and ``unmodelled`` instead of the
        CSV files.
    """
    logs = read_run_logs(path, problem, smoothing)
    motion = run_motion(logs, smoothing)
    eta0 = logs.pose.eta[0]
    x0 = np.concatenate([eta0[0:3], sp.euler_to_quaternion(NUMPY, eta0), logs.nu[0]])
    info = {"run": str(path), "run_problem": logs.problem_name, "log_rate_hz": 1.0 / logs.log_period,
            "control_rate_hz": 1.0 / logs.control_period,
            "wrench": "zero-order hold" if logs.log_every == 1 else "interpolated",
            "current_ned_m_s": [float(c) for c in logs.current], "truncated": logs.truncated,
            "run_status": logs.status, "unmodelled": list(logs.unmodelled)}
    predictor = Predictor(problem.model, current=logs.current)
    return replay_motion(name or Path(path).stem, float(logs.joints.t[0]), motion, x0, logs.pose, predictor, info)


__all__ = ["MAX_STEP", "SMOOTHING", "RunLogs", "held_average", "read_run_logs", "replay_run", "run_motion",
           "run_smoothing"]
