"""The closed loop's JSON topics are formatted by their fixed layouts (uvms_opt.results.layout):
the bytes in the file are those the generic encoder writes, a message with NaN goes through the
generic encoder (``null``), and a layout with empty arrays works."""
from __future__ import annotations

import json

import numpy as np
from mcap.reader import make_reader

import uvms_opt
from uvms_opt.results.encoding import MessageEncoder
from uvms_opt.results.layout import LayoutEncoder
from uvms_opt.sim.closed_loop import simulate

JSON_TOPICS = ("/state", "/reference", "/effort", "/error", "/timing")


def test_logged_bytes_are_the_generic_encoders(tmp_path):
    out = tmp_path / "run.mcap"
    simulate(uvms_opt.load_problem(), duration=0.3, out=out)
    enc, seen = MessageEncoder(), dict.fromkeys(JSON_TOPICS, 0)
    with open(out, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=list(JSON_TOPICS)):
            assert enc.encode(json.loads(message.data)) == message.data, channel.topic
            seen[channel.topic] += 1
    assert all(v == 30 for v in seen.values()), seen


def test_layout_encoder_matches_and_leaves_nan_to_the_generic_encoder():
    rng = np.random.default_rng(1)
    fields = {"a": 3, "empty": 0, "s": None, "b": 2}
    layout = LayoutEncoder(fields)
    msg = {"a": rng.normal(size=3) * 1e-7, "empty": np.zeros(0), "s": -0.0, "b": np.array([1e300, 0.1])}
    assert layout.encode(layout.values(msg)) == MessageEncoder().encode(msg)
    msg["b"] = np.array([np.inf, 0.1])
    assert layout.encode(layout.values(msg)) is None
    # a field name holding "inf" or "nan" does not hide a non-finite number
    named = LayoutEncoder({"info": None, "nancy": 1})
    assert named.encode([1.0, 2.0]) == b'{"info":1,"nancy":[2]}'
    assert named.encode([float("nan"), 2.0]) is None
