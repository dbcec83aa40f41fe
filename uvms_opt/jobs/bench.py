"""``uvms-opt bench``: performance figures, with references measured in the same run.

Machines are noisy: every figure is the median over repeats of a timed loop, and where a
reference exists (Pinocchio on the dry model) the ratio is reported beside it.
"""
from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from uvms_opt.errors import UVMSError
from uvms_opt.jobs.bench_plan import fatrop_reference, format_plan_benchmarks, plan_benchmarks  # noqa: F401 (the CLI's names)


def per_call_us(fn, calls: int, repeats: int = 7) -> float:
    """Median over ``repeats`` of the mean time per call of ``fn()`` in a loop of ``calls`` (us)."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - t0) / calls * 1e6)
    return statistics.median(times)


def model_benchmarks(problem, batch: int = 1000, progress=None, quick: bool = False) -> dict:
    """Forward and inverse dynamics through the compiled fast path, single and batched, and
    Pinocchio's ``aba``/``rnea`` on the dry model (if ``pin`` is installed), all from Python.
    ``quick`` shortens the loops (for smoke tests; the figures are then rougher)."""
    k = 20 if quick else 1
    m = problem.model
    rng = np.random.default_rng(0)
    n = m.n_joints
    q, eta = rng.uniform(-1, 1, n), np.r_[rng.uniform(-1, 1, 3), rng.uniform(-0.5, 0.5, 3)]
    zeta, tau, zd = rng.uniform(-0.5, 0.5, m.nv), rng.uniform(-10, 10, m.nv), rng.uniform(-1, 1, m.nv)
    Vc = np.array([0.2, 0.0, 0.0])
    say = progress or (lambda s: None)
    say("compiling the model (cached after the first run)")
    cm = m.compiled()
    out = {"problem": problem.name, "degrees_of_freedom": m.nv, "compiled": cm.compiled}
    say("forward / inverse dynamics")
    fd, idn = cm.forward_dynamics, cm.inverse_dynamics
    out["forward_dynamics_us"] = per_call_us(lambda: fd(q, eta, zeta, tau, Vc), 20000 // k)
    out["inverse_dynamics_us"] = per_call_us(lambda: idn(q, eta, zeta, zd, Vc), 20000 // k)
    fb = cm.batched("forward_dynamics", batch)
    for i, a in enumerate((q, eta, zeta, tau, Vc)):
        fb.inputs[i][:] = a + 0.01 * rng.standard_normal((batch, a.size))
    out["forward_dynamics_batch"] = batch
    out["forward_dynamics_batched_us_per_state"] = per_call_us(fb.eval, 200 // k) / batch
    out["forward_dynamics_numpy_us"] = per_call_us(lambda: m.forward_dynamics(q, eta, zeta, tau, Vc), 50 // k + 1, 5)
    try:
        import pinocchio as pin

        from uvms_opt.testing.oracle import pinocchio_configuration, pinocchio_model
    except ImportError:
        out["pinocchio"] = None
        return out
    say("Pinocchio reference (dry model)")
    pm = pinocchio_model(problem)
    pd = pm.createData()
    qp = pinocchio_configuration(eta, q)
    out["pinocchio"] = pin.__version__
    out["pin_aba_us"] = per_call_us(lambda: pin.aba(pm, pd, qp, zeta, tau), 20000 // k)
    out["pin_rnea_us"] = per_call_us(lambda: pin.rnea(pm, pd, qp, zeta, zd), 20000 // k)
    out["forward_dynamics_vs_pin_aba"] = out["forward_dynamics_us"] / out["pin_aba_us"]
    out["inverse_dynamics_vs_pin_rnea"] = out["inverse_dynamics_us"] / out["pin_rnea_us"]
    return out


def format_model_benchmarks(r: dict) -> str:
    rows = [("hydrodynamic forward dynamics (ABA), fast path", f"{r['forward_dynamics_us']:.2f} us/call"),
            (f"  batched x{r['forward_dynamics_batch']}", f"{r['forward_dynamics_batched_us_per_state']:.3f} us/state"),
            ("  numpy (interpreted model code)", f"{r['forward_dynamics_numpy_us']:.0f} us/call"),
            ("hydrodynamic inverse dynamics (RNEA), fast path", f"{r['inverse_dynamics_us']:.2f} us/call")]
    if r.get("pinocchio"):
        rows += [(f"pin.aba, dry model (Pinocchio {r['pinocchio']})", f"{r['pin_aba_us']:.2f} us/call"),
                 ("pin.rnea, dry model", f"{r['pin_rnea_us']:.2f} us/call"),
                 ("ratio forward dynamics / pin.aba", f"{r['forward_dynamics_vs_pin_aba']:.2f}x"),
                 ("ratio inverse dynamics / pin.rnea", f"{r['inverse_dynamics_vs_pin_rnea']:.2f}x")]
    else:
        rows.append(("Pinocchio reference", "not installed (pip install pin)"))
    w = max(len(a) for a, _ in rows)
    head = f"model: {r['problem']} ({r['degrees_of_freedom']} DOF), compiled={r['compiled']}, medians"
    return "\n".join([head] + [f"  {a:<{w}}  {b}" for a, b in rows])


def closed_loop_benchmarks(problem, duration: float = 5.0, progress=None) -> dict:
    """One control period at the scenario's rate (reference update, feedback linearisation,
    allocation, RK4 plant step, bookkeeping; no result file) and the closed-loop real-time
    factor, for the problem's allocation solver and for daqp; medians of 3 runs.  Under
    ``"fbl_period"``: the FBL period fused and unfused, with and without the result file,
    against ``pin.aba`` timed in the same run (:func:`uvms_opt.jobs.bench_loop.fbl_period_benchmarks`)."""
    from dataclasses import replace

    from uvms_opt.jobs.bench_loop import fbl_period_benchmarks
    from uvms_opt.sim.closed_loop import simulate

    say = progress or (lambda s: None)
    out = {"duration_s": duration, "control_rate_hz": problem.scenario.control_rate}
    for solver in dict.fromkeys([problem.allocation.solver, "daqp"]):
        say(f"closed loop, {solver} allocation")
        p = replace(problem, allocation=replace(problem.allocation, solver=solver))
        simulate(p, duration=0.05)  # build and compile outside the timing
        runs = [simulate(p, duration=duration) for _ in range(3)]
        rtf = statistics.median(r["real_time_factor"] for r in runs)
        out[solver] = {
            "real_time_factor": rtf,
            "control_period_us": 1e6 / (rtf * problem.scenario.control_rate),
            "controller_step_us_median": statistics.median(r["controller_step_us_median"] for r in runs),
            "allocation_step_us_median": statistics.median(r["allocation_step_us_median"] for r in runs),
        }
    # (a short smoke run, --quick, times each variant once)
    out["fbl_period"] = fbl_period_benchmarks(problem, duration=duration, runs=5 if duration >= 2 else 1,
                                              progress=progress)
    return out


def _sensitivity_ms(problem, N: int, repeats: int = 200) -> float:
    """Median ms of the compiled sensitivities alone at horizon ``N``: the ``4 integrator_steps``
    evaluations of the mapped ``ode_jac`` (dynamics and their Jacobian) one RK4 linearisation
    of the horizon needs, the part of an SQP step no QP formulation avoids."""
    import time as _time
    from dataclasses import replace

    import numpy as np

    from uvms_opt.control.mpc import MPCController
    from uvms_opt.control.references import ReferenceTable, WaypointReference

    sc = problem.scenario
    dt = 1.0 / sc.control_rate
    ref = WaypointReference(sc.initial_eta, sc.initial_q, sc.waypoints, problem.reference, dt)
    ctrl = MPCController(problem, problem.model, replace(problem.mpc, horizon=N), dt,
                         ReferenceTable.from_stepper(ref, 10, dt), current=sc.current)
    f, evals = ctrl._ode_jac, 4 * problem.mpc.integrator_steps
    f.inputs[0][:] = np.r_[sc.initial_eta, sc.initial_q, np.zeros(6 + len(sc.initial_q))]
    times = []
    for _ in range(repeats):
        t0 = _time.perf_counter()
        for _ in range(evals):
            f.eval()
        times.append(_time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


#: the MPC configurations timed by :func:`mpc_benchmarks`: (QP, mode, horizon, rate Hz or None)
MPC_CASES = [(qp, mode, N, None) for qp in ("daqp", "hpipm") for mode in ("rti", "converged") for N in (20, 40)] \
    + [("hpipm", "rti", 20, 100.0)]


def mpc_benchmarks(problem, cases=None, duration: float = 5.0, progress=None) -> dict:
    """MPC solve time per control update (median, p95, max over the run's solves), SQP
    iterations, the closed-loop real-time factor (no result file) and the tracking on the
    problem's scenario for each (QP, mode, horizon, rate) of ``cases`` (default
    :data:`MPC_CASES`: the condensed daqp and the stage-wise HPIPM path, RTI and converged,
    N = 20 and 40, and HPIPM's RTI at 100 Hz), the stage functions compiled before the timing;
    with the compiled sensitivities at N = 20 and 40 (:func:`_sensitivity_ms`) as the
    reference measured in the same run, and the ratios the MPC targets are stated in."""
    from dataclasses import replace

    from uvms_opt.sim.closed_loop import simulate

    say = progress or (lambda s: None)
    out: dict = {"duration_s": duration, "rate_hz": problem.mpc.rate, "step_s": problem.mpc.interval,
                 "sensitivities_ms": {f"N{N}": _sensitivity_ms(problem, N) for N in (20, 40)}}
    for qp, mode, N, rate in cases or MPC_CASES:
        key = f"{qp}_{mode}_N{N}" + (f"_{rate:g}Hz" if rate else "")
        say(f"mpc {key}")
        m = replace(problem.mpc, mode=mode, horizon=N, qp_solver=qp)
        if rate:  # as `[mpc] rate = 100` in a problem file: the interval follows (1 / rate)
            m = replace(m, rate=rate)
        p = replace(problem, mpc=m)
        simulate(p, controller="mpc", duration=0.1)  # compile outside the timing
        r = simulate(p, controller="mpc", duration=duration)
        out[key] = {k: r[k] for k in ("solver_step_ms_median", "solver_step_ms_p95", "solver_step_ms_max",
                                      "solver_iterations_mean", "failed_steps", "real_time_factor",
                                      "rms_end_effector_error_m", "mpc_step_s")}
    ratios = {}
    sens = out["sensitivities_ms"]["N20"]
    for qp in ("daqp", "hpipm"):
        a, b = out.get(f"{qp}_rti_N20"), out.get(f"{qp}_rti_N40")
        if a:
            ratios[f"{qp}_rti_N20_over_sensitivities"] = a["solver_step_ms_median"] / sens
        if a and b:
            ratios[f"{qp}_rti_N40_over_N20"] = b["solver_step_ms_median"] / a["solver_step_ms_median"]
    out["ratios"] = ratios
    return out


def format_mpc_benchmarks(r: dict) -> str:
    sens = r["sensitivities_ms"]
    lines = [f"MPC on the default scenario ({r['duration_s']:g} s, {r['rate_hz']:g} Hz unless stated, interval "
             f"{r['step_s']:g} s): solve time per update; compiled sensitivities alone "
             f"{sens['N20']:.2f} ms at N = 20, {sens['N40']:.2f} ms at N = 40"]
    lines.append(f"  {'QP':<6} {'mode':<10} {'N':>3} {'rate':>6}  {'median ms':>9}  {'p95 ms':>7}  {'max ms':>7}  "
                 f"{'SQP it':>6}  {'failed':>6}  {'RTF':>5}  {'EE RMS mm':>9}")
    for k, v in r.items():
        if not isinstance(v, dict) or "solver_step_ms_median" not in v:
            continue
        parts = k.split("_")
        qp, mode, N = parts[0], parts[1], parts[2][1:]
        rate = parts[3] if len(parts) > 3 else f"{r['rate_hz']:g}Hz"
        lines.append(f"  {qp:<6} {mode:<10} {N:>3} {rate:>6}  {v['solver_step_ms_median']:9.2f}  "
                     f"{v['solver_step_ms_p95']:7.2f}  {v['solver_step_ms_max']:7.2f}  "
                     f"{v['solver_iterations_mean']:6.2f}  {v['failed_steps']:6d}  {v['real_time_factor']:5.1f}  "
                     f"{1e3 * v['rms_end_effector_error_m']:9.2f}")
    for k, v in r.get("ratios", {}).items():
        lines.append(f"  {k}: {v:.2f}")
    return "\n".join(lines)


def allocation_benchmarks(problem, calls: int = 2000) -> dict:
    """Median us per ``allocate()`` for each QP path on slowly varying requests that saturate
    some of the time, with the unconstrained shortcut off (every call solves the QP)."""
    from uvms_opt.control.allocation import Allocator, QPSettings

    rng = np.random.default_rng(3)
    base = rng.normal(size=6) * np.array([60, 60, 60, 8, 8, 8])
    reqs = [base * (0.6 + 0.6 * np.sin(0.01 * k)) + rng.normal(size=6) for k in range(calls)]
    out = {}
    for solver in ("proxsuite", "osqp", "daqp", "qpsolvers"):
        a = Allocator(problem, solver, settings=QPSettings(unconstrained_shortcut=False))
        ts, sat = [], 0
        for tau in reqs:
            t0 = time.perf_counter()
            r = a.allocate(tau)
            ts.append((time.perf_counter() - t0) * 1e6)
            sat += r.saturated
        out[solver] = {"us_median": statistics.median(ts), "us_p95": float(np.percentile(ts, 95)),
                       "saturated_fraction": sat / calls}
    return out


def format_closed_loop(r: dict, alloc: dict) -> str:
    from uvms_opt.jobs.bench_loop import format_fbl_period

    lines = [f"closed loop: {r['control_rate_hz']:.0f} Hz control, {r['duration_s']:g} s runs, medians "
             "(a fused period's controller time is the whole compiled call: law, allocation and plant step)"]
    for k, v in r.items():
        if isinstance(v, dict) and k != "fbl_period":
            lines.append(f"  {k:<10} allocation: {v['control_period_us']:6.1f} us per control period, "
                         f"real-time factor {v['real_time_factor']:5.1f} "
                         f"(controller {v['controller_step_us_median']:.1f} us, "
                         f"allocation {v['allocation_step_us_median']:.1f} us)")
    lines.append("allocation QP alone (shortcut off, requests saturating part of the time):")
    for k, v in alloc.items():
        lines.append(f"  {k:<10} {v['us_median']:6.1f} us median, {v['us_p95']:6.1f} us p95 "
                     f"({100 * v['saturated_fraction']:.0f} % saturated)")
    if "fbl_period" in r:
        lines.append(format_fbl_period(r["fbl_period"]))
    return "\n".join(lines)


def _tf_file(problem, path: Path, encoding: str, states, dt: float) -> float:
    """Write the 3D topics of ``problem`` in ``encoding`` and one ``/tf`` per state (``dt`` s
    apart) to the result file ``path``; us per ``Scene.write`` (frame tree, encoding, MCAP)."""
    from uvms_opt.results.foxglove import Scene, waypoint_scene
    from uvms_opt.results.writer import RunLog

    with RunLog(path, problem_text=problem.text) as log:
        scene = Scene(log, problem, encoding=encoding)
        scene.static(0.0, *waypoint_scene(problem))
        t0 = time.perf_counter()
        for k, (q, eta) in enumerate(states):
            scene.write(k * dt, q, eta)
        return (time.perf_counter() - t0) / max(len(states), 1) * 1e6


def _message_bytes(path: Path, topics) -> dict[str, list[int]]:
    from mcap.reader import make_reader

    out: dict[str, list[int]] = {t: [] for t in topics}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=list(topics)):
            out[channel.topic].append(len(message.data))
    return out


def logging_benchmarks(problem, duration: float | None = None, messages: int = 2000, repeats: int = 3,
                       runs: int = 5, progress=None) -> dict:
    """The result file's 3D topics in each encoding of :class:`~uvms_opt.results.foxglove.Scene`
    (``json``: Foxglove's JSON schemas, the format before; ``protobuf``: foxglove-sdk's typed
    messages, the default), measured in the same run:

    * per ``/tf`` message (the whole frame tree): the time of ``Scene.write`` (compiled frame
      tree, encoding, MCAP writer with its zstd chunks), median over ``repeats`` files of
      ``messages`` random states; its bytes as written, and in the compressed file (the file's
      growth per message); the bytes of ``/scene/robot`` and ``/scene/path``;
    * the real-time factor of ``simulate`` with its result file (the problem's controller,
      ``duration`` s, default the scenario's), median of ``runs`` runs per encoding, the
      encodings alternating; and without a file, for reference.
    """
    import tempfile

    from uvms_opt.results.foxglove import ENCODINGS, Scene, frame_transforms
    from uvms_opt.sim.closed_loop import simulate

    say = progress or (lambda s: None)
    rng = np.random.default_rng(5)
    n = problem.model.n_joints
    states = [(rng.uniform(-1, 1, n), np.r_[rng.uniform(-1, 1, 3), rng.uniform(-0.5, 0.5, 3)])
              for _ in range(messages)]
    dt = 1.0 / problem.scenario.log_rate
    duration = problem.scenario.duration if duration is None else duration
    out: dict[str, Any] = {"messages": messages, "repeats": repeats, "runs": runs, "duration_s": duration}
    default = Scene.encoding
    with tempfile.TemporaryDirectory() as tmp:
        for enc in ENCODINGS:
            say(f"logging, /tf {enc}")
            _tf_file(problem, Path(tmp) / f"{enc}_empty.mcap", enc, [], dt)
            us = [_tf_file(problem, Path(tmp) / f"{enc}{r}.mcap", enc, states, dt) for r in range(repeats)]
            sizes = _message_bytes(Path(tmp) / f"{enc}0.mcap", ("/tf", "/scene/robot", "/scene/path"))
            grown = (Path(tmp) / f"{enc}0.mcap").stat().st_size - (Path(tmp) / f"{enc}_empty.mcap").stat().st_size
            out[enc] = {"tf_write_us": statistics.median(us), "tf_bytes": statistics.mean(sizes["/tf"]),
                        "tf_file_bytes_per_message": grown / messages,
                        "scene_bytes": sum(sizes["/scene/robot"]) + sum(sizes["/scene/path"])}
        out["transforms"] = len(frame_transforms(problem.model, np.zeros(n), np.zeros(6)))
        say("logging, simulate with its file")
        simulate(problem, duration=0.05)  # build and compile outside the timing
        rtf: dict[str, list[float]] = {enc: [] for enc in (*ENCODINGS, "no_file")}
        try:
            for r in range(runs):
                for enc in ENCODINGS:
                    Scene.encoding = enc
                    rtf[enc].append(simulate(problem, duration=duration, out=Path(tmp) / f"sim_{enc}{r}.mcap")
                                    ["real_time_factor"])
                rtf["no_file"].append(simulate(problem, duration=duration)["real_time_factor"])
        finally:
            Scene.encoding = default
    for enc in ENCODINGS:
        out[enc]["real_time_factor"] = statistics.median(rtf[enc])
    out["no_file_real_time_factor"] = statistics.median(rtf["no_file"])
    typed, text = out["protobuf"], out["json"]
    out["typed_vs_json"] = {k: typed[k] / text[k] for k in ("tf_write_us", "tf_bytes", "tf_file_bytes_per_message",
                                                           "scene_bytes", "real_time_factor")}
    return out


def format_logging_benchmarks(r: dict) -> str:
    lines = [f"logging: the 3D topics of the result file per encoding; /tf = {r['transforms']} transforms, "
             f"medians of {r['repeats']} x {r['messages']} messages; simulate {r['duration_s']:g} s with its file, "
             f"medians of {r['runs']} runs",
             f"  {'encoding':<22} {'/tf write':>10} {'/tf bytes':>10} {'in file':>9} {'/scene/*':>9} "
             f"{'simulate RTF':>12}"]
    for enc, label in (("json", "json (before)"), ("protobuf", "protobuf (typed, now)")):
        v = r[enc]
        lines.append(f"  {label:<22} {v['tf_write_us']:7.1f} us {v['tf_bytes']:8.0f} B "
                     f"{v['tf_file_bytes_per_message']:7.0f} B {v['scene_bytes']:7.0f} B {v['real_time_factor']:12.1f}")
    x = r["typed_vs_json"]
    lines.append(f"  typed / json: /tf write {x['tf_write_us']:.2f}x, bytes {x['tf_bytes']:.2f}x "
                 f"(in file {x['tf_file_bytes_per_message']:.2f}x), /scene/* {x['scene_bytes']:.2f}x, "
                 f"simulate RTF {x['real_time_factor']:.2f}x (without a file: RTF {r['no_file_real_time_factor']:.1f})")
    return "\n".join(lines)


def sweep_benchmarks(problem, samples: int = 8, duration: float = 1.0, workers=(1, 2), repeats: int = 3,
                     progress=None) -> dict:
    """Throughput of ``uvms-opt sweep`` (runs per minute) on a local Dask cluster of each size in
    ``workers``: the median over ``repeats`` campaigns of ``samples`` samples of ``duration`` s
    (fresh directories, no plots), after a warm-up campaign that starts the workers' imports.
    Cluster start-up is reported apart.  Parallel efficiency = throughput(w) / (w throughput(1))."""
    import dataclasses
    import tempfile

    from uvms_opt.sweep.results import RUNS_FILE, read_rows
    from uvms_opt.sweep.runner import local_cluster, run_sweep

    if problem.sweep is None:
        raise UVMSError(f"{problem.path}: sweep: the problem has no [sweep] table")
    p = dataclasses.replace(problem, sweep=dataclasses.replace(problem.sweep, duration=duration))
    say = progress or (lambda s: None)
    out: dict[str, Any] = {"samples": samples, "duration_s": duration, "repeats": repeats}
    with tempfile.TemporaryDirectory() as tmp:
        for w in workers:
            say(f"sweep, {w} local worker(s)")
            t0 = time.perf_counter()
            cluster = local_cluster(w)
            start = time.perf_counter() - t0
            try:
                run_sweep(p, f"{tmp}/warm{w}", samples=2 * w, scheduler=cluster.scheduler_address, plots=False)
                walls, runs = [], []
                for r in range(repeats):
                    t0 = time.perf_counter()
                    run_sweep(p, f"{tmp}/w{w}r{r}", samples=samples, scheduler=cluster.scheduler_address,
                              plots=False)
                    walls.append(time.perf_counter() - t0)
                    runs += [row["wall_time_s"] for row in read_rows(Path(tmp) / f"w{w}r{r}" / RUNS_FILE)]
            finally:
                cluster.close()
            wall = statistics.median(walls)
            # one run's time inside its worker: grows with w when the cores are shared, not with Dask
            out[f"workers_{w}"] = {"cluster_start_s": start, "campaign_s": wall, "runs_per_minute": 60 * samples / wall,
                                   "run_s_median": statistics.median(runs)}
    base = out[f"workers_{workers[0]}"]["runs_per_minute"] / workers[0]
    for w in workers:
        out[f"workers_{w}"]["parallel_efficiency"] = out[f"workers_{w}"]["runs_per_minute"] / (w * base)
    return out


def format_sweep_benchmarks(r: dict) -> str:
    lines = [f"sweep: {r['samples']} samples x {r['duration_s']:g} s on a local Dask cluster, "
             f"medians of {r['repeats']} campaigns"]
    for k, v in r.items():
        if k.startswith("workers_"):
            lines.append(f"  {k[8:]:>2} worker(s): {v['runs_per_minute']:6.1f} runs/min "
                         f"({v['campaign_s']:.2f} s per campaign, {v['run_s_median']:.3f} s per run in its worker), "
                         f"parallel efficiency {v['parallel_efficiency']:.2f}, "
                         f"cluster start {v['cluster_start_s']:.1f} s")
    return "\n".join(lines)
