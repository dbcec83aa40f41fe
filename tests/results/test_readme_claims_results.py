"""README claims about result files that no other test backed (issue 20, "claims backed by name").

"Looking at results" and the Benchmarks' logging table: a ``/tf`` message (the whole frame
tree of the default problem) takes 898 B as foxglove-sdk's typed protobuf against 3005 B as
JSON text (0.30x), 292 B against 404 B per message in the zstd file (0.72x), and
``/scene/robot`` + ``/scene/path`` take 1738 B against 6060 B (0.29x).  The sizes are
deterministic (the benchmark's seeded random states), so they are asserted to 0.5 % of the
README's figures (the scene's exactly); the benchmark's times are not asserted.  Measured
2026-12-15 with ``uvms_opt.jobs.bench.logging_benchmarks`` (2000 messages): 3004.8 B, 897.6 B
(0.2987x), 403.7 B, 292.5 B (0.7246x), 6060 B, 1738 B.
"""
from __future__ import annotations

import pytest

import uvms_opt
from uvms_opt.jobs import bench


def test_tf_and_scene_bytes_are_the_readmes():
    r = bench.logging_benchmarks(uvms_opt.load_problem(), duration=0.05, messages=2000, repeats=1, runs=1)
    js, pb, x = r["json"], r["protobuf"], r["typed_vs_json"]
    assert js["tf_bytes"] == pytest.approx(3005, rel=5e-3) and pb["tf_bytes"] == pytest.approx(898, rel=5e-3)
    assert x["tf_bytes"] == pytest.approx(0.30, abs=5e-3)
    assert js["tf_file_bytes_per_message"] == pytest.approx(404, rel=5e-3)
    assert pb["tf_file_bytes_per_message"] == pytest.approx(292, rel=5e-3)
    assert x["tf_file_bytes_per_message"] == pytest.approx(0.72, abs=5e-3)
    assert (js["scene_bytes"], pb["scene_bytes"]) == (6060, 1738)
    assert x["scene_bytes"] == pytest.approx(0.29, abs=5e-3)
