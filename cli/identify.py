"""``uvms-opt identify`` (the vehicle's parameters from logged runs, written into a problem
file) and ``uvms-opt excite`` (the excitation scenario to record them).

Both write one text file (``--out``), checked and locked before any work, as the robot
commands do (:mod:`uvms_opt.cli.robot`).  ``identify`` writes each changed ``[vehicle]`` key on
its own line with a comment naming, per value, the estimate, its standard error and the source
runs (or that the value was kept, and why); the rest of the file is kept word for word
(:func:`uvms_opt.jobs.overrides.with_settings`; a link's ``drag_coefficient`` and
``added_mass_scale`` and its joint's ``damping`` and ``armature`` by
:func:`uvms_opt.identify.parameters.set_link_value`).  Thruster
gains have no field in the problem format: they are printed, not written.  Runs are simulation
run files, or with ``--mapping`` ROS 2 bags (:mod:`uvms_opt.identify.bag`).
"""
from __future__ import annotations

import sys
from pathlib import Path

from uvms_opt.cli.progress import print_json, status_line
from uvms_opt.cli.robot import _claim_text_output, _write_text


def _comment(ident, key: str, names: list[str], runs: str) -> str:
    """The comment of ``[vehicle] key``: per parameter its estimate and standard error, or kept."""
    parts = []
    for name in names:
        e = ident.value(name)
        sym = e.parameter.symbol
        if e.identified:
            parts.append(f"{sym} {e.value:.6g} +- {e.std_error:.2g} {e.parameter.unit}")
        else:
            parts.append(f"{sym} kept {e.nominal:.6g} (not identified)")
    how = ""
    if ident.refinement is not None and ident.refinement.kept and any(n in ident.refinement.parameters for n in names):
        how = ", refined by output error"
    return f"identified from {runs}{how}: " + "; ".join(parts) + " (estimate +- standard error)"


def identified_text(ident, problem) -> str:
    """The text of ``problem``'s file with the identified values of ``ident`` written in."""
    from uvms_opt.identify.parameters import file_changes, file_value, set_link_value
    from uvms_opt.jobs.overrides import with_settings

    runs = ", ".join(Path(s).name for s in ident.sources)
    out = problem
    for key, names in file_changes(problem, [e.parameter for e in ident.estimates]).items():
        if not any(ident.value(n).identified for n in names):
            continue
        why = _comment(ident, key, names, runs)
        if key.startswith("manipulator.links["):  # an array of tables: written by identify's own editor
            out = set_link_value(out, key, file_value(ident.problem, key), why)
        else:
            out = with_settings(out, {key: file_value(ident.problem, key)}, why)
    return out.text


def cmd_identify(args) -> int:
    from uvms_opt.config.problem import load_problem, resolve_problem_path
    from uvms_opt.errors import UVMSError
    from uvms_opt.identify import data, estimate, parameters
    from uvms_opt.replay.mapping import load_bag_mapping

    inputs = [resolve_problem_path(args.problem), *args.runs]
    if args.result:
        import os

        from uvms_opt.results.outputs import OutputError, check_output_file

        if os.path.realpath(args.result) == os.path.realpath(args.out):
            raise OutputError(args.result, "is also --out: choose another name", "--result")
        check_output_file(args.result, kind="text", inputs=inputs, force=args.force, what="--result")
    with _claim_text_output(args, inputs):
        problem = load_problem(args.problem)
        params = parameters.select(problem, args.params)
        gains = any(p.group == "thruster_gain" for p in params)
        mapping = None if args.mapping is None else load_bag_mapping(args.mapping)
        say = status_line("identify")
        runs = []
        for path in args.runs:
            if mapping is None and Path(path).is_dir():
                raise UVMSError(f"{path}: a folder (a ROS 2 bag?): name its topics with --mapping MAP.toml "
                                "(e.g. --mapping uvms_opt_ros2 for a bag of 'uvms-opt export --ros2')")
            say(f"reading {path}")
            logs, f = data.load_run(path, problem, thrust=gains, mapping=mapping)
            tq = data.load_joint_torque(path, problem, logs, mapping) if parameters.needs_joint_rows(params) else None
            runs.append((logs, f, tq))
        say("identifying")
        ident = estimate.identify_runs(problem, params, runs, copies=args.copies)
        if args.refine:
            from uvms_opt.identify.refine import refine

            say("refining by output error")
            ident = refine(ident, [r[0] for r in runs], horizon=args.refine_horizon)
        say("done")
        text = identified_text(ident, problem)
        _write_text(args.out, text)
        if args.result:
            from uvms_opt.identify.report import write_result

            write_result(args.result, ident, problem, text, args.mapping)
    summary = ident.summary()
    summary["out"] = args.out
    if args.json:
        print_json(summary)
        return 0
    for row in summary["parameters"]:
        if row["identified"]:
            print(f"{row['name']:28s} {row['nominal']:12.6g} -> {row['estimate']:12.6g} +- "
                  f"{row['std_error']:.2g} {row['unit']}")
        else:
            print(f"{row['name']:28s} {row['nominal']:12.6g}    kept: {row['reason']}")
    ref = summary.get("refinement")
    if ref is not None:
        print(f"output-error refinement of {len(ref['parameters'])} parameters over {ref['segments']} segments: "
              f"{ref['iterations']} iterations, sigma^2 {ref['sigma2']:.3g}, "
              + ("kept" if ref["kept"] else f"not kept: {ref['reason']}"))
    elif args.refine:
        print("output-error refinement: no identified parameter to refine")
    print(f"{len(ident.sources)} run(s), {ident.samples} samples -> {args.out}", file=sys.stdout)
    return 0


def cmd_excite(args) -> int:
    from uvms_opt.config.problem import load_problem, parse_problem_text, resolve_problem_path
    from uvms_opt.identify.excite import excitation_text

    with _claim_text_output(args, [resolve_problem_path(args.problem)]):
        problem = load_problem(args.problem)
        text = excitation_text(problem)
        new = parse_problem_text(text, file=args.out)  # the written file must load
        _write_text(args.out, text)
    print(f"{problem.name}: {len(new.scenario.waypoints)} waypoints over {new.scenario.duration:g} s -> {args.out}")
    return 0


def _positive(text: str) -> float:
    """argparse type: a finite number > 0."""
    import argparse
    import math

    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number > 0")
    return x


def add_identify_parser(sub) -> None:
    """Register ``identify`` and ``excite`` on the sub-parsers ``sub`` of ``uvms-opt``."""
    i = sub.add_parser("identify", help="estimate the vehicle's added mass, damping, restoring terms, the links' drag "
                                        "coefficients and added-mass factors, the joints' friction and armature "
                                        "(and thruster gains) from "
                                        "logged runs; write them into a new problem file")
    i.add_argument("problem", help="problem file or shipped problem name (the logged robot, the prior values)")
    i.add_argument("runs", nargs="+", metavar="RUN", help="simulation runs (uvms-opt simulate --out), or with "
                   "--mapping ROS 2 bags (rosbag2 folders or their .mcap)")
    i.add_argument("--mapping", metavar="MAP.toml", help="read every RUN as a ROS 2 bag whose pose, body-velocity, "
                   "joint-state and thrust topics this mapping names (a file, or uvms_opt_ros2: the topics of "
                   "'uvms-opt export --ros2'); see uvms_opt/replay/mapping.py")
    i.add_argument("--params", default="vehicle", metavar="LIST",
                   help="comma-separated parameters or groups: vehicle (default), added_mass, linear_damping, "
                        "quadratic_damping, restoring, thruster_gain, arm (link_drag, joint_damping, armature: from "
                        "the logged joint torques), link_added_mass (each link's added_mass_scale, also from the "
                        "joint torques), or names like added_mass.surge, link_drag.<link>, "
                        "link_added_mass.<link>")
    i.add_argument("--copies", type=int, default=2, help="noisier copies of the runs for the noise correction "
                   "(0: none; default 2)")
    i.add_argument("--refine", action="store_true", help="then refine the identified added masses, dampings, "
                   "restoring terms and link factors by output error: the predicted motion of segments of the runs "
                   "against the logged one (multiple shooting; see uvms_opt/identify/refine.py)")
    i.add_argument("--refine-horizon", type=_positive, default=2.0, metavar="S",
                   help="--refine: the segments' length, s (default 2)")
    i.add_argument("--out", required=True, metavar="NEW.toml", help="the problem file to write (a new file)")
    i.add_argument("--result", metavar="IDENT.json", help="also write the identification result (for 'uvms-opt "
                   "report IDENT.json [HELD.mcap ...]': fit and held-out prediction against the file's model)")
    i.add_argument("--force", action="store_true", help="--out: replace an existing file (never an input)")
    i.add_argument("--json", action="store_true", help="print the result as JSON")
    i.set_defaults(func=cmd_identify)
    e = sub.add_parser("excite", help="write a problem file whose scenario excites every vehicle DOF within the "
                                      "thrust limits (record it, then identify)")
    e.add_argument("problem", help="problem file or shipped problem name")
    e.add_argument("--out", required=True, metavar="ident.toml", help="the problem file to write (a new file)")
    e.add_argument("--force", action="store_true", help="--out: replace an existing file (never an input)")
    e.set_defaults(func=cmd_excite)


__all__ = ["add_identify_parser", "cmd_excite", "cmd_identify", "identified_text"]
