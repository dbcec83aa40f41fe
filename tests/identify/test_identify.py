"""Identification of the vehicle's parameters from simulated runs (uvms_opt.identify, uvms-opt
identify / excite).

The plant (tests/identify/identify_helpers.py): added mass +30 %, linear and quadratic damping
-25 %, the CG moved by (1, -0.5, 0.5) cm, against the default problem file; runs at 200 Hz
logged at 100 Hz; sensor noise added to the read logs (1 sigma: nu 5 mm/s and 2.5 mrad/s,
position 2.5 mm, angles 1 mrad, joints 0.5 mrad and 2.5 mrad/s).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pytest

from uvms_opt.config.problem import load_problem, parse_problem_text
from uvms_opt.errors import UVMSError
from uvms_opt.identify import data, estimate, parameters, validate
from uvms_opt.identify.estimate import Z95
from uvms_opt.identify.excite import ORDER, capacity, excitation_text, peak_rates
from uvms_opt.identify.regressor import Regressor
from uvms_opt.results.format import STATE_TOPIC
from uvms_opt.results.writer import RunLog, array_schema
from uvms_opt.robot.toml_text import split_tables

sys.path.insert(0, str(Path(__file__).parent))
import identify_helpers as H  # noqa: E402

DIAGONAL = ("added_mass", "linear_damping", "quadratic_damping")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A held-out run (the default waypoints) and a pure-surge run of the plant (the excitation
    run, 88 s, is :func:`excite_run`, for the slow tests)."""
    d = tmp_path_factory.mktemp("identify")
    nominal = H.excitation(H.nominal())
    held_nominal = H.nominal(20.0)
    out = {"nominal": nominal, "held_nominal": held_nominal, "plant": H.plant(nominal)}
    out["held"] = H.run(H.plant(held_nominal), d / "held.mcap")
    out["surge"] = H.run(H.plant(H.surge_only(H.nominal())), d / "surge.mcap")
    out["dir"] = d
    return out


@pytest.fixture(scope="module")
def excite_run(runs):
    """The plant's run of the excitation scenario."""
    return H.run(runs["plant"], runs["dir"] / "excite.mcap")


@pytest.fixture(scope="module")
def excited(runs, excite_run):
    """The identification of the vehicle and arm parameters from the noisy excitation run (its
    joint torques as logged)."""
    nominal = runs["nominal"]
    logs, _ = data.load_run(excite_run, nominal)
    tq = data.load_joint_torque(excite_run, nominal, logs)
    return estimate.identify_runs(nominal, parameters.select(nominal, "vehicle,arm"), [(H.noisy(logs, 1), None, tq)])


def test_regressor_reproduces_the_model(runs):
    """``c + Y theta`` is the model's inverse dynamics (vehicle and joint rows) at other parameter
    values: exact for the affine terms, to the quadratic CG term after re-linearising; and at the
    plant's values it reproduces the logged (filtered) wrench and joint torques of the noise-free
    (pure-surge) run."""
    nominal = runs["nominal"]
    logs, _ = data.load_run(runs["surge"], nominal)
    s = data.run_samples(logs, joint_torque=data.load_joint_torque(runs["surge"], nominal, logs))
    params = parameters.select(nominal, f"added_mass,restoring,link_drag.{H.LINK},joint_damping.shoulder,"
                                        "armature.elbow")
    reg = Regressor(nominal, params, [s])
    assert reg.rows == 6 + nominal.n_joints
    theta0 = parameters.values(nominal, params)
    sysm = reg.system(theta0)
    other = parameters.values(runs["plant"], params) + np.r_[np.zeros(len(params) - 2), 0.1, 0.01]
    tau = np.array(reg.tau(parameters.problem_with(nominal, params, other))).ravel()
    logged = np.column_stack([s.wrench, s.joint_torque]).ravel()
    # b = logged - c: the model's forces at other = c + A other = logged - b + A other
    predicted = logged - sysm.b + sysm.A @ other
    assert np.max(np.abs(predicted - tau)) < 2e-3 * np.max(np.abs(tau))
    at = reg.system(other)
    predicted = logged - at.b + at.A @ other
    assert np.max(np.abs(predicted - tau)) < 1e-9 * np.max(np.abs(tau))
    # the plant's model fits the logged forces up to the filtering's approximation: per row RMS,
    # within 1 % of the row's RMS force, or 1e-4 of the largest row's in a row the run hardly
    # loads (measured: surge 1.1e-4 of its 20 N, the rows of unmoved DOFs ~1e-6 N)
    r = (reg.tau(runs["plant"]) - np.column_stack([s.wrench, s.joint_torque]))
    scale = np.sqrt(np.mean(logged.reshape(-1, reg.rows) ** 2, axis=0))
    rms = np.sqrt(np.mean(r ** 2, axis=0))
    assert np.all(rms < 0.01 * scale + 1e-4 * scale.max()), rms / scale


@pytest.mark.slow
def test_excitation_identifies_the_plant(runs, excited):
    """Every added mass and quadratic damping, the nonzero linear dampings, every link's C_D (the
    upper arm's changed) and the restoring terms within 5 % of the plant's; the 95 % intervals
    cover the plant's values (measured 29 of 29 identified for this noise draw, worst |z| 1.8); the zero
    dampings, frictions and armatures are not estimated into garbage."""
    params = parameters.select(runs["plant"], "vehicle,arm")
    truth = dict(zip([p.name for p in params], parameters.values(runs["plant"], params)))
    assert truth[f"link_drag.{H.LINK}"] == H.LINK_CD
    checked = 0
    for e in excited.estimates:
        t = truth[e.parameter.name]
        if not e.identified:
            assert e.value == e.nominal and e.reason
            continue
        if e.parameter.group in (*DIAGONAL, "link_drag") and t != 0:
            assert abs(e.value - t) <= 0.05 * abs(t), (e.parameter.name, e.value, t)
            checked += 1
        if e.parameter.group == "restoring":
            assert abs(e.value - t) <= 0.05 * max(abs(t), 1.0), (e.parameter.name, e.value, t)
    assert checked == 19  # 6 added masses, 6 quadratic dampings, surge, heave, pitch linear damping, 4 C_D
    assert excited.value(f"link_drag.{H.LINK}").identified
    covered = [lo <= truth[e.parameter.name] <= hi for e in excited.estimates if e.identified
               for lo, hi in [e.interval()]]
    assert np.mean(covered) >= 0.9, covered
    zeros = [f"linear_damping.{d}" for d in ("sway", "roll", "yaw")] + \
        [f"{g}.{lk.name}" for g in ("joint_damping", "armature") for lk in runs["plant"].manipulator.links]
    for name in zeros:  # zero in the file and in the plant
        e = excited.value(name)
        assert e.value == 0.0 or abs(e.value) <= Z95 * e.std_error, (name, e.value, e.std_error)


@pytest.mark.slow
def test_held_out_prediction_three_times_better(runs, excited):
    """Multi-step (2 s) prediction of a held-out run: the identified problem at least 3x better
    than the nominal one."""
    logs, _ = data.load_run(runs["held"], runs["held_nominal"])
    logs = H.noisy(logs, 2)
    identified = parameters.problem_with(runs["held_nominal"], [e.parameter for e in excited.estimates],
                                         [e.value for e in excited.estimates])
    nominal_err, _ = validate.prediction_error(runs["held_nominal"], logs)
    ident_err, _ = validate.prediction_error(identified, logs)
    assert ident_err * 3 <= nominal_err, (nominal_err, ident_err)


def test_pure_surge_names_the_unidentifiable(runs):
    """A run that only surges identifies the surge terms and names the others, left unchanged."""
    nominal = runs["nominal"]
    logs, _ = data.load_run(runs["surge"], nominal)
    res = estimate.identify_runs(nominal, parameters.select(nominal, "vehicle"), [(H.noisy(logs, 3), None)])
    names = set(res.unidentified)
    for g in DIAGONAL:
        assert res.value(f"{g}.surge").identified
        for dof in parameters.DOFS[1:]:
            assert f"{g}.{dof}" in names
            e = res.value(f"{g}.{dof}")
            assert e.value == e.nominal and np.isnan(e.std_error) and e.reason
    # the z moment needs roll or pitch: named, or (the surge run's small pitching, its 8 % interval
    # rejecting the file's value) within 5 % of the plant's 1.979 N m
    mz = res.value("restoring.moment_z")
    assert "restoring.moment_z" in names or abs(mz.value - 1.979) < 0.05 * 1.979
    assert abs(res.value("added_mass.surge").value - 1.3 * 6.36) < 0.05 * 1.3 * 6.36


def test_identifiability_rule_applies_after_the_noise_correction(runs, monkeypatch):
    """A parameter whose standard error the noise correction (SIMEX) widens past the rule's
    bound is named as not identified and keeps the file's value, not returned with the wide
    interval: the rule runs on the final standard errors."""
    import dataclasses

    nominal = runs["nominal"]
    logs, _ = data.load_run(runs["surge"], nominal)
    real = estimate._extrapolated

    def widened(fit, problem, params, *args):
        out = real(fit, problem, params, *args)
        k = [p.name for p in params].index("added_mass.surge")
        se = out.se.copy()
        se[k] = 0.3 * abs(out.theta[k])  # 30 % of its value: beyond the 20 % that drops it regardless
        return dataclasses.replace(out, se=se)

    monkeypatch.setattr(estimate, "_extrapolated", widened)
    res = estimate.identify_runs(nominal, parameters.select(nominal, "vehicle"), [(H.noisy(logs, 3), None)])
    e = res.value("added_mass.surge")
    assert not e.identified and "standard error" in e.reason, e
    assert e.value == e.nominal and np.isnan(e.std_error)
    assert res.value("quadratic_damping.surge").identified  # the others refitted without it


def test_excite_text_moves_every_dof_within_the_thrust(tmp_path):
    """Each vehicle DOF, then each joint, moves in turn; the time-scaled reference keeps the
    vehicle's demand within half the thrust capacity; joint targets stay inside the limits."""
    from uvms_opt.identify.excite import excitation_reference, joint_amplitudes, time_scales

    p = H.nominal()
    text = excitation_text(p)
    new = parse_problem_text(text, file="ident.toml")
    _, before = split_tables(p.text)
    _, after = split_tables(text)
    assert [b for b in before if b[0] not in ("scenario", "reference")] == \
        [a for a in after if a[0] not in ("scenario", "reference")]
    wps = new.scenario.waypoints
    n = p.n_joints
    assert len(wps) == 18 + 3 * n
    moved = [int(np.argmax(np.abs(w.eta - new.scenario.initial_eta))) for w in wps[0:18:3]]
    assert moved == list(ORDER)
    for j, w in enumerate(wps[18::3]):  # the joints, base to tip, the vehicle at its start
        assert int(np.argmax(np.abs(w.q - new.scenario.initial_q))) == j
        assert np.all(w.eta == new.scenario.initial_eta)
    for w in wps:
        for lk, q in zip(p.manipulator.links, w.q):
            assert lk.joint.lower < q < lk.joint.upper
    assert np.all(np.abs(joint_amplitudes(p)) > 0.1)
    s = time_scales(p)
    rates, cap = s * peak_rates(p), capacity(p)
    veh = p.vehicle
    acc = s ** 2 * p.reference.max_acceleration[:6]
    inertia = np.r_[np.full(3, veh.mass), np.diag(veh.inertia)] + np.diag(veh.added_mass)
    demand = np.diag(veh.linear_damping) * rates + veh.quadratic_damping * rates ** 2 + inertia * acc
    assert np.all(demand <= 0.5 * cap + 1e-9) and np.all(rates > 0) and np.all(s >= 1)
    ref = excitation_reference(p)
    assert np.allclose(new.reference.max_velocity, ref.max_velocity)
    assert np.allclose(new.reference.max_jerk[:6], p.reference.max_jerk[:6] * s ** 3, rtol=1e-5)
    assert np.all(new.reference.max_velocity[6:] == p.reference.max_velocity[6:])
    assert s[4] > 2  # pitch: its 0.35 rad moves need the faster profile (see uvms_opt.identify.excite)
    assert new.scenario.duration > 30


def _parser():
    from uvms_opt.cli.identify import add_identify_parser

    p = argparse.ArgumentParser()
    add_identify_parser(p.add_subparsers(dest="command", required=True))
    return p


def test_cli_identify_writes_the_problem_file(runs, tmp_path):
    out = tmp_path / "identified.toml"
    src = tmp_path / "nominal.toml"
    src.write_text(runs["nominal"].text)
    args = _parser().parse_args(["identify", str(src), runs["surge"], "--params", "added_mass.surge,"
                                 "linear_damping.surge,quadratic_damping.surge,added_mass.sway", "--copies", "0",
                                 "--out", str(out)])
    assert args.func(args) == 0
    text = out.read_text()
    new = load_problem(str(out))
    assert abs(new.vehicle.added_mass[0, 0] - 1.3 * 6.36) < 0.05 * 1.3 * 6.36
    line = next(ln for ln in text.splitlines() if ln.startswith("added_mass"))
    assert "X_udot" in line and "Y_vdot" in line and "+-" in line and "surge.mcap" in line
    assert text.split("[manipulator]", 1)[1] == runs["nominal"].text.split("[manipulator]", 1)[1]


def test_cli_excite(tmp_path):
    src = tmp_path / "p.toml"
    src.write_text(H.nominal().text)
    out = tmp_path / "ident.toml"
    args = _parser().parse_args(["excite", str(src), "--out", str(out)])
    assert args.func(args) == 0 and len(load_problem(str(out)).scenario.waypoints) == 18 + 3 * H.nominal().n_joints


def test_bad_input_one_line(runs, tmp_path):
    nominal = runs["nominal"]
    # a run of another robot
    with pytest.raises(UVMSError, match="another robot") as e:
        data.load_run(runs["surge"], load_problem("rov_6dof_arm"))
    assert "\n" not in str(e.value)
    # a run without the effort topic
    path = tmp_path / "no_effort.mcap"
    with RunLog(path, problem_text=nominal.text, kind="simulation") as log:
        n = nominal.n_joints
        ch = log.channel(STATE_TOPIC, "uvms.State", array_schema({"eta": 6, "q": n, "nu": 6, "qdot": n}, "s",
                                                                 {"eta": "", "q": "", "nu": "", "qdot": ""}))
        for k in range(50):
            ch.write(k * 0.01, {"eta": np.zeros(6), "q": np.zeros(n), "nu": np.zeros(6), "qdot": np.zeros(n)})
    with pytest.raises(UVMSError, match="/effort") as e:
        data.load_run(path, nominal)
    assert "\n" not in str(e.value)
    # a too-short run
    short = H.run(H.nominal(3.0), tmp_path / "short.mcap")
    logs, _ = data.load_run(short, nominal)
    with pytest.raises(UVMSError, match="too short") as e:
        data.run_samples(logs)
    assert "\n" not in str(e.value)
    # an unknown parameter
    with pytest.raises(UVMSError, match="unknown parameter"):
        parameters.select(nominal, "added_mass,drag")
