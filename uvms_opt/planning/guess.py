"""The planner's cold initial guess: a Ruckig time-parametrised straight line in ``eta`` and
``q`` from the start to the goal, bent around the keep-out zones it would cross.

:func:`straight_line` samples the line at the knots; :func:`detour` adds to the vehicle's
position a bump ``a u sin(pi s)`` (``s`` in [0, 1] the progress along the line, ``u`` a unit
vector across it, horizontal or vertical, either sign) with the smallest amplitude ``a`` that
keeps every knot clear of the keep-out zones (and inside the depth range): the interior-point
solvers then start on the right side of each zone instead of inside it.
"""
from __future__ import annotations

import numpy as np
from ruckig import InputParameter, Ruckig, Trajectory

__all__ = ["straight_line", "detour", "DETOUR_AMPLITUDES", "CLEARANCE_MARGIN"]

#: m, the bump amplitudes tried, smallest first
DETOUR_AMPLITUDES = np.arange(0.1, 4.01, 0.1)
#: the keep-out measures a detour must reach at every knot (1 is the boundary)
CLEARANCE_MARGIN = 1.1


def straight_line(settings, limits, n: int) -> tuple[float, np.ndarray, np.ndarray]:
    """``(T, P, V)``: the horizon (s; with ``free_time`` Ruckig's duration within the bounds),
    positions ``P`` (N+1, 6+n: eta, q) and their rates ``V`` (eta_dot, qdot) at the N+1 knots
    of the Ruckig trajectory from the start at rest to the goal at rest (``goal.eta``,
    ``goal.q_guess``) within the ``[reference]`` ``limits``, stretched over the horizon."""
    s, N = settings, settings.knots
    start = np.r_[s.start_eta, s.start_q]
    goal = np.r_[s.goal_eta if s.goal_eta is not None else s.start_eta,
                 s.q_guess if s.q_guess is not None else s.start_q]
    dof = 6 + n
    otg = Ruckig(dof)
    inp = InputParameter(dof)
    inp.current_position, inp.target_position = list(start), list(goal)
    inp.current_velocity = inp.current_acceleration = [0.0] * dof
    inp.target_velocity = inp.target_acceleration = [0.0] * dof
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = (list(limits.max_velocity), list(limits.max_acceleration),
                                                            list(limits.max_jerk))
    traj = Trajectory(dof)
    otg.calculate(inp, traj)
    dur = traj.duration
    T = min(max(dur, s.min_horizon), s.max_horizon) if s.free_time else s.horizon
    scale = dur / T if dur > 0 else 1.0
    P, V = np.zeros((N + 1, dof)), np.zeros((N + 1, dof))
    for k in range(N + 1):
        p, v, _ = traj.at_time(min(k * T / N * scale, dur)) if dur > 0 else (goal, np.zeros(dof), None)
        P[k], V[k] = np.asarray(p), np.asarray(v) * scale
    return T, P, V


def _bump_directions(d: np.ndarray) -> list[np.ndarray]:
    """Unit vectors across the straight displacement ``d`` (NED): horizontal, then vertical,
    each in both senses."""
    horizontal = np.cross([0.0, 0.0, 1.0], d)
    if np.linalg.norm(horizontal) < 1e-9:  # a vertical line
        horizontal = np.array([1.0, 0.0, 0.0])
    horizontal /= np.linalg.norm(horizontal)
    vertical = np.cross(d, horizontal)
    vertical = vertical / np.linalg.norm(vertical) if np.linalg.norm(vertical) > 1e-9 else np.array([0.0, 1.0, 0.0])
    return [horizontal, -horizontal, vertical, -vertical]


def detour(P: np.ndarray, V: np.ndarray, clearance, depth: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """``(P, V)`` with the vehicle's position bent around the keep-out zones.

    ``clearance(P)`` is the smallest keep-out measure of each knot's configuration
    ((N+1,) from (N+1, 6+n); >= 1 outside every zone).  Unchanged if every knot is clear
    already or no bump of :data:`DETOUR_AMPLITUDES` clears them all; else the smallest
    amplitude reaching :data:`CLEARANCE_MARGIN` at every knot inside the ``depth`` range (NED z,
    m), the first direction of :func:`_bump_directions` on a tie."""
    if clearance(P).min() >= 1.0:
        return P, V
    d = P[-1, :3] - P[0, :3]
    length2 = float(d @ d)
    if length2 < 1e-12:
        return P, V
    s = np.clip((P[:, :3] - P[0, :3]) @ d / length2, 0.0, 1.0)
    s_dot = V[:, :3] @ d / length2
    for a in DETOUR_AMPLITUDES:
        for u in _bump_directions(d):
            Pb, Vb = P.copy(), V.copy()
            Pb[:, :3] += a * np.outer(np.sin(np.pi * s), u)
            Vb[:, :3] += a * np.outer(np.pi * np.cos(np.pi * s) * s_dot, u)
            inside = np.all((Pb[:, 2] >= depth[0]) & (Pb[:, 2] <= depth[1]))
            if inside and clearance(Pb).min() >= CLEARANCE_MARGIN:
                return Pb, Vb
    return P, V
