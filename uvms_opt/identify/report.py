"""The identification result file and its report page: ``uvms-opt identify ... --result
IDENT.json`` writes the result, ``uvms-opt report IDENT.json [HELD.mcap ...] --out DIR`` draws
it.

The result (JSON, ``"kind": "identification"``, :func:`write_result`) holds the identification's
summary (:meth:`uvms_opt.identify.estimate.Identification.summary`: per parameter the file's
value, the estimate, its standard error and 95 % interval, or why it was kept), the text of the
input problem file and of the written one, the runs and the bag mapping, if any.

The report (:func:`report_identification`, into a report folder of
:mod:`uvms_opt.results.outputs`, marker ``.uvms_opt-report.json``) compares the identified
problem with the input (nominal) one:

=================================  ======================================================
identification_parameters.png      each identified parameter's estimate / file value with
                                   its 95 % interval (1: unchanged)
identification_fit.png             RMS of the inverse-dynamics residual per row (vehicle
                                   DOFs, joints) with the file's and the identified values
identification_prediction.png      body velocity of the first held-out run (or, with none,
                                   the first fitted run): logged, predicted by the file's and
                                   by the identified model over 2 s segments
                                   (:func:`uvms_opt.identify.validate.predictions`)
summary.md                         the parameter table, the residuals, and per run the
                                   prediction's RMS error per DOF and the ratio nominal /
                                   identified of the prediction figure
=================================  ======================================================

Held-out runs are run files of the same robot (or, when the result came from bags, bags of
the same mapping).  Bad input (not an identification result, a run of another robot) is one
line, before anything is written.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from uvms_opt.config.problem import parse_problem_text
from uvms_opt.errors import UVMSError
from uvms_opt.identify.data import load_run
from uvms_opt.identify.parameters import DOFS
from uvms_opt.identify.validate import HORIZON_S, prediction_error, predictions
from uvms_opt.replay.mapping import load_bag_mapping
from uvms_opt.results.outputs import REPORT_MARKER, claim_output_dir, write_owned_folder
from uvms_opt.results.report_figures import FIGURE_DPI, legend_outside, new_figure

RESULT_KIND = "identification"
FORMAT_VERSION = 1
_UNITS = ("m/s", "m/s", "m/s", "rad/s", "rad/s", "rad/s")


def write_result(path, ident, problem, identified_text: str, mapping: str | None = None) -> None:
    """The identification result of ``ident`` (from ``problem``, written as ``identified_text``)
    into ``path`` (JSON, see the module docstring)."""
    doc = {"kind": RESULT_KIND, "version": FORMAT_VERSION, "problem": str(problem.path or problem.name),
           "problem_text": problem.text, "identified_text": identified_text, "mapping": mapping,
           **ident.summary()}
    Path(path).write_text(json.dumps(doc, indent=1, allow_nan=True) + "\n", encoding="utf-8")


def is_result(path) -> bool:
    """Whether ``path`` is an identification result file (a JSON file of that kind)."""
    p = Path(path)
    if p.suffix.lower() != ".json" or not p.is_file():
        return False
    try:
        return json.loads(p.read_text(encoding="utf-8")).get("kind") == RESULT_KIND
    except (OSError, ValueError, AttributeError):
        return False


def read_result(path) -> dict:
    """The identification result in ``path``; :class:`~uvms_opt.errors.UVMSError` (one line) if
    it is not one."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise UVMSError(f"{path}: not an identification result ({type(e).__name__})") from None
    if not isinstance(doc, dict) or doc.get("kind") != RESULT_KIND or doc.get("version") != FORMAT_VERSION:
        raise UVMSError(f"{path}: not an identification result of version {FORMAT_VERSION} "
                        "(uvms-opt identify --result)")
    return doc


def _parameters_figure(doc):
    fig = new_figure()
    ax = fig.add_subplot(1, 1, 1)
    rows = [r for r in doc["parameters"] if r["identified"] and r["nominal"] != 0]
    y = np.arange(len(rows))
    ratio = np.array([r["estimate"] / r["nominal"] for r in rows])
    half = np.array([1.959963984540054 * r["std_error"] / abs(r["nominal"]) for r in rows])
    ax.errorbar(ratio, y, xerr=half, fmt="o", color="C0", label="estimate / file value, 95 % interval")
    ax.axvline(1.0, color="k", ls=":", lw=1.0, label="file value")
    ax.set_yticks(y, [r["name"] for r in rows], fontsize="small")
    ax.invert_yaxis()
    ax.set_xlabel("estimate / file value")
    kept = [r["name"] for r in doc["parameters"] if not r["identified"]]
    zero = [r["name"] for r in doc["parameters"] if r["identified"] and r["nominal"] == 0]
    ax.set_title(f"{len(rows)} identified (nonzero in the file); {len(zero)} identified from a zero file value; "
                 f"{len(kept)} kept", fontsize="small")
    legend_outside(fig)
    return fig


def _fit_figure(doc, joints: list[str]):
    fig = new_figure()
    ax = fig.add_subplot(1, 1, 1)
    nom, ide = np.array(doc["rms_residual_nominal"]), np.array(doc["rms_residual_identified"])
    names = list(DOFS) + joints[:max(0, len(nom) - 6)]
    x = np.arange(len(nom))
    ax.bar(x - 0.2, nom, 0.4, label="file's values", color="C1")
    ax.bar(x + 0.2, ide, 0.4, label="identified", color="C0")
    ax.set_xticks(x, names[:len(nom)], fontsize="small")
    ax.set_yscale("log")
    ax.set_ylabel("RMS residual (N, N m)")
    ax.set_title("inverse-dynamics residual of the fitted runs, per row", fontsize="small")
    legend_outside(fig)
    return fig


def _prediction_figure(name: str, t, logged, nominal, identified):
    fig = new_figure()
    axes = fig.subplots(3, 2, sharex=True)
    for i in range(6):
        ax = axes[i % 3, i // 3]
        ax.plot(t, logged[:, i], ".", ms=1.5, color="k", label="logged")
        ax.plot(t, nominal[:, i], ".", ms=1.5, color="C1", label="file's model")
        ax.plot(t, identified[:, i], ".", ms=1.5, color="C0", label="identified model")
        ax.set_ylabel(f"{DOFS[i]} ({_UNITS[i]})", fontsize="small")
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle(f"{name}: body velocity predicted over {HORIZON_S:g} s segments from the logged state",
                 fontsize="small")
    legend_outside(fig, loc="outside lower center", markerscale=6.0)  # the title is above
    return fig


def _runs(doc, held, nominal):
    mapping = load_bag_mapping(doc["mapping"]) if doc.get("mapping") else None
    held_logs = [(str(p), load_run(p, nominal, mapping=mapping)[0]) for p in held]
    return held_logs or [(doc["runs"][0], load_run(doc["runs"][0], nominal, mapping=mapping)[0])], bool(held_logs)


def _refinement_lines(doc) -> list[str]:
    """The summary's line on the output-error refinement (none without one)."""
    ref = doc.get("refinement")
    if not ref:
        return []
    state = "kept" if ref["kept"] else f"not kept ({ref['reason']})"
    return [f"- output-error refinement ({ref['horizon_s']:g} s segments, {ref['segments']} of them) of "
            f"{len(ref['parameters'])} parameters: {ref['iterations']} Gauss-Newton iterations, sigma^2 "
            f"{ref['sigma2']:.3g}, {state}"]


def _table(doc) -> list[str]:
    out = ["| parameter | unit | file | estimate | s.e. | 95 % interval | |", "|---|---|---|---|---|---|---|"]
    for r in doc["parameters"]:
        if r["identified"]:
            lo, hi = r["ci95"]
            out.append(f"| {r['name']} | {r['unit']} | {r['nominal']:.6g} | {r['estimate']:.6g} | "
                       f"{r['std_error']:.2g} | [{lo:.6g}, {hi:.6g}] | |")
        else:
            out.append(f"| {r['name']} | {r['unit']} | {r['nominal']:.6g} | kept | | | {r['reason']} |")
    return out


def report_identification(result, held=(), out_dir="report", *, force: bool = False) -> list[Path]:
    """Write the identification report of the result file ``result`` (with the held-out runs
    ``held``) into the report folder ``out_dir`` (see the module docstring); the files written.

    Raises
    ------
    UVMSError
        Bad input, one line (before anything is written); the folder may not be written.
    """
    doc = read_result(result)
    inputs = (result, *held)
    nominal = parse_problem_text(doc["problem_text"], file=f"{result}[problem]")
    identified = parse_problem_text(doc["identified_text"], file=f"{result}[identified]")
    with claim_output_dir(out_dir, kind="report", marker=REPORT_MARKER, inputs=inputs, force=force, what=""):
        runs, is_held = _runs(doc, held, nominal)
        rows = []
        first: tuple | None = None
        for path, logs in runs:
            fn, rn = prediction_error(nominal, logs)
            fi, ri = prediction_error(identified, logs)
            rows.append((path, fn, fi, rn, ri))
            if first is None:
                t, ref, pn = predictions(nominal, logs)
                first = (Path(path).name, t, ref, pn, predictions(identified, logs)[2])

        def build(folder: Path) -> list[str]:
            figs = [("identification_parameters.png", _parameters_figure(doc)),
                    ("identification_fit.png", _fit_figure(doc, [lk.name for lk in nominal.manipulator.links])),
                    ("identification_prediction.png", _prediction_figure(*(first or ())))]
            for name, fig in figs:
                fig.savefig(folder / name, dpi=FIGURE_DPI, format="png")
            what = "held-out" if is_held else "fitted (no held-out run given)"
            text = [f"# Identification: {doc['problem']}", "", f"- runs fitted: {', '.join(doc['runs'])}",
                    f"- samples: {doc['samples']}, condition number {doc['condition']:.3g}",
                    f"- unidentified (kept): {', '.join(doc['unidentified']) or 'none'}", *_refinement_lines(doc), "",
                    *_table(doc), "",
                    f"## Prediction of {what} runs ({HORIZON_S:g} s segments, body-velocity RMS error)", "",
                    "| run | model | " + " | ".join(f"{d} ({u})" for d, u in zip(DOFS, _UNITS)) + " | figure |",
                    "|---|---|" + "---|" * 7]
            for path, fn, fi, rn, ri in rows:
                for label, f, r in (("file", fn, rn), ("identified", fi, ri)):
                    text.append(f"| {Path(path).name} | {label} | " + " | ".join(f"{x:.3g}" for x in r)
                                + f" | {f:.3g} |")
                text.append(f"| {Path(path).name} | file / identified | | | | | | | {fn / max(fi, 1e-300):.3g} |")
            text += ["", "Figures: " + ", ".join(f"[{n}]({n})" for n, _ in figs), ""]
            (folder / "summary.md").write_text("\n".join(text))
            return [n for n, _ in figs] + ["summary.md"]

        names = write_owned_folder(out_dir, build, kind="report", marker=REPORT_MARKER, inputs=inputs, force=force,
                                   what="")
    return [Path(out_dir) / n for n in names]


__all__ = ["FORMAT_VERSION", "RESULT_KIND", "is_result", "read_result", "report_identification", "write_result"]
