"""The ``[sweep] mass_scale`` input (plant vehicle and link masses and inertias = scale x model):
drawn without changing the other inputs of existing campaigns, checked against its range,
applied to the plant only, and kept in ``runs.csv``."""
from __future__ import annotations

import dataclasses
import tomllib

import numpy as np
import pytest
from conftest import PROBLEMS_DIR

import uvms_opt
from uvms_opt.config.problem import parse_problem
from uvms_opt.config.sweep import Distribution, draw_sample
from uvms_opt.errors import ProblemError
from uvms_opt.replay.runs import read_run_logs
from uvms_opt.replay.smoothing import Smoothing
from uvms_opt.sim.closed_loop import simulate
from uvms_opt.sweep import runner as sw
from uvms_opt.sweep.results import COLUMNS, RUNS_FILE, RowWriter, read_rows

CAMPAIGN = PROBLEMS_DIR / "campaigns" / "keep_out_box_robustness.toml"
DEFAULT = (PROBLEMS_DIR / "bluerov2_heavy_alpha5.toml").read_text()
BASE = DEFAULT[:DEFAULT.index("\n[sweep]")]  # the default problem without its [sweep] table


def problem_of(sweep_text: str, name="short"):
    text = BASE + "\n" + sweep_text
    return parse_problem(tomllib.loads(text), file=name, text=text)


def old_layout(settings, seed: int, index: int, n_thrusters: int) -> dict:
    """The inputs as drawn before ``mass_scale`` existed (its stream layout written out: the
    simulation seed, one number per quantity, two per thruster)."""
    rng = np.random.default_rng([seed, index])
    sim_seed = int(rng.integers(0, 2**63 - 1))
    u = rng.random(6 + 2 * n_thrusters)
    s = settings
    fails = [k for k in range(n_thrusters) if u[6 + 2 * k] < s.thruster_failure_probability]
    return {"index": index, "seed": sim_seed, "duration_s": s.duration,
            "current_speed_m_s": s.current_speed.draw(u[0]), "current_direction_rad": s.current_direction.draw(u[1]),
            "added_mass_scale": s.added_mass_scale.draw(u[2]), "damping_scale": s.damping_scale.draw(u[3]),
            "payload_mass_kg": s.payload_mass.draw(u[4]), "payload_volume_m3": s.payload_volume.draw(u[5]),
            "failed_thrusters": fails, "failure_times_s": [s.thruster_failure_time.draw(u[7 + 2 * k]) for k in fails]}


@pytest.fixture(scope="module")
def campaign():
    return uvms_opt.load_problem(CAMPAIGN)


def test_campaign_draws_mass_scale_within_its_range(campaign):
    st = campaign.sweep
    assert (st.mass_scale.kind, st.mass_scale.low, st.mass_scale.high) == ("uniform", 0.95, 1.05)
    k = np.array([draw_sample(st, st.seed, i, len(campaign.thrusters))["mass_scale"] for i in range(2000)])
    assert 0.95 <= k.min() and k.max() <= 1.05 and abs(k.mean() - 1.0) < 0.002 and k.std() > 0.025


def test_existing_inputs_are_unchanged(campaign):
    """The campaign's other inputs are bit-identical to those drawn before ``mass_scale`` was
    added, and to those of the same campaign without a ``mass_scale`` distribution."""
    st, n = campaign.sweep, len(campaign.thrusters)
    without = dataclasses.replace(st, mass_scale=Distribution.constant(1.0))
    for i in range(200):
        new, bare = draw_sample(st, st.seed, i, n), draw_sample(without, st.seed, i, n)
        assert {k: v for k, v in new.items() if k != "mass_scale"} == old_layout(st, st.seed, i, n)
        assert {k: v for k, v in bare.items() if k != "mass_scale"} == old_layout(st, st.seed, i, n)
        assert bare["mass_scale"] == 1.0
    # the other draws are not all constant: the comparison above tests the stream
    assert len({draw_sample(st, st.seed, i, n)["current_speed_m_s"] for i in range(20)}) == 20


@pytest.mark.parametrize(("snippet", "reason"), [
    ('mass_scale = { distribution = "uniform", low = 0.5, high = 2.5 }',
     "range [0.5, 2.5] is outside the allowed (0, 2)"),
    ("mass_scale = 0.0", "value 0 is outside the allowed (0, 2)"),
    ('mass_scale = { distribution = "normal", mean = 1.0, std = 0.05 }', "needs low and high"),
])
def test_mass_scale_range(snippet, reason):
    with pytest.raises(ProblemError) as e:
        problem_of(f"\n[sweep]\n{snippet}\n", name="bad.toml")
    msg = str(e.value)
    assert e.value.field == "sweep.mass_scale" and reason in msg and msg.startswith("bad.toml: ") and "\n" not in msg


def test_mass_scale_defaults_to_the_scenario():
    text = BASE.replace("damping_error = -0.2 ", "mass_error = 0.03\ndamping_error = -0.2 ", 1) + "\n[sweep]\n"
    assert "mass_error = 0.03" in text
    p = parse_problem(tomllib.loads(text), file="x", text=text)
    assert (p.sweep.mass_scale.kind, p.sweep.mass_scale.low) == ("constant", 1.03)
    assert draw_sample(p.sweep, 0, 0, len(p.thrusters))["mass_scale"] == 1.03


def test_mass_scale_is_a_column(tmp_path, campaign):
    s = draw_sample(campaign.sweep, 0, 3, len(campaign.thrusters))
    assert COLUMNS.index("mass_scale") == COLUMNS.index("damping_scale") + 1
    with RowWriter(tmp_path / RUNS_FILE) as w:
        w.write(dict(sw.sample_row(s, "mpc"), status="finished", error=""))
    (row,) = read_rows(tmp_path / RUNS_FILE)
    assert row["mass_scale"] == s["mass_scale"] and 0.95 <= row["mass_scale"] <= 1.05


def test_mass_scale_reaches_the_plant_only():
    """A sample's ``mass_scale`` becomes the scenario's ``mass_error`` (plant only): the
    controller's model keeps the nominal masses, so the feedback-linearising controller, which
    cancels the nominal weight and inertia, tracks worse with a 5 % heavier plant."""
    p = problem_of("\n[sweep]\nduration = 0.3\n")
    base = dict(draw_sample(p.sweep, 0, 0, len(p.thrusters)), failed_thrusters=[], failure_times_s=[],
                added_mass_scale=1.0, damping_scale=1.0, payload_mass_kg=0.0, payload_volume_m3=0.0)
    exact, heavy = sw.apply_sample(p, base), sw.apply_sample(p, dict(base, mass_scale=1.05))
    assert exact.scenario.mass_error == 0.0 and heavy.scenario.mass_error == pytest.approx(0.05, abs=1e-15)
    assert heavy.model.mass_scale == 1.0 and heavy.model.vehicle_mass == p.vehicle.mass
    # a sample made before the input existed keeps the scenario's own mass_error
    assert sw.apply_sample(p, {k: v for k, v in base.items() if k != "mass_scale"}).scenario.mass_error == 0.0
    s0, s1 = simulate(exact, controller="fbl", compile=False), simulate(heavy, controller="fbl", compile=False)
    # measured: position 0.70 -> 2.61 mm, end effector 0.77 -> 4.01 mm RMS over 0.3 s
    assert s1["rms_position_error_m"] > 2 * s0["rms_position_error_m"]
    assert s1["rms_end_effector_error_m"] > 2 * s0["rms_end_effector_error_m"]


def test_replay_names_the_plant_mass(tmp_path):
    """A run of a file with ``[scenario] mass_error``: the replay lists the plant's mass among
    what its model does not have (it reads the run file's stored problem)."""
    text = BASE.replace("damping_error = -0.2 ", "mass_error = 0.05\ndamping_error = -0.2 ", 1)
    p = parse_problem(tomllib.loads(text), file="heavy", text=text)
    simulate(p, controller="fbl", duration=0.3, compile=False, out=tmp_path / "heavy.mcap")
    logs = read_run_logs(tmp_path / "heavy.mcap", p, Smoothing(window=0.05))  # a 0.3 s run: short windows
    assert "plant mass x 1.05" in logs.unmodelled
