"""Monte Carlo campaigns (``uvms_opt.sweep.runner``, ``uvms-opt sweep``): parallel = serial, resumption,
failed runs as data, reproducible sampling, ``[sweep]`` validation, the command line."""
from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import PROBLEMS_DIR, SHIPPED, without_tables

import uvms_opt
from uvms_opt.config.problem import parse_problem
from uvms_opt.config.scenario import Payload
from uvms_opt.config.sweep import draw_sample
from uvms_opt.errors import ProblemError, UVMSError
from uvms_opt.sim.closed_loop import simulate
from uvms_opt.sweep import runner as sw
from uvms_opt.sweep.results import COLUMNS, METRICS, RUNS_FILE, TIMING_COLUMNS, read_rows, write_reports

DEFAULT = (PROBLEMS_DIR / "bluerov2_heavy_alpha5.toml").read_text()
BASE = DEFAULT[:DEFAULT.index("\n[sweep]")]  # the default problem without its [sweep] table
SWEEP = """
[sweep]
samples = 4
duration = 0.3
current_speed = { distribution = "uniform", low = 0.0, high = 0.5 }
current_direction = { distribution = "uniform", low = -3.141592653589793, high = 3.141592653589793 }
added_mass_scale = { distribution = "normal", mean = 1.0, std = 0.1, low = 0.8, high = 1.2 }
damping_scale = { distribution = "uniform", low = 0.8, high = 1.2 }
payload_mass = { distribution = "uniform", low = 0.0, high = 0.3 }
thruster_failure_probability = 0.2
thruster_failure_time = { distribution = "uniform", low = 0.0, high = 0.3 }
"""
# currents up to 20 m/s: the fast samples diverge within 0.3 s, the slow ones finish
DIVERGING = SWEEP.replace('current_speed = { distribution = "uniform", low = 0.0, high = 0.5 }',
                          'current_speed = { distribution = "uniform", low = 0.0, high = 20.0 }')


def problem_of(sweep_text: str, name="short"):
    text = BASE + "\n" + sweep_text
    return parse_problem(tomllib.loads(text), file=name, text=text)


def table(out) -> list[dict]:
    """The rows of a campaign sorted by (index, controller), without the wall-clock columns."""
    rows = read_rows(Path(out) / RUNS_FILE)
    return sorted(({k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows),
                  key=lambda r: (r["index"], r["controller"]))


def assert_same_table(a, b):
    assert [(r["index"], r["controller"]) for r in a] == [(r["index"], r["controller"]) for r in b]
    for ra, rb in zip(a, b):
        for k, va in ra.items():
            vb = rb[k]
            if isinstance(va, float) and math.isnan(va):
                assert isinstance(vb, float) and math.isnan(vb), (ra["index"], k)
            elif k in METRICS:  # same computation, same numbers: equal to float precision
                assert va == pytest.approx(vb, rel=1e-12, abs=1e-15), (ra["index"], k, va, vb)
            else:
                assert va == vb, (ra["index"], k, va, vb)


@pytest.fixture(scope="module")
def cluster():
    c = sw.local_cluster(2)
    yield c.scheduler_address
    c.close()


@pytest.fixture(scope="module")
def short():
    return problem_of(SWEEP)


@pytest.fixture(scope="module")
def serial(short, tmp_path_factory):
    """The short campaign run serially once, in this process."""
    out = tmp_path_factory.mktemp("serial")
    r = sw.run_sweep(short, out, workers=0)
    return out, r


def test_parallel_table_equals_serial(short, serial, cluster, tmp_path):
    out_s, r_s = serial
    r_p = sw.run_sweep(short, tmp_path, scheduler=cluster)
    assert r_s["ran"] == r_p["ran"] == 4
    rows = table(tmp_path)
    assert len(rows) == 4 and all(r["status"] == "finished" for r in rows), rows
    assert_same_table(rows, table(out_s))
    # the inputs are the sampler's for (seed, index), whoever ran them
    for r in rows:
        s = draw_sample(short.sweep, 0, r["index"], len(short.thrusters))
        assert r["seed"] == s["seed"] and r["payload_mass_kg"] == s["payload_mass_kg"]
        assert r["failed_thrusters"] == ";".join(map(str, s["failed_thrusters"]))
    # the samples differ from each other and some thruster failed somewhere
    assert len({r["current_speed_m_s"] for r in rows}) == 4 and any(r["failed_thrusters"] for r in rows)
    for m in METRICS:
        assert r_p["aggregate"]["fbl"]["metrics"][m] == pytest.approx(r_s["aggregate"]["fbl"]["metrics"][m], rel=1e-12)


def test_sampling_depends_on_seed_and_index_only(short):
    st, n = short.sweep, len(short.thrusters)
    forward = [draw_sample(st, 7, i, n) for i in range(20)]
    backward = [draw_sample(st, 7, i, n) for i in reversed(range(20))][::-1]
    assert forward == backward
    assert draw_sample(st, 8, 3, n) != forward[3]
    assert len({s["seed"] for s in forward}) == 20
    # the distributions: uniform inside its bounds, the truncated normal inside its own
    big = [draw_sample(st, 1, i, n) for i in range(3000)]
    speed = np.array([s["current_speed_m_s"] for s in big])
    am = np.array([s["added_mass_scale"] for s in big])
    assert 0 <= speed.min() and speed.max() <= 0.5 and abs(speed.mean() - 0.25) < 0.015
    assert 0.8 <= am.min() and am.max() <= 1.2
    # normal(1, 0.1) truncated at +-2 sigma: mean 1, std 0.1 * sqrt(1 - 2 * 2 phi(2) / (Phi(2) - Phi(-2))) = 0.0880
    assert abs(am.mean() - 1.0) < 0.006 and abs(am.std() - 0.0880) < 0.005
    # each thruster fails with probability 0.2, at a time inside [0, 0.3]
    fails = [k for s in big for k in s["failed_thrusters"]]
    assert abs(len(fails) / (3000 * n) - 0.2) < 0.015
    assert all(0 <= t <= 0.3 for s in big for t in s["failure_times_s"])


@pytest.mark.parametrize("low, high", [(-math.inf, math.inf), (0.8, 1.2), (1.05, math.inf), (0.2, 0.95)])
def test_normal_draw_is_scipys_truncated_normal_quantile(low, high):
    """The inverse-CDF draw against an independent implementation (scipy.stats.truncnorm)."""
    from scipy.stats import truncnorm

    from uvms_opt.config.sweep import Distribution

    d = Distribution("normal", low, high, 1.0, 0.1)
    u = np.array([1e-6, 0.01, 0.2, 0.5, 0.77, 0.99, 1 - 1e-6])
    ref = truncnorm.ppf(u, (low - 1.0) / 0.1, (high - 1.0) / 0.1, loc=1.0, scale=0.1)
    assert np.array([d.draw(x) for x in u]) == pytest.approx(ref, rel=1e-9, abs=1e-9)
    assert Distribution("uniform", 2.0, 4.0).draw(0.25) == 2.5 and Distribution.constant(3.0).draw(0.9) == 3.0


def test_resume_skips_finished_samples(short, tmp_path, monkeypatch):
    calls = []
    real = sw.run_sample
    monkeypatch.setattr(sw, "run_sample", lambda text, s, c: calls.append(s["index"]) or real(text, s, c))
    r = sw.run_sweep(short, tmp_path, samples=3, workers=0)
    assert (r["ran"], r["skipped"], calls) == (3, 0, [0, 1, 2])
    first = (tmp_path / RUNS_FILE).read_bytes()
    r = sw.run_sweep(short, tmp_path, samples=5, workers=0)
    assert (r["ran"], r["skipped"], calls[3:]) == (2, 3, [3, 4])
    after = (tmp_path / RUNS_FILE).read_bytes()
    assert after.startswith(first)  # finished rows untouched (their wall times too)
    assert sorted(x["index"] for x in read_rows(tmp_path / RUNS_FILE)) == [0, 1, 2, 3, 4]
    assert json.loads((tmp_path / "manifest.json").read_text())["samples"] == 5
    assert sw.run_sweep(short, tmp_path, samples=5, workers=0)["ran"] == 0


def test_interrupted_sweep_resumes_to_the_same_table(short, serial, tmp_path):
    def stop_after_two(done, total, failed, elapsed):
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sw.run_sweep(short, tmp_path, workers=0, progress=stop_after_two)
    assert len(read_rows(tmp_path / RUNS_FILE)) == 2
    with open(tmp_path / RUNS_FILE, "a") as f:  # a kill inside a write: half a row, no newline
        f.write("2,fbl,123,0.1")
    assert len(read_rows(tmp_path / RUNS_FILE)) == 2
    r = sw.run_sweep(short, tmp_path, workers=0)
    assert (r["ran"], r["skipped"]) == (2, 2)
    assert_same_table(table(tmp_path), table(serial[0]))


def test_diverging_sample_is_recorded_as_failed(cluster, tmp_path):
    p = problem_of(DIVERGING)
    r = sw.run_sweep(p, tmp_path, samples=6, scheduler=cluster)
    rows = table(tmp_path)
    failed = [x for x in rows if x["status"] == "failed"]
    ok = [x for x in rows if x["status"] == "finished"]
    assert failed and ok, [(x["current_speed_m_s"], x["status"]) for x in rows]
    for x in failed:
        assert x["error"].startswith("DivergenceError: simulation diverged at t = ")
        assert all(math.isnan(x[m]) for m in METRICS)
    assert all(x["error"] == "" and x["simulated_s"] == pytest.approx(0.3) for x in ok)
    # the fast currents are the ones that diverged
    assert min(x["current_speed_m_s"] for x in failed) > max(x["current_speed_m_s"] for x in ok)
    agg = r["aggregate"]["fbl"]
    assert (agg["runs"], agg["failed"]) == (6, len(failed)) and agg["failure_rate"] == len(failed) / 6
    e = np.array([x["rms_end_effector_error_m"] for x in ok])
    assert agg["metrics"]["rms_end_effector_error_m"]["mean"] == pytest.approx(e.mean(), rel=1e-12)
    assert agg["metrics"]["rms_end_effector_error_m"]["worst"] == e.max()


def test_run_sample_catches_every_exception(short):
    s = draw_sample(short.sweep, 0, 0, len(short.thrusters))
    del s["damping_scale"]
    row = sw.run_sample(short.text, s, "fbl")
    assert row["status"] == "failed" and row["error"] == "KeyError: 'damping_scale'"
    row = sw.run_sample("not = [toml", draw_sample(short.sweep, 0, 1, 8), "fbl")
    assert row["status"] == "failed" and row["error"].startswith("ProblemError: <sweep problem>: not valid TOML")
    assert "\n" not in row["error"]


def test_aggregate_is_rewritten_from_the_rows_file(serial):
    out, r = serial
    for f in ("aggregate.csv", "aggregate.md", "end_effector_error.png"):
        assert (out / f).stat().st_size > 0
        (out / f).unlink()
    assert write_reports(out) == r["aggregate"]
    assert (out / "end_effector_error.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = (out / "aggregate.csv").read_text().splitlines()
    assert text[0] == "controller,metric,mean,p95,worst,runs,failed,failure_rate" and len(text) == 1 + len(METRICS)
    # mean <= p95 <= worst for every metric
    for m, s in r["aggregate"]["fbl"]["metrics"].items():
        assert s["mean"] <= s["p95"] + 1e-15 and s["p95"] <= s["worst"], m


def test_other_campaign_in_the_same_directory_is_refused(short, serial):
    out, _ = serial
    before = (out / RUNS_FILE).read_bytes()
    with pytest.raises(UVMSError, match="seed 0"):
        sw.run_sweep(short, out, seed=1, workers=0)
    edited = problem_of(SWEEP.replace("samples = 4", "samples = 5"))
    with pytest.raises(UVMSError, match="another problem"):
        sw.run_sweep(edited, out, workers=0)
    with pytest.raises(UVMSError, match="controllers"):
        sw.run_sweep(short, out, controller="fbl_task", workers=0)
    assert (out / RUNS_FILE).read_bytes() == before


def test_unknown_controllers_fail_before_any_work(short, tmp_path):
    with pytest.raises(UVMSError, match="'pid' is not available"):
        sw.run_sweep(short, tmp_path / "x", controller="pid", workers=0)
    with pytest.raises(UVMSError, match="'pid' is not available"):
        sw.resolve_controllers("pid")
    assert not (tmp_path / "x").exists()
    assert sw.resolve_controllers("fbl_task") == ("fbl_task",)
    assert sw.resolve_controllers("both") == ("fbl", "mpc")
    # a list (the main job's, ``uvms-opt compare``'s): each name checked, groups expanded
    assert sw.resolve_controllers(["mpc", "fbl_task"], "run") == ("mpc", "fbl_task")
    assert sw.resolve_controllers(("both",)) == ("fbl", "mpc")
    with pytest.raises(UVMSError, match=r"^run: unknown controller: 'pid' is not available"):
        sw.resolve_controllers(["fbl", "pid"], "run")
    with pytest.raises(UVMSError, match="no controller"):
        sw.resolve_controllers([])


def test_rows_file_with_other_columns_is_refused(tmp_path):
    (tmp_path / RUNS_FILE).write_text("index,status\n0,finished\n")
    with pytest.raises(UVMSError, match="columns"):
        read_rows(tmp_path / RUNS_FILE)
    assert len(COLUMNS) == len(set(COLUMNS))


@pytest.mark.parametrize("snippet, field, reason", [
    ('current_speed = { distribution = "uniform", low = 0.5, high = 0.1 }', "sweep.current_speed.high",
     "must be above low"),
    ('damping_scale = { distribution = "normal", mean = 1.0, std = 0.0, low = 0.5, high = 1.5 }',
     "sweep.damping_scale.std", "must be positive"),
    ('added_mass_scale = { distribution = "uniform", low = 0.5, high = 2.5 }', "sweep.added_mass_scale",
     "outside the allowed (0, 2)"),
    ('payload_mass = { distribution = "normal", mean = 0.5, std = 0.1 }', "sweep.payload_mass",
     "needs low and high"),
    ('payload_mass = -1.0', "sweep.payload_mass", "value -1 is outside"),
    ('current_speed = { distribution = "lognormal", low = 0.0, high = 1.0 }', "sweep.current_speed.distribution",
     "must be one of 'uniform', 'normal'"),
    ('current_speed = { distribution = "uniform", low = 0.0, hihg = 1.0 }', "sweep.current_speed.hihg",
     "did you mean 'high'"),
    ('curent_speed = 0.2', "sweep.curent_speed", "did you mean 'current_speed'"),
    ('thruster_failure_probability = 1.5', "sweep.thruster_failure_probability", "probability in [0, 1]"),
    ('damping_scale = { distribution = "normal", mean = 1.0, std = 0.01, low = 1.5, high = 1.9 }',
     "sweep.damping_scale", "holds almost none"),
    ('samples = 0', "sweep.samples", "between 1 and"),
])
def test_bad_sweep_input_is_one_line_naming_the_field(snippet, field, reason):
    with pytest.raises(ProblemError) as e:
        problem_of(f"\n[sweep]\n{snippet}\n", name="bad.toml")
    msg = str(e.value)
    assert e.value.field == field and reason in msg and msg.startswith("bad.toml: ") and "\n" not in msg


def test_shipped_default_sweep():
    st = uvms_opt.load_problem().sweep
    assert (st.current_speed.low, st.current_speed.high) == (0.0, 0.5)
    assert (st.added_mass_scale.low, st.added_mass_scale.high) == (0.8, 1.2)
    assert (st.payload_mass.low, st.payload_mass.high) == (0.0, 1.0)
    assert st.thruster_failure_probability == 0.02 and 0 < st.duration <= 20
    # the rest of the README's sentence: "from any heading", damping +-20 %, 10 s per run
    assert (st.current_direction.low, st.current_direction.high) == (-math.pi, math.pi)
    assert (st.damping_scale.low, st.damping_scale.high) == (0.8, 1.2) and st.duration == 10.0
    assert all(uvms_opt.load_problem(n).sweep is not None for n in SHIPPED)  # every verb on every problem


def test_sample_reaches_the_plant_only(short):
    """The payload and scale factors go to the plant: the controller's model stays nominal,
    so an unknown payload makes the joints lag (the known nominal model would not)."""
    s = dict(draw_sample(short.sweep, 0, 0, 8), failed_thrusters=[], failure_times_s=[], added_mass_scale=1.0,
             damping_scale=1.0, payload_mass_kg=0.3)
    p = sw.apply_sample(short, s)
    assert p.scenario.payload == Payload(0.3, 0.0) and p.model.payload is None
    assert p.scenario.duration == 0.3 and p.scenario.seed == s["seed"]
    heading = s["current_direction_rad"]
    assert p.scenario.current == pytest.approx(s["current_speed_m_s"] * np.array([np.cos(heading), np.sin(heading), 0]))
    loaded = simulate(p, compile=False)
    bare = simulate(dataclasses.replace(p, scenario=dataclasses.replace(p.scenario, payload=None)), compile=False)
    assert loaded["rms_joint_error_rad"] > 5 * bare["rms_joint_error_rad"]


# --------------------------------------------------------------------------- command line
def uvms(*args, cwd=None):
    exe = Path(sys.executable).parent / "uvms-opt"
    cmd = [str(exe), *args] if exe.exists() else [sys.executable, "-m", "uvms_opt.cli.main", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=cwd,
                          env={**os.environ, "PYTHONWARNINGS": "ignore"})


@pytest.mark.slow  # 5 s: a Dask campaign through the CLI, run, resumed and refused
def test_cli_sweep_runs_resumes_and_refuses(tmp_path):
    f = tmp_path / "short.toml"
    f.write_text(BASE + "\n" + SWEEP.replace("samples = 4", "samples = 2"))
    out = tmp_path / "campaign"
    r = uvms("sweep", str(f), "--workers", "0", "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    j = json.loads(r.stdout)
    assert (j["ran"], j["skipped"], j["samples"]) == (2, 0, 2) and j["aggregate"]["fbl"]["runs"] == 2
    r = uvms("sweep", str(f), "--workers", "0", "--out", str(out))
    assert r.returncode == 0 and re.search(r"ran 0 \(skipped 2 already done\)", r.stdout), r.stdout
    assert "| `rms_end_effector_error_m` |" in r.stdout
    r = uvms("sweep", str(f), "--workers", "0", "--out", str(out), "--seed", "3")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "seed" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.slow  # waits out the 5 s connect timeout
def test_cli_unreachable_scheduler_fails_in_seconds(tmp_path):
    """A ``--scheduler`` nobody listens on: one line naming it, exit status 2, after the
    5 s connect timeout rather than Dask's 30 s; no row recorded."""
    import socket
    import time

    with socket.socket() as sock:  # a free local port, closed again: nothing listens there
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    f = tmp_path / "short.toml"
    f.write_text(BASE + "\n" + SWEEP.replace("samples = 4", "samples = 2"))
    t0 = time.perf_counter()
    r = uvms("sweep", str(f), "--scheduler", f"tcp://127.0.0.1:{port}", "--out", str(tmp_path / "c"))
    wall = time.perf_counter() - t0
    assert r.returncode == 2 and "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and f"--scheduler tcp://127.0.0.1:{port}" in lines[0] and "cannot connect" in lines[0]
    assert wall < 25, wall
    runs = tmp_path / "c" / "runs.csv"
    assert not runs.exists() or len(runs.read_text().strip().splitlines()) <= 1  # a header at most


@pytest.mark.parametrize("args, needle", [
    (["--controller", "pid"], "'pid' is not available"),
    (["NO_SWEEP"], "has no [sweep] table"),
    (["--samples", "0"], "--samples: need at least 1"),
])
def test_cli_sweep_bad_input_exit_2(tmp_path, args, needle):
    if args == ["NO_SWEEP"]:
        f = tmp_path / "no_sweep.toml"
        f.write_text(without_tables((PROBLEMS_DIR / "single_cylinder.toml").read_text(), "sweep"))
        args = [str(f)]
    r = uvms("sweep", *args, "--out", str(tmp_path / "c"), "--workers", "0")
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "c" / RUNS_FILE).exists()


def test_both_controllers_run_every_sample(short, tmp_path):
    """``controller="both"``: FBL and MPC on each sample's same drawn inputs and seed."""
    r = sw.run_sweep(short, tmp_path, samples=2, workers=0, controller="both")
    assert r["ran"] == 4
    rows = read_rows(tmp_path / RUNS_FILE)
    by = {(x["index"], x["controller"]): x for x in rows}
    assert set(by) == {(i, c) for i in (0, 1) for c in ("fbl", "mpc")}
    for i in (0, 1):
        f, m = by[(i, "fbl")], by[(i, "mpc")]
        assert f["status"] == m["status"] == "finished", (f.get("error"), m.get("error"))
        assert f["seed"] == m["seed"] and f["current_speed_m_s"] == m["current_speed_m_s"]
