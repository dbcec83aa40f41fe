"""Code generation: a compiler that fails makes compile_functions fall back to the interpreted
functions, with the reason logged once per function set on the "uvms_opt" logger; a build
records the library's SHA-256, two processes healing one library at once are safe, and a
library cached without a hash is used (and its hash recorded where the cache is writable)."""
from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from uvms_opt.dynamics import codegen


def _functions():
    x = ca.SX.sym("x", 2)
    return [ca.Function("h1a_square", [x], [x * x])]


@pytest.mark.parametrize("cc, reason", [("/nonexistent/bin/cc", "FileNotFoundError"),
                                        (shutil.which("false") or "false", "compiler failed")])
def test_fallback_warns_once_with_the_reason(tmp_path, monkeypatch, caplog, cc, reason):
    monkeypatch.setenv("UVMS_OPT_CACHE", str(tmp_path))  # nothing cached: the compiler must run
    monkeypatch.setenv("CC", cc)
    monkeypatch.setattr(codegen, "_warned", set())
    with caplog.at_level(logging.WARNING, logger="uvms_opt"):
        for _ in range(3):
            fns, compiled, why = codegen.compile_functions(_functions(), "h1a_fallback_test")
            assert not compiled and reason in why
            np.testing.assert_array_equal(np.array(fns["h1a_square"]([2.0, 3.0])).ravel(), [4.0, 9.0])
    records = [r for r in caplog.records if r.name == "uvms_opt"]
    assert len(records) == 1, [r.getMessage() for r in records]
    assert records[0].levelno == logging.WARNING
    assert "h1a_fallback_test" in records[0].getMessage() and reason in records[0].getMessage()


def test_compiled_model_reports_the_fallback(tmp_path, monkeypatch, caplog, problem):
    monkeypatch.setenv("UVMS_OPT_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "/nonexistent/bin/cc")
    monkeypatch.setattr(codegen, "_warned", set())
    with caplog.at_level(logging.WARNING, logger="uvms_opt"):
        cm = codegen.CompiledModel(problem.model)
    assert not cm.compiled and "FileNotFoundError" in cm.reason
    assert any("uvms_model" in r.getMessage() for r in caplog.records if r.name == "uvms_opt")


# ---- the cache heals (the damaged-cache cases themselves are in tests/reliability/test_setups.py)

_SQUARE = """
import sys, logging, casadi as ca, numpy as np
logging.basicConfig(level=logging.WARNING, format="%(name)s %(message)s")
from uvms_opt.dynamics import codegen
x = ca.SX.sym("x", 2)
fns, ok, why = codegen.compile_functions([ca.Function("r3_cg_square", [x], [x * x])], "r3_cg_test")
assert ok, why
print(np.array(fns["r3_cg_square"]([2.0, 3.0])).ravel().tolist())
"""


def _square():
    x = ca.SX.sym("x", 2)
    return [ca.Function("r3_cg_square", [x], [x * x])]


def _in_subprocess(cache, **popen):
    return subprocess.Popen([sys.executable, "-c", _SQUARE], env={**os.environ, "UVMS_OPT_CACHE": str(cache)},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)


def test_a_build_records_the_library_hash(tmp_path, monkeypatch):
    monkeypatch.setenv("UVMS_OPT_CACHE", str(tmp_path))
    _, compiled, where = codegen.compile_functions(_square(), "r3_cg_test")
    so = Path(where)
    assert compiled and so.parent == tmp_path
    recorded = (tmp_path / (so.name + ".sha256")).read_text().strip()
    assert recorded == hashlib.sha256(so.read_bytes()).hexdigest()
    key, = tmp_path.glob("r3_cg_test_*.key")
    assert json.loads(key.read_text()) == {"library": so.name, "functions": ["r3_cg_square"]}
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([so.name, so.name + ".sha256", key.name])  # no temp


def test_two_processes_heal_one_library_at_once(tmp_path):
    """Both rebuild the garbage library at the same time (each into its own temporary file,
    then one atomic rename): both compute with a compiled library, which ends up whole."""
    first = _in_subprocess(tmp_path)
    assert first.wait(timeout=300) == 0, first.stderr.read()
    so, = tmp_path.glob("r3_cg_test_*.so")
    so.write_bytes(b"\0garbage" * 4096)
    procs = [_in_subprocess(tmp_path) for _ in range(2)]
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0 and out.strip() == "[4.0, 9.0]", err
        assert "rebuilt" in err or err == ""  # the second may find the first's fresh library
    assert so.read_bytes()[:4] == b"\x7fELF"
    assert (tmp_path / (so.name + ".sha256")).read_text().strip() == hashlib.sha256(so.read_bytes()).hexdigest()
    key, = tmp_path.glob("r3_cg_test_*.key")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([so.name, so.name + ".sha256", key.name])


def test_a_library_without_a_recorded_hash_is_used_and_recorded(tmp_path, monkeypatch, caplog):
    """A cache from before hashes were recorded loads silently and gets its hash; where the
    hash cannot be written (read-only cache) the library is still used."""
    monkeypatch.setenv("UVMS_OPT_CACHE", str(tmp_path))
    assert _in_subprocess(tmp_path).wait(timeout=300) == 0
    so, = tmp_path.glob("r3_cg_test_*.so")
    sidecar = tmp_path / (so.name + ".sha256")
    sidecar.unlink()

    def read_only(*a, **kw):
        raise PermissionError(13, "Permission denied")
    with caplog.at_level(logging.WARNING, logger="uvms_opt"):
        monkeypatch.setattr(codegen.tempfile, "mkstemp", read_only)
        _, compiled, _ = codegen.compile_functions(_square(), "r3_cg_test")
        assert compiled and not sidecar.exists()
        monkeypatch.undo()
        monkeypatch.setenv("UVMS_OPT_CACHE", str(tmp_path))
        _, compiled, _ = codegen.compile_functions(_square(), "r3_cg_test")
        assert compiled and sidecar.read_text().strip() == hashlib.sha256(so.read_bytes()).hexdigest()
    assert not [r for r in caplog.records if r.name == "uvms_opt"]


def _derive(f):
    """A derive step: the function and its Jacobian (as with_derivatives does, smaller)."""
    return [f, f.jacobian()]


def test_a_fingerprint_hit_generates_no_c_and_derives_nothing(tmp_path, monkeypatch):
    """The second call finds the library by the functions' fingerprint: no C generated, the
    derive step not run, the same functions (the derived ones too) loaded from the library."""
    monkeypatch.setenv("UVMS_OPT_CACHE", str(tmp_path))
    calls = []

    def derive(f):
        calls.append(f.name())
        return _derive(f)
    first, ok, where = codegen.compile_functions(_square(), "r3_fp_test", derive=derive)
    assert ok and calls == ["r3_cg_square"] and set(first) == {"r3_cg_square", "jac_r3_cg_square"}

    def no_codegen(*a, **kw):
        raise AssertionError("C generated on a fingerprint hit")
    monkeypatch.setattr(codegen.ca, "CodeGenerator", no_codegen)
    again, ok2, where2 = codegen.compile_functions(_square(), "r3_fp_test", derive=derive)
    assert ok2 and where2 == where and calls == ["r3_cg_square"] and set(again) == set(first)
    jac = np.array(again["jac_r3_cg_square"]([2.0, 3.0], [0.0, 0.0]))
    np.testing.assert_array_equal(jac, np.diag([4.0, 6.0]))
    np.testing.assert_array_equal(np.array(again["r3_cg_square"]([2.0, 3.0])).ravel(), [4.0, 9.0])


def test_a_changed_function_or_derive_step_misses_the_fingerprint(tmp_path, monkeypatch):
    """Another expression under the same name, another derive step or other flags: other
    fingerprints, each library computing its own function."""
    monkeypatch.setenv("UVMS_OPT_CACHE", str(tmp_path))
    x = ca.SX.sym("x", 2)
    cube = [ca.Function("r3_cg_square", [x], [x * x * x])]
    a, _, wa = codegen.compile_functions(_square(), "r3_fp_test")
    b, _, wb = codegen.compile_functions(cube, "r3_fp_test")
    assert wa != wb and np.array(b["r3_cg_square"]([2.0, 3.0])).ravel().tolist() == [8.0, 27.0]
    c, _, wc = codegen.compile_functions(_square(), "r3_fp_test", derive=_derive)
    d, _, wd = codegen.compile_functions(_square(), "r3_fp_test", optimize="-O0")
    assert len({wa, wb, wc, wd}) == 4 and "jac_r3_cg_square" in c
    assert len(list(tmp_path.glob("r3_fp_test_*.key"))) == 4


def test_a_damaged_library_behind_a_fingerprint_is_rebuilt(tmp_path, monkeypatch, caplog):
    """The fingerprint leads to a library that no longer matches its hash: the slow path
    rebuilds it with its one warning, and the functions compute."""
    monkeypatch.setenv("UVMS_OPT_CACHE", str(tmp_path))
    _, _, where = codegen.compile_functions(_square(), "r3_fp_test")
    Path(where).write_bytes(b"\0garbage" * 4096)
    with caplog.at_level(logging.WARNING, logger="uvms_opt"):
        fns, ok, where2 = codegen.compile_functions(_square(), "r3_fp_test")
    assert ok and where2 == where and Path(where).read_bytes()[:4] == b"\x7fELF"
    assert [r.getMessage() for r in caplog.records if "rebuilt" in r.getMessage()]
    np.testing.assert_array_equal(np.array(fns["r3_cg_square"]([2.0, 3.0])).ravel(), [4.0, 9.0])
    for key in tmp_path.glob("r3_fp_test_*.key"):
        key.write_text("not json")  # a damaged key file: the slow path, no error
    fns, ok, _ = codegen.compile_functions(_square(), "r3_fp_test")
    assert ok and np.array(fns["r3_cg_square"]([1.0, 2.0])).ravel().tolist() == [1.0, 4.0]
