"""``uvms-opt``: the command-line front end.  Thin: the work lives in importable functions.

Errors in the user's input print one line and exit with status 2 (``--debug`` shows the
traceback); an interrupted command (Ctrl-C, SIGTERM) exits with 130; an operating-system error while working
(a full disk, a file made unreadable meanwhile) prints one line and exits with 1.

Every command with ``--out`` checks its output and its numeric options first, before loading
or compiling anything, and holds the output's lock while it works
(:mod:`uvms_opt.results.outputs`): an output may replace only a previous result of its kind
(``--force``: any file, never an input; a folder is never emptied), its parent folder must
exist, and a second command writing the same output is refused at once.
"""
from __future__ import annotations

import argparse
import math
import os
import sys

from uvms_opt._version import __version__
from uvms_opt.cli.output import add_live_arguments
from uvms_opt.cli.progress import (
    Progress,
    end_progress_bar,
    hide_log,
    print_json,
    progress_bar,
    show_log,
    status_line,
    warn,
)
from uvms_opt.cli.settings import add_plan_settings, add_scenario_settings, check_settings, with_args
from uvms_opt.config.plan import KNOTS_RANGE, PLAN_SOLVERS
from uvms_opt.errors import RunFailed, UVMSError

EXIT_OS_ERROR = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
EXIT_RUN_FAILED = 3


def check_duration(duration) -> None:
    """``--duration``: a positive, finite number of seconds (or absent)."""
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise UVMSError(f"--duration: must be a positive finite number of seconds, got {duration:g}")


def _check_knots(knots) -> None:
    """``--knots``: in the range the problem file's ``[plan] knots`` accepts (or absent)."""
    lo, hi = KNOTS_RANGE
    if knots is not None and not lo <= knots <= hi:
        raise UVMSError(f"--knots: must be between {lo} and {hi} (as [plan] knots), got {knots}")


def _inputs(args) -> list:
    """The files the command reads, never an output: result files, problem, plan, warm start."""
    from uvms_opt.config.problem import resolve_problem_path

    ins = list(getattr(args, "files", []))
    if "problem" in args and (args.problem is None or str(args.problem).strip()):
        ins.append(resolve_problem_path(args.problem))
    return ins + [p for p in (getattr(args, "plan", None), getattr(args, "warm_start", None)) if p is not None]


def claim_output(args, kind: str, folder: bool = False, marker: str | None = None):
    """Check ``--out`` (a result file of ``kind``, or a folder) and hold its lock, before any work."""
    from uvms_opt.results import outputs

    if folder:
        return outputs.claim_output_dir(args.out, kind=kind, marker=marker, inputs=_inputs(args), force=args.force)
    return outputs.claim_output_file(args.out, kind=kind, inputs=_inputs(args), force=args.force)


def cmd_check(args) -> int:
    from uvms_opt.config.problem import load_problem
    from uvms_opt.jobs.check import format_summary, require_sound, summary

    problem = load_problem(args.problem)
    s = summary(problem)
    if args.json:
        print_json(s)
    else:
        print(format_summary(s))
    warn(s["warnings"])
    require_sound(s)  # a failed property check of the model: one line, exit 2, after the figures
    return 0


def cmd_bench(args) -> int:
    from uvms_opt.config.problem import load_problem
    from uvms_opt.jobs import bench

    problem = load_problem(args.problem)
    say = status_line("bench")
    r = {"model": bench.model_benchmarks(problem, progress=say, quick=args.quick)}
    r["closed_loop"] = bench.closed_loop_benchmarks(problem, duration=0.5 if args.quick else 5.0, progress=say)
    say("allocation")
    r["allocation"] = bench.allocation_benchmarks(problem, calls=200 if args.quick else 2000)
    r["mpc"] = bench.mpc_benchmarks(problem, duration=1.0 if args.quick else 5.0, progress=say)
    r["logging"] = bench.logging_benchmarks(problem, duration=0.5 if args.quick else None,
                                            messages=200 if args.quick else 2000, progress=say)
    if args.plan and problem.plan is not None:
        r["plan"] = bench.plan_benchmarks(problem, progress=say)
    if args.sweep:
        r["sweep"] = bench.sweep_benchmarks(problem, progress=say)
    say("done")
    if args.json:
        print_json(r)
    else:
        print(bench.format_model_benchmarks(r["model"]))
        print(bench.format_closed_loop(r["closed_loop"], r["allocation"]))
        print(bench.format_mpc_benchmarks(r["mpc"]))
        print(bench.format_logging_benchmarks(r["logging"]))
        if "plan" in r:
            print(bench.format_plan_benchmarks(r["plan"]))
        if "sweep" in r:
            print(bench.format_sweep_benchmarks(r["sweep"]))
    return 0


SIMULATION_KEYS = ("rms_position_error_m", "rms_attitude_error_rad", "rms_joint_error_rad",
                   "rms_end_effector_error_m", "max_end_effector_error_m", "max_thrust_N",
                   "thrust_saturation_fraction", "residual_wrench_max", "thruster_energy_J", "real_time_factor",
                   "controller_step_us_median", "allocation_step_us_median")


def _plan_for(problem, path):
    """The plan file ``--plan`` (None without one), checked against the problem."""
    if path is None:
        return None
    from uvms_opt.results.plan_file import load_plan

    plan = load_plan(path)
    if plan.q.shape[1] != problem.n_joints:
        raise UVMSError(f"--plan: {path} has {plan.q.shape[1]} joints, the problem {problem.n_joints}")
    _warn_truncated(plan, path)
    return plan


def _warn_truncated(plan, path) -> None:
    """A plan file cut short (a killed writer): say which part of it is used."""
    if plan.stats.get("truncated"):
        warn([f"{path} is truncated: using its first {len(plan.t)} knots (to t = {plan.t[-1]:.3g} s)"])


def cmd_simulate(args) -> int:
    from uvms_opt.config.problem import load_problem
    from uvms_opt.sim.closed_loop import simulate
    from uvms_opt.sweep.runner import resolve_controllers

    if args.controller is not None and len(resolve_controllers(args.controller)) != 1:
        raise UVMSError(f"--controller: simulate runs one controller, {args.controller!r} stands for several "
                        "(uvms-opt compare runs several)")
    check_duration(args.duration)
    check_settings(args)
    with claim_output(args, "simulation"):
        problem = with_args(load_problem(args.problem), args, "simulate")
        plan = _plan_for(problem, args.plan)
        bar = progress_bar("simulate")  # stderr, with --json too: the JSON on stdout stays clean
        try:
            s = simulate(problem, controller=args.controller, duration=args.duration, out=args.out, progress=bar,
                         plan=plan)
        finally:
            end_progress_bar(bar)
    warn(s["warnings"])
    if args.json:
        print_json(s)
    else:
        print(f"simulated {s['simulated_s']:.2f} s of {s['problem']} with {s['controller']} "
              f"({s['allocation_solver']} allocation), current {s['current_ned_m_s']} m/s"
              + (f" -> {args.out}" if args.out else ""))
        for k in SIMULATION_KEYS:
            print(f"  {k:<30} {s[k]:.4g}")
    return 0


PLAN_SOLVER_CHOICES = PLAN_SOLVERS


def cmd_plan(args) -> int:
    from uvms_opt.config.problem import load_problem

    _check_knots(args.knots)
    check_settings(args)
    with claim_output(args, "plan"):
        return _plan(args, with_args(load_problem(args.problem), args, "plan"))


def _plan(args, problem) -> int:
    """``uvms-opt plan`` once its output is held."""
    from uvms_opt.planning.plan import IncompatibleWarmStart, PlanFailed
    from uvms_opt.planning.planner import Planner
    from uvms_opt.results.plan_file import STATS_KEYS as PLAN_KEYS
    from uvms_opt.results.plan_file import write_plan

    if problem.plan is None:
        raise UVMSError(f"{problem.path}: plan: the problem has no [plan] table")
    say = Progress("plan")  # stderr, with --json too: long work is never silent
    say("building the NLP...")
    warm = None
    if args.warm_start is not None:
        from uvms_opt.results.plan_file import load_plan

        warm = load_plan(args.warm_start)  # a missing or foreign file: one line, exit 2
        _warn_truncated(warm, args.warm_start)
    planner = Planner(problem, solver=args.solver, knots=args.knots)
    if warm is not None:
        try:
            planner.check_warm_start(warm)
        except IncompatibleWarmStart as e:
            raise UVMSError(f"{args.warm_start}: --warm-start: {e}") from None

    def progress(i):
        say(f"{planner.s.solver} iteration {i}")
    failed = None
    try:
        plan = planner.solve(warm_start=warm, progress=progress)
    except PlanFailed as e:
        failed, plan = e, e.plan
    finally:
        say.end()
    write_plan(plan, args.out, problem)
    stats = {k: plan.stats[k] for k in PLAN_KEYS}
    stats["most_violated"] = plan.stats["most_violated"]
    stats["out"] = args.out
    if args.json:
        print_json(stats)
    else:
        print(f"plan of {problem.name}: {stats['status']} ({stats['solver']}, {stats['iterations']} iterations, "
              f"{stats['solve_time_s']:.2f} s) -> {args.out}")
        for k in PLAN_KEYS[5:]:
            print(f"  {k:<30} {stats[k]:.4g}")
    if failed is not None:
        raise RunFailed(str(failed))
    return 0


def cmd_report(args) -> int:
    from uvms_opt.identify.report import is_result, report_identification
    from uvms_opt.results.outputs import REPORT_MARKER
    from uvms_opt.results.report import report

    with claim_output(args, "report", folder=True, marker=REPORT_MARKER):
        if args.files and is_result(args.files[0]):  # an identification result, then its held-out runs
            written = report_identification(args.files[0], args.files[1:], args.out, force=args.force)
        else:
            written = report(args.files, args.out, force=args.force)
    for path in written:
        print(path)
    return 0


def cmd_run(args) -> int:
    from uvms_opt.config.problem import load_problem
    from uvms_opt.jobs.run import check_job_outputs
    from uvms_opt.sweep.runner import resolve_controllers

    _check_knots(args.knots)
    check_duration(args.duration)
    resolve_controllers(args.controllers, "--controllers")
    with claim_output(args, "run", folder=True):
        check_job_outputs(args.out, args.controllers, inputs=_inputs(args), force=args.force)
        return _run(args, load_problem(args.problem))


def _run(args, problem) -> int:
    """``uvms-opt run`` once its output folder is held."""
    from uvms_opt.jobs.run import run

    say = Progress("run")  # stderr, with --json too: long work is never silent

    def progress(stage, fraction):
        say(f"{stage} {100 * fraction:3.0f}%")
    try:
        job = run(problem, args.out, controllers=args.controllers, progress=progress, knots=args.knots,
                  solver=args.solver, force=args.force, duration=args.duration)
    finally:
        say.end()
    if args.json:
        from uvms_opt.results.encoding import json_ready
        from uvms_opt.results.plan_file import STATS_KEYS

        print_json(json_ready({"plan": {**{k: job.plan_stats.get(k) for k in STATS_KEYS}, "file": str(job.plan_file)},
                               "runs": {c: {**job.summaries[c], "file": str(f)} for c, f in job.run_files.items()},
                               "report": str(job.report_dir)}))
        return 0
    print(f"plan of {problem.name}: {job.plan_stats['status']} ({job.plan_stats['solve_time_s']:.2f} s) "
          f"-> {job.plan_file}")
    for c, f in job.run_files.items():
        print(f"run {c} -> {f}")
    print(f"report -> {job.report_dir}")
    print()
    print(job.comparison(), end="")
    return 0


def cmd_compare(args) -> int:
    from uvms_opt.config.problem import load_problem
    from uvms_opt.jobs.run import check_job_outputs
    from uvms_opt.results.outputs import make_dir
    from uvms_opt.sweep.runner import resolve_controllers

    check_duration(args.duration)
    check_settings(args)
    resolve_controllers(args.controllers, "--controllers")
    if args.out is None:
        return _compare(args, with_args(load_problem(args.problem), args, "compare"))
    with claim_output(args, "compare", folder=True):
        check_job_outputs(args.out, args.controllers, plan=False, inputs=_inputs(args), force=args.force)
        problem = with_args(load_problem(args.problem), args, "compare")
        make_dir(args.out)
        return _compare(args, problem)


def _compare(args, problem) -> int:
    """``uvms-opt compare`` once its output folder (if any) is held."""
    from uvms_opt.jobs.run import COMPARISON_KEYS, track
    from uvms_opt.results.report import summary_table

    plan = _plan_for(problem, args.plan)
    out = args.out
    say = Progress("compare")  # stderr, with --json too: long work is never silent

    def progress(stage, fraction):
        say(f"{stage} {100 * fraction:3.0f}%")
    try:
        summaries, files = track(problem, plan, args.controllers, out, duration=args.duration, say=progress,
                                 force=args.force)
    finally:
        say.end()
    if args.json:
        print_json(summaries)
        return 0
    ref = f"the plan {args.plan}" if plan is not None else "the scenario's waypoints"
    print(f"{problem.name}: {', '.join(summaries)} on the same scenario and {ref}")
    for c, f in files.items():
        print(f"run {c} -> {f}")
    print()
    print(summary_table(summaries, COMPARISON_KEYS), end="")
    return 0


def _add_report_and_run(sub) -> None:
    r = sub.add_parser("report", help="PNG figures and summary.md of result files (runs, plans), overlaid")
    r.add_argument("files", nargs="+", help="MCAP result files (runs or plans); or an identification result "
                   "(uvms-opt identify --result IDENT.json) followed by held-out runs")
    r.add_argument("--out", default="report", help="report folder: new (its parent must exist), empty or a previous "
                   "report's; only the report's own files are replaced, nothing else (default: report)")
    add_force(r, "write into a folder holding other files (still nothing is deleted)")
    r.set_defaults(func=cmd_report)
    j = sub.add_parser("run", help="the main job: plan the problem's [plan], track it with each controller, report")
    j.add_argument("problem", nargs="?", default=None, help="problem (default: the shipped default)")
    j.add_argument("--out", default="results", help="output folder (parent must exist): plan.mcap, "
                   "<controller>.mcap and report/ replace previous results only (default: results)")
    add_force(j, "replace files of other kinds at those names")
    j.add_argument("--controllers", nargs="+", default=["fbl", "mpc"],
                   help="controllers tracking the plan (default: fbl mpc)")
    j.add_argument("--knots", type=int, default=None, help="shooting intervals (default: the problem's)")
    j.add_argument("--solver", choices=PLAN_SOLVER_CHOICES, default=None, help="NLP solver (default: the problem's)")
    j.add_argument("--duration", type=float, default=None, help="seconds each controller tracks the plan "
                   "(default: the plan's horizon + 2 s)")
    j.add_argument("--json", action="store_true", help="print the plan's statistics and each run's summary as "
                   "one JSON object")
    j.set_defaults(func=cmd_run)
    add_live_arguments(j)
    c = sub.add_parser("compare", help="feedback linearisation and MPC on the same scenario, plan and seed: one table")
    c.add_argument("problem", nargs="?", default=None, help="problem (default: the shipped default)")
    c.add_argument("--plan", default=None, help="track this plan file (default: the scenario's waypoints)")
    c.add_argument("--controllers", nargs="+", default=["fbl", "mpc"], help="default: fbl mpc")
    c.add_argument("--duration", type=float, default=None, help="seconds (default: the scenario's, or plan + 2 s)")
    c.add_argument("--out", default=None, help="folder (parent must exist) for one MCAP file per controller; "
                   "replaces previous simulation results only (default: none)")
    add_force(c, "replace files of other kinds at those names")
    c.add_argument("--json", action="store_true", help="one JSON object with an entry per controller")
    add_scenario_settings(c)
    c.set_defaults(func=cmd_compare)
    add_live_arguments(c)
def add_force(parser, what: str) -> None:
    parser.add_argument("--force", action="store_true", help=f"--out: {what}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uvms-opt", description="Underwater vehicle-manipulator systems: "
                                "model, plan, control, simulate.")
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    c = sub.add_parser("check", help="validate a problem file and summarise the model")
    c.add_argument("problem", nargs="?", default=None,
                   help="problem file or shipped problem name (default: bluerov2_heavy_alpha5)")
    c.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    c.set_defaults(func=cmd_check)
    b = sub.add_parser("bench", help="performance benchmarks (medians, with references)")
    b.add_argument("problem", nargs="?", default=None, help="problem (default: the shipped default)")
    b.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    b.add_argument("--quick", action="store_true", help="short loops (a smoke run; rough figures)")
    b.add_argument("--plan", action="store_true", help="also the planner (N = 50 and 100, fatrop and ipopt; minutes)")
    b.add_argument("--sweep", action="store_true", help="also sweep throughput with 1 and 2 local Dask workers "
                   "(8 samples x 1 s; about a minute)")
    b.set_defaults(func=cmd_bench)
    m = sub.add_parser("simulate", help="closed-loop simulation of the problem's scenario, logged to MCAP")
    m.add_argument("problem", nargs="?", default=None, help="problem (default: the shipped default)")
    m.add_argument("--controller", default=None, help="fbl (default), fbl_task or mpc")
    m.add_argument("--duration", type=float, default=None, help="seconds (default: the scenario's)")
    m.add_argument("--out", default="run.mcap", help="MCAP result file; replaces a previous simulation result "
                   "only (default: run.mcap)")
    add_force(m, "replace any other file at --out (never an input)")
    m.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    m.add_argument("--plan", default=None, help="track a plan file written by 'uvms-opt plan'")
    add_scenario_settings(m)
    m.set_defaults(func=cmd_simulate)
    add_live_arguments(m)
    pl = sub.add_parser("plan", help="optimal coordinated trajectory of the problem's [plan]")
    pl.add_argument("problem", nargs="?", default=None, help="problem (default: the shipped default)")
    pl.add_argument("--solver", choices=PLAN_SOLVER_CHOICES, default=None,
                    help="default: the problem's; fatrop+ipopt: fatrop to 1e-5, then ipopt from its primal and dual")
    pl.add_argument("--knots", type=int, default=None, help="shooting intervals (default: the problem's)")
    pl.add_argument("--out", default="plan.mcap", help="MCAP plan file; replaces a previous plan only "
                    "(default: plan.mcap)")
    add_force(pl, "replace any other file at --out (never an input)")
    pl.add_argument("--warm-start", default=None, metavar="PLAN",
                    help="start from a plan file's solution (primal and dual) of the same NLP")
    pl.add_argument("--json", action="store_true", help="print the statistics as one JSON object")
    add_plan_settings(pl)
    pl.set_defaults(func=cmd_plan)
    _add_report_and_run(sub)
    from uvms_opt.cli.sweep import add_sweep_parser

    add_sweep_parser(sub)
    from uvms_opt.cli.output import add_export_parser
    from uvms_opt.cli.robot import add_robot_parsers

    add_robot_parsers(sub)  # import-urdf, export-urdf
    add_export_parser(sub)  # export --ros2
    from uvms_opt.cli.replay import add_replay_parser

    add_replay_parser(sub)  # replay logged trials
    from uvms_opt.cli.identify import add_identify_parser

    add_identify_parser(sub)  # identify, excite
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from uvms_opt.signals import InterruptGuard, raise_if_swallowed

    log_handler = show_log()
    try:
        with InterruptGuard():  # SIGTERM ends every command like Ctrl-C: its cleanup runs, exit 130
            status = args.func(args)
            raise_if_swallowed()  # an interrupt that landed where Python could not raise it
            return status
    except RunFailed as e:
        if args.debug:
            raise
        print(f"uvms-opt: error: {str(e).splitlines()[0]}", file=sys.stderr)
        return EXIT_RUN_FAILED
    except UVMSError as e:  # the package's own errors only: anything else is a bug and keeps its traceback
        if args.debug:
            raise
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        print(f"uvms-opt: error: {msg}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("uvms-opt: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # output piped into a reader that stopped early (e.g. head)
        sys.stdout = open(os.devnull, "w")
        return 0
    except OSError as e:  # the system refused a read or write while working (full disk, permissions)
        if args.debug:
            raise
        where = f"{e.filename}: " if e.filename else ""
        print(f"uvms-opt: error: {where}{e.strerror or e}".splitlines()[0], file=sys.stderr)
        return EXIT_OS_ERROR
    finally:
        hide_log(log_handler)


if __name__ == "__main__":
    sys.exit(main())
