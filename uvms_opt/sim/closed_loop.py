"""A closed-loop run: reference -> controller -> thrust allocation -> plant, logged to MCAP.

:func:`simulate` runs the scenario of a problem file (``[scenario]``: the plant's model
errors and payload, the current, noise, thruster failures) with one controller and returns
the summary.  It is built in three steps:

* build (:func:`_build`): the plant (:class:`~uvms_opt.sim.plant.Simulator` on the nominal or
  perturbed model), the reference, the controller and what turns its command into
  actuator efforts.  The reference is the scenario's waypoints smoothed by Ruckig
  (``[reference]`` limits, :class:`~uvms_opt.control.references.WaypointReference`) or, with
  ``plan``, the planned trajectory interpolated through its knots from the plan's start state
  (:class:`~uvms_opt.control.references.PlanReference`).  ``fbl`` and ``fbl_task``
  (:mod:`uvms_opt.control.fbl`, ``[controller]``) request a generalized force that the QP
  allocator (``[allocation]``) turns into thrusts and joint torques.  ``mpc``
  (:mod:`uvms_opt.control.mpc.controller`, ``[mpc]``) previews the reference, sampled once
  over the run and its last horizon into a :class:`~uvms_opt.control.references.ReferenceTable`
  that the loop steps too, and allocates the thrust itself: the loop applies its command
  clipped to the thruster and joint limits (failed thrusters at 0 N) and records how far it
  exceeded them (``command_bound_violation``).
* loop (:class:`_Loop`, one :meth:`~_Loop.step` per control period): thruster failures due,
  ``reference.step()``, ``controller.step(t, state, reference)``, allocation,
  ``simulator.step(applied)``.  With feedback linearisation on the compiled paths and every
  thruster working, the law, the allocation and the plant step are one compiled call
  (:mod:`uvms_opt.sim.fused`), the exact QP and the plant's own step taking over in a period
  whose allocation saturates; after a thruster failure the loop runs unfused.  At the
  scenario's ``log_rate`` the state, reference, efforts, errors and timings are logged
  (:mod:`uvms_opt.sim.topics`), with the Foxglove 3D topics of :mod:`uvms_opt.results.foxglove`,
  and each MPC solve as it happens (``/mpc``).  In a fused period ``/timing.controller_us`` is
  the whole compiled call (law, allocation and plant step) and ``allocation_us`` the QP's time
  where it ran, else 0.
* finish (:meth:`_Loop.summary`): the figures of :mod:`uvms_opt.sim.metrics` and their
  ``warnings`` (:func:`~uvms_opt.sim.metrics.run_warnings`: wrench missed, actuators at their
  limits, an unconverged plan tracked; computed once from the figures, not per step), stored
  in the result file, which is finished on every exit path (divergence, Ctrl-C, SIGTERM).
"""
from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from uvms_opt.config.scenario import CONTROLLERS
from uvms_opt.control.allocation import Allocation, Allocator
from uvms_opt.control.fbl import FeedbackLinearization
from uvms_opt.control.references import ReferenceTable, WaypointReference
from uvms_opt.control.types import AllocatingController, Command, Controller, ReferenceSource
from uvms_opt.dynamics.actuation import ThrusterActuation
from uvms_opt.results.foxglove import Scene, plan_scene, waypoint_scene
from uvms_opt.results.writer import RunLog
from uvms_opt.sim.fused import FusedAllocation, FusedFBLStep
from uvms_opt.sim.metrics import TrackingMetrics, run_warnings, solver_summary
from uvms_opt.sim.plant import DivergenceError, SimState, Simulator
from uvms_opt.sim.topics import MPCLog, run_channels

if TYPE_CHECKING:
    from uvms_opt.config.problem import Problem
    from uvms_opt.config.scenario import Scenario
    from uvms_opt.dynamics.model import UVMSModel
    from uvms_opt.planning.plan import Plan

__all__ = ["simulate", "CONTROLLERS", "current_function"]

#: s simulated past a plan's horizon by default (the plant settles on the final pose)
PLAN_SETTLE_S = 2.0
#: s, a thruster failure scheduled within this of a step's time fails at that step (k dt
#: is a product of floats: a failure at 0.3 s must not slip to the next period)
FAILURE_TIME_TOL_S = 1e-12
#: a thrust or joint torque within this fraction of its bound counts as saturated
SATURATION_REL_TOL = 1e-6


def current_function(scenario):
    """t -> NED current (m/s): the base value plus a slow sinusoid along it (if set)."""
    v0 = np.asarray(scenario.current, float)
    amp, period = scenario.current_variation, scenario.current_period
    speed = np.linalg.norm(v0)
    direction = v0 / speed if speed > 0 else np.array([1.0, 0.0, 0.0])
    if amp == 0.0:
        return lambda t: v0
    (x0, x1, x2), (d0, d1, d2) = v0.tolist(), direction.tolist()

    def current(t: float) -> np.ndarray:
        # v0 + (amp sin(2 pi t / T)) d in scalars: a third of the numpy version's time per period
        s = amp * math.sin(2 * math.pi * t / period)
        return np.array((x0 + s * d0, x1 + s * d1, x2 + s * d2))

    return current


def simulate(problem, controller: str | None = None, duration: float | None = None, out: str | Path | None = None,
             progress=None, compile: bool = True, plan=None, compile_plant: bool | None = None,
             fused: bool | None = None) -> dict:
    """Run the problem's scenario in closed loop and return the summary (JSON-ready dict; its
    ``warnings`` key lists, one line each, what makes the run doubtful although it finished:
    :func:`uvms_opt.sim.metrics.run_warnings`).

    Parameters
    ----------
    problem : Problem
    controller : "fbl", "fbl_task" or "mpc", optional (default: the problem's ``[controller] type``)
    duration : float, optional (s; default: the scenario's)
    out : path, optional
        MCAP result file; written completely whatever ends the run.
    progress : callable(fraction, t, wall), optional
        Called at every logged step with the fraction done, the simulated time (s) and
        the wall time so far (s).
    compile : bool
        Use the compiled C fast paths (controller, plant); ``compile_plant`` (default: the
        same) overrides it for the plant, whose model differs from run to run in a sweep.
    plan : Plan, optional
        Track this plan (cubic Hermite through its knots) instead of the scenario's waypoints,
        from its start state; the default duration is the plan's horizon plus
        :data:`PLAN_SETTLE_S`.
    fused : bool, optional
        With ``fbl`` or ``fbl_task`` and the compiled paths, run each period as one compiled
        call (:mod:`uvms_opt.sim.fused`; the exact QP where the allocation saturates); the
        result equals the unfused path's (to rounding).  False: the unfused path.  Default:
        fused unless ``compile_plant`` is given (a caller that decides per run whether to
        compile the plant, as a sweep whose plant differs from run to run does, would pay a
        second compilation per run for the fused call).

    Raises
    ------
    DivergenceError
        after the result file has been written, if the plant diverged.
    """
    setup = _build(problem, controller, duration, plan, compile, compile_plant, fused)
    with contextlib.ExitStack() as stack:
        log = None if out is None else stack.enter_context(RunLog(out, problem_text=problem.text, kind="simulation"))
        loop = _Loop(setup, progress)
        status = "finished"
        try:
            if log is not None:
                loop.attach(log)
            loop.run()
        except DivergenceError as err:
            status = f"diverged: {err}"
            raise
        except KeyboardInterrupt:
            status = "interrupted"
            raise
        finally:
            summary = loop.summary(status)
            if log is not None:
                log.set_summary(summary)
    return summary


# --------------------------------------------------------------------------- build


class _QPAllocation:
    """The allocator's QP between a controller's generalized force and the actuators."""

    def __init__(self, problem, failed):
        s = problem.allocation
        self.allocator = Allocator(problem, solver=s.solver, regularization=s.regularization, failed=failed)

    def __call__(self, cmd: Command) -> Allocation:
        return self.allocator.allocate(cmd.tau[:6], cmd.tau[6:])

    def fail_thruster(self, i: int) -> None:
        self.allocator.fail_thruster(i)


class _CommandLimits:
    """A controller-allocated command (MPC) through the actuators' limits: the thrusters
    still saturate and fail.  ``violation`` is the largest excess of a command over its
    (nominal) bounds so far (N or N m)."""

    def __init__(self, actuation: ThrusterActuation):
        self.actuation = actuation
        self.violation = 0.0

    def __call__(self, cmd: Command) -> Allocation:
        act = self.actuation
        assert cmd.thrust is not None and cmd.joint_torque is not None  # an allocating controller's command
        self.violation = max(self.violation, float(np.max(np.r_[cmd.thrust - act.max_thrust,
                                                                act.min_thrust - cmd.thrust,
                                                                np.abs(cmd.joint_torque) - act.max_torque])))
        return _applied(cmd, act)

    def fail_thruster(self, i: int) -> None:
        self.actuation = self.actuation.with_failed(self.actuation.failed | {i})


def _applied(cmd: Command, act: ThrusterActuation) -> Allocation:
    """What the thrusters and joints deliver of a controller-allocated command."""
    lb, ub, max_tq = act.min_thrust, act.max_thrust, act.max_torque
    assert cmd.thrust is not None and cmd.joint_torque is not None  # an allocating controller's command
    f = np.minimum(np.maximum(cmd.thrust, lb), ub)
    failed = sorted(act.failed)
    f[failed] = 0.0
    tm = np.minimum(np.maximum(cmd.joint_torque, -max_tq), max_tq)
    tol = SATURATION_REL_TOL * np.maximum(ub, -lb)
    working = np.ones(len(f), dtype=bool)
    working[failed] = False
    sat = bool(np.any(working & ((f <= lb + tol) | (f >= ub - tol)))
               or np.any(np.abs(tm) >= max_tq * (1 - SATURATION_REL_TOL)))
    wrench = act.B @ f
    return Allocation(thrust=f, joint_torque=tm, wrench=wrench, residual=cmd.tau[:6] - wrench, saturated=sat,
                      status="solved", solver_status="controller", iterations=0, solve_time_s=0.0)


class _Failures:
    """The scenario's thruster failures, in time order."""

    def __init__(self, failures):
        self._pending = sorted(failures, key=lambda f: f.time)
        self.next_time = self._pending[0].time if self._pending else math.inf

    def due(self, t: float) -> list[int]:
        """The thrusters failing at or before ``t`` (s) not yet returned."""
        out = []
        while self._pending and self._pending[0].time <= t + FAILURE_TIME_TOL_S:
            out.append(self._pending.pop(0).index)
        self.next_time = self._pending[0].time if self._pending else math.inf
        return out


@dataclass
class _Setup:
    """What :func:`_build` puts together for one run (``kind``: the controller type)."""

    problem: Problem
    scenario: Scenario
    kind: str
    plan: Plan | None
    dt: float
    steps: int
    model: UVMSModel  # the controller's (nominal) model
    sim: Simulator
    reference: ReferenceSource
    controller: Controller
    mpc: AllocatingController | None  # the controller again, if it allocates the thrust itself
    allocate: _QPAllocation | _CommandLimits
    fused: FusedFBLStep | None  # the fused period (fbl, compiled, every thruster working)
    actuation: ThrusterActuation
    end_effector: object  # the compiled end-effector pose, or None
    head: dict  # the summary's first keys


def _build(problem, controller, duration, plan, compile, compile_plant, fused: bool | None = None) -> _Setup:
    """The plant, reference, controller and allocation of a run (the arguments of :func:`simulate`)."""
    sc = problem.scenario
    settings = problem.controller if controller is None else replace(problem.controller, type=controller)
    if plan is not None:
        sc = replace(sc, initial_eta=plan.eta[0].copy(), initial_q=plan.q[0].copy())
    if duration is not None:
        T = float(duration)
    else:
        T = sc.duration if plan is None else plan.horizon + PLAN_SETTLE_S
    dt = 1.0 / sc.control_rate
    steps = int(round(T / dt))
    nominal = problem.model
    sim = _plant(nominal, sc, dt, compile if compile_plant is None else compile_plant)
    actuation = ThrusterActuation.from_problem(problem)
    ref: ReferenceSource
    if plan is None:
        ref = WaypointReference(sc.initial_eta, sc.initial_q, sc.waypoints, problem.reference, dt)
    else:
        ref = plan.reference(dt)
    mpc = step = None
    ctrl: Controller
    allocate: _QPAllocation | _CommandLimits
    if settings.type == "mpc":
        ref, mpc = _mpc(problem, nominal, ref, steps, dt, sc.current, compile)
        ctrl, allocate = mpc, _CommandLimits(actuation)
    else:
        fbl = FeedbackLinearization(nominal, settings, dt, current=sc.current, compile=compile)
        ctrl, allocate = fbl, _QPAllocation(problem, sorted(actuation.failed))
        if fused is None:
            fused = compile_plant is None
        if fused and compile and sim.compiled and allocate.allocator.has_shortcut:
            step = FusedFBLStep(fbl, allocate.allocator, sim)
            if not step.compiled:  # interpreted, the fused call would be far slower than the parts
                step = None
    ee = nominal.compiled().end_effector_pose if compile else None
    head = _summary_head(problem, sc, settings.type, T, plan is None)
    return _Setup(problem, sc, settings.type, plan, dt, steps, nominal, sim, ref, ctrl, mpc, allocate, step,
                  actuation, ee, head)


def _plant(nominal, sc, dt: float, compile: bool) -> Simulator:
    """The simulator of the scenario's plant: the nominal model with its model errors and payload."""
    exact = sc.added_mass_error == 0 and sc.damping_error == 0 and sc.mass_error == 0 and sc.payload is None
    plant = nominal if exact else nominal.perturbed(1 + sc.added_mass_error, 1 + sc.damping_error, sc.payload,
                                                    mass_scale=1 + sc.mass_error)
    return Simulator(plant, dt, sc.substeps, current=current_function(sc), sigma_c=sc.sigma_c,
                     vortex_shedding=sc.vortex_shedding, seed=sc.seed, compile=compile)


def _mpc(problem, nominal, ref: ReferenceSource, steps: int, dt: float, current, compile: bool):
    """``(table, controller)``: the reference sampled over the run and the MPC's last horizon
    (the MPC previews it, the loop steps it), and the MPC on it."""
    from uvms_opt.control.mpc.controller import MPCController

    ahead = steps + int(math.ceil((problem.mpc.horizon + 1) * problem.mpc.interval / dt)) + 1
    table = ReferenceTable.from_stepper(ref, ahead, dt)
    return table, MPCController(problem, nominal, problem.mpc, dt, table, current=current, compile=compile)


def _summary_head(problem, sc, kind: str, T: float, waypoints: bool) -> dict:
    """The summary's keys known before the run: what runs, for how long (``T`` s), on what."""
    mpc = kind == "mpc"
    head = {"problem": problem.name, "controller": kind, "duration_s": T, "control_rate_hz": sc.control_rate,
            "reference": "waypoints" if waypoints else "plan",
            "allocation_solver": "inside the MPC" if mpc else problem.allocation.solver,
            "current_ned_m_s": [float(x) for x in sc.current]}
    if mpc:
        m_s = problem.mpc
        head.update({"mpc_mode": m_s.mode, "mpc_solver": m_s.solver, "mpc_horizon": m_s.horizon,
                     "mpc_rate_hz": m_s.rate, "mpc_step_s": m_s.interval})
    return head


# --------------------------------------------------------------------------- loop


class _Loop:
    """The control loop of a built run: :meth:`step` advances it by one period."""

    def __init__(self, setup: _Setup, progress=None):
        self.setup, self.progress = setup, progress
        sc, model = setup.scenario, setup.model
        self.dt, self.steps, self.sim = setup.dt, setup.steps, setup.sim
        self.ref, self.ctrl, self.mpc, self.allocate = setup.reference, setup.controller, setup.mpc, setup.allocate
        self.fused = setup.fused
        self.failures = _Failures(sc.thruster_failures)
        n = model.n_joints
        self.metrics = TrackingMetrics(model.nv, setup.actuation.n_thrusters, n, setup.dt, list(range(6, 6 + n)),
                                       setup.actuation.B)
        self.log_every = max(1, int(round(sc.control_rate / sc.log_rate)))
        # the joint controller's errors are in joint space; the task-space controller's task
        # rows are replaced by the joint error for the summary (and so are the MPC's)
        self.joint_mode = setup.kind == "fbl"
        self.state = setup.sim.reset(sc.initial_eta, sc.initial_q)
        self.channels: dict | None = None
        self.scene: Scene | None = None
        self.mpc_log: MPCLog | None = None
        self.wall0 = time.perf_counter()

    def attach(self, log: RunLog) -> None:
        """Register the run's topics on ``log`` and write the static 3D scene."""
        s = self.setup
        self.channels = run_channels(log, s.model.n_joints, s.actuation.n_thrusters)
        if s.mpc is not None:
            self.mpc_log = MPCLog(log, s.model.nv)
        self.scene = Scene(log, s.problem)
        self.scene.static(0.0, *(waypoint_scene(s.problem) if s.plan is None else plan_scene(s.plan, s.problem.plan)))
        # the run's clock (wall time, real-time factor) starts with the loop, not with this
        # one-off set-up of the file (compiling or loading the frame tree, the static scene:
        # about 0.1 s, which would halve the real-time factor of a 5 s run)
        self.wall0 = time.perf_counter()

    def run(self) -> None:
        for k in range(self.steps):
            self.step(k)

    def step(self, k: int) -> None:
        """Control period ``k`` (``t = k dt``)."""
        t = k * self.dt
        if t + FAILURE_TIME_TOL_S >= self.failures.next_time:
            for i in self.failures.due(t):
                self.allocate.fail_thruster(i)
                if self.mpc is not None:
                    self.mpc.fail_thruster(i)
            if self.fused is not None:  # no shortcut with a failed thruster: unfused from now on
                self.fused, self.state = None, self.sim.state()
        if self.fused is not None:
            self._step_fused(k, t, self.fused)
            return
        state = self.state
        r = self.ref.step()
        cmd = self.ctrl.step(t, state, r)
        t1 = time.perf_counter()
        a = self.allocate(cmd)
        t_alloc = time.perf_counter() - t1
        applied = np.concatenate((a.wrench, a.joint_torque))
        e = cmd.error if self.joint_mode else np.concatenate([cmd.error[:6], state.q - r.q])
        self.metrics.record(e, a, state.nu, state.qdot, cmd.compute_time_s, t_alloc)
        if k % self.log_every == 0:
            self._sample(k, t, state, r, cmd, a, t_alloc)
        if self.mpc_log is not None:
            assert self.mpc is not None
            self.mpc_log.write(t, self.mpc)
        self.state = self.sim.step(applied)

    def _step_fused(self, k: int, t: float, f: FusedFBLStep) -> None:
        """Period ``k`` as one compiled call (:mod:`uvms_opt.sim.fused`); where the allocation
        saturates, the exact QP and the plant's own step, as :meth:`step`."""
        r = self.ref.step()
        a: Allocation | FusedAllocation
        if f.evaluate(r.stacked()):
            a, t_alloc, applied = f.allocated, 0.0, None
        else:
            t1 = time.perf_counter()
            a = f.allocator.allocate(f.tau[:6], f.tau[6:])
            t_alloc = time.perf_counter() - t1
            applied = np.concatenate((a.wrench, a.joint_torque))
        # f.q, f.nu, f.qdot: the state at t (views of the plant's buffer, advanced below)
        e = f.error if self.joint_mode else np.concatenate([f.error[:6], f.q - r.q])
        self.metrics.record(e, a, f.nu, f.qdot, f.time_s, t_alloc)
        if k % self.log_every == 0:
            state = cmd = None  # only the messages need them
            if self.channels is not None:
                state = SimState(t, f.eta.copy(), f.q.copy(), f.nu.copy(), f.qdot.copy(), f.quat.copy())
                cmd = Command(*f.command_arrays(), f.time_s)
            self._sample(k, t, state, r, cmd, a, t_alloc, float(f.out["end_effector_error"][0]))
        if applied is None:
            f.advance()
        else:
            self.sim.step(applied)

    def _sample(self, k, t, state, r, cmd, a, t_alloc, ee_err: float | None = None) -> None:
        """A logged step: the end-effector error (unless given), the messages, the progress."""
        if ee_err is None:
            ee_err = _ee_error(self.setup.model, self.setup.end_effector, state, r)
        self.metrics.record_end_effector(ee_err)
        if self.channels is not None and self.scene is not None:
            assert state is not None and cmd is not None  # given whenever there are channels
            _log_step(self.channels, t, state, r, cmd, a, ee_err, cmd.compute_time_s, t_alloc)
            self.scene.write(t, state.q, state.eta)
        if self.progress:
            self.progress(k / self.steps, t, time.perf_counter() - self.wall0)

    # ---- finish

    def summary(self, status: str) -> dict:
        """The run's summary so far (``status``: "finished", "diverged: ..." or "interrupted")."""
        wall = time.perf_counter() - self.wall0
        s, m = self.setup, self.metrics
        summary = dict(s.head)
        summary.update(m.summary())
        if s.mpc is not None:
            st = s.mpc.stats
            summary.update(solver_summary(np.array(st.solve_time_s) * 1e3, sum(st.failed), st.iterations))
        else:
            summary.update(solver_summary(m.step_times_ms()))
        if isinstance(s.allocate, _CommandLimits):
            summary["command_bound_violation"] = s.allocate.violation
        summary["simulated_s"] = m.n * s.dt
        summary["real_time_factor"] = m.n * s.dt / wall if wall > 0 else float("nan")
        summary["wall_time_s"] = wall
        summary["status"] = status
        summary["end_effector_error_sampled_hz"] = s.scenario.log_rate
        summary["warnings"] = run_warnings(summary, None if s.plan is None else s.plan.stats)
        return summary


def _ee_error(model, ee_fast, state, r) -> float:
    """|p_e - p_e,ref| (m), the end-effector position error of ``state`` against ``r``."""
    if ee_fast is not None:
        p, _ = ee_fast(state.q, state.eta)
        pd, _ = ee_fast(r.q, r.eta)
    else:
        p, _ = model.end_effector_pose(state.q, state.eta)
        pd, _ = model.end_effector_pose(r.q, r.eta)
    return float(np.linalg.norm(p - pd))


# --------------------------------------------------------------------------- logging


def _log_step(ch, t, state, r, cmd, a, ee_err, ctrl_s, alloc_s):
    """One logged period: each message formatted by its layout (the generic encoder writes
    one holding NaN or an infinity, as ``null``)."""
    messages = (
        ("state", {"eta": state.eta, "q": state.q, "nu": state.nu, "qdot": state.qdot}),
        ("reference", {"eta": r.eta, "eta_dot": r.eta_dot, "q": r.q, "qdot": r.qdot}),
        ("effort", {"tau_commanded": cmd.tau, "thrust": a.thrust, "joint_torque": a.joint_torque,
                    "wrench_allocated": a.wrench, "residual": a.residual, "saturated": float(a.saturated)}),
        ("error", {"error": cmd.error, "error_rate": cmd.error_rate, "end_effector_error": ee_err}),
        ("timing", {"controller_us": ctrl_s * 1e6, "allocation_us": alloc_s * 1e6}),
    )
    for name, message in messages:
        channel, layout = ch[name]
        data = layout.encode(layout.values(message))
        if data is None:
            channel.write(t, message)
        else:
            channel.write_encoded(t, data)
