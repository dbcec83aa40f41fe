"""Reference sources: the desired motion ``[eta; q]`` (NED m, zyx rad, rad) with its first two
time derivatives, advanced once per control period (:class:`uvms_opt.control.types.ReferenceSource`).

* :class:`WaypointReference` follows a list of waypoints segment by segment with Ruckig
  (community edition, online): the reference (6 + N DOFs, per-DOF velocity, acceleration and
  jerk limits) moves from its current state to the next waypoint with zero final velocity,
  holds it for the waypoint's ``hold`` time, then starts the next segment.  Ruckig's
  intermediate waypoints are computed by a remote service in the community edition and are
  never used here.
* :class:`PlanReference` interpolates a planned trajectory's knots (cubic Hermite through the
  knot poses and rates), given as arrays so that control does not depend on the planner.
* :class:`ReferenceTable` is a reference sampled every ``dt`` s: the MPC's preview over its
  horizon and, stepped, the loop's reference (so both see the same numbers).
"""
from __future__ import annotations

import numpy as np
from ruckig import InputParameter, OutputParameter, Result, Ruckig

from uvms_opt.control.types import Reference, ReferenceSource
from uvms_opt.errors import UVMSError

#: s, a hold shorter than this is over (the hold time is counted down by the period)
HOLD_TOLERANCE_S = 1e-12


def _reference(p: np.ndarray, v: np.ndarray, a: np.ndarray) -> Reference:
    """The :class:`Reference` of the stacked ``[eta; q]``, its rate and acceleration (views)."""
    return Reference(p[:6], v[:6], a[:6], p[6:], v[6:], a[6:], (p, v, a))


class WaypointReference:
    """Online jerk-limited reference through ``waypoints`` (:class:`uvms_opt.config.scenario.Waypoint`).

    Parameters
    ----------
    start_eta, start_q : initial reference (at rest)
    waypoints : sequence of Waypoint
    limits : ReferenceLimits ((6 + N,) velocity, acceleration, jerk)
    dt : float
        Update period (s).

    Raises
    ------
    UVMSError
        From :meth:`step`, if Ruckig cannot compute a segment (e.g. inconsistent limits).
    """

    def __init__(self, start_eta, start_q, waypoints, limits, dt: float):
        self.n_dof = 6 + len(start_q)
        self.n = len(start_q)
        self.dt = float(dt)
        self.otg = Ruckig(self.n_dof, self.dt)
        self.inp, self.out = InputParameter(self.n_dof), OutputParameter(self.n_dof)
        self.inp.max_velocity = list(limits.max_velocity)
        self.inp.max_acceleration = list(limits.max_acceleration)
        self.inp.max_jerk = list(limits.max_jerk)
        p0 = np.r_[start_eta, start_q]
        self.inp.current_position = list(p0)
        self.inp.current_velocity = [0.0] * self.n_dof
        self.inp.current_acceleration = [0.0] * self.n_dof
        self.waypoints = list(waypoints)
        self.segment = 0
        self.hold_left = 0.0
        self._pos, self._vel, self._acc = p0.copy(), np.zeros(self.n_dof), np.zeros(self.n_dof)
        self._current = _reference(self._pos, self._vel, self._acc)  # views: built once
        self.finished = not self.waypoints
        if self.waypoints:
            self._target(0)

    def _target(self, i):
        w = self.waypoints[i]
        self.inp.target_position = list(np.r_[w.eta, w.q])
        self.inp.target_velocity = [0.0] * self.n_dof
        self.inp.target_acceleration = [0.0] * self.n_dof

    def current(self) -> Reference:
        """The reference now (views into the filter's buffers, updated in place by every step:
        the same object each time)."""
        return self._current

    def step(self) -> Reference:
        """Advance the reference by one period and return it."""
        if self.finished:
            self._vel[:] = 0.0
            self._acc[:] = 0.0
            return self.current()
        if self.hold_left > 0.0:
            self.hold_left -= self.dt
            if self.hold_left <= HOLD_TOLERANCE_S:
                self._next_segment()
            return self.current()
        res = self.otg.update(self.inp, self.out)
        if res not in (Result.Working, Result.Finished):
            raise UVMSError(f"reference: Ruckig cannot reach waypoint {self.segment} within the [reference] "
                            f"limits ({res})")
        self._pos[:] = self.out.new_position
        self._vel[:] = self.out.new_velocity
        self._acc[:] = self.out.new_acceleration
        self.out.pass_to_input(self.inp)
        if res == Result.Finished:
            self.hold_left = self.waypoints[self.segment].hold
            if self.hold_left <= 0.0:
                self._next_segment()
        return self.current()

    def _next_segment(self):
        self.hold_left = 0.0
        self.segment += 1
        if self.segment >= len(self.waypoints):
            self.finished = True
        else:
            self._target(self.segment)


class PlanReference:
    """A planned trajectory as a reference: cubic Hermite interpolation of the stacked pose
    ``[eta; q]`` through its knots with their rates, so that positions, velocities and
    accelerations are consistent; before the first knot and after the last it holds the end
    pose (at rest after the last).

    Parameters
    ----------
    t : (K,) s
        Knot times, increasing, K >= 2.
    positions : (K, 6 + N)
        ``[eta; q]`` at the knots (NED m, zyx rad, rad).
    rates : (K, 6 + N)
        ``[eta_dot; qdot]`` at the knots (earth-frame pose rates m/s, rad/s, then rad/s).
    dt : float, optional
        The period (s) of :meth:`step`, which samples ``t = 0, dt, 2 dt, ...``.

    Calling the object, ``ref(t)``, gives the :class:`Reference` at time ``t`` (s).
    """

    def __init__(self, t, positions, rates, dt: float | None = None):
        self.t = np.asarray(t, float)
        self.P, self.V = np.asarray(positions, float), np.asarray(rates, float)
        self.dt = None if dt is None else float(dt)
        self.k = 0

    def __call__(self, t: float) -> Reference:
        T, P, V = self.t, self.P, self.V
        t = min(max(t, T[0]), T[-1])
        k = min(int(np.searchsorted(T, t, side="right")) - 1, len(T) - 2)
        h = T[k + 1] - T[k]
        s = (t - T[k]) / h
        p0, p1, v0, v1 = P[k], P[k + 1], V[k] * h, V[k + 1] * h
        # the Hermite basis h00..h11 and its first and second derivatives in s
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        d00, d10, d01, d11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
        dd00, dd10, dd01, dd11 = 12 * s - 6, 6 * s - 4, -12 * s + 6, 6 * s - 2
        pos = h00 * p0 + h10 * v0 + h01 * p1 + h11 * v1
        vel = (d00 * p0 + d10 * v0 + d01 * p1 + d11 * v1) / h
        acc = (dd00 * p0 + dd10 * v0 + dd01 * p1 + dd11 * v1) / h**2
        if t >= T[-1]:
            vel, acc = vel * 0, acc * 0
        return _reference(pos, vel, acc)

    def step(self) -> Reference:
        """The reference at ``k dt`` for the k-th call (k = 0, 1, ...)."""
        if self.dt is None:
            raise ValueError("PlanReference.step needs the period dt")
        r = self(self.k * self.dt)
        self.k += 1
        return r


class ReferenceTable:
    """A reference sampled every ``dt`` s from ``t = 0``: ``P, V, A`` (K, 6 + N) hold
    ``[eta; q]`` (NED m, zyx rad, rad), their rates and accelerations.  Times past the end
    hold the last pose at rest.  Used for the MPC's preview and, stepped, as the loop's
    reference (so both see the same numbers)."""

    def __init__(self, P, V, A, dt: float):
        self.P, self.V, self.A, self.dt = np.asarray(P), np.asarray(V), np.asarray(A), float(dt)
        self.k = 0

    @classmethod
    def from_stepper(cls, stepper: ReferenceSource, steps: int, dt: float) -> ReferenceTable:
        """Sample a reference source (e.g. :class:`WaypointReference`) ``steps`` times."""
        rows = [tuple(a.copy() for a in stepper.step().stacked()) for _ in range(steps)]
        P, V, A = (np.array([r[i] for r in rows]) for i in range(3))
        return cls(P, V, A, dt)

    def sample(self, times: np.ndarray):
        """``(P, V, A)`` at ``times`` (s), each (len(times), 6 + N), nearest sample."""
        idx = np.rint(np.asarray(times) / self.dt).astype(int)
        last = len(self.P) - 1
        past = idx > last
        idx = np.clip(idx, 0, last)
        P, V, A = self.P[idx], self.V[idx].copy(), self.A[idx].copy()
        V[past] = 0.0
        A[past] = 0.0
        return P, V, A

    def step(self) -> Reference:
        """The next sample (views into the table)."""
        k = min(self.k, len(self.P) - 1)
        self.k += 1
        p, v, a = self.P[k], self.V[k], self.A[k]
        if self.k > len(self.P):
            v, a = v * 0, a * 0
        return _reference(p, v, a)


__all__ = ["WaypointReference", "PlanReference", "ReferenceTable", "HOLD_TOLERANCE_S"]
