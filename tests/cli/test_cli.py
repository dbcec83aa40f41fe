"""The command line through its real entry point (a subprocess running ``uvms-opt``)."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def run(*args, cwd=None):
    exe = shutil.which("uvms-opt", path=str(Path(sys.executable).parent)) or shutil.which("uvms-opt")
    cmd = [exe, *args] if exe else [sys.executable, "-m", "uvms_opt.cli.main", *args]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=cwd, timeout=600,
                          env={**os.environ, "PYTHONWARNINGS": "ignore"})


def test_check_default_problem():
    r = run("check")
    assert r.returncode == 0, r.stderr
    assert "bluerov2_heavy_alpha5" in r.stdout and "Newton-Euler vs closed form" in r.stdout


def test_check_json_is_one_object_with_small_residuals():
    r = run("check", "rov_6dof_arm", "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["degrees_of_freedom"] == 12 and s["joints"] == 6 and s["thrusters"] == 8
    assert s["residuals"]["newton_euler_vs_closed_form"] < 1e-9
    assert s["residuals"]["mdot_minus_2c_skew"] < 1e-9
    assert s["residuals"]["mass_matrix_min_eigenvalue"] > 0
    # weight and buoyancy are reported consistently
    assert abs(s["net_weight_in_water_N"] - (s["vehicle_weight_N"] + s["arm_weight_N"]
                                             - s["vehicle_buoyancy_N"] - s["arm_buoyancy_N"])) < 1e-9


def test_check_bad_file_one_line_exit_2(tmp_path):
    text = (ROOT / "problems" / "single_cylinder.toml").read_text().replace("mass = 20.0", "mass = -20.0", 1)
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    r = run("check", str(bad))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0] and "vehicle.mass" in lines[0] and "positive" in lines[0]


def test_check_missing_file_exit_2(tmp_path):
    r = run("check", str(tmp_path / "nope.toml"))
    assert r.returncode == 2 and "cannot read file" in r.stderr and "Traceback" not in r.stderr


def test_unknown_command_exit_2():
    r = run("frobnicate")
    assert r.returncode == 2 and "Traceback" not in r.stderr


@pytest.mark.slow  # 27 s: every benchmark family once
def test_bench_json_quick():
    r = run("bench", "--json", "--quick")
    assert r.returncode == 0, r.stderr
    b = json.loads(r.stdout)["model"]
    for k in ("forward_dynamics_us", "forward_dynamics_batched_us_per_state", "inverse_dynamics_us",
              "pin_aba_us", "pin_rnea_us", "forward_dynamics_vs_pin_aba", "inverse_dynamics_vs_pin_rnea"):
        assert b[k] > 0, k
    assert b["compiled"] is True
    m = json.loads(r.stdout)["mpc"]
    cases = [f"{qp}_{mode}_N{N}" for qp in ("daqp", "hpipm") for mode in ("rti", "converged") for N in (20, 40)]
    for case in cases + ["hpipm_rti_N20_100Hz"]:
        v = m[case]
        assert 0 < v["solver_step_ms_median"] <= v["solver_step_ms_p95"] <= v["solver_step_ms_max"], case
        assert v["failed_steps"] == 0 and v["real_time_factor"] > 0
    assert m["daqp_rti_N20"]["solver_iterations_mean"] == m["hpipm_rti_N20"]["solver_iterations_mean"] == 1.0
    for mode in ("rti", "converged"):  # the two QP paths track alike (their steps agree to ~1e-9)
        assert abs(m[f"hpipm_{mode}_N20"]["rms_end_effector_error_m"]
                   - m[f"daqp_{mode}_N20"]["rms_end_effector_error_m"]) < 1e-8
    assert m["sensitivities_ms"]["N40"] > m["sensitivities_ms"]["N20"] > 0
    assert set(m["ratios"]) == {f"{qp}_rti_{k}" for qp in ("daqp", "hpipm")
                                for k in ("N20_over_sensitivities", "N40_over_N20")}


def test_readme_commands_match_ci():
    """The README's test command is exactly what .ci/run runs."""
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    block = readme.split("```", 2)[1].splitlines()[1:]
    cmds = [ln.strip() for ln in block if ln.strip() and not ln.strip().startswith("#")]
    assert len(cmds) == 2, cmds
    assert "uvms-opt" in cmds[0] and "pytest" in cmds[1]
    assert cmds[1] in ci


def test_version_is_the_package_metadata():
    from importlib.metadata import version

    r = run("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"uvms-opt {version('uvms_opt')}"


def test_only_the_package_errors_become_one_line_exit_2(monkeypatch, capsys):
    """A UVMSError is the user's: one line, exit 2.  Any other exception (a ValueError from a
    numpy shape bug, say) is a bug: it keeps its traceback instead of posing as a usage error."""
    from uvms_opt.cli import main as cli
    from uvms_opt.errors import UVMSError
    from uvms_opt.jobs import check

    def user_error(problem):
        raise UVMSError("bad: the reason\nsecond line")
    monkeypatch.setattr(check, "summary", user_error)
    assert cli.main(["check"]) == cli.EXIT_USAGE
    assert capsys.readouterr().err == "uvms-opt: error: bad: the reason\n"

    def bug(problem):
        raise ValueError("operands could not be broadcast together")
    monkeypatch.setattr(check, "summary", bug)
    with pytest.raises(ValueError, match="broadcast"):
        cli.main(["check"])
