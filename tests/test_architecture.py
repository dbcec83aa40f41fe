"""The package's layout as a contract: every module imports on its own, with no other module of
the package loaded (no import cycles, no dependence on import order), and no module imports
from a layer above its own (lazy imports inside functions included).

The layers, lowest first (README, "Architecture"):

    errors, _version, signals  <  dynamics  <  config  <  robot  <  testing  <  ocp  <  control
    <  planning  <  results  <  sim  <  replay  <  identify  <  sweep  <  jobs  <  cli

A module may import from its own subpackage and from any layer to its left.  The package
root (``uvms_opt/__init__.py``) is the public entry point and may import anything.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "uvms_opt"
CLI = ROOT / "cli"

LAYERS = ["errors", "_version", "signals", "dynamics", "config", "robot", "testing", "ocp", "control", "planning",
          "results", "sim", "replay", "identify", "sweep", "jobs", "cli"]
RANK = {name: i for i, name in enumerate(LAYERS)}
RANK["_version"] = RANK["signals"] = RANK["errors"]  # the root modules form the bottom layer together


def _modules() -> list[tuple[str, Path]]:
    """``(dotted name, file)`` of every module of the package (cli/ is ``uvms_opt.cli``)."""
    out = []
    for base, prefix in ((PACKAGE, "uvms_opt"), (CLI, "uvms_opt.cli")):
        for f in sorted(base.rglob("*.py")):
            rel = f.relative_to(base).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            out.append((".".join([prefix, *parts]), f))
    return out


MODULES = _modules()


def _layer(dotted: str) -> str | None:
    """The layer of ``uvms_opt.<layer>...``; None for the package root itself."""
    parts = dotted.split(".")
    return parts[1] if len(parts) > 1 else None


def _imports(path: Path) -> list[tuple[int, str]]:
    """``(line, module)`` of every ``uvms_opt`` import in ``path``, wherever it stands."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "uvms_opt"]
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}:{node.lineno}: relative import (the package uses absolute ones)"
            if node.module and node.module.split(".")[0] == "uvms_opt":
                if node.module == "uvms_opt":  # from uvms_opt import x: x is a layer (or a root name)
                    found += [(node.lineno, f"uvms_opt.{a.name}") for a in node.names]
                else:
                    found.append((node.lineno, node.module))
    return found


def test_the_layer_list_covers_the_package():
    """Every subpackage and root module has a place in the layer order (a new one must be placed)."""
    layers = {_layer(name) for name, _ in MODULES} - {None}
    assert layers <= set(RANK), f"not placed in LAYERS: {sorted(layers - set(RANK))}"


@pytest.mark.parametrize("name,path", MODULES, ids=[m for m, _ in MODULES])
def test_no_import_from_a_higher_layer(name, path):
    mine = _layer(name)
    if mine is None:
        return  # the package root: the public API re-exports from every layer
    bad = []
    for line, target in _imports(path):
        theirs = _layer(target)
        if theirs is None or theirs not in RANK:
            bad.append(f"line {line}: {target} (the package root or an unplaced name)")
        elif theirs != mine and RANK[theirs] >= RANK[mine]:
            bad.append(f"line {line}: {target} (layer {theirs!r} is not below {mine!r})")
    assert not bad, f"{path.relative_to(ROOT)} imports upwards:\n  " + "\n  ".join(bad)


#: run in a fresh interpreter with module names as arguments: imports each one with no module of
#: the package loaded (every ``uvms_opt`` entry removed from ``sys.modules`` first), so the
#: package's own modules run in the order a fresh interpreter runs them; the third-party modules
#: stay loaded between imports (importing them afresh is what made one interpreter per module
#: cost 0.3 s a module).  Prints one line per module that fails: ``FAILED module: last error line``
#: (a marker, as a module may print on import).
_IMPORT_EACH = """
import importlib, sys, traceback
for name in sys.argv[1:]:
    for key in [k for k in sys.modules if k == "uvms_opt" or k.startswith("uvms_opt.")]:
        del sys.modules[key]
    try:
        importlib.import_module(name)
    except BaseException:
        last = (traceback.format_exc().strip().splitlines() or ["?"])[-1]
        print(f"FAILED {name}: {last}", flush=True)
"""


def test_every_module_imports_alone_in_a_fresh_interpreter():
    """Each module imported with no other module of the package loaded, so that a cycle hidden
    by import order shows (the old ``log``/``log_reader`` pair failed this way)."""
    names = [m for m, _ in MODULES]

    def import_each(part: list[str]) -> list[str]:
        r = subprocess.run([sys.executable, "-c", _IMPORT_EACH, *part], capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-2000:]  # the loop itself failed (a crash, not an import error)
        return [ln.removeprefix("FAILED ") for ln in r.stdout.splitlines() if ln.startswith("FAILED ")]

    with ThreadPoolExecutor(max_workers=2) as pool:  # two interpreters at a time: the machine's cores
        bad = [b for lines in pool.map(import_each, [names[0::2], names[1::2]]) for b in lines]
    assert not bad, "modules that fail to import alone:\n" + "\n".join(bad)


def test_module_size():
    """No module over about 500 lines (the house style: small, single-purpose modules)."""
    big = {str(p.relative_to(ROOT)): n for _, p in MODULES if (n := len(p.read_text().splitlines())) > 520}
    assert not big, f"modules over 520 lines: {big}"
