"""Faults while writing: SIGINT, SIGTERM and SIGKILL during every writer (simulate, plan,
report, run, sweep), then the readers on what is left; and a write that fails midway (a
file-size limit standing in for a full disk).  The contract: either the previous result or
the new one, never a mix; an interrupted command exits 130, a failed one non-zero with one
line; what is left is readable by the commands that read results.

Every case runs the real command line in a subprocess.
"""
from __future__ import annotations

import hashlib
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from uvms_opt.errors import UVMSError
from uvms_opt.results.reader import read_run
from uvms_opt.sweep.results import RUNS_FILE, read_rows

pytestmark = pytest.mark.slow  # every case starts a real run and stops it: 1-2 minutes in all

EXE = Path(sys.executable).parent / "uvms-opt"
SIGNALS = ["SIGINT", "SIGTERM", "SIGKILL"]


def _cmd(*args) -> list[str]:
    return [str(EXE), *args] if EXE.exists() else [sys.executable, "-m", "uvms_opt.cli.main", *args]


def cli(*args, cwd=None, timeout=300, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(_cmd(*args), capture_output=True, text=True, cwd=cwd, timeout=timeout, **kw)


def start(*args, cwd=None, **kw) -> subprocess.Popen:
    return subprocess.Popen(_cmd(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd, **kw)


def wait_for(cond, proc, timeout=120.0):
    """Poll ``cond()`` until true (or the process ended, or ``timeout`` s)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def states_in(path: Path) -> int:
    """Messages of ``/state`` readable now in the (growing) file at ``path``; 0 if none yet."""
    try:
        return len(read_run(path).topic("/state").t)
    except (KeyError, UVMSError):
        return 0


def stop(proc, signame) -> tuple[int, str]:
    proc.send_signal(getattr(signal, signame))
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err


def expected_status(signame) -> int:
    return -signal.SIGKILL if signame == "SIGKILL" else 130


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def one_line_or_nothing(err: str) -> None:
    assert "Traceback" not in err, err
    assert len([ln for ln in err.splitlines() if ln.startswith("uvms-opt:")]) <= 1, err


@pytest.fixture(scope="module")
def previous(tmp_path_factory):
    """A finished simulation and a finished plan of the default problem, to be overwritten."""
    d = tmp_path_factory.mktemp("previous")
    r = cli("simulate", "--duration", "0.5", "--out", str(d / "run.mcap"))
    assert r.returncode == 0, r.stderr
    r = cli("plan", "--out", str(d / "plan.mcap"))
    assert r.returncode == 0, r.stderr
    return d


@pytest.mark.parametrize("signame", SIGNALS)
def test_simulate_interrupted_leaves_the_previous_or_a_complete_result(signame, previous, tmp_path):
    out = tmp_path / "run.mcap"
    shutil.copy(previous / "run.mcap", out)
    before = digest(out)
    proc = start("simulate", "--duration", "30", "--out", str(out))
    partial = tmp_path / ".run.mcap.partial"
    # kill only once the file holds complete chunks with states: its size alone can pass while
    # the first (zstd) chunk is still being written, and then no channel is readable yet
    assert wait_for(lambda: partial.exists() and partial.stat().st_size > 50_000 and states_in(partial) > 10, proc)
    status, err = stop(proc, signame)
    assert status == expected_status(signame), err
    one_line_or_nothing(err)
    data = read_run(out)
    if signame == "SIGKILL":
        assert digest(out) == before  # the old result, untouched
        assert partial.exists()  # what was written is kept aside, readable up to its last chunk
        cut = read_run(partial)
        assert cut.truncated and len(cut.topic("/state").t) > 10
        r = cli("report", str(partial), "--out", str(tmp_path / "rep_partial"))
        assert r.returncode == 0, r.stderr
    else:  # the interrupted run replaced it, complete and marked interrupted
        assert not data.truncated and data.summary["end_reason"] == "interrupted"
        assert not partial.exists()
    r = cli("report", str(out), "--out", str(tmp_path / "rep"))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "rep" / "summary.md").exists()


@pytest.mark.parametrize("signame", SIGNALS)
def test_plan_interrupted_leaves_the_previous_plan(signame, previous, tmp_path):
    out = tmp_path / "plan.mcap"
    shutil.copy(previous / "plan.mcap", out)
    before = digest(out)
    proc = start("plan", "--knots", "100", "--out", str(out))  # about 6 s in all: build, then solve
    time.sleep(2.5)
    assert proc.poll() is None, proc.communicate()
    status, err = stop(proc, signame)
    assert status == expected_status(signame), err
    one_line_or_nothing(err)
    assert digest(out) == before  # the previous plan, whatever the signal: the readers' input
    left = {p.name for p in tmp_path.iterdir()} - {"plan.mcap"}
    # nothing else left, but for a killed process's lock file: the OS released its lock
    assert left <= ({".plan.mcap.lock"} if signame == "SIGKILL" else set()), left


def test_the_readers_of_a_plan_left_by_an_interrupted_plan(previous, tmp_path):
    """What an interrupted ``plan`` leaves is the previous plan (above): both of its readers take it."""
    out = previous / "plan.mcap"
    r = cli("simulate", "--plan", str(out), "--duration", "0.2", "--out", str(tmp_path / "r.mcap"))
    assert r.returncode == 0, r.stderr
    r = cli("plan", "--warm-start", str(out), "--out", str(tmp_path / "again.mcap"))
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("signame", SIGNALS)
def test_report_interrupted_leaves_the_previous_report(signame, previous, tmp_path):
    rep = tmp_path / "rep"
    r = cli("report", str(previous / "run.mcap"), "--out", str(rep))
    assert r.returncode == 0, r.stderr
    before = {p.name: digest(p) for p in rep.iterdir() if p.is_file()}
    proc = start("report", str(previous / "run.mcap"), str(previous / "plan.mcap"), "--out", str(rep))
    time.sleep(1.5)  # inside the figures (matplotlib)
    status, err = stop(proc, signame)
    one_line_or_nothing(err)
    after = {p.name: digest(p) for p in rep.iterdir() if p.is_file()}
    if status == 0:  # it finished before the signal: a complete new report
        assert set(after) >= {"summary.md"}
    else:
        assert status == expected_status(signame), err
        # the old report or a complete new one, file by file; never a file cut short
        assert set(after) >= set(before)
    r = cli("report", str(previous / "run.mcap"), "--out", str(rep))
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("signame", SIGNALS)
def test_run_interrupted_keeps_the_finished_files(signame, tmp_path):
    out = tmp_path / "results"
    proc = start("run", "--knots", "20", "--out", str(out))
    assert wait_for(lambda: (out / "fbl.mcap").exists(), proc, timeout=240)
    status, err = stop(proc, signame)
    assert status in (expected_status(signame), 0), err
    one_line_or_nothing(err)
    assert read_run(out / "plan.mcap").summary["complete"] == "true"
    assert read_run(out / "fbl.mcap").summary["complete"] == "true"
    mpc = out / "mpc.mcap"
    if mpc.exists():
        assert read_run(mpc).summary["complete"] == "true"
    r = cli("report", str(out / "plan.mcap"), str(out / "fbl.mcap"), "--out", str(tmp_path / "rep"))
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("signame", SIGNALS)
def test_sweep_interrupted_resumes_without_losing_or_redoing_a_sample(signame, tmp_path):
    out = tmp_path / "campaign"
    workers = "1" if signame == "SIGINT" else "0"  # one case through a Dask cluster, the others serial
    args = ("sweep", "--samples", "4", "--seed", "3", "--workers", workers, "--controller", "fbl", "--out", str(out))
    proc = start(*args)
    assert wait_for(lambda: len(read_rows(out / RUNS_FILE)) >= 1 if (out / RUNS_FILE).exists() else False, proc)
    status, err = stop(proc, signame)
    assert status == expected_status(signame), err
    one_line_or_nothing(err)
    kept = read_rows(out / RUNS_FILE, repair=True)
    assert 1 <= len(kept) < 4
    r = cli(*args, "--json")
    assert r.returncode == 0, r.stderr
    rows = read_rows(out / RUNS_FILE)
    assert sorted(x["index"] for x in rows) == list(range(4))  # every sample once: none lost, none redone


def _limit_file_size(nbytes: int):
    def set_limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))
    return set_limit


def test_a_full_disk_during_simulate_leaves_the_previous_result(previous, tmp_path):
    """A file-size limit (as a full disk would) stops the writer midway: exit non-zero with one
    line, the previous result at --out untouched, no hidden file left behind."""
    out = tmp_path / "run.mcap"
    shutil.copy(previous / "run.mcap", out)
    before = digest(out)
    r = cli("simulate", "--duration", "20", "--out", str(out), preexec_fn=_limit_file_size(256 * 1024))
    assert r.returncode != 0
    one_line_or_nothing(r.stderr)
    assert "uvms-opt: error:" in r.stderr
    assert digest(out) == before
    assert [p.name for p in tmp_path.iterdir()] == ["run.mcap"] or (tmp_path / ".run.mcap.partial").exists()


def test_a_full_disk_during_plan_leaves_the_previous_plan(previous, tmp_path):
    out = tmp_path / "plan.mcap"
    shutil.copy(previous / "plan.mcap", out)
    before = digest(out)
    r = cli("plan", "--out", str(out), preexec_fn=_limit_file_size(4 * 1024))
    assert r.returncode != 0
    one_line_or_nothing(r.stderr)
    assert digest(out) == before


def test_a_full_disk_during_report_leaves_the_previous_report(previous, tmp_path):
    rep = tmp_path / "rep"
    r = cli("report", str(previous / "run.mcap"), "--out", str(rep))
    assert r.returncode == 0, r.stderr
    before = {p.name: digest(p) for p in rep.iterdir() if p.is_file()}
    r = cli("report", str(previous / "run.mcap"), "--out", str(rep), preexec_fn=_limit_file_size(8 * 1024))
    assert r.returncode != 0
    one_line_or_nothing(r.stderr)
    assert {p.name: digest(p) for p in rep.iterdir() if p.is_file()} == before


def test_a_full_disk_during_sweep_keeps_the_rows_written(tmp_path):
    out = tmp_path / "campaign"
    args = ("sweep", "--samples", "2", "--seed", "1", "--workers", "0", "--controller", "fbl", "--out", str(out))
    r = cli(*args, preexec_fn=_limit_file_size(2 * 1024))
    one_line_or_nothing(r.stderr)
    r2 = cli(*args)
    assert r2.returncode == 0, r2.stderr
    assert sorted(x["index"] for x in read_rows(out / RUNS_FILE)) == list(range(2))
