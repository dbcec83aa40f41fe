"""``uvms-opt``: the command-line front end.  Thin: the work lives in importable functions.

Errors in the user's input print one line and exit with status 2 (``--debug`` shows the
traceback); an interrupted command exits with 130.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def _progress(enabled: bool):
    """A one-line status printer on stderr when it is a terminal."""
    if not (enabled and sys.stderr.isatty()):
        return lambda msg: None

    def say(msg: str):
        sys.stderr.write(f"\r\033[K... {msg}")
        sys.stderr.flush()
        if msg.endswith("done"):
            sys.stderr.write("\n")
    return say


def _print_json(obj) -> None:
    print(json.dumps(obj, indent=2, allow_nan=False, default=float))


def cmd_check(args) -> int:
    from uvms_opt import load_problem
    from uvms_opt.check import format_summary, summary

    problem = load_problem(args.problem)
    s = summary(problem)
    if args.json:
        _print_json(s)
    else:
        print(format_summary(s))
    return 0


def cmd_bench(args) -> int:
    from uvms_opt import load_problem
    from uvms_opt.bench import format_model_benchmarks, model_benchmarks

    problem = load_problem(args.problem)
    say = _progress(not args.json)
    r = {"model": model_benchmarks(problem, progress=say, quick=args.quick)}
    say("done")
    if args.json:
        _print_json(r)
    else:
        print(format_model_benchmarks(r["model"]))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uvms-opt", description="Underwater vehicle-manipulator systems: "
                                "model, plan, control, simulate.")
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")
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
    b.set_defaults(func=cmd_bench)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from uvms_opt.errors import UVMSError

    try:
        return args.func(args)
    except (UVMSError, ValueError) as e:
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


if __name__ == "__main__":
    sys.exit(main())
