"""The identification page of ``uvms-opt report``: ``uvms-opt identify ... --result IDENT.json``
then ``uvms-opt report IDENT.json HELD.mcap --out DIR`` writes the parameter, fit and prediction
figures and a summary whose numbers are the identification's and the held-out prediction's."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from uvms_opt.cli.main import main
from uvms_opt.identify import data, validate
from uvms_opt.identify.report import is_result, read_result

sys.path.insert(0, str(Path(__file__).parent))
import identify_helpers as H  # noqa: E402

PARAMS = "vehicle"


def test_report_of_an_identification(tmp_path, capsys):
    nominal = H.nominal()
    src = tmp_path / "nominal.toml"
    src.write_text(nominal.text)
    run = H.run(H.plant(H.surge_only(nominal)), tmp_path / "surge.mcap")
    held = H.run(H.plant(H.surge_only(nominal, distance=1.0, duration=12.0)), tmp_path / "held.mcap")
    res, new = tmp_path / "ident.json", tmp_path / "identified.toml"
    rc = main(["identify", str(src), run, "--params", PARAMS, "--copies", "0", "--out", str(new),
               "--result", str(res), "--json"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert is_result(res) and not is_result(run)
    doc = read_result(res)
    assert doc["parameters"] == json.loads(out)["parameters"] and doc["identified_text"] == new.read_text()
    rc = main(["report", str(res), held, "--out", str(tmp_path / "rep")])
    _, err = capsys.readouterr()
    assert rc == 0, err
    names = {p.name for p in (tmp_path / "rep").iterdir()}
    assert {"identification_parameters.png", "identification_fit.png", "identification_prediction.png",
            "summary.md"} <= names
    summary = (tmp_path / "rep" / "summary.md").read_text()
    assert "added_mass.surge" in summary and "held.mcap" in summary
    # the summary's prediction rows are the validation's numbers; the surge prediction is better identified
    from uvms_opt.config.problem import load_problem

    logs, _ = data.load_run(held, nominal)
    _, rn = validate.prediction_error(nominal, logs)
    _, ri = validate.prediction_error(load_problem(str(new)), logs)
    assert ri[0] * 3 <= rn[0], (rn[0], ri[0])
    row = next(ln for ln in summary.splitlines() if ln.startswith("| held.mcap | identified |"))
    assert np.isclose(float(row.split("|")[3]), ri[0], rtol=1e-2)
    # a file that is not an identification result goes to the run report; a bad one is one line, exit 2
    bad = tmp_path / "bad.json"
    bad.write_text('{"kind": "identification", "version": 99}')
    assert not is_result(tmp_path / "nothing.json")
    assert main(["report", str(res), str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "rep2")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
