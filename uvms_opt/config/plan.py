"""The ``[plan]`` table of a problem file: a declarative optimal-control problem.

Validated with the rest of the file (typed errors naming the field); consistency that needs
the whole problem (goal inside the limits, horizon bounds) is checked here too, before any
solve.  Keys of the sub-tables (``[plan.start]``, ``[plan.goal]``, ``[plan.bounds]``) map to
flat :class:`PlanSettings` fields; a field's metadata names its TOML key where the two differ.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any, Literal, get_args

import numpy as np

from uvms_opt.config.scenario import Scenario, default_initial_q
from uvms_opt.config.system import Link
from uvms_opt.config.table import TOML_KEY, Table, field_default

PlanObjective = Literal["effort", "energy", "time"]
OBJECTIVES: tuple[PlanObjective, ...] = get_args(PlanObjective)
WarmSolver = Literal["fatrop", "ipopt"]
WARM_SOLVERS: tuple[WarmSolver, ...] = get_args(WarmSolver)
PlanSolver = Literal[WarmSolver, "fatrop+ipopt"]  # the last: fatrop to 1e-5, then warm_solver
PLAN_SOLVERS: tuple[PlanSolver, ...] = get_args(PlanSolver)
Transcription = Literal["multiple_shooting", "collocation"]
TRANSCRIPTIONS: tuple[Transcription, ...] = get_args(Transcription)
PlanFormulation = Literal["body", "earth_fixed"]  #: the NLP's velocity coordinates: zeta, or xi_dot of Eq. (19)
FORMULATIONS: tuple[PlanFormulation, ...] = get_args(PlanFormulation)
CollocationScheme = Literal["radau", "legendre"]
COLLOCATION_SCHEMES: tuple[CollocationScheme, ...] = get_args(CollocationScheme)


def _key(toml_key: str) -> dict[str, str]:
    """Field metadata: the field is read from ``toml_key`` (dotted, relative to ``[plan]``)."""
    return {TOML_KEY: toml_key}


@dataclass(frozen=True)
class KeepOut:
    """A sphere (NED centre, m; radius, m) that the vehicle and the links must not enter."""

    center: np.ndarray
    radius: float


@dataclass(frozen=True)
class KeepOutBox:
    """An axis-aligned box (NED centre and half sizes, m) that the vehicle and the links must
    not enter."""

    center: np.ndarray
    half_size: np.ndarray


@dataclass(frozen=True)
class EEWaypoint:
    """The end effector at ``position`` (NED, m) within ``tolerance`` (m) at time ``t`` (s)."""

    t: float
    position: np.ndarray = field(metadata=_key("end_effector"))
    tolerance: float = 0.01


#: the range of ``[plan] knots`` (and of ``--knots``): shooting intervals N
KNOTS_RANGE: tuple[int, int] = (2, 2000)


@dataclass(frozen=True)
class PlanSettings:
    """An optimal coordinated motion of vehicle and arm (see ``problems/README.md``)."""

    knots: int = 50  #: shooting intervals N
    horizon: float = 10.0  #: s, the fixed horizon (with free_time the guess uses Ruckig's duration)
    free_time: bool = False
    min_horizon: float = 1.0  #: s, with free_time
    max_horizon: float = 60.0  #: s, with free_time
    objective: PlanObjective = "effort"  #: or "energy", "time"; ``weights`` combine them
    weights: dict[PlanObjective, float] | None = None  #: {"effort": w, "energy": w, "time": w}
    solver: PlanSolver = "fatrop+ipopt"  #: or "fatrop", "ipopt"
    #: the solver of warm re-solves: ipopt starts from the previous multipliers; fatrop 1.1.8
    #: (through CasADi) re-initialises its own, and needs 3 to 7 times more iterations
    warm_solver: WarmSolver = "ipopt"
    transcription: Transcription = "collocation"  #: or "multiple_shooting" (RK4 through forward dynamics)
    #: "body" (velocities zeta, Eq. (14)) or "earth_fixed" (velocities xi_dot = J zeta, Eq. (19))
    formulation: PlanFormulation = "body"
    collocation_degree: int = 2  #: collocation points per interval
    collocation_scheme: CollocationScheme = "radau"  #: "radau" (L-stable, order 2d-1) or "legendre" (order 2d)
    integrator_steps: int = 2  #: RK4 steps per interval (multiple shooting)
    current: np.ndarray | None = None  #: NED m/s; default: the scenario's
    #: (6,) NED m / zyx rad; parsed default: the scenario's initial state
    start_eta: np.ndarray | None = field(default=None, metadata=_key("start.eta"))
    start_q: np.ndarray | None = field(default=None, metadata=_key("start.q"))  #: (N,) rad
    goal_eta: np.ndarray | None = field(default=None, metadata=_key("goal.eta"))  #: vehicle pose goal (NED m, zyx rad)
    #: (6,) box half-widths, m and rad
    goal_eta_tolerance: np.ndarray = field(default_factory=lambda: np.full(6, 0.01),
                                           metadata=_key("goal.eta_tolerance"))
    goal_end_effector: np.ndarray | None = field(default=None, metadata=_key("goal.end_effector"))  #: NED m
    goal_end_effector_tolerance: float = field(default=0.005, metadata=_key("goal.end_effector_tolerance"))  #: m
    #: end-effector orientation goal (zyx rad, NED)
    goal_rpy: np.ndarray | None = field(default=None, metadata=_key("goal.end_effector_rpy"))
    goal_rpy_tolerance: float = field(default=0.05, metadata=_key("goal.end_effector_rpy_tolerance"))  #: rad
    rest_at_goal: bool = field(default=True, metadata=_key("goal.rest"))  #: zero velocity at the end
    #: joint angles at the goal for the initial guess, rad
    q_guess: np.ndarray | None = field(default=None, metadata=_key("goal.q_guess"))
    waypoints: tuple[EEWaypoint, ...] = ()
    depth: tuple[float, float] = field(default=(-1.0e3, 1.0e3), metadata=_key("bounds.depth"))  #: z range (NED, m)
    roll_pitch_limit: float = field(default=0.5, metadata=_key("bounds.roll_pitch"))  #: |phi|, |theta| <= this (rad)
    #: sqrt(det(J_g^T J_g)) >= this (0: off)
    manipulability_min: float = field(default=0.01, metadata=_key("bounds.manipulability"))
    keep_out: tuple[KeepOut, ...] = ()
    keep_out_box: tuple[KeepOutBox, ...] = ()
    vehicle_radius: float = 0.35  #: m, the vehicle as a sphere for keep-out zones
    tolerance: float = 1e-8  #: solver tolerance
    abs_eps: float = 1e-3  #: m/s, smoothing of |v| in the planning model's damping (see UVMSModel)
    max_iterations: int = 500
    #: collocation: compile the per-knot functions and their derivatives to C (else the NLP is
    #: expanded to SX and CasADi's virtual machine evaluates it)
    compile: bool = True



_d = partial(field_default, PlanSettings)


def _horizon(t: Table) -> dict[str, Any]:
    kw: dict[str, Any] = {}
    kw["knots"] = t.integer("knots", _d("knots"), lo=KNOTS_RANGE[0], hi=KNOTS_RANGE[1])
    kw["horizon"] = t.number("horizon", _d("horizon"), positive=True)
    kw["free_time"] = t.boolean("free_time", _d("free_time"))
    kw["min_horizon"] = t.number("min_horizon", _d("min_horizon"), positive=True)
    kw["max_horizon"] = t.number("max_horizon", _d("max_horizon"), positive=True)
    if kw["free_time"] and not kw["min_horizon"] < kw["max_horizon"]:
        t.fail("min_horizon", f"must be below max_horizon ({kw['max_horizon']:g} s)")
    return kw


def _objective(t: Table, free_time: bool) -> dict[str, Any]:
    """``objective`` and ``weights`` (a time objective or weight needs ``free_time``)."""
    kw: dict[str, Any] = {"objective": t.choice("objective", OBJECTIVES, _d("objective"))}
    if t.has("weights"):
        w = t.table("weights")
        weights = {k: w.number(k, 0.0, nonneg=True) for k in OBJECTIVES}  # an absent term is off
        w.finish()
        if not any(weights.values()):
            t.fail("weights", "at least one weight must be positive")
        if weights["time"] > 0 and not free_time:
            t.fail("weights", "a time weight needs free_time = true")
        kw["weights"] = weights
    if kw["objective"] == "time" and not free_time:
        t.fail("objective", "the minimum-time objective needs free_time = true")
    return kw


def _transcription(t: Table) -> dict[str, Any]:
    return {
        "solver": t.choice("solver", PLAN_SOLVERS, _d("solver")),
        "warm_solver": t.choice("warm_solver", WARM_SOLVERS, _d("warm_solver")),
        "transcription": t.choice("transcription", TRANSCRIPTIONS, _d("transcription")),
        "formulation": t.choice("formulation", FORMULATIONS, _d("formulation")),
        "collocation_degree": t.integer("collocation_degree", _d("collocation_degree"), lo=1, hi=9),
        "collocation_scheme": t.choice("collocation_scheme", COLLOCATION_SCHEMES, _d("collocation_scheme")),
        "integrator_steps": t.integer("integrator_steps", _d("integrator_steps"), lo=1, hi=20),
    }


def _start(t: Table, links: Sequence[Link], scenario: Scenario) -> dict[str, Any]:
    """``[plan.start]``: the scenario's initial state unless given."""
    st = t.table("start", {})
    q0 = default_initial_q(links) if scenario.initial_q is None else scenario.initial_q
    kw = {"start_eta": st.array("eta", (6,), scenario.initial_eta), "start_q": st.joint_angles("q", links, q0)}
    st.finish()
    return kw


def _goal(t: Table, links: Sequence[Link]) -> dict[str, Any]:
    """``[plan.goal]``: a vehicle pose and/or an end-effector position, with tolerances."""
    g = t.table("goal", {})
    kw: dict[str, Any] = {}
    kw["goal_eta"] = g.array("eta", (6,)) if g.has("eta") else _d("goal_eta")
    kw["goal_eta_tolerance"] = g.vector("eta_tolerance", 6, _d("goal_eta_tolerance"), positive=True)
    kw["goal_end_effector"] = g.array("end_effector", (3,)) if g.has("end_effector") else _d("goal_end_effector")
    kw["goal_end_effector_tolerance"] = g.number("end_effector_tolerance", _d("goal_end_effector_tolerance"),
                                                 positive=True)
    kw["goal_rpy"] = g.array("end_effector_rpy", (3,)) if g.has("end_effector_rpy") else _d("goal_rpy")
    kw["goal_rpy_tolerance"] = g.number("end_effector_rpy_tolerance", _d("goal_rpy_tolerance"), positive=True)
    kw["rest_at_goal"] = g.boolean("rest", _d("rest_at_goal"))
    kw["q_guess"] = g.joint_angles("q_guess", links) if g.has("q_guess") else _d("q_guess")
    if kw["goal_eta"] is None and kw["goal_end_effector"] is None:
        g.fail("", "a goal needs eta and/or end_effector")
    g.finish()
    return kw


def _waypoints(t: Table, free_time: bool, horizon: float) -> tuple[EEWaypoint, ...]:
    """``[[plan.waypoints]]``: timed end-effector positions (a fixed horizon only)."""
    wps = []
    for w in t.tables("waypoints", []):
        wt = w.number("t", nonneg=True)
        if free_time:
            w.fail("t", "timed waypoints need a fixed horizon")
        if wt > horizon:
            w.fail("t", f"{wt:g} s is beyond the horizon ({horizon:g} s)")
        wps.append(EEWaypoint(wt, w.array("end_effector", (3,)),
                              w.number("tolerance", field_default(EEWaypoint, "tolerance"), positive=True)))
        w.finish()
    return tuple(wps)


def _bounds(t: Table) -> dict[str, Any]:
    """``[plan.bounds]``: depth range, roll/pitch limit, manipulability floor."""
    b = t.table("bounds", {})
    depth = b.array("depth", (2,), _d("depth"))
    if not depth[0] < depth[1]:
        b.fail("depth", f"minimum depth {depth[0]:g} must be below maximum {depth[1]:g}")
    rp = b.number("roll_pitch", _d("roll_pitch_limit"), positive=True)
    if rp >= 1.5:
        b.fail("roll_pitch", "must stay below 1.5 rad (the Euler singularity is at pi/2)")
    kw = {"depth": (float(depth[0]), float(depth[1])), "roll_pitch_limit": rp,
          "manipulability_min": b.number("manipulability", _d("manipulability_min"), nonneg=True)}
    b.finish()
    return kw


def _check_poses_in_bounds(t: Table, kw: dict[str, Any]) -> None:
    """``start.eta`` and ``goal.eta`` inside the depth range and the roll/pitch limit."""
    (zmin, zmax), rp = kw["depth"], kw["roll_pitch_limit"]
    for key, val in (("start.eta", kw["start_eta"]), ("goal.eta", kw["goal_eta"])):
        if val is not None and not zmin <= val[2] <= zmax:
            t.fail(key, f"depth {val[2]:g} m is outside bounds.depth [{zmin:g}, {zmax:g}]")
        if val is not None and max(abs(val[3]), abs(val[4])) > rp:
            t.fail(key, f"roll/pitch beyond bounds.roll_pitch ({rp:g} rad)")


def _keep_outs(t: Table) -> dict[str, Any]:
    """``[[plan.keep_out]]`` spheres and ``[[plan.keep_out_box]]`` boxes."""
    spheres = []
    for k in t.tables("keep_out", []):
        spheres.append(KeepOut(k.array("center", (3,)), k.number("radius", positive=True)))
        k.finish()
    boxes = []
    for k in t.tables("keep_out_box", []):
        hs = k.array("half_size", (3,))
        if np.any(hs <= 0):
            k.fail("half_size", f"every half size must be > 0, got {list(hs)}")
        boxes.append(KeepOutBox(k.array("center", (3,)), hs))
        k.finish()
    return {"keep_out": tuple(spheres), "keep_out_box": tuple(boxes)}


def parse_plan(t: Table, links: Sequence[Link], scenario: Scenario) -> PlanSettings:
    """The ``[plan]`` of a problem with arm ``links``; start and current default to ``scenario``'s."""
    kw = _horizon(t)
    kw.update(_objective(t, kw["free_time"]))
    kw.update(_transcription(t))
    kw["current"] = t.array("current", (3,), scenario.current)
    kw.update(_start(t, links, scenario))
    kw.update(_goal(t, links))
    kw["waypoints"] = _waypoints(t, kw["free_time"], kw["horizon"])
    kw.update(_bounds(t))
    _check_poses_in_bounds(t, kw)
    kw.update(_keep_outs(t))
    kw["vehicle_radius"] = t.number("vehicle_radius", _d("vehicle_radius"), positive=True)
    kw["tolerance"] = t.number("tolerance", _d("tolerance"), positive=True)
    kw["abs_eps"] = t.number("abs_eps", _d("abs_eps"), nonneg=True)
    kw["max_iterations"] = t.integer("max_iterations", _d("max_iterations"), lo=1, hi=100000)
    kw["compile"] = t.boolean("compile", _d("compile"))
    t.finish()
    return PlanSettings(**kw)
