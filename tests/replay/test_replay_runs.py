"""The replay of uvms_opt simulation runs (uvms_opt.replay.runs, ``uvms-opt replay --run``): the
whole pipeline against an independent truth (a closed-loop simulation of the default problem
without model errors or disturbances, replayed with the same problem), the zero-order hold of
the logged wrench, the run's structures, and the files that cannot be replayed."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest

from uvms_opt.config.problem import load_problem, resolve_problem_path
from uvms_opt.errors import UVMSError
from uvms_opt.replay.predict import PREDICTIONS
from uvms_opt.replay.runs import held_average, read_run_logs, replay_run, run_motion, run_smoothing
from uvms_opt.results.format import EFFORT_TOPIC, REPLAY_MEASURED_TOPIC, STATE_TOPIC
from uvms_opt.results.reader import read_run
from uvms_opt.results.writer import RunLog, array_schema
from uvms_opt.sim.closed_loop import simulate

DURATION = 3.0  # s simulated
#: (control_rate, log_rate) Hz: a 1 kHz loop logged at 100 Hz (the wrench interpolated between
#: samples), and a loop logged at every period (the wrench a zero-order hold)
RATES = {"interpolated": (1000, 100), "zero-order hold": (200, 200)}
#: measured RMS errors of the coupled prediction against the simulation over 3 s (roll rad,
#: pitch rad, position m): interpolated 3.9e-7, 2.3e-6, 2.8e-6; zero-order hold 4.3e-7,
#: 6.6e-7, 1.4e-7 (2026-12-15, the figures of the README).  Bounds: 2x (they were ~3x).
BOUNDS = {"interpolated": (8e-7, 4.6e-6, 5.6e-6), "zero-order hold": (8.6e-7, 1.4e-6, 3e-7)}
#: coupling off (the arm held, same thrust), both modes (roll rad, pitch rad, position m): measured
#: 0.078, 0.0315, 0.0116 (README: 0.08, 0.03, 1.2 cm); asserted within [0.85x, 1.15x] of that
COUPLING_OFF = (0.078, 0.0315, 0.0116)
EXACT = {"current_variation": "0.0", "sigma_c": "[0.0, 0.0, 0.0, 0.0, 0.0, 0.0]", "vortex_shedding": "false",
         "added_mass_error": "0.0", "damping_error": "0.0"}


def scenario_text(**keys) -> str:
    """The default problem's text with the given [scenario] keys replaced (each present once)."""
    text = resolve_problem_path(None).read_text()
    for k, v in keys.items():
        text, n = re.subn(rf"^{k} = .*$", f"{k} = {v}", text, count=1, flags=re.M)
        assert n == 1, k
    return text


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Per wrench mode: (problem file, problem, run file) of a 3 s simulation without model
    errors, noise, vortex shedding or current variation (the 0.2 m/s current kept)."""
    d = tmp_path_factory.mktemp("runs")
    out = {}
    for mode, (control, log) in RATES.items():
        f = d / f"exact_{control}_{log}.toml"
        f.write_text(scenario_text(**EXACT, control_rate=f"{control}.0", log_rate=f"{log}.0"))
        problem = load_problem(f)
        run = d / f"run_{control}_{log}.mcap"
        with pytest.MonkeyPatch.context() as mp:  # several chunks, so that a cut file keeps some
            mp.setattr("uvms_opt.results.writer.DEFAULT_CHUNK_SIZE", 1 << 16)
            s = simulate(problem, duration=DURATION, out=run, compile=False)
        assert s["status"] == "finished"
        out[mode] = (f, problem, run)
    return out


@pytest.mark.parametrize("mode", list(RATES))
def test_the_replay_reproduces_the_simulation(runs, mode):
    """The coupled prediction with the logged thrust reproduces the simulated vehicle motion to
    the bounds above; coupling off (the arm held, same thrust) is worse by over 1000x."""
    _, problem, run = runs[mode]
    r = replay_run(problem, run)
    s = r.summary
    assert s["wrench"] == mode and s["unmodelled"] == [] and not s["truncated"]
    assert s["current_ned_m_s"] == [0.2, 0.0, 0.0] and s["run_status"] == "finished"
    assert s["duration_s"] == pytest.approx(DURATION - 1.0 / RATES[mode][1], abs=1e-9)
    assert s["pose_samples"] == round(DURATION * RATES[mode][1])
    c, off = s["coupled"], s["coupling_off"]
    got = (c["roll_rms_rad"], c["pitch_rms_rad"], c["position_rms_m"])
    assert all(g < b for g, b in zip(got, BOUNDS[mode])), (mode, got)
    assert off["roll_rms_rad"] > max(0.01, 1000 * c["roll_rms_rad"]), off
    assert off["pitch_rms_rad"] > max(0.01, 1000 * c["pitch_rms_rad"]), off
    assert off["position_rms_m"] > max(0.005, 1000 * c["position_rms_m"]), off
    got_off = (off["roll_rms_rad"], off["pitch_rms_rad"], off["position_rms_m"])
    assert all(0.85 * x < g < 1.15 * x for g, x in zip(got_off, COUPLING_OFF)), (mode, got_off)
    assert s["pitch_rms_gain_rad"] > 0.01
    # the predicted body velocity too (the state the simulation logged)
    nu = read_run(run).topic(STATE_TOPIC)["nu"]
    assert np.abs(r.states["coupled"][:, 7:] - nu[:len(r.t)]).max() < 1e-4


def test_held_average():
    """Averages of a zero-order hold over intervals that straddle its changes, against a fine
    numerical integral."""
    t = np.array([0.0, 0.1, 0.25, 0.4])
    w = np.array([[1.0, -2.0], [3.0, 0.5], [-1.0, 4.0], [2.0, 2.0]])
    edges = np.array([-0.05, 0.05, 0.12, 0.3, 0.5])
    got = held_average(t, w, edges)
    for i in range(len(edges) - 1):
        s = np.linspace(edges[i], edges[i + 1], 200001)
        k = np.clip(np.searchsorted(t, s, side="right") - 1, 0, len(t) - 1)
        np.testing.assert_allclose(got[i], np.trapezoid(w[k], s, axis=0) / (edges[i + 1] - edges[i]), atol=1e-4)
    np.testing.assert_allclose(held_average(t, w, t), w[:-1], atol=1e-14)  # aligned: the held values


def test_the_run_smoothing_grid():
    """2 j points per logging period, the step at most 0.01 s and a whole fraction of the period."""
    assert run_smoothing(0.01).rate == pytest.approx(200.0)
    assert run_smoothing(0.005).rate == pytest.approx(400.0)
    assert run_smoothing(0.03).rate == pytest.approx(200.0)  # j = 3: step 0.01 s
    assert run_smoothing(0.025).rate == pytest.approx(240.0)  # j = 3: step 0.00833 s


def _fake_run(path, text: str, t, *, q=None, eta=None, wrench=None, effort: bool = True):
    """A simulation file holding only /state and /effort (a robot of 4 joints)."""
    n = len(t)
    q = np.zeros((n, 4)) if q is None else q
    eta = np.zeros((n, 6)) if eta is None else eta
    wrench = np.zeros((n, 6)) if wrench is None else wrench
    with RunLog(path, problem_text=text, kind="simulation") as log:
        fields = {"eta": 6, "q": 4, "nu": 6, "qdot": 4}
        st = log.channel(STATE_TOPIC, "uvms.State", array_schema(fields, "state", dict.fromkeys(fields, "")))
        ef = None
        if effort:
            ef = log.channel(EFFORT_TOPIC, "uvms.Effort", array_schema({"wrench_allocated": 6}, "effort",
                                                                       {"wrench_allocated": "N, N m"}))
        for i, tk in enumerate(t):
            st.write(float(tk), {"eta": eta[i], "q": q[i], "nu": np.zeros(6), "qdot": np.zeros(4)})
            if ef is not None:
                ef.write(float(tk), {"wrench_allocated": wrench[i]})
    return path


def test_the_run_structures(tmp_path):
    """A run's /state as JointLog and PoseLog, the wrench with the scenario's sigma_c added, what
    the replay does not model, and the wrench interpolated at the middle of its hold periods."""
    problem = load_problem()
    text = scenario_text(sigma_c="[1.0, 0.0, -2.0, 0.0, 0.0, 0.5]", log_rate="100.0", control_rate="1000.0")
    t = np.arange(120) * 0.01
    q = np.outer(np.sin(t), [0.1, 0.2, 0.3, 0.4]) + [0.0, 1.7, 1.7, 0.0]
    eta = np.column_stack([t, 0 * t, 0 * t, 0.1 * t, -0.05 * t, 0.2 * t])
    wrench = np.column_stack([t, -t, 0 * t, 0 * t, 0 * t, 2 * t])
    logs = read_run_logs(_fake_run(tmp_path / "r.mcap", text, t, q=q, eta=eta, wrench=wrench), problem)
    np.testing.assert_allclose(logs.joints.q, q)
    np.testing.assert_allclose(logs.pose.eta, eta)
    th, ps = eta[5, 4], eta[5, 5]  # the body x axis in NED of R = Rz(psi) Ry(theta) Rx(phi)
    np.testing.assert_allclose(logs.pose.R[5][:, 0], [np.cos(ps) * np.cos(th), np.sin(ps) * np.cos(th), -np.sin(th)],
                               atol=1e-15)
    np.testing.assert_allclose(logs.wrench, wrench + [1.0, 0.0, -2.0, 0.0, 0.0, 0.5])
    assert logs.log_every == 10 and logs.log_period == pytest.approx(0.01)
    assert logs.unmodelled == ("plant added mass x 1.2", "plant damping x 0.8", "vortex shedding",
                               "current variation of 0.05 m/s (the base current is used)")
    m = run_motion(logs)
    assert m.tau_hold is None and m.t[2] == pytest.approx(0.01)
    # a wrench linear in time, sampled at t_k and held from there: interpolated at t_k + 0.5 ms
    np.testing.assert_allclose(m.tau_r[10:-10, 0], m.t[10:-10] - 0.0005 + 1.0, atol=1e-12)  # + sigma_c
    np.testing.assert_allclose(m.q[:, 1], np.interp(m.t, t, q[:, 1]), atol=1e-15)


@pytest.mark.parametrize("case,match", [
    ("gap", "not one logging period"), ("nan", "not finite"), ("no effort", "/effort: missing"),
    ("short", "less than 3 smoothing windows")])
def test_a_bad_run_is_one_line(tmp_path, case, match):
    problem = load_problem()
    text = scenario_text(log_rate="100.0")
    t = np.arange(120) * 0.01
    kw: dict = {}
    if case == "gap":
        t = np.delete(t, 50)
    elif case == "nan":
        kw["q"] = np.zeros((len(t), 4))
        kw["q"][7, 2] = np.nan
    elif case == "no effort":
        kw["effort"] = False
    else:
        t = t[:60]
    f = _fake_run(tmp_path / "bad.mcap", text, t, **kw)
    with pytest.raises(UVMSError, match=match) as e:
        read_run_logs(f, problem)
    assert "\n" not in str(e.value) and str(f) in str(e.value)


def _main(args, capsys):
    from uvms_opt.cli.main import main

    rc = main(args)
    out, err = capsys.readouterr()
    return rc, out, err.strip()


def test_cli_replays_a_run(tmp_path, runs, capsys):
    """``uvms-opt replay PROBLEM --run RUN --out R.mcap --json``; its output, a replay file, is
    not a run."""
    f, _, run = runs["interpolated"]
    out = tmp_path / "r.mcap"
    rc, stdout, err = _main(["replay", str(f), "--run", str(run), "--out", str(out), "--json"], capsys)
    assert rc == 0 and err == ""
    s = json.loads(stdout)
    assert s["trial"] == run.stem and s["run"] == str(run) and s["coupled"]["pitch_rms_rad"] < 1e-5
    r = read_run(out)
    assert REPLAY_MEASURED_TOPIC in r.topics and r.summary["coupled"] == pytest.approx(s["coupled"])
    assert r.metadata["run"]["replayed_run"] == str(run)
    rc, stdout, err = _main(["replay", str(f), "--run", str(run)], capsys)
    assert rc == 0 and all(k in stdout for k in PREDICTIONS)
    rc, _, err = _main(["replay", str(f), "--run", str(out)], capsys)
    assert rc == 2 and "a replay of a logged trial" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("extra,match", [
    (["--all", "."], "not --all and --run together"), (["--joints", "j.csv"], "not --joints/--pose and --run"),
    (["--map", "hinsdale"], "--map: a simulation run needs no mapping")])
def test_cli_run_is_exclusive(runs, capsys, extra, match):
    f, _, run = runs["interpolated"]
    rc, _, err = _main(["replay", str(f), "--run", str(run), *extra], capsys)
    assert rc == 2 and match in err and len(err.splitlines()) == 1


def test_cli_another_robot_and_a_plan_file(tmp_path, runs, capsys):
    """A run of 4 joints replayed with a 6-joint problem, and a plan file: one line, exit 2."""
    _, problem, run = runs["interpolated"]
    rc, _, err = _main(["replay", "rov_6dof_arm", "--run", str(run)], capsys)
    assert rc == 2 and len(err.splitlines()) == 1
    assert "4 joints logged" in err and "has 6" in err and "another robot" in err
    plan = tmp_path / "plan.mcap"
    with RunLog(plan, problem_text=problem.text, kind="plan"):
        pass
    rc, _, err = _main(["replay", "bluerov2_heavy_alpha5", "--run", str(plan)], capsys)
    assert rc == 2 and "a plan file" in err and len(err.splitlines()) == 1


def test_cli_a_truncated_run(tmp_path, runs, capsys):
    """A run cut short (its writer killed) is replayed up to its last complete sample with a
    one-line warning; cut before its first /state record, it is one line, exit 2."""
    f, _, run = runs["interpolated"]
    data = run.read_bytes()
    half, stub = tmp_path / "half.mcap", tmp_path / "stub.mcap"
    half.write_bytes(data[:len(data) * 4 // 5])  # the first chunk of records complete, the second cut
    stub.write_bytes(data[:len(data) // 20])
    rc, stdout, err = _main(["replay", str(f), "--run", str(half), "--json"], capsys)
    s = json.loads(stdout)
    assert rc == 0 and s["truncated"] and 1.0 < s["duration_s"] < DURATION - 0.5
    assert len(err.splitlines()) == 1 and "truncated" in err and "warning" in err
    assert s["coupled"]["pitch_rms_rad"] < BOUNDS["interpolated"][1]
    rc, _, err = _main(["replay", str(f), "--run", str(stub)], capsys)
    assert rc == 2 and "truncated" in err and len(err.splitlines()) == 1
