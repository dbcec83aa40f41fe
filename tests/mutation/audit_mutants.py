"""Re-apply the test audit's 15 hand-written mutants to the current code and run the tests
aimed at each: a mutant the fast lane does not kill is a bug the tests would let through.

Each mutant is an exact text substitution (``old -> new``; every ``old`` must occur exactly
once in its file, so a mutant whose code has moved fails loudly instead of testing nothing).
It is applied, alone, to a temporary copy of the repository (``uvms_opt/``, ``cli/``,
``problems/``, ``tests/``, ``pyproject.toml``, ``README.md``, and ``LICENSE``, ``.ci/``,
``docs/`` that some tests read; ``uvms_opt/cli`` and
``uvms_opt/problems`` are symlinks to ``../cli`` and ``../problems``, as the installed package
maps them), and ``python -m pytest -m "not slow" -x -q -n 0 -p no:cacheprovider <files>`` runs
with the copy as the working directory and first on ``PYTHONPATH`` (subprocesses of the tests
import the copy too).  Before the mutants, two checks: a syntax error planted in the copy must
fail the tests (the copy is what runs), and the unmutated copy must pass the files run.  The
compiled-model cache is a private copy of the user's (``$UVMS_OPT_CACHE``), so the mutants'
libraries never land in the shared one.

The mutants (the audit's locations are those of the old flat layout):

===  =======================================  ======================================================
#    where now (audit's location)             mutation
===  =======================================  ======================================================
M01  dynamics/model.py ``_rnea`` (model.py)   RNEA only: the vehicle's added-mass Coriolis/Munk term
                                              ``v_r x* (I_a v_r)`` with its sign flipped
M02  dynamics/model.py ``end_effector_pose``  end-effector position through ``R.T`` instead of ``R``
M03  dynamics/hydro.py ``drag_points``        link cross-flow drag: the 1/2 of ``1/2 rho C_D A`` dropped
M04  dynamics/model.py ``__init__``           vehicle quadratic damping doubled
M05  dynamics/hydro.py                        link axial added mass 20 % instead of 10 % of its mass
     ``cylinder_added_mass``
M06  dynamics/actuation.py                    thruster moment ``d x r`` instead of ``r x d``
     ``configuration_matrix`` (allocation.py)
M07  control/allocation.py ``_build``         lower bounds ``min_thrust[:n]`` (the first n thrusters'
                                              nominal ones) instead of those of the n active ones
M08  dynamics/integrators.py ``RK4_WEIGHTS``  RK4 weight of k3 1 instead of 2 (the audit's plant
     (simulator.py)                           RK4 is now the one shared RK4)
M09  dynamics/model.py ``_current``           the current's sign flipped model-wide
M10  control/mpc/controller.py ``_warm``      warm start shifted by s - 1 stages instead of s
     (mpc.py)
M11  sim/closed_loop.py (closed_loop.py)      ``/timing.controller_us`` logged in ms
M12  results/report_data.py ``_run_result``   the report's reference read from ``/state``
     (report.py)
M13  control/mpc/controller.py ``_observe``   disturbance-observer update with its sign flipped
M14  dynamics/spatial.py ``rpy_matrix``       the rotation transposed
M15  sim/plant.py ``vortex_lift``             vortex-induced lift x10 (0.5 -> 5.0)
===  =======================================  ======================================================

Usage (from the repository root, the venv active; not collected by pytest)::

    python tests/mutation/audit_mutants.py                 # all 15, each on its aimed files
    python tests/mutation/audit_mutants.py --mutant M07    # one (repeatable)
    python tests/mutation/audit_mutants.py --all-fast      # the whole fast lane per mutant (slow)
    python tests/mutation/audit_mutants.py --list          # the table above with the files run

Exit status 0 when every mutant run was killed, 1 when one survived, 2 on a setup error.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# the package, its data and tests, and what the tests read beside them (.ci/run, docs/)
COPIED = ("uvms_opt", "cli", "problems", "tests", "pyproject.toml", "README.md", "LICENSE", ".ci", "docs")
PYTEST_ARGS = ("-m", "not slow", "-x", "-q", "-n", "0", "-p", "no:cacheprovider")
FAST_LANE = ("tests",)


@dataclass(frozen=True)
class Mutant:
    """One audit mutant: ``subs`` are ``(old, new)`` texts of ``path`` (each ``old`` once)."""

    id: str
    path: str
    meaning: str
    subs: tuple[tuple[str, str], ...]
    tests: tuple[str, ...]


MUTANTS = (
    Mutant("M01", "uvms_opt/dynamics/model.py", "RNEA: vehicle added-mass Coriolis/Munk sign flipped",
           (("f0 = self._vehicle_loads(B, R, v0, v0r, a0, a0r)\n",
             "f0 = (self._vehicle_loads(B, R, v0, v0r, a0, a0r)\n"
             "              - 2 * sp.cross_force(B, v0r, B.asmat(self.vehicle_I_a) @ v0r))\n"),),
           ("tests/dynamics/test_model.py",)),
    Mutant("M02", "uvms_opt/dynamics/model.py", "end-effector position uses R.T @ pe",
           (("return eta[0:3] + R @ pe, R @ (Rn @ B.asmat(self.ee_R))",
             "return eta[0:3] + R.T @ pe, R @ (Rn @ B.asmat(self.ee_R))"),),
           ("tests/dynamics/test_kinematics.py", "tests/dynamics/test_pinocchio.py")),
    Mutant("M03", "uvms_opt/dynamics/hydro.py", "link cross-flow drag 2x (the 1/2 dropped)",
           (("quad_area=0.5 * rho * 2.0 * cyl.radius", "quad_area=rho * 2.0 * cyl.radius"),),
           ("tests/dynamics/test_hydro.py",)),
    Mutant("M04", "uvms_opt/dynamics/model.py", "vehicle quadratic damping doubled",
           (("self.vehicle_D_quad = kd * veh.quadratic_damping",
             "self.vehicle_D_quad = 2 * kd * veh.quadratic_damping"),),
           ("tests/dynamics/test_coefficients.py",)),
    Mutant("M05", "uvms_opt/dynamics/hydro.py", "link axial added mass 20 % of the link mass",
           (("np.diag([0.1 * link_mass,", "np.diag([0.2 * link_mass,"),),
           ("tests/dynamics/test_coefficients.py",)),
    Mutant("M06", "uvms_opt/dynamics/actuation.py", "configuration matrix moment d x r",
           (("np.concatenate([d, np.cross(r, d)])", "np.concatenate([d, np.cross(d, r)])"),),
           ("tests/control/test_allocation.py",)),
    Mutant("M07", "uvms_opt/control/allocation.py", "after a failure min_thrust[:n], not [active]",
           (("lb, ub = act.lb_u[active], act.ub_u[active]", "lb, ub = act.min_thrust[:n], act.ub_u[active]"),),
           ("tests/control/test_allocation.py",)),
    Mutant("M08", "uvms_opt/dynamics/integrators.py", "RK4 weight of k3 is 1",
           (("RK4_WEIGHTS = (1.0, 2.0, 2.0, 1.0)", "RK4_WEIGHTS = (1.0, 2.0, 1.0, 1.0)"),),
           ("tests/dynamics/test_integrators.py",)),
    Mutant("M09", "uvms_opt/dynamics/model.py", "current sign flipped model-wide",
           (("        return self.current if current is None else current\n",
             "        c = self.current if current is None else current\n"
             "        return -c if hasattr(c, '__neg__') else -np.asarray(c, float)\n"),),
           ("tests/dynamics/test_coefficients.py",)),
    Mutant("M10", "uvms_opt/control/mpc/controller.py", "warm start shifted by s - 1 stages",
           (("self.X = np.vstack([self.X[s:],", "self.X = np.vstack([self.X[s - 1:],"),
            ("self.U = np.vstack([self.U[s:],", "self.U = np.vstack([self.U[s - 1:],")),
           ("tests/control/test_mpc.py",)),
    Mutant("M11", "uvms_opt/sim/closed_loop.py", "/timing.controller_us logged in ms",
           (('{"controller_us": ctrl_s * 1e6,', '{"controller_us": ctrl_s * 1e3,'),),
           ("tests/sim/test_timing_units.py",)),
    Mutant("M12", "uvms_opt/results/report_data.py", "report reference read from /state",
           (("    st, ref, ef, er, tm = run.sampled_together(RUN_TOPICS)\n",
             "    st, ref, ef, er, tm = run.sampled_together(RUN_TOPICS)\n    ref = st\n"),),
           ("tests/results/test_report_figures.py",)),
    Mutant("M13", "uvms_opt/control/mpc/controller.py", "disturbance observer update sign flipped",
           (("self.d_hat += self.s.observer_gain * (M @ ez) / dt_obs",
             "self.d_hat -= self.s.observer_gain * (M @ ez) / dt_obs"),),
           # the observer's own test (a closed-loop tracking threshold also fails, later)
           ("tests/control/test_mpc.py::test_disturbance_observer_recovers_a_constant_body_wrench",)),
    Mutant("M14", "uvms_opt/dynamics/spatial.py", "rpy_matrix returns its transpose",
           (("        [-sth, cth * sph, cth * cph],\n    ])\n", "        [-sth, cth * sph, cth * cph],\n    ]).T\n"),),
           ("tests/dynamics/test_pinocchio.py", "tests/dynamics/test_spatial.py")),
    Mutant("M15", "uvms_opt/sim/plant.py", "vortex-induced lift x10",
           (("amp = 0.5 * rho * lift_coeff[k]", "amp = 5.0 * rho * lift_coeff[k]"),),
           ("tests/sim/test_vortex_lift.py",)),
)
BY_ID = {m.id: m for m in MUTANTS}


class SetupError(RuntimeError):
    """The copy could not be made, a mutant does not apply, or a self-check failed."""


# ---------------------------------------------------------------------- the copy
def make_copy(work: Path) -> Path:
    """``work/repo``: the copied repository with the package's cli/problems symlinks, and
    ``work/cache``: a copy of the compiled-model cache."""
    repo = work / "repo"
    repo.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".hypothesis", ".pytest_cache")
    for name in COPIED:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, repo / name, ignore=ignore, symlinks=True)
        else:
            shutil.copy2(src, repo / name)
    for name in ("cli", "problems"):
        link = repo / "uvms_opt" / name
        if link.exists() or link.is_symlink():
            raise SetupError(f"{link} exists in the copy; expected only the installed mapping")
        link.symlink_to(Path("..") / name)
    user_cache = Path(os.environ.get("UVMS_OPT_CACHE", Path.home() / ".cache" / "uvms_opt"))
    if user_cache.is_dir():
        shutil.copytree(user_cache, work / "cache")
    else:
        (work / "cache").mkdir()
    return repo


def environment(work: Path) -> dict[str, str]:
    """The tests' environment: the copy first on the path, no bytecode (an equal-size mutant
    must never meet a stale .pyc), the private cache."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(work / "repo"), *filter(None, [env.get("PYTHONPATH")])])
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    env["UVMS_OPT_CACHE"] = str(work / "cache")
    return env


def apply(repo: Path, mutant: Mutant) -> str:
    """Write the mutant into the copy; returns the original text (for :func:`restore`)."""
    path = repo / mutant.path
    original = path.read_text()
    text = original
    for old, new in mutant.subs:
        count = text.count(old)
        if count != 1:
            raise SetupError(f"{mutant.id}: {old!r} occurs {count} times in {mutant.path} (expected once)")
        text = text.replace(old, new)
    path.write_text(text)
    return original


def restore(repo: Path, mutant_path: str, original: str) -> None:
    path = repo / mutant_path
    path.write_text(original)
    if path.read_text() != original:
        raise SetupError(f"{mutant_path}: could not be restored")


# ---------------------------------------------------------------------- running pytest
@dataclass
class Outcome:
    rc: int | None  #: pytest's exit status, None on a timeout
    first_failure: str
    seconds: float
    summary: str  #: pytest's last line

    @property
    def killed(self) -> bool:
        return self.rc != 0


_FAILED = re.compile(r"^(FAILED|ERROR) (\S+)(?: - (.*))?$")


def run_pytest(work: Path, files, log: Path, timeout: float) -> Outcome:
    cmd = [sys.executable, "-m", "pytest", *PYTEST_ARGS, *files]
    t0 = time.perf_counter()
    try:
        p = subprocess.run(cmd, cwd=work / "repo", env=environment(work), capture_output=True, text=True,
                           timeout=timeout, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired as e:
        out = (e.stdout or b"").decode() if isinstance(e.stdout, bytes) else (e.stdout or "")
        log.write_text(out)
        return Outcome(None, f"(timeout after {timeout:.0f} s)", time.perf_counter() - t0, "timeout")
    out = p.stdout + p.stderr
    log.write_text(" ".join(cmd) + "\n" + out)
    first = ""
    for line in out.splitlines():
        m = _FAILED.match(line.strip())
        if m:
            msg = (m.group(3) or "").strip()
            first = f"{m.group(2)}" + (f" - {msg[:90]}" if msg else "")
            break
    lines = [ln for ln in out.splitlines() if ln.strip()]
    return Outcome(p.returncode, first, time.perf_counter() - t0, lines[-1] if lines else "")


def check_copy_runs(work: Path, timeout: float) -> None:
    """The copy is what is imported (by the tests and by their subprocesses), and a syntax
    error planted in it fails the tests."""
    repo = work / "repo"
    probe = ("import uvms_opt, uvms_opt.cli.main, uvms_opt.problems, uvms_opt.dynamics.spatial as s;"
             "print(uvms_opt.__file__, uvms_opt.cli.main.__file__, list(uvms_opt.problems.__path__)[0], s.__file__)")
    for cwd in (repo, Path(tempfile.gettempdir())):
        out = subprocess.run([sys.executable, "-c", probe], cwd=cwd, env=environment(work), capture_output=True,
                             text=True, check=True).stdout.split()
        if not all(Path(f).resolve().is_relative_to(repo.resolve()) for f in out):
            raise SetupError(f"the copy is not what is imported from {cwd}: {out}")
    target = Mutant("SYNTAX", "uvms_opt/dynamics/spatial.py", "planted syntax error",
                    (("def skew(B, v):", "def skew(B, v:"),), ("tests/dynamics/test_spatial.py",))
    original = apply(repo, target)
    try:
        res = run_pytest(work, target.tests, work / "logs" / "SYNTAX.log", timeout)
    finally:
        restore(repo, target.path, original)
    log = (work / "logs" / "SYNTAX.log").read_text()
    if res.rc == 0 or "SyntaxError" not in log or str(repo / target.path) not in log:
        raise SetupError(f"a syntax error planted in the copy did not fail its tests (rc {res.rc}); see "
                         f"{work / 'logs' / 'SYNTAX.log'}")
    print(f"check: the copy is imported (also from another cwd) and a planted syntax error fails "
          f"{target.tests[0]} (rc {res.rc})", flush=True)


# ---------------------------------------------------------------------- the table
def table(rows) -> str:
    head = ("| mutant | file | mutation | result | first failing test | s |\n"
            "|---|---|---|---|---|---|")
    body = [f"| {m.id} | {m.path.removeprefix('uvms_opt/')} | {m.meaning} | "
            f"{'killed' if o.killed else '**survived**'}{' (timeout)' if o.rc is None else ''} | "
            f"{o.first_failure or ('-' if not o.killed else o.summary)} | {o.seconds:.0f} |" for m, o in rows]
    return "\n".join([head, *body])


def list_mutants() -> str:
    head = "| mutant | file | mutation | files run |\n|---|---|---|---|"
    body = [f"| {m.id} | {m.path} | {m.meaning} | {', '.join(m.tests)} |" for m in MUTANTS]
    return "\n".join([head, *body])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--mutant", action="append", choices=sorted(BY_ID), help="run only this mutant (repeatable)")
    ap.add_argument("--all-fast", action="store_true", help="run the whole fast lane (tests/) per mutant")
    ap.add_argument("--list", action="store_true", help="print the mutants and their files, run nothing")
    ap.add_argument("--no-baseline", action="store_true", help="skip the unmutated run (the syntax check still runs)")
    ap.add_argument("--timeout", type=float, default=1800.0, help="s per pytest run (default 1800)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary copy and the logs")
    args = ap.parse_args(argv)
    if args.list:
        print(list_mutants())
        return 0
    chosen = [BY_ID[i] for i in args.mutant] if args.mutant else list(MUTANTS)
    work = Path(tempfile.mkdtemp(prefix="uvms_opt_mutants_"))
    (work / "logs").mkdir()
    print(f"copy: {work / 'repo'} (logs in {work / 'logs'})", flush=True)
    try:
        repo = make_copy(work)
        for m in chosen:  # every mutant applies before anything runs
            restore(repo, m.path, apply(repo, m))
        check_copy_runs(work, args.timeout)
        if not args.no_baseline:
            files = FAST_LANE if args.all_fast else sorted({f for m in chosen for f in m.tests})
            base = run_pytest(work, files, work / "logs" / "baseline.log", args.timeout)
            print(f"baseline (unmutated copy) on {' '.join(files)}: {base.summary} ({base.seconds:.0f} s)", flush=True)
            if base.killed:
                raise SetupError(f"the unmutated copy fails: {base.first_failure}")
        rows = []
        for m in chosen:
            original = apply(repo, m)
            try:
                o = run_pytest(work, FAST_LANE if args.all_fast else m.tests, work / "logs" / f"{m.id}.log",
                               args.timeout)
            finally:
                restore(repo, m.path, original)
            print(f"{m.id}: {'killed' if o.killed else 'SURVIVED'} {o.first_failure} ({o.seconds:.0f} s)", flush=True)
            rows.append((m, o))
        print()
        print(table(rows))
        survived = [m.id for m, o in rows if not o.killed]
        print(f"\n{len(rows) - len(survived)}/{len(rows)} killed" + (f"; survived: {', '.join(survived)}" if survived
                                                                     else ""))
        return 1 if survived else 0
    except SetupError as e:
        print(f"setup error: {e} (kept {work})", file=sys.stderr)
        args.keep = True
        return 2
    finally:
        if args.keep:
            print(f"kept {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
