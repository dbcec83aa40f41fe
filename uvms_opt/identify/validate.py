"""Multi-step prediction of a logged run: how well a problem's vehicle model predicts motion it
was not fitted to.

The run is cut into segments of ``horizon`` s.  From the logged state at each segment's start
(pose, its quaternion, ``nu``) the vehicle is integrated under the logged wrench (held over each
control period) and arm motion by the replay's predictor (:class:`uvms_opt.replay.predict.Predictor`,
RK4 on the grid of :func:`uvms_opt.replay.runs.run_motion`), and its body velocity compared with
the logged one over the segment.  The figure is the RMS over all segments' samples of the
velocity error per DOF divided by the RMS logged velocity of that DOF, averaged over the six
DOFs (dimensionless; 0: perfect, 1: as large as the motion itself).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from uvms_opt.dynamics import spatial as sp
from uvms_opt.dynamics.backend import NUMPY
from uvms_opt.replay.predict import Predictor
from uvms_opt.replay.runs import RunLogs, run_motion

#: s, the default prediction horizon
HORIZON_S = 2.0


def predictions(problem, logs: RunLogs, horizon: float = HORIZON_S) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t (n,) s, logged nu (n, 6), predicted nu (n, 6))`` over the run's segments of ``horizon``
    s (each predicted from the logged state at its start, see the module docstring; a segment's
    first sample is its initial state), the segments one after the other."""
    motion = run_motion(logs)
    steps_per_sample = (len(motion.t) - 1) // 2 // (len(logs.joints.t) - 1)
    L = max(1, int(round(horizon / logs.log_period)))
    predictor = Predictor(problem.model if hasattr(problem, "model") else problem, current=logs.current)
    ts, pred, ref = [], [], []
    for k0 in range(0, len(logs.joints.t) - L - 1, L):
        a, b = 2 * k0 * steps_per_sample, 2 * (k0 + L) * steps_per_sample + 1
        hold = None if motion.tau_hold is None else motion.tau_hold[a // 2:(b - 1) // 2]
        seg = replace(motion, t=motion.t[a:b], q=motion.q[a:b], qdot=motion.qdot[a:b], qddot=motion.qddot[a:b],
                      tau_r=motion.tau_r[a:b], tau_hold=hold)
        eta0 = logs.pose.eta[k0]
        x0 = np.concatenate([eta0[0:3], sp.euler_to_quaternion(NUMPY, eta0), logs.nu[k0]])
        X = predictor.integrate(x0, seg)[::steps_per_sample]
        ts.append(logs.joints.t[k0:k0 + L + 1])
        pred.append(X[:, 7:13])
        ref.append(logs.nu[k0:k0 + L + 1])
    return np.concatenate(ts), np.vstack(ref), np.vstack(pred)


def prediction_error(problem, logs: RunLogs, horizon: float = HORIZON_S) -> tuple[float, np.ndarray]:
    """``(figure, per-DOF RMS error (6,; m/s, rad/s))`` of ``problem``'s predictions of ``logs``
    over segments of ``horizon`` s (see the module docstring)."""
    _, r, p = predictions(problem, logs, horizon)
    rms = np.sqrt(np.mean((p - r) ** 2, axis=0))
    return float(np.mean(rms / np.maximum(np.sqrt(np.mean(r ** 2, axis=0)), 1e-9))), rms


__all__ = ["HORIZON_S", "prediction_error", "predictions"]
