"""The replay of a trial (uvms_opt.replay.predict, .trial, .output): the integrator against an
independent one under a known arm motion, the initial state of a known motion, the decimated
Hinsdale trials (coupled beats coupling off), the MCAP file and the report folder, and the
command line."""
from __future__ import annotations

import json

import numpy as np
import pytest
from replay_helpers import FIXTURES, TRIALS, hinsdale_problem, trial_files
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from uvms_opt.dynamics import spatial as sp
from uvms_opt.dynamics.backend import NUMPY
from uvms_opt.dynamics.prescribed import prescribed_acceleration
from uvms_opt.replay import frames
from uvms_opt.replay.logs import PoseLog
from uvms_opt.replay.mapping import load_mapping
from uvms_opt.replay.output import REPLAY_MARKER, replay_folder, write_trial
from uvms_opt.replay.predict import PREDICTIONS, ArmMotion, Predictor
from uvms_opt.replay.trial import initial_state, replay_trial
from uvms_opt.results.format import REPLAY_MEASURED_TOPIC, REPLAY_PREDICTION_TOPICS, STATE_TOPIC
from uvms_opt.results.reader import read_run


@pytest.fixture(scope="module")
def problem():
    return hinsdale_problem()


@pytest.fixture(scope="module")
def predictor(problem):
    return Predictor(problem.model)


@pytest.fixture(scope="module")
def results(problem, predictor):
    m = load_mapping()
    return {k: replay_trial(problem, *trial_files(k), m, name=k, predictor=predictor) for k in TRIALS}


def _arm(t):
    """A known arm motion (N = 4): q, qdot, qddot at times t."""
    a, w = np.array([0.6, 0.8, 0.7, 0.5]), np.array([1.3, 0.9, 1.7, 2.1])
    c = np.array([0.0, 1.0, 1.0, 0.0])
    s, co = np.sin(np.outer(t, w)), np.cos(np.outer(t, w))
    return c + a * s, a * w * co, -a * w * w * s


def test_the_integrator_matches_an_independent_one(problem, predictor):
    """RK4 with the arm's motion at each stage's time vs scipy's DOP853 at 1e-11."""
    model = problem.model
    h, steps = 0.01, 100
    tg = np.arange(2 * steps + 1) * h / 2
    q, qd, qdd = _arm(tg)
    motion = ArmMotion(tg, q, qd, qdd, np.zeros((len(tg), 6)))
    x0 = np.concatenate([[0.3, -0.2, 1.5], sp.euler_to_quaternion(NUMPY, [0.05, -0.03, 2.0]),
                         [0.02, 0.0, -0.03, 0.05, -0.04, 0.01]])
    X = predictor.integrate(x0, motion)

    def f(t, x):
        qq, qqd, qqdd = (a[0] for a in _arm(np.array([t])))
        qt = x[3:7] / np.linalg.norm(x[3:7])
        R = sp.quaternion_to_rotation(NUMPY, qt)
        nu_dot = prescribed_acceleration(model, qq, np.r_[x[0:3], 0, 0, 0], x[7:], qqd, qqdd, rotation=R)
        return np.concatenate([R @ x[7:10], sp.quaternion_rate(NUMPY, qt, x[10:13]), nu_dot])

    ref = solve_ivp(f, (0.0, steps * h), x0, method="DOP853", rtol=1e-11, atol=1e-12, t_eval=tg[::2])
    err = np.abs(X - ref.y.T).max()
    assert err < 1e-7, err
    assert np.abs(X[-1, 7:] - x0[7:]).max() > 1e-3  # the arm did move the vehicle


def test_the_initial_state_of_a_known_motion():
    t = np.linspace(0.0, 0.5, 51)
    v_ned, w_body = np.array([0.05, -0.02, 0.03]), np.array([0.1, -0.05, 0.2])
    R0 = sp.rpy_matrix(NUMPY, 0.1, -0.05, 1.0)
    R = np.array([R0 @ Rotation.from_rotvec(w_body * tk).as_matrix() for tk in t])
    p = np.outer(t, v_ned) + [1.0, 2.0, 3.0]
    pose = PoseLog("known", t, p, R, frames.eta_from(p, R), len(t), 0)
    x0 = initial_state(pose, 0.0, 0.3)
    np.testing.assert_allclose(x0[0:3], [1.0, 2.0, 3.0], atol=1e-12)
    # a quaternion turning at a constant rate is no quadratic in time: the fit's attitude is off by
    # O((w t)^3) ~ 1e-6 rad over the 0.3 s window, which rotates the body velocity as much
    np.testing.assert_allclose(frames.quaternion_rotations(x0[None, 3:7])[0], R0, atol=1e-6)
    np.testing.assert_allclose(x0[7:10], R0.T @ v_ned, atol=1e-7)
    np.testing.assert_allclose(x0[10:13], w_body, atol=1e-4)


def test_coupled_beats_coupling_off_on_the_trials(results):
    """On the decimated Hinsdale trials (not tuned on them): the coupled model's RMS pitch error
    is below 0.03 rad (1.7 deg) and less than a third of the coupling-off and at-rest ones."""
    for name, r in results.items():
        s = r.summary
        c, off, rest = (s[k]["pitch_rms_rad"] for k in PREDICTIONS)
        assert c < 0.03 and c < off / 3 and c < rest / 3, (name, c, off, rest)
        assert s["coupled"]["roll_rms_rad"] < min(0.02, s["coupling_off"]["roll_rms_rad"]), name
        assert s["pitch_rms_gain_rad"] == pytest.approx(off - c)
        assert s["pose_samples"] > 250 and s["pose_rows_dropped"] == 0
        # the at-rest prediction holds the initial pose
        assert np.ptp(r.eta["at_rest"], axis=0).max() == 0.0


def test_traj012_1_figures_of_the_readme(results):
    """The README's trial figure (traj012-1): the arm tips the vehicle by about 12 deg in pitch
    and in roll, the coupled model follows it to RMS 1.35 deg pitch and 0.76 deg roll, coupling
    off is off by about 9 deg.  Measured on this decimated copy (2026-12-15): largest departure
    from the initial attitude 12.0 deg pitch, 12.4 deg roll; coupled RMS 1.349 deg pitch, 0.763
    deg roll; coupling off 8.86 deg pitch, 9.13 deg roll.  The replay is deterministic, so the
    bands are the figures' rounding, not a factor."""
    r = results["traj012-1"]
    tipped = np.degrees(np.abs(r.measured_eta[:, 3:5] - r.measured_eta[0, 3:5]).max(axis=0))
    assert 11.0 < tipped[1] < 13.0 and 11.5 < tipped[0] < 13.5, tipped  # pitch, roll
    s = r.summary
    coupled = np.degrees([s["coupled"]["pitch_rms_rad"], s["coupled"]["roll_rms_rad"]])
    off = np.degrees([s["coupling_off"]["pitch_rms_rad"], s["coupling_off"]["roll_rms_rad"]])
    assert 1.25 < coupled[0] < 1.45 and 0.7 < coupled[1] < 0.85, coupled
    assert np.all((8.0 < off) & (off < 10.0)), off


def test_the_result_file(tmp_path, problem, results):
    r = results["traj012-1"]
    out = tmp_path / "r.mcap"
    write_trial(r, problem, out, {"mapping": "hinsdale"})
    run = read_run(out)
    assert not run.truncated and run.metadata["run"]["kind"] == "simulation"
    assert run.summary["coupled"] == pytest.approx(r.summary["coupled"])
    meas = run.topic(REPLAY_MEASURED_TOPIC)
    np.testing.assert_allclose(meas["eta"], r.measured_eta)
    np.testing.assert_allclose(meas.t, r.measured_t, atol=1e-9)
    st = run.topic(STATE_TOPIC)
    np.testing.assert_allclose(st["eta"], r.eta["coupled"][::2], atol=1e-12)
    for k in PREDICTIONS:
        assert len(run.topic(REPLAY_PREDICTION_TOPICS[k])) == len(st)
    assert "/tf" in run.topics and "/robot_description" in run.topics


def test_the_report_folder(tmp_path, problem):
    out = tmp_path / "report"
    res = replay_folder(problem, FIXTURES, out, load_mapping())
    assert res["failed"] == {}
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted([REPLAY_MARKER, "summary.json", "summary.md"]
                           + [f"{k}.{e}" for k in TRIALS for e in ("mcap", "png")])
    s = json.loads((out / "summary.json").read_text())
    assert [t["trial"] for t in s["trials"]] == list(TRIALS)
    assert s["overall"]["coupled_better"] == 2
    md = (out / "summary.md").read_text()
    assert "| traj004-0 |" in md and "in 2 of 2 trials" in md
    replay_folder(problem, FIXTURES, out, load_mapping())  # a previous report is replaced
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(Exception, match="did not write"):
        replay_folder(problem, FIXTURES, foreign, load_mapping())


def test_cli_one_trial_and_a_folder(tmp_path, capsys):
    """``uvms-opt replay`` on one trial (its name from the mapping's file pattern) and on a
    folder; ``uvms-opt report`` refuses a replay file with one line saying what it is."""
    from uvms_opt.cli.main import main

    jf, pf = trial_files("traj004-0")
    out = tmp_path / "r.mcap"
    assert main(["replay", "hinsdale_bluerov2_alpha", "--joints", str(jf), "--pose", str(pf),
                 "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["trial"] == "traj004-0" and out.is_file()
    assert main(["replay", "hinsdale_bluerov2_alpha", "--all", str(FIXTURES), "--out", str(tmp_path / "rep")]) == 0
    assert "summary.md" in capsys.readouterr().out
    assert main(["report", str(out), "--out", str(tmp_path / "report")]) == 2
    err = capsys.readouterr().err.strip()
    assert "a replay of a logged trial" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "report").exists()


def test_a_still_arm_is_left_out_of_the_overall_figures(tmp_path, problem):
    """A trial whose arm does not move (a baseline): coupled = coupling off, not counted."""
    jf, pf = trial_files("traj004-0")
    folder = tmp_path / "logs"
    folder.mkdir()
    lines = jf.read_text().splitlines()
    first = lines[1].split(",")
    still = [lines[0]] + [",".join([ln.split(",")[0], *first[1:]]) for ln in lines[1:]]
    (folder / "still_joint_states.csv").write_text("\n".join(still) + "\n")
    (folder / "still_mocap.csv").write_text(pf.read_text())
    for f in trial_files("traj012-1"):
        (folder / f.name).write_text(f.read_text())
    replay_folder(problem, folder, tmp_path / "rep", load_mapping())
    s = json.loads((tmp_path / "rep" / "summary.json").read_text())
    by = {t["trial"]: t for t in s["trials"]}
    assert not by["still"]["arm_moved"] and by["traj012-1"]["arm_moved"]
    assert by["still"]["coupled"] == pytest.approx(by["still"]["coupling_off"], rel=1e-9)
    assert s["overall"]["trials"] == 1
    assert "did not move in still" in (tmp_path / "rep" / "summary.md").read_text()
