"""The files of a Monte Carlo campaign (``uvms-opt sweep --out DIR``).

``runs.csv``
    One row per run (inputs, seed, status, error, summary metrics, keep-out penetration), appended with one
    ``write`` and a flush as each run finishes, so a killed command keeps every finished row.
    On resumption an incomplete last line (a write cut by the kill) is dropped.
``manifest.json``
    What the campaign is (problem hash, seed, controllers, samples); a rerun with other
    settings in the same directory is refused.
``aggregate.csv``, ``aggregate.md``, ``*.png``
    Mean, 95th percentile and worst of each metric and the failure rate per controller, and
    distribution plots; rewritten at the end from ``runs.csv`` alone (:func:`write_reports`).
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
from pathlib import Path

import numpy as np

from uvms_opt.errors import UVMSError
from uvms_opt.results.encoding import json_ready as json_ready  # re-exported: ``uvms-opt sweep --json``

RUNS_FILE = "runs.csv"
MANIFEST_FILE = "manifest.json"
MANIFEST_FORMAT = 1

INPUT_COLUMNS = ("index", "controller", "seed", "duration_s", "current_speed_m_s", "current_direction_rad",
                 "added_mass_scale", "damping_scale", "mass_scale", "payload_mass_kg", "payload_volume_m3",
                 "failed_thrusters", "failure_times_s")
#: closed-loop summary metrics kept per run (all "smaller is better": the worst is the maximum)
METRICS = ("rms_position_error_m", "rms_attitude_error_rad", "rms_joint_error_rad", "rms_end_effector_error_m",
           "max_end_effector_error_m", "max_thrust_N", "thrust_saturation_fraction", "residual_wrench_max",
           "thruster_energy_J", "failed_steps")
#: how far the run entered the [plan]'s keep-out zones (m; negative: the least clearance; empty
#: without zones), :func:`uvms_opt.sweep.runner.keep_out_penetration`; not aggregated
KEEP_OUT_COLUMNS = ("keep_out_penetration_m",)
#: wall-clock figures: not reproducible from run to run
TIMING_COLUMNS = ("wall_time_s", "solver_step_ms_median")
COLUMNS = INPUT_COLUMNS + ("status", "error") + METRICS + KEEP_OUT_COLUMNS + ("simulated_s",) + TIMING_COLUMNS
_INTEGER = {"index", "seed"}
_TEXT = {"controller", "status", "error", "failed_thrusters", "failure_times_s"}


# --------------------------------------------------------------------------- rows
def format_row(row: dict) -> str:
    """One CSV line (with its newline) of ``row``; floats in full precision (``repr``)."""
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(["" if _missing(row.get(c)) else row.get(c) for c in COLUMNS])
    return buf.getvalue()


def _missing(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def _parse(col: str, text: str):
    if col in _TEXT:
        return text
    if text == "":
        return math.nan
    return int(text) if col in _INTEGER else float(text)


def read_rows(path: Path, repair: bool = False) -> list[dict]:
    """The complete rows of a ``runs.csv`` (a missing file: none).  An incomplete last line
    (no newline: the command was killed inside a write) is ignored, and with ``repair``
    cut from the file so that appending starts on a fresh line."""
    path = Path(path)
    if not path.exists():
        return []
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    if end < len(data) and repair:
        with open(path, "r+b") as f:
            f.truncate(end)
    lines = data[:end].decode("utf-8").splitlines()
    if not lines:
        return []
    reader = csv.reader(lines)
    header = next(reader)
    if tuple(header) != COLUMNS:
        raise UVMSError(f"{path}: columns do not match this version's ({len(header)} found, {len(COLUMNS)} expected)")
    return [{c: _parse(c, v) for c, v in zip(COLUMNS, values, strict=True)} for values in reader]


class RowWriter:
    """Appends rows to ``runs.csv``: each row is one ``write`` followed by a flush and an fsync,
    so a killed command loses at most the runs in flight, never a finished row."""

    def __init__(self, path: Path):
        new = not Path(path).exists() or Path(path).stat().st_size == 0
        self._f = open(path, "a", encoding="utf-8", newline="")
        if new:
            self._f.write(",".join(COLUMNS) + "\n")
            self._f.flush()

    def write(self, row: dict) -> None:
        self._f.write(format_row(row))
        self._f.flush()
        os.fsync(self._f.fileno())

    def close(self) -> None:
        self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# --------------------------------------------------------------------------- manifest
def problem_hash(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def check_manifest(out: Path, problem, seed: int, controllers: tuple[str, ...], samples: int) -> dict:
    """Read (or start) the campaign's manifest: refuse a directory holding another campaign,
    and record the largest sample count asked so far.  Returns the manifest written."""
    path = Path(out) / MANIFEST_FILE
    want = {"format": MANIFEST_FORMAT, "problem": problem.name, "problem_sha256": problem_hash(problem.text),
            "seed": int(seed), "controllers": list(controllers), "duration_s": problem.sweep.duration}
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise UVMSError(f"{path}: not a readable campaign manifest ({e})") from None
        for key in ("format", "problem_sha256", "seed", "controllers"):
            if old.get(key) != want[key]:
                what = {"problem_sha256": "another problem file (or an edited one)"}.get(key, f"{key} {old.get(key)!r}")
                raise UVMSError(f"--out {out}: holds a campaign of {what}, not this one's "
                                f"({want[key]!r}); choose another directory")
        samples = max(samples, int(old.get("samples", 0)))
    want["samples"] = int(samples)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(want, indent=2) + "\n")
    os.replace(tmp, path)
    return want


# --------------------------------------------------------------------------- aggregate
def aggregate(rows: list[dict], controllers) -> dict:
    """Per controller: runs, failures, failure rate, and per metric the mean, 95th percentile
    (linear interpolation) and worst (maximum) over the finished runs (NaN if none)."""
    out = {}
    for c in controllers:
        mine = [r for r in rows if r["controller"] == c]
        ok = [r for r in mine if r["status"] == "finished"]
        stats = {}
        for m in METRICS:
            v = np.array([r[m] for r in ok], float)
            stats[m] = ({"mean": float(v.mean()), "p95": float(np.percentile(v, 95)), "worst": float(v.max())}
                        if v.size else {"mean": math.nan, "p95": math.nan, "worst": math.nan})
        n_failed = len(mine) - len(ok)
        out[c] = {"runs": len(mine), "failed": n_failed, "failure_rate": n_failed / len(mine) if mine else math.nan,
                  "metrics": stats}
    return out


def _aggregate_csv(agg: dict) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["controller", "metric", "mean", "p95", "worst", "runs", "failed", "failure_rate"])
    for c, a in agg.items():
        for m, s in a["metrics"].items():
            w.writerow([c, m, s["mean"], s["p95"], s["worst"], a["runs"], a["failed"], a["failure_rate"]])
    return buf.getvalue()


def format_aggregate(agg: dict) -> str:
    """The aggregate as Markdown tables, one per controller."""
    parts = []
    for c, a in agg.items():
        parts.append(f"### {c}: {a['runs']} runs, {a['failed']} failed (failure rate {a['failure_rate']:.1%})\n")
        parts.append("| metric | mean | p95 | worst |\n|---|---|---|---|")
        for m, s in a["metrics"].items():
            parts.append(f"| `{m}` | {s['mean']:.4g} | {s['p95']:.4g} | {s['worst']:.4g} |")
        parts.append("")
    return "\n".join(parts)


PLOTS = {  # file -> (x column or None for a histogram, y / histogram column)
    "end_effector_error.png": (None, "rms_end_effector_error_m"),
    "max_thrust.png": (None, "max_thrust_N"),
    "energy.png": (None, "thruster_energy_J"),
    "error_vs_current.png": ("current_speed_m_s", "rms_end_effector_error_m"),
    "error_vs_payload.png": ("payload_mass_kg", "rms_end_effector_error_m"),
}


def write_plots(out: Path, rows: list[dict], controllers) -> list[Path]:
    """Histograms and scatter plots of the finished runs, one series per controller (PNG)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    files = []
    for name, (x, y) in PLOTS.items():
        fig = Figure(figsize=(6, 4), dpi=100)
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        for c in controllers:
            ok = [r for r in rows if r["controller"] == c and r["status"] == "finished"]
            if x is None:
                ax.hist([r[y] for r in ok], bins=max(5, min(40, len(ok) // 3 or 1)), alpha=0.6, label=c)
            else:
                ax.scatter([r[x] for r in ok], [r[y] for r in ok], s=12, alpha=0.7, label=c)
        ax.set_xlabel(y if x is None else x)
        ax.set_ylabel("runs" if x is None else y)
        ax.set_title(f"{y}, {sum(r['status'] == 'finished' for r in rows)} finished runs")
        ax.legend()
        fig.tight_layout()
        fig.savefig(Path(out) / name)
        files.append(Path(out) / name)
    return files


def write_reports(out: Path, samples: int | None = None, plots: bool = True) -> dict:
    """Aggregate tables (CSV, Markdown) and plots of a campaign directory, from its rows file
    and manifest alone (the first ``samples`` samples; default all the manifest names)."""
    out = Path(out)
    manifest = json.loads((out / MANIFEST_FILE).read_text())
    n = manifest["samples"] if samples is None else samples
    controllers = manifest["controllers"]
    rows = [r for r in read_rows(out / RUNS_FILE) if r["index"] < n and r["controller"] in controllers]
    agg = aggregate(rows, controllers)
    (out / "aggregate.csv").write_text(_aggregate_csv(agg))
    (out / "aggregate.md").write_text(f"# Campaign {manifest['problem']}: {n} samples, seed {manifest['seed']}\n\n"
                                      + format_aggregate(agg))
    if plots:
        write_plots(out, rows, controllers)
    return agg
