"""A link's added-mass factor (``--params link_added_mass``, the file's ``added_mass_scale``):
its parameter, its write into the link's table of the output file, and its identification from
the excitation run of a plant whose upper arm has 1.3 times its cylinder's added mass (with the
other plant changes of identify_helpers)."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

from uvms_opt.config.problem import load_problem, parse_problem_text
from uvms_opt.identify import data, estimate, parameters

sys.path.insert(0, str(Path(__file__).parent))
import identify_helpers as H  # noqa: E402

NAME = f"link_added_mass.{H.LINK}"
SCALE = 1.3  #: the plant's added_mass_scale of the upper arm (the file's: 1)


def _link_table(text: str, k: int) -> list[str]:
    """The lines of the ``k``-th ``[[manipulator.links]]`` table of ``text``."""
    parts = text.split("[[manipulator.links]]")
    return parts[k + 1].split("\n[")[0].splitlines()


def test_parameter_and_file_round_trip(tmp_path):
    """The group names one factor per link (unit 1, bounded above 0, affine, from the joint
    rows); its value is the link's ``added_mass_scale``; the written file carries it in that
    link's table only (a second write replaces the line) and loads back to it."""
    p = H.nominal()
    group = parameters.select(p, "link_added_mass")
    assert [q.name for q in group] == [f"link_added_mass.{lk.name}" for lk in p.manipulator.links]
    assert all(q.unit == "1" and q.affine and q.lower == parameters.MIN_ADDED_MASS_SCALE > 0 for q in group)
    assert parameters.needs_joint_rows(group)
    assert not any(q.group == "link_added_mass" for q in parameters.select(p, "arm"))
    (par,) = parameters.select(p, NAME)
    k = par.index
    assert p.manipulator.links[k].name == H.LINK and parameters.values(p, [par]).tolist() == [1.0]
    changed = parameters.problem_with(p, [par], [1.234])
    assert [lk.added_mass_scale for lk in changed.manipulator.links] == [1.0, 1.234, 1.0, 1.0]
    assert changed.text == p.text and parameters.values(changed, [par]).tolist() == [1.234]
    (key,) = parameters.file_changes(changed, [par])
    assert key == f"manipulator.links[{k}].added_mass_scale" and parameters.file_value(changed, key) == 1.234
    out = parameters.set_link_value(p, key, parameters.file_value(changed, key), "first")
    out = parameters.set_link_value(out, key, 1.25, "second")
    for j in range(p.n_joints):
        lines = [ln for ln in _link_table(out.text, j) if ln.startswith("added_mass_scale")]
        assert lines == (["added_mass_scale = 1.25   # second"] if j == k else [])
    path = tmp_path / "written.toml"
    path.write_text(out.text)
    assert [lk.added_mass_scale for lk in load_problem(str(path)).manipulator.links] == [1.0, 1.25, 1.0, 1.0]


@pytest.mark.slow
def test_excitation_identifies_the_link_added_mass(tmp_path):
    """From the noisy excitation run (joint torques as logged) with the vehicle and arm
    parameters: the upper arm's factor within 5 % of the plant's 1.3 and its 95 % interval
    covering it (measured 1.284 +- 0.021), the vehicle's added masses within 5 %; the written
    file carries the estimate in the upper arm's table and loads back to it."""
    from uvms_opt.cli.identify import identified_text

    nominal = H.excitation(H.nominal())
    (par,) = parameters.select(nominal, NAME)
    plant = parameters.problem_with(H.plant(nominal), [par], [SCALE])
    run = H.run(plant, tmp_path / "excite.mcap")
    logs, _ = data.load_run(run, nominal)
    tq = data.load_joint_torque(run, nominal, logs)
    params = parameters.select(nominal, f"vehicle,arm,{NAME}")
    res = estimate.identify_runs(nominal, params, [(H.noisy(logs, 1), None, tq)])
    truth = dict(zip([p.name for p in params], parameters.values(plant, params)))
    assert truth[NAME] == SCALE
    e = res.value(NAME)
    assert e.identified and NAME not in res.unidentified, e.reason
    assert abs(e.value - SCALE) <= 0.05 * SCALE, (e.value, e.std_error)
    lo, hi = e.interval()
    assert lo <= SCALE <= hi, (e.value, e.std_error)
    for d in parameters.DOFS:
        a = res.value(f"added_mass.{d}")
        assert a.identified and abs(a.value - truth[a.parameter.name]) <= 0.05 * truth[a.parameter.name], a
    assert res.problem.manipulator.links[par.index].added_mass_scale == e.value
    # the output file: the estimate in the upper arm's table, with its comment; loads back to it
    text = identified_text(res, nominal)
    (line,) = [ln for ln in _link_table(text, par.index) if ln.startswith("added_mass_scale")]
    assert f"{H.LINK} link_added_mass" in line and "+-" in line and "excite.mcap" in line
    back = parse_problem_text(text, file=str(tmp_path / "identified.toml"))
    assert back.manipulator.links[par.index].added_mass_scale == e.value
    assert [lk.added_mass_scale for j, lk in enumerate(back.manipulator.links) if j != par.index] == [1.0] * 3
