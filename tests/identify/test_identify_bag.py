"""Identification from ROS 2 bags (``uvms-opt identify PROBLEM BAG --mapping MAP``) and the
command's bad input: a simulated run of the plant (tests/identify/identify_helpers.py) exported
with ``uvms-opt export --ros2`` gives the identification the run file gives; every bad input is
one line on stderr and exit status 2."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from uvms_opt.cli.main import main
from uvms_opt.identify import data, estimate, parameters
from uvms_opt.replay.mapping import load_bag_mapping
from uvms_opt.results.ros2 import export_ros2

sys.path.insert(0, str(Path(__file__).parent))
import identify_helpers as H  # noqa: E402

PARAMS = "added_mass.surge,linear_damping.surge,quadratic_damping.surge,restoring"


@pytest.fixture(scope="module")
def surge(tmp_path_factory):
    """The plant's pure-surge run, its ROS 2 export, and the nominal problem file."""
    d = tmp_path_factory.mktemp("identify_bag")
    nominal = H.nominal()
    run = H.run(H.plant(H.surge_only(nominal)), d / "surge.mcap")
    export_ros2(run, d / "surge_bag")
    src = d / "nominal.toml"
    src.write_text(nominal.text)
    return {"dir": d, "run": run, "bag": d / "surge_bag", "nominal": nominal, "problem": src}


def test_the_bag_reads_as_the_run_file(surge):
    """The bag's logs are the run file's (frames converted back from REP-103), and so is the
    identification from them."""
    nominal = surge["nominal"]
    a, fa = data.load_run(surge["run"], nominal, thrust=True)
    b, fb = data.load_run(surge["bag"], nominal, thrust=True, mapping=load_bag_mapping("uvms_opt_ros2"))
    assert np.array_equal(a.joints.t, b.joints.t) or np.max(np.abs(a.joints.t - b.joints.t)) < 1e-12
    assert np.max(np.abs(a.pose.eta - b.pose.eta)) < 1e-12
    for k in ("nu", "qdot"):
        assert np.max(np.abs(getattr(a, k) - getattr(b, k))) < 1e-12
    assert np.max(np.abs(a.wrench - b.wrench)) < 1e-9 * np.max(np.abs(a.wrench))
    assert np.array_equal(fa, fb) and a.control_period == b.control_period
    params = parameters.select(nominal, PARAMS)
    ra = estimate.identify_runs(nominal, params, [(a, None)], copies=0)
    rb = estimate.identify_runs(nominal, params, [(b, None)], copies=0)
    for ea, eb in zip(ra.estimates, rb.estimates):
        assert ea.identified == eb.identified
        assert abs(ea.value - eb.value) <= 1e-9 * max(abs(ea.value), 1.0), (ea.parameter.name, ea.value, eb.value)


def _cli(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_cli_identify_from_a_bag(surge, capsys, tmp_path):
    """``uvms-opt identify PROBLEM BAG --mapping uvms_opt_ros2`` writes what the run file gives."""
    common = ["--params", PARAMS, "--copies", 0, "--json"]
    rc, out, err = _cli(capsys, "identify", surge["problem"], surge["bag"], "--mapping", "uvms_opt_ros2", *common,
                        "--out", tmp_path / "from_bag.toml")
    assert rc == 0, err
    rc, out_run, err = _cli(capsys, "identify", surge["problem"], surge["run"], *common, "--out",
                            tmp_path / "from_run.toml")
    assert rc == 0, err
    a, b = json.loads(out_run)["parameters"], json.loads(out)["parameters"]
    assert [r["identified"] for r in a] == [r["identified"] for r in b] and any(r["identified"] for r in a)
    for ra, rb in zip(a, b):
        assert abs(ra["value"] - rb["value"]) <= 1e-9 * max(abs(ra["value"]), 1.0), (ra, rb)


def _one_line_exit_2(rc, err, *words):
    assert rc == 2, err
    assert err.startswith("uvms-opt: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    for w in words:
        assert w in err, (w, err)


def test_bad_bag_input_is_one_line_exit_2(surge, capsys, tmp_path):
    out = tmp_path / "new.toml"
    base = ["identify", surge["problem"], surge["bag"], "--params", PARAMS, "--copies", 0, "--out", out]
    # a mapping naming a topic the bag lacks
    m = tmp_path / "missing.toml"
    m.write_text('version = 1\n[topics]\npose = "/odometry"\nvelocity = "/odometry"\n'
                 'joint_states = "/joint_states"\nthrust = "/thrust_cmd"\n')
    _one_line_exit_2(*_cli(capsys, *base, "--mapping", m)[::2], "/thrust_cmd", "not in the bag", "/thrusters")
    # a bag without thrust: the topic named as thrust is of another type
    w = tmp_path / "wrong.toml"
    w.write_text('version = 1\n[topics]\npose = "/odometry"\nvelocity = "/odometry"\n'
                 'joint_states = "/joint_states"\nthrust = "/wrench/allocated"\n')
    _one_line_exit_2(*_cli(capsys, *base, "--mapping", w)[::2], "Float64MultiArray")
    # a bag folder without a mapping
    _one_line_exit_2(*_cli(capsys, *base)[::2], "--mapping")
    # a bag of another robot (the problem has other joints)
    other = ["identify", "rov_6dof_arm", surge["bag"], "--mapping", "uvms_opt_ros2", "--params", "added_mass.surge",
             "--copies", 0, "--out", out]
    _one_line_exit_2(*_cli(capsys, *other)[::2], "another robot")
    # not a bag
    _one_line_exit_2(*_cli(capsys, "identify", surge["problem"], surge["problem"], "--mapping", "uvms_opt_ros2",
                           "--out", out)[::2], "not a readable ROS 2 bag")
    assert not out.exists()


def test_bad_run_input_is_one_line_exit_2(surge, capsys, tmp_path):
    """Run files through the command: another robot's run, a too-short run."""
    out = tmp_path / "new.toml"
    _one_line_exit_2(*_cli(capsys, "identify", "rov_6dof_arm", surge["run"], "--out", out)[::2], "another robot")
    short = H.run(H.nominal(3.0), tmp_path / "short.mcap")
    _one_line_exit_2(*_cli(capsys, "identify", surge["problem"], short, "--out", out)[::2], "too short")
    assert not out.exists()
