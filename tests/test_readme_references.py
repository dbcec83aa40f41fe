"""Every test the documentation names exists (issue 20, "claims backed by name").

The README and the docs back their figures by naming the test that produces them:
``tests/<area>/test_x.py``, ``tests/<area>/test_x.py::test_name`` (a parametrised id
``[...]`` after the name is stripped), a folder ``tests/<area>/``, and in backticks a bare
file name `` `test_x.py` `` or a bare function name `` `test_name` ``.  Each must resolve: the
file or folder exists, and the function is defined in that file (read with ``ast``, never
imported, so this test is cheap).  A renamed or deleted test then fails here instead of
leaving a claim that points nowhere.
"""
from __future__ import annotations

import ast
import re
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TESTS = ROOT / "tests"
#: the documents whose test references are checked
DOCUMENTS = ["README.md", "problems/README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md"))]

#: tests/<path>.py, optionally ::Name(::Name) and a parametrised id [..]; or a folder tests/<path>/
PATH_REF = re.compile(r"tests/(?P<path>[A-Za-z0-9_./-]*?\.py)(?P<names>(?:::[A-Za-z_][A-Za-z0-9_]*)*)(?:\[[^\]\s]*\])?"
                      r"|tests/(?P<folder>(?:[A-Za-z0-9_-]+/)+)")
#: in backticks: a bare test file name, or a bare test function name (with an optional [id])
BARE_FILE = re.compile(r"`(test_[A-Za-z0-9_]+\.py)`")
BARE_NAME = re.compile(r"`(test_[A-Za-z0-9_]+)(?:\[[^\]`]*\])?`")


@cache
def _defined_names(path: Path) -> frozenset[str]:
    """The names a test id can take in ``path``: top-level functions and classes, and
    ``Class::method`` for the methods of each class."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            names.add(node.name)
        elif isinstance(node, ast.ClassDef):
            names.add(node.name)
            names.update(f"{node.name}::{m.name}" for m in node.body
                         if isinstance(m, (ast.FunctionDef, ast.AsyncFunctionDef)))
    return frozenset(names)


@cache
def _test_files() -> tuple[Path, ...]:
    return tuple(sorted(TESTS.rglob("test_*.py")))


def references(text: str) -> list[tuple[int, str]]:
    """(line number, reference) for every test reference in ``text``."""
    out = []
    for lineno, line in enumerate(text.splitlines(), 1):
        out += [(lineno, m.group(0)) for m in PATH_REF.finditer(line)]
        out += [(lineno, m.group(0)) for m in BARE_FILE.finditer(line)]
        out += [(lineno, m.group(0)) for m in BARE_NAME.finditer(line)]
    return out


def unresolved(text: str) -> list[str]:
    """``"line N: reference (reason)"`` for every reference in ``text`` that does not resolve."""
    bad = []
    all_names = None
    for lineno, line in enumerate(text.splitlines(), 1):
        for m in PATH_REF.finditer(line):
            if m.group("folder"):
                if not (TESTS / m.group("folder")).is_dir():
                    bad.append(f"line {lineno}: {m.group(0)} (no such folder)")
                continue
            f = TESTS / m.group("path")
            if not f.is_file():
                bad.append(f"line {lineno}: {m.group(0)} (no such file)")
            elif m.group("names") and m.group("names")[2:] not in _defined_names(f):
                bad.append(f"line {lineno}: {m.group(0)} (no {m.group('names')[2:]} in {f.relative_to(ROOT)})")
        for m in BARE_FILE.finditer(line):
            if not any(p.name == m.group(1) for p in _test_files()):
                bad.append(f"line {lineno}: {m.group(0)} (no such file under tests/)")
        for m in BARE_NAME.finditer(line):
            if all_names is None:
                all_names = frozenset().union(*(_defined_names(p) for p in _test_files()))
            if m.group(1) not in all_names:
                bad.append(f"line {lineno}: {m.group(0)} (no such test function under tests/)")
    return bad


@pytest.mark.parametrize("document", DOCUMENTS)
def test_every_named_test_exists(document):
    assert not unresolved((ROOT / document).read_text()), "\n".join(unresolved((ROOT / document).read_text()))


def test_the_readme_names_tests():
    """The README backs its claims by name: its references are found at all (a change of the
    pattern that finds none would make the check above pass vacuously)."""
    refs = references((ROOT / "README.md").read_text())
    assert len(refs) >= 20, refs
    assert any("::" in r for _, r in refs)


@pytest.mark.parametrize("text", [
    "see `tests/dynamics/test_model.py::test_no_such_test`",
    "see tests/dynamics/test_no_such_file.py",
    "(`tests/no_such_area/`)",
    "`test_no_such_file_anywhere.py`",
    "`test_no_such_function_anywhere[case]`",
])
def test_a_reference_to_a_missing_test_is_reported(text):
    assert len(unresolved(text)) == 1, unresolved(text)


def test_existing_references_resolve_with_and_without_ids():
    text = ("tests/dynamics/test_model.py::test_newton_euler_equals_closed_form[False-bluerov2_heavy_alpha5] - "
            "`test_hydro.py`, `test_energy_conserved_in_ideal_fluid[single_cylinder]`, tests/replay/, "
            "`tests/test_architecture.py`")
    assert len(references(text)) == 5 and unresolved(text) == []
