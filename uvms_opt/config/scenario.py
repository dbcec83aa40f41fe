"""Run settings of a problem file: ``[scenario]``, ``[controller]``, ``[reference]`` and
``[allocation]``, as frozen dataclasses, and their parsers.

All four tables are optional; every key takes its default from the dataclass field (or,
where it depends on the system, from the function named in the field's comment).  The
default scenario moves vehicle and arm together in the ``[environment]`` current (the
shipped default problem sets 0.2 m/s).  Validated like the rest of the file (see
:mod:`uvms_opt.config.table`).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any, Literal, get_args

import numpy as np

from uvms_opt.config.system import Link
from uvms_opt.config.table import TOML_KEY, Table, field_default, zeros_factory

AllocationSolver = Literal["proxsuite", "osqp", "daqp", "qpsolvers"]
ALLOCATION_SOLVERS: tuple[AllocationSolver, ...] = get_args(AllocationSolver)
ControllerType = Literal["fbl", "fbl_task", "mpc"]
CONTROLLERS: tuple[ControllerType, ...] = get_args(ControllerType)
#: rad/s, the default triple pole of the vehicle loop and of the joint and task loops
VEHICLE_BANDWIDTH = 2.0
ARM_BANDWIDTH = 4.0


@dataclass(frozen=True)
class Waypoint:
    """A target of the reference: vehicle pose ``eta`` (6, NED m / zyx rad) and joints ``q`` (N, rad),
    held for ``hold`` seconds once reached."""

    eta: np.ndarray
    q: np.ndarray
    hold: float = 0.0


@dataclass(frozen=True)
class ThrusterFailure:
    """Thruster ``index`` (0-based, order of ``[[thrusters]]``) fails at ``time`` s."""

    index: int
    time: float = 0.0


@dataclass(frozen=True)
class Payload:
    """A point mass rigidly attached at the end-effector point, plant only (the controller's
    model does not know it); its displaced volume gives buoyancy at the same point."""

    mass: float = 0.0  #: kg
    volume: float = 0.0  #: m^3, displaced volume


@dataclass(frozen=True)
class Scenario:
    """A closed-loop run."""

    duration: float = 20.0  #: s
    control_rate: float = 1000.0  #: Hz, controller and allocation rate
    substeps: int = 1  #: RK4 steps of the plant per control period
    log_rate: float = 100.0  #: Hz, rate of the logged messages
    #: (3,) NED m/s, the base value (parsed default: the [environment] current)
    current: np.ndarray = field(default_factory=zeros_factory(3))
    current_variation: float = 0.0  #: m/s amplitude of a slow sinusoidal variation along the current
    current_period: float = 60.0  #: s, period of that variation
    sigma_c: np.ndarray = field(default_factory=zeros_factory(6))  #: constant body-frame disturbance (N, N m)
    vortex_shedding: bool = False  #: oscillating lift on the links (Table 1), plant only
    added_mass_error: float = 0.0  #: plant added mass = (1 + e) x nominal, e in (-1, 1)
    damping_error: float = 0.0  #: plant damping = (1 + e) x nominal
    #: plant vehicle and link masses and inertias = (1 + e) x nominal (not volumes, added mass, centres)
    mass_error: float = 0.0
    seed: int = 0
    #: (6,) start pose, NED m / zyx rad
    initial_eta: np.ndarray = field(default_factory=zeros_factory(6), metadata={TOML_KEY: "initial.eta"})
    #: (N,) start joints, rad; None: mid-range of the joint limits (:func:`default_initial_q`)
    initial_q: np.ndarray | None = field(default=None, metadata={TOML_KEY: "initial.q"})
    waypoints: tuple[Waypoint, ...] = ()  #: empty: built by :func:`default_waypoints`
    thruster_failures: tuple[ThrusterFailure, ...] = ()
    payload: Payload | None = None  #: end-effector payload, plant only


@dataclass(frozen=True)
class PIDGains:
    """Diagonal PID gains of one loop (error dynamics s^3 + kd s^2 + kp s + ki = 0 per DOF)."""

    kp: np.ndarray
    kd: np.ndarray
    ki: np.ndarray


@dataclass(frozen=True)
class ControllerSettings:
    """The ``[controller]``: ``type`` "fbl" (feedback linearisation of Section 3, vehicle pose +
    joints), "fbl_task" (vehicle pose + end-effector task, Eq. (19)) or "mpc" (the ``[mpc]``
    controller); the gains are those of the two feedback-linearising laws (None: the
    :func:`default_gains` at :data:`VEHICLE_BANDWIDTH`, :data:`ARM_BANDWIDTH`)."""

    type: ControllerType = "fbl"
    vehicle: PIDGains | None = None
    joints: PIDGains | None = None
    task: PIDGains | None = None
    task_damping: float = 0.01  #: damped least-squares lambda of the task-space law (0: exact J^-1)


@dataclass(frozen=True)
class ReferenceLimits:
    """Per-DOF limits of the Ruckig reference filter: ``[vehicle (6); joints (N)]``
    (defaults: :func:`default_reference_limits`)."""

    max_velocity: np.ndarray
    max_acceleration: np.ndarray
    max_jerk: np.ndarray


@dataclass(frozen=True)
class AllocationSettings:
    """The ``[allocation]``: QP solver and the epsilon of its ``eps ||f||^2`` term."""

    solver: AllocationSolver = "proxsuite"
    regularization: float = 1e-6  #: eps of eps ||f||^2, dimensionless


def default_gains(n: int, bandwidth: float) -> PIDGains:
    """Critically placed triple pole at ``-bandwidth`` rad/s: kd = 3w, kp = 3w^2, ki = w^3."""
    w = bandwidth
    return PIDGains(np.full(n, 3 * w * w), np.full(n, 3 * w), np.full(n, w**3))


def _gains(t: Table, key: str, n: int, default: PIDGains) -> PIDGains:
    """A gains table ``{ kp, kd, ki }`` (each a number or n values; absent: ``default``'s),
    checked against Routh-Hurwitz."""
    if not t.has(key):
        return default
    g = t.table(key)
    kp, kd, ki = (g.vector(k, n, getattr(default, k)) for k in ("kp", "kd", "ki"))
    for i in range(n):
        # Routh-Hurwitz for s^3 + kd s^2 + kp s + ki (ki = 0: s (s^2 + kd s + kp))
        if not (kp[i] > 0 and kd[i] > 0 and ki[i] >= 0 and kd[i] * kp[i] > ki[i]):
            which = "kd" if kd[i] <= 0 else "kp" if kp[i] <= 0 else "ki"
            g.fail(which, f"DOF {i}: gains kp={kp[i]:g}, kd={kd[i]:g}, ki={ki[i]:g} make the error dynamics "
                          "s^3 + kd s^2 + kp s + ki unstable (need kp > 0, kd > 0, 0 <= ki < kd kp)")
    g.finish()
    return PIDGains(kp, kd, ki)


def parse_controller(t: Table, n: int) -> ControllerSettings:
    """The ``[controller]`` of an arm of ``n`` joints (task gains: min(n, 6) DOFs)."""
    d = partial(field_default, ControllerSettings)
    m = min(n, 6)
    s = ControllerSettings(t.choice("type", CONTROLLERS, d("type")),
                           _gains(t, "vehicle", 6, default_gains(6, VEHICLE_BANDWIDTH)),
                           _gains(t, "joints", n, default_gains(n, ARM_BANDWIDTH)),
                           _gains(t, "task", m, default_gains(m, ARM_BANDWIDTH)),
                           t.number("task_damping", d("task_damping"), nonneg=True))
    t.finish()
    return s


def default_reference_limits(links: Sequence[Link]) -> ReferenceLimits:
    """Vehicle 0.5 m/s and 0.5 rad/s reached in 1 s, jerk in 0.5 s; joints their
    ``max_velocity``, reached in 1 s, jerk in 0.5 s."""
    vmax = np.array([lk.joint.max_velocity for lk in links])
    return ReferenceLimits(max_velocity=np.r_[np.full(6, 0.5), vmax],
                           max_acceleration=np.r_[np.full(6, 0.5), vmax],
                           max_jerk=np.r_[np.full(6, 1.0), 2 * vmax])


def parse_reference(t: Table, links: Sequence[Link]) -> ReferenceLimits:
    d = default_reference_limits(links)
    out = {}
    for key in ("max_velocity", "max_acceleration", "max_jerk"):
        v = t.array(key, (6 + len(links),), getattr(d, key))
        if np.any(v <= 0):
            t.fail(key, "limits must be positive")
        out[key] = v
    t.finish()
    return ReferenceLimits(**out)


def parse_allocation(t: Table) -> AllocationSettings:
    d = partial(field_default, AllocationSettings)
    s = AllocationSettings(t.choice("solver", ALLOCATION_SOLVERS, d("solver")),
                           t.number("regularization", d("regularization"), positive=True))
    t.finish()
    return s


def default_initial_q(links: Sequence[Link]) -> np.ndarray:
    """Mid-range of each joint's limits (rad or m); 0 for a continuous joint."""
    return np.array([0.5 * (lk.joint.lower + lk.joint.upper) if math.isfinite(lk.joint.upper - lk.joint.lower)
                     else 0.0 for lk in links])


def joint_span(links: Sequence[Link]) -> np.ndarray:
    """The range ``upper - lower`` of each joint (rad or m); one turn, 2 pi, for a continuous one."""
    return np.array([lk.joint.upper - lk.joint.lower if math.isfinite(lk.joint.upper - lk.joint.lower)
                     else 2 * math.pi for lk in links])


def default_waypoints(links: Sequence[Link]) -> tuple[Waypoint, ...]:
    """Move the vehicle 2 m forward and 0.5 m down with a 30 deg turn while the arm moves a
    0.15 of its range, then come back part of the way."""
    q0 = default_initial_q(links)
    q1 = q0 + 0.15 * joint_span(links) * np.where(np.arange(len(links)) % 2 == 0, 1.0, -1.0)
    return (Waypoint(np.array([2.0, 0.0, 0.5, 0.0, 0.0, np.pi / 6]), q1, 1.0),
            Waypoint(np.array([1.0, 0.5, 0.5, 0.0, 0.0, 0.0]), q0, 1.0))


def _waypoints(t: Table, links: Sequence[Link]) -> tuple[Waypoint, ...]:
    wps = []
    for w in t.tables("waypoints", []):
        q = w.joint_angles("q", links)
        wps.append(Waypoint(w.array("eta", (6,)), q, w.number("hold", field_default(Waypoint, "hold"), nonneg=True)))
        w.finish()
    return tuple(wps) if wps else default_waypoints(links)


def _failures(t: Table, n_thrusters: int) -> tuple[ThrusterFailure, ...]:
    fails = []
    for f in t.tables("thruster_failures", []):
        idx = f.integer("index", lo=0, hi=n_thrusters - 1)
        fails.append(ThrusterFailure(idx, f.number("time", field_default(ThrusterFailure, "time"), nonneg=True)))
        f.finish()
    return tuple(fails)


def parse_scenario(t: Table, links: Sequence[Link], n_thrusters: int,
                   environment_current: np.ndarray | None = None) -> Scenario:
    """The ``[scenario]``; ``current`` defaults to ``environment_current`` (NED m/s) when given."""
    d = partial(field_default, Scenario)
    kw: dict[str, Any] = {}
    kw["duration"] = t.number("duration", d("duration"), positive=True)
    control_rate = kw["control_rate"] = t.number("control_rate", d("control_rate"), positive=True)
    kw["substeps"] = t.integer("substeps", d("substeps"), lo=1, hi=100)
    kw["log_rate"] = t.number("log_rate", d("log_rate"), positive=True)
    if kw["log_rate"] > control_rate:
        t.fail("log_rate", f"cannot exceed control_rate ({control_rate:g} Hz)")
    # default: the problem's [environment] current (the shipped default problem sets 0.2 m/s there)
    kw["current"] = t.array("current", (3,), d("current") if environment_current is None else environment_current)
    kw["current_variation"] = t.number("current_variation", d("current_variation"), nonneg=True)
    kw["current_period"] = t.number("current_period", d("current_period"), positive=True)
    kw["sigma_c"] = t.array("sigma_c", (6,), d("sigma_c"))
    kw["vortex_shedding"] = t.boolean("vortex_shedding", d("vortex_shedding"))
    for k in ("added_mass_error", "damping_error", "mass_error"):
        e = kw[k] = t.number(k, d(k))
        if not -1.0 < e < 1.0:
            t.fail(k, f"must be a fraction in (-1, 1), got {e:g}")
    kw["seed"] = t.integer("seed", d("seed"), lo=0, hi=2**63 - 1)
    init = t.table("initial", {})
    kw["initial_eta"] = init.array("eta", (6,), d("initial_eta"))
    kw["initial_q"] = init.joint_angles("q", links, default_initial_q(links))
    init.finish()
    kw["waypoints"] = _waypoints(t, links)
    kw["thruster_failures"] = _failures(t, n_thrusters)
    if t.has("payload"):
        pt = t.table("payload")
        kw["payload"] = Payload(pt.number("mass", field_default(Payload, "mass"), nonneg=True),
                                pt.number("volume", field_default(Payload, "volume"), nonneg=True))
        pt.finish()
    t.finish()
    return Scenario(**kw)
