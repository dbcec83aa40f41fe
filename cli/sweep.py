"""``uvms-opt sweep``: a Monte Carlo campaign over the problem's ``[sweep]`` table, on Dask."""
from __future__ import annotations

from uvms_opt.cli.progress import Progress, print_json
from uvms_opt.cli.settings import with_args


def _sweep_progress():
    """Samples done / total, failures and ETA on stderr (:class:`Progress`), with ``--json`` too."""
    say = Progress("sweep")

    def cb(done, total, failed, elapsed):
        eta = f"ETA {elapsed / done * (total - done):5.0f} s" if done else "starting"
        say(f"{done}/{total} runs, {failed} failed, {eta}")
        if done == total:
            say.end()
    return cb


def cmd_sweep(args) -> int:
    from uvms_opt.cli.main import check_duration, claim_output
    from uvms_opt.config.problem import load_problem
    from uvms_opt.results.encoding import json_ready
    from uvms_opt.sweep.results import MANIFEST_FILE, format_aggregate
    from uvms_opt.sweep.runner import check_sweep_arguments, resolve_controllers, run_sweep

    resolve_controllers(args.controller)  # before loading anything
    check_sweep_arguments(args.samples, args.seed, args.workers)
    check_duration(args.duration)
    with claim_output(args, "sweep", folder=True, marker=MANIFEST_FILE):
        problem = with_args(load_problem(args.problem), args, "sweep")
        r = run_sweep(problem, args.out, samples=args.samples, seed=args.seed, controller=args.controller,
                      scheduler=args.scheduler, workers=args.workers, progress=_sweep_progress(),
                      force=args.force)
    if args.json:
        print_json(json_ready(r))
    else:
        print(f"sweep of {r['problem']}: {r['samples']} samples, seed {r['seed']}, ran {r['ran']} "
              f"(skipped {r['skipped']} already done) -> {r['out']}")
        print(format_aggregate(r["aggregate"]))
    return 0


def add_sweep_parser(sub) -> None:
    """Register ``sweep`` on the sub-parsers ``sub`` of ``uvms-opt``."""
    from uvms_opt.cli.main import add_force

    w = sub.add_parser("sweep", help="Monte Carlo campaign over the problem's [sweep] table, on Dask (resumable)")
    w.add_argument("problem", nargs="?", default=None, help="problem (default: the shipped default)")
    w.add_argument("--samples", type=int, default=None, help="number of samples (default: the [sweep] table's)")
    w.add_argument("--controller", default="fbl", help="fbl (default), mpc or both")
    w.add_argument("--seed", type=int, default=None, help="campaign seed (default: the [sweep] table's)")
    w.add_argument("--duration", type=float, default=None, help="seconds simulated per sample "
                   "(default: the [sweep] table's)")
    w.add_argument("--scheduler", default=None, help="address of a running Dask scheduler, e.g. tcp://host:8786 "
                   "(default: a local cluster)")
    w.add_argument("--workers", type=int, default=None, help="local worker processes (default: one per core; "
                   "0: serially in this process)")
    w.add_argument("--out", default="sweep", help="campaign directory: new (parent must exist), empty or the same "
                   "campaign's; rerun to resume (default: sweep)")
    add_force(w, "run in a non-empty folder holding no campaign (nothing is deleted)")
    w.add_argument("--json", action="store_true", help="print the aggregate as one JSON object")
    w.set_defaults(func=cmd_sweep)
