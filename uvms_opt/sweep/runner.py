"""Monte Carlo campaigns: one closed-loop run per sample of the ``[sweep]`` table, on Dask.

:func:`run_sweep` draws each sample's inputs from ``(seed, index)`` alone
(:func:`uvms_opt.config.sweep.draw_sample`), runs :func:`run_sample` for every sample and
controller not yet in the campaign directory, on a ``dask.distributed`` cluster (a
``LocalCluster`` of one single-threaded process per core by default, or an existing
scheduler) or serially in this process (``workers=0``), and appends each row to ``runs.csv``
as it arrives (:mod:`uvms_opt.sweep.results`).  A failed run is a row with its error, never
the end of the campaign; rerunning the same command resumes it.  SIGTERM ends a campaign like
Ctrl-C (:mod:`uvms_opt.signals`): the cluster is shut down, the finished rows are kept.

:func:`resolve_controllers` checks controller names (``--controller``, the main job's list),
:func:`check_sweep_arguments` the sample count, seed and worker count, before any work.  The
campaign directory is new (its parent must exist), empty or a campaign's (``manifest.json``),
and held by one command at a time (:mod:`uvms_opt.results.outputs`).
"""
from __future__ import annotations

import contextlib
import dataclasses
import functools
import logging
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from uvms_opt import signals
from uvms_opt.config.scenario import CONTROLLERS, Payload, ThrusterFailure
from uvms_opt.config.sweep import draw_sample
from uvms_opt.errors import UVMSError, _one_line
from uvms_opt.results.outputs import claim_output_dir, make_dir
from uvms_opt.signals import InterruptGuard
from uvms_opt.sweep.results import (
    MANIFEST_FILE,
    METRICS,
    RUNS_FILE,
    RowWriter,
    check_manifest,
    read_rows,
    write_reports,
)

#: controller names standing for several controllers (``--controller both``)
CONTROLLER_GROUPS = {"both": ("fbl", "mpc")}


def resolve_controllers(names: str | Sequence[str], what: str = "--controller") -> tuple[str, ...]:
    """The controllers that ``names`` (one name or several) stand for, in order, each checked
    against :data:`uvms_opt.config.scenario.CONTROLLERS` before any work starts; a name of
    :data:`CONTROLLER_GROUPS` stands for its members.

    Raises
    ------
    UVMSError
        An unknown name, or none (the message starts with ``what``, e.g. the option).
    """
    given = (names,) if isinstance(names, str) else tuple(names)
    out = tuple(c for name in given for c in CONTROLLER_GROUPS.get(name, (name,)))
    groups = "".join(f", or {g!r} for {' and '.join(m)}" for g, m in CONTROLLER_GROUPS.items())
    for c in out:
        if c not in CONTROLLERS:
            raise UVMSError(f"{what}: unknown controller: {c!r} is not available in this version "
                            f"(available: {', '.join(CONTROLLERS)}{groups})")
    if not out:
        raise UVMSError(f"{what}: no controller given (available: {', '.join(CONTROLLERS)}{groups})")
    return out


def check_sweep_arguments(samples: int | None = None, seed: int | None = None, workers: int | None = None) -> None:
    """Refuse a sample count below 1, a negative seed or worker count (one line naming the option).

    Raises
    ------
    UVMSError
        ``--samples``, ``--seed`` or ``--workers`` out of range.
    """
    if samples is not None and samples < 1:
        raise UVMSError(f"--samples: need at least 1, got {samples}")
    if seed is not None and seed < 0:
        raise UVMSError(f"--seed: must not be negative, got {seed}")
    if workers is not None and workers < 0:
        raise UVMSError(f"--workers: must not be negative, got {workers}")


def apply_sample(problem, sample: dict):
    """The problem whose scenario is the sample's plant: the drawn horizontal current (plus the
    scenario's vertical part) for the plant and the controller alike, scale factors, payload
    and thruster failures (added to the scenario's own) for the plant only, the sample's
    simulation seed and duration.  A sample without ``mass_scale`` (one made before that
    input existed) keeps the scenario's ``mass_error``."""
    sc = problem.scenario
    speed, heading = sample["current_speed_m_s"], sample["current_direction_rad"]
    current = np.array([speed * np.cos(heading), speed * np.sin(heading), sc.current[2]])
    failures = sc.thruster_failures + tuple(ThrusterFailure(int(k), float(t))
                                            for k, t in zip(sample["failed_thrusters"], sample["failure_times_s"]))
    mass, volume = sample["payload_mass_kg"], sample["payload_volume_m3"]
    sc = dataclasses.replace(
        sc, duration=sample["duration_s"], current=current, seed=int(sample["seed"]),
        added_mass_error=sample["added_mass_scale"] - 1.0, damping_error=sample["damping_scale"] - 1.0,
        mass_error=sample.get("mass_scale", 1.0 + sc.mass_error) - 1.0,
        payload=Payload(mass, volume) if (mass or volume) else None, thruster_failures=failures)
    return dataclasses.replace(problem, scenario=sc)


@functools.lru_cache(maxsize=4)
def _problem_from_text(text: str):
    """The parsed problem, kept per worker process (its nominal model is built once)."""
    from uvms_opt.config.problem import parse_problem_text

    return parse_problem_text(text, file="<sweep problem>")


def sample_row(sample: dict, controller: str) -> dict:
    """A row's input columns (lists joined with ``;``)."""
    row = {k: v for k, v in sample.items() if k not in ("failed_thrusters", "failure_times_s")}
    row["controller"] = controller
    row["failed_thrusters"] = ";".join(str(k) for k in sample["failed_thrusters"])
    row["failure_times_s"] = ";".join(repr(float(t)) for t in sample["failure_times_s"])
    return row


def failed_row(sample: dict, controller: str, error: BaseException, wall: float = float("nan")) -> dict:
    row = sample_row(sample, controller)
    row.update(status="failed", error=_one_line(f"{type(error).__name__}: {error}"), wall_time_s=wall)
    return row


def keep_out_penetration(problem, eta, q) -> float:
    """m: how deep the run's states went into the ``[plan]``'s keep-out spheres and boxes, the
    largest over time and over the points the planner and the MPC keep out (the vehicle origin
    with ``vehicle_radius``, each link cylinder's ends and centre with its radius) of the
    point's sphere's depth inside the zone (negative: the least clearance); NaN without zones.
    ``eta`` (T, 6), ``q`` (T, N): the logged states."""
    plan = problem.plan
    zones = () if plan is None else tuple(plan.keep_out) + tuple(plan.keep_out_box)
    if not zones:
        return math.nan
    from uvms_opt.ocp.constraints import PathConstraints

    pc = PathConstraints(problem, problem.model, plan)
    n = problem.model.n_joints
    x = np.zeros((12 + 2 * n, len(eta)))
    x[0:6], x[6:6 + n] = np.asarray(eta, float).T, np.asarray(q, float).T
    # the map stacks each state's (3, points) block side by side: (3, T, points) -> (3, points, T)
    pts = np.asarray(pc.points.map(len(eta))(x)).reshape(3, len(eta), -1).transpose(0, 2, 1)
    r = pc.point_radii[:, None]
    worst = -math.inf
    for ko in plan.keep_out:
        dist = np.linalg.norm(pts - np.asarray(ko.center)[:, None, None], axis=0)
        worst = max(worst, float(np.max(ko.radius + r - dist)))
    for bx in plan.keep_out_box:
        c, h = np.asarray(bx.center)[:, None, None], np.asarray(bx.half_size)[:, None, None]
        outside = np.maximum(np.abs(pts - c) - h, 0.0)  # per axis, beyond the box's faces
        worst = max(worst, float(np.max(r - np.linalg.norm(outside, axis=0))))
    return worst


def run_sample(problem_text: str, sample: dict, controller: str) -> dict:
    """One run of a campaign (the Dask task): plain data in (the problem's TOML text, the
    sample's inputs, a controller name), one row out.  Every exception of the run is caught
    into the row (``status = "failed"``, ``error = "<type>: <message>"``).  With keep-out
    zones in the ``[plan]`` the run is logged to a temporary file, for
    :func:`keep_out_penetration` of its states."""
    t0 = time.perf_counter()
    try:
        import tempfile

        from uvms_opt.results.reader import read_run
        from uvms_opt.sim.closed_loop import simulate

        problem = _problem_from_text(problem_text)
        zones = problem.plan is not None and bool(problem.plan.keep_out or problem.plan.keep_out_box)
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "run.mcap" if zones else None
            # the plant differs per sample: compiled only if the [sweep] asks for it.  The MPC's
            # stage functions are the nominal model's (cached C after the first run) and far too
            # slow interpreted, so they are always compiled; FBL follows the [sweep] (generating
            # the C to find it in the cache costs about 0.1 s per run)
            s = simulate(apply_sample(problem, sample), controller=controller, out=out,
                         compile=problem.sweep.compile or controller == "mpc", compile_plant=problem.sweep.compile)
            depth = math.nan
            if out is not None:
                st = read_run(out).topic("/state")
                depth = keep_out_penetration(problem, st["eta"], st["q"])
    except Exception as e:  # a failed run is a result of the campaign, not the end of it
        return failed_row(sample, controller, e, time.perf_counter() - t0)
    row = sample_row(sample, controller)
    row.update({m: s[m] for m in METRICS}, keep_out_penetration_m=depth,
               status="finished", error="", simulated_s=s["simulated_s"],
               wall_time_s=time.perf_counter() - t0, solver_step_ms_median=s["solver_step_ms_median"])
    return row


def local_cluster(workers: int | None = None):
    """A ``LocalCluster`` of ``workers`` single-threaded processes (default: one per core;
    simulations hold the GIL, so threads would not run in parallel)."""
    from dask.distributed import LocalCluster

    if not workers:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                        dashboard_address=None, silence_logs=logging.ERROR)


def run_sweep(problem, out, samples: int | None = None, seed: int | None = None, controller: str = "fbl",
              scheduler: str | None = None, workers: int | None = None, progress=None, plots: bool = True,
              force: bool = False) -> dict:
    """Run (or resume, or extend) a campaign in directory ``out``.

    Parameters
    ----------
    problem : Problem with a ``[sweep]`` table, loaded from TOML (each run rebuilds it from
        ``problem.text``; only the sample's inputs and duration come from elsewhere)
    out : path of the campaign directory: new (created; its parent must exist), empty, or the
        same campaign's (resumed); locked while the campaign runs
    samples, seed : int, optional (default: the ``[sweep]`` table's)
    controller : a name of :data:`~uvms_opt.config.scenario.CONTROLLERS` or ``"both"``
    scheduler : ``tcp://host:port`` of a running Dask scheduler, optional
    workers : processes of the local cluster (default: one per core); 0 runs serially in
        this process, without Dask
    progress : callable(done, total, failed, elapsed_s), optional: once before the first run
        (``done = 0``), then after each row
    plots : write the PNG plots at the end
    force : also write into a non-empty directory that holds no campaign (nothing is deleted)

    Returns
    -------
    dict with ``aggregate`` (see :func:`uvms_opt.sweep.results.aggregate`), ``ran`` (runs done
    now), ``skipped`` (already in the directory), ``samples``, ``seed``, ``controllers``, ``out``.
    """
    controllers = resolve_controllers(controller)
    if problem.sweep is None:
        raise UVMSError(f"{problem.path}: sweep: the problem has no [sweep] table")
    if not problem.text:  # the runs rebuild the problem from its TOML text
        raise UVMSError(f"{problem.path}: a sweep needs the problem's TOML text (load it with load_problem)")
    n = problem.sweep.samples if samples is None else int(samples)
    seed = problem.sweep.seed if seed is None else int(seed)
    check_sweep_arguments(n, seed, workers)
    with claim_output_dir(out, kind="sweep", marker=MANIFEST_FILE, inputs=(problem.path or None,), force=force,
                          what="") as real:
        created = not real.exists()
        make_dir(out, what="")
        try:
            return _campaign(problem, Path(out), n, seed, controllers, scheduler, workers, progress, plots)
        except BaseException:
            if created:  # e.g. an unreachable --scheduler: leave no campaign that never ran
                with contextlib.suppress(OSError, UVMSError):
                    _remove_if_empty(real)
            raise


def _remove_if_empty(out: Path) -> None:
    """Remove a campaign directory this command created if it holds no row (only its manifest
    and the header of ``runs.csv``)."""
    names = {p.name for p in out.iterdir()}
    if names <= {MANIFEST_FILE, RUNS_FILE} and not read_rows(out / RUNS_FILE):
        for name in names:
            (out / name).unlink()
        out.rmdir()


def _campaign(problem, out: Path, n: int, seed: int, controllers, scheduler, workers, progress, plots) -> dict:
    """The body of :func:`run_sweep`, in the campaign directory it holds."""
    check_manifest(out, problem, seed, controllers, n)
    done = {(r["index"], r["controller"]) for r in read_rows(out / RUNS_FILE, repair=True)}
    n_thr = len(problem.thrusters)
    todo = [(draw_sample(problem.sweep, seed, i, n_thr), c) for i in range(n) for c in controllers
            if (i, c) not in done]
    skipped = n * len(controllers) - len(todo)
    counts = {"done": 0, "failed": 0}
    t0 = time.perf_counter()

    guard = InterruptGuard()  # SIGTERM shuts the cluster down like Ctrl-C; neither cuts a row in half

    def record(writer, row):
        with guard.held():
            writer.write(row)
        guard.raise_pending()
        counts["done"] += 1
        counts["failed"] += row["status"] != "finished"
        if progress:
            progress(counts["done"], len(todo), counts["failed"], time.perf_counter() - t0)

    if progress and todo:
        progress(0, len(todo), 0, 0.0)
    with guard, RowWriter(out / RUNS_FILE) as writer:
        if todo and workers == 0 and scheduler is None:
            for sample, c in todo:
                row = run_sample(problem.text, sample, c)
                signals.raise_if_swallowed()  # interrupted inside CasADi: the sample is redone, not recorded
                record(writer, row)
        elif todo:
            _run_on_dask(problem.text, todo, scheduler, workers, lambda row: record(writer, row))
    agg = write_reports(out, n, plots=plots)
    return {"problem": problem.name, "samples": n, "seed": seed, "controllers": list(controllers),
            "ran": counts["done"], "skipped": skipped, "out": str(out), "aggregate": agg}


#: seconds to reach an existing Dask scheduler (``--scheduler``)
SCHEDULER_TIMEOUT_S = 5.0


def _run_on_dask(text: str, todo, scheduler, workers, record) -> None:
    """Submit every run, record rows as they complete (``as_completed``); a task whose worker
    died is recorded as failed too."""
    from dask.distributed import Client, as_completed

    cluster = None if scheduler is not None else local_cluster(workers)
    try:
        try:
            if scheduler is not None:  # fail in seconds, not after Dask's default 30 s
                client = Client(scheduler, set_as_default=False, timeout=SCHEDULER_TIMEOUT_S)
            else:
                client = Client(cluster, set_as_default=False)
        except OSError as e:  # (TimeoutError included)
            raise UVMSError(f"--scheduler {scheduler}: cannot connect within {SCHEDULER_TIMEOUT_S:g} s "
                            f"({type(e).__name__}: {e})") from None
        with client:
            text_f = client.scatter(text, broadcast=True)
            futures = {client.submit(run_sample, text_f, sample, c, pure=False, retries=0): (sample, c)
                       for sample, c in todo}
            try:
                for fut in as_completed(list(futures), loop=client.loop):
                    try:
                        row = fut.result()
                    except Exception as e:  # the task itself failed (e.g. its worker was killed)
                        row = failed_row(*futures[fut], e)
                    record(row)
            finally:
                client.cancel(list(futures))
    finally:
        if cluster is not None:
            cluster.close()
