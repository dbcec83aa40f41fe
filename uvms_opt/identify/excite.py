"""The excitation scenario of ``uvms-opt excite``: waypoints that move each vehicle DOF in turn,
fast and slow, within the thrust limits, so that a recorded run identifies every diagonal term.

The scenario format holds waypoints (smoothed by Ruckig with the ``[reference]`` limits), not an
arbitrary reference, so the excitation is a waypoint sequence.  For each DOF ``i`` in the order
surge, sway, heave, yaw, roll, pitch (from the initial pose, the arm held at its initial joints):

* the peak rate ``v_i`` is the reference's ``max_velocity`` or less: the largest rate whose
  steady demand ``D_lin v + D_q v^2`` plus the inertial demand ``(m_RB + m_A) a_max`` (plus, for
  roll and pitch, the restoring moment at the largest tilt) is at most :data:`THRUST_FRACTION`
  of the thrusters' capacity along that DOF (:func:`capacity`: the largest ``s`` with
  ``B f = s e_i`` and every ``f`` within its limits, a linear programme, the smaller of the two
  signs), leaving the rest to the feedback;
* the amplitude ``A_i`` lets the Ruckig profile reach ``v_i`` and cruise :data:`CRUISE_S` s
  (``v^2 / a + v a / j + v CRUISE_S``), at most :data:`MAX_TILT` rad in roll and pitch and
  :data:`MAX_YAW` rad in yaw;
* three moves with :data:`HOLD_S` s holds: ``+A_i``, ``-0.4 A_i`` (a longer move at the peak
  rate) and back to the start (a short one that peaks lower), so that the run spans slow and
  fast motion in both directions (linear against quadratic damping) and the accelerations of
  starting and stopping (added mass).

Then each joint in turn (base to tip, the vehicle held at its initial pose) moves ``+A_j``,
``-0.4 A_j`` and back, ``A_j`` at most :data:`MAX_JOINT` rad (m) and at most
:data:`JOINT_ROOM` of the room to the joint's limits on each side, so that the coupling of arm
and vehicle, the joints' friction and the links' drag are in the record too.

**Faster than the file's reference.** The file's ``[reference]`` limits are for tracking, not
for identification: with 0.5 rad/s and 0.5 rad/s^2 a 0.35 rad roll or pitch move never gets
fast enough to tell quadratic from linear damping (on the default BlueROV2 Heavy the pitch
quadratic damping's standard error stayed at 12 %, and fixing it at the file's wrong value
pulled the pitch linear damping 6 % off).  The written file's ``[reference]`` therefore
time-scales each vehicle DOF's profile by the factor ``s_i`` (:func:`time_scales`, 1 ..
:data:`MAX_SPEED_UP`): velocity ``s v``, acceleration ``s^2 a``, jerk ``s^3 j``, the same
moves in space, faster, the largest ``s_i`` whose demand (damping at ``s v_i``, inertia at
``s^2 a``, restoring at the largest tilt) stays within :data:`THRUST_FRACTION` of the
capacity.  The joints keep the file's limits.  Identify with the original problem file (the
prior), not with the excitation file.

The scenario's duration is the reference's own time to the last waypoint (Ruckig run through
the sequence) plus :data:`SETTLE_S` s.  The rest of the ``[scenario]`` (rates, current, model
errors, seed) is kept, and every other table of the file is copied word for word.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib

import numpy as np
from scipy.optimize import linprog

from uvms_opt.config.scenario import Waypoint
from uvms_opt.control.references import WaypointReference
from uvms_opt.dynamics.actuation import ThrusterActuation
from uvms_opt.errors import UVMSError
from uvms_opt.identify.parameters import DOFS
from uvms_opt.robot.toml_text import split_tables, toml_table

ORDER = (0, 1, 2, 5, 3, 4)  #: surge, sway, heave, yaw, roll, pitch
THRUST_FRACTION = 0.5
CRUISE_S = 0.5
HOLD_S = 0.5
SETTLE_S = 2.0
MAX_TILT = 0.35  #: rad, roll and pitch amplitude
MAX_YAW = 1.0  #: rad
MAX_TRANSLATION = 2.0  #: m
RETURN = -0.4  #: the second target as a fraction of the first
MAX_SPEED_UP = 3.0  #: the largest time scale of a vehicle DOF's reference profile
MAX_JOINT = 0.8  #: rad (m), the largest joint amplitude
JOINT_ROOM = 0.8  #: the fraction of the room to a joint limit a move may use


def capacity(problem) -> np.ndarray:
    """(6,) the largest wrench component (N, N m; body FRD at CO) the working thrusters can
    produce alone along each DOF, the smaller of the two directions."""
    act = ThrusterActuation.from_problem(problem)
    lb, ub = act.min_thrust.copy(), act.max_thrust.copy()
    lb[sorted(act.failed)] = ub[sorted(act.failed)] = 0.0
    m = act.B.shape[1]
    out = np.zeros(6)
    for i in range(6):
        best = math.inf
        for sign in (1.0, -1.0):
            e = np.zeros(6)
            e[i] = sign
            # maximise s subject to B f - s e = 0, lb <= f <= ub, s >= 0
            res = linprog(np.r_[np.zeros(m), -1.0], A_eq=np.column_stack([act.B, -e]), b_eq=np.zeros(6),
                          bounds=[*zip(lb, ub), (0, None)], method="highs")
            best = min(best, float(res.x[-1]) if res.status == 0 else 0.0)
        out[i] = best
    return out


def peak_rates(problem) -> np.ndarray:
    """(6,) the peak rate ``v_i`` of each DOF (m/s, rad/s; see the module docstring)."""
    veh, ref = problem.vehicle, problem.reference
    cap = THRUST_FRACTION * capacity(problem)
    inertia = np.r_[np.full(3, veh.mass), np.diag(veh.inertia)] + np.diag(veh.added_mass)
    env = problem.environment
    W, Bw = veh.mass * env.gravity, env.water_density * env.gravity * veh.displaced_volume
    bg = np.linalg.norm(W * veh.center_of_gravity - Bw * veh.center_of_buoyancy)
    out = np.zeros(6)
    for i in range(6):
        a, dq, dl = ref.max_acceleration[i], veh.quadratic_damping[i], veh.linear_damping[i, i]
        room = cap[i] - inertia[i] * a - (bg * math.sin(MAX_TILT) if i in (3, 4) else 0.0)
        if room <= 0:
            raise UVMSError(f"excite: the thrusters cannot accelerate {DOFS[i]} at the reference's "
                            f"{a:g} (capacity {cap[i] / THRUST_FRACTION:.3g}): lower [reference] max_acceleration")
        v = room / dl if dq == 0 else (-dl + math.sqrt(dl * dl + 4 * dq * room)) / (2 * dq)
        out[i] = min(v, ref.max_velocity[i])
    return out


def amplitudes(problem, rates: np.ndarray) -> np.ndarray:
    """(6,) the first target's offset per DOF (m, rad), see the module docstring."""
    ref = problem.reference
    a, j = ref.max_acceleration[:6], ref.max_jerk[:6]
    A = rates ** 2 / a + rates * a / j + rates * CRUISE_S
    return np.minimum(A, [MAX_TRANSLATION] * 3 + [MAX_TILT, MAX_TILT, MAX_YAW])


def time_scales(problem) -> np.ndarray:
    """(6,) the time scale ``s_i`` of each vehicle DOF's reference profile (see the module
    docstring): the largest in ``[1, MAX_SPEED_UP]`` (steps of 0.05) whose demand at ``s v_i``
    and ``s^2 a_i`` is within :data:`THRUST_FRACTION` of the capacity; 1 when even the file's
    limits need more."""
    veh, ref = problem.vehicle, problem.reference
    cap = THRUST_FRACTION * capacity(problem)
    rates = peak_rates(problem)
    inertia = np.r_[np.full(3, veh.mass), np.diag(veh.inertia)] + np.diag(veh.added_mass)
    restoring = _tilt_moment(problem)
    out = np.ones(6)
    for i in range(6):
        for s in np.arange(1.0, MAX_SPEED_UP + 1e-9, 0.05):
            v, a = s * rates[i], s * s * ref.max_acceleration[i]
            demand = veh.linear_damping[i, i] * v + veh.quadratic_damping[i] * v * v + inertia[i] * a
            if demand + (restoring if i in (3, 4) else 0.0) > cap[i]:
                break
            out[i] = s
    return out


def _tilt_moment(problem) -> float:
    """N m, the restoring moment at the largest tilt :data:`MAX_TILT`."""
    veh, env = problem.vehicle, problem.environment
    W, Bw = veh.mass * env.gravity, env.water_density * env.gravity * veh.displaced_volume
    return float(np.linalg.norm(W * veh.center_of_gravity - Bw * veh.center_of_buoyancy) * math.sin(MAX_TILT))


def excitation_reference(problem):
    """The ``[reference]`` limits of the excitation file: each vehicle DOF's time-scaled by
    :func:`time_scales` (velocity ``s``, acceleration ``s^2``, jerk ``s^3``), the joints' kept."""
    ref = problem.reference
    s = np.r_[time_scales(problem), np.ones(len(ref.max_velocity) - 6)]
    return dataclasses.replace(ref, max_velocity=ref.max_velocity * s, max_acceleration=ref.max_acceleration * s ** 2,
                               max_jerk=ref.max_jerk * s ** 3)


def joint_amplitudes(problem) -> np.ndarray:
    """(N,) the first target's offset per joint (rad or m): at most :data:`MAX_JOINT` and
    :data:`JOINT_ROOM` of the room to the upper limit (``+A``) and, over ``0.4 A``, to the lower."""
    q0 = np.asarray(problem.scenario.initial_q, float)
    out = []
    for lk, q in zip(problem.manipulator.links, q0):
        up, down = lk.joint.upper - q, q - lk.joint.lower
        A = min(MAX_JOINT, JOINT_ROOM * up, JOINT_ROOM * down / -RETURN)
        if A < 0.05 * MAX_JOINT:  # no room upwards: move downwards first
            A = -min(MAX_JOINT, JOINT_ROOM * down, JOINT_ROOM * up / -RETURN)
        out.append(A)
    return np.array(out, float)


def waypoints(problem) -> tuple[Waypoint, ...]:
    """The excitation waypoints (see the module docstring), from the scenario's initial pose."""
    sc = problem.scenario
    eta0 = np.asarray(sc.initial_eta, float)
    q0 = np.asarray(sc.initial_q, float)
    A = amplitudes(problem, peak_rates(problem))
    out = []
    for i in ORDER:
        for f in (1.0, RETURN, 0.0):
            eta = eta0.copy()
            eta[i] += f * A[i]
            out.append(Waypoint(eta, q0.copy(), HOLD_S))
    for j, Aj in enumerate(joint_amplitudes(problem)):
        if Aj == 0.0:
            continue
        for f in (1.0, RETURN, 0.0):
            q = q0.copy()
            q[j] += f * Aj
            out.append(Waypoint(eta0.copy(), q, HOLD_S))
    return tuple(out)


def duration(problem, wps, reference=None) -> float:
    """s: the reference's time through ``wps`` (Ruckig at 100 Hz, the limits ``reference``, by
    default the problem's) plus :data:`SETTLE_S`."""
    sc = problem.scenario
    dt = 0.01
    ref = WaypointReference(sc.initial_eta, sc.initial_q, wps, reference or problem.reference, dt)
    k = 0
    while not ref.finished and k < 10**6:
        ref.step()
        k += 1
    return round(k * dt + SETTLE_S, 2)


def _sections(problem, replaced: dict[str, str]) -> str:
    """``problem``'s text with the tables named in ``replaced`` (their text) put in place of the
    file's ones (appended when the file has none), everything else word for word."""
    pre, sections = split_tables(problem.text)
    parts = [pre.rstrip("\n") + "\n"] if pre.strip() else []
    placed: set[str] = set()
    for name, body in sections:
        if name in replaced:
            if name not in placed:
                parts.append(replaced[name])
                placed.add(name)
            continue
        parts.append(body)
    parts += [text for name, text in replaced.items() if name not in placed]
    return "\n".join(p.rstrip("\n") + "\n" for p in parts)


def excitation_text(problem) -> str:
    """The text of ``problem``'s file with its ``[scenario]`` replaced by the excitation scenario
    and its ``[reference]`` by the time-scaled limits (see the module docstring)."""
    wps = waypoints(problem)
    ref = excitation_reference(problem)
    T = duration(problem, wps, ref)
    raw = dict(tomllib.loads(problem.text).get("scenario", {})) if problem.text else {}
    raw.pop("waypoints", None)
    raw["duration"] = T
    raw["initial"] = {"eta": [float(x) for x in problem.scenario.initial_eta],
                      "q": [float(x) for x in problem.scenario.initial_q]}
    raw["waypoints"] = [{"eta": [float(x) for x in w.eta], "q": [float(x) for x in w.q], "hold": w.hold}
                        for w in wps]
    rates, scales = peak_rates(problem), time_scales(problem)
    A = amplitudes(problem, rates)
    note = ["# Excitation scenario written by 'uvms-opt excite': each vehicle DOF in turn (surge, sway,",
            "# heave, yaw, roll, pitch), then each joint, moves +A, -0.4 A and back, holding 0.5 s; vehicle",
            "# demand within half the thrust capacity (uvms_opt.identify.excite). Per DOF, A (m, rad), the",
            "# peak rate (m/s, rad/s) and the time scale of the [reference] below:"]
    note += [f"#   {DOFS[i]}: A = {A[i]:.3g}, rate = {scales[i] * rates[i]:.3g}, scale = {scales[i]:.3g}"
             for i in range(6)]
    note += [f"#   joint {j + 1}: A = {a:.3g}" for j, a in enumerate(joint_amplitudes(problem))]
    section = "\n".join(note + toml_table(["scenario"], raw)) + "\n"
    limits = {"max_velocity": ref.max_velocity, "max_acceleration": ref.max_acceleration, "max_jerk": ref.max_jerk}
    reference = "\n".join(["# the file's limits, each vehicle DOF time-scaled for the excitation (not for tracking)"]
                          + toml_table(["reference"], {k: [float(round(x, 6)) for x in v]
                                                       for k, v in limits.items()})) + "\n"
    return _sections(problem, {"scenario": section, "reference": reference})


__all__ = ["CRUISE_S", "HOLD_S", "JOINT_ROOM", "MAX_JOINT", "MAX_SPEED_UP", "MAX_TILT", "MAX_YAW", "ORDER",
           "THRUST_FRACTION", "amplitudes", "capacity", "duration", "excitation_reference", "excitation_text",
           "joint_amplitudes", "peak_rates", "time_scales", "waypoints"]
