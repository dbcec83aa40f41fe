"""README claims about the model that no other test backed (issue 20, "claims backed by name").

"numpy vs CasADi SX and MX for every public method" (README, Tests): ``test_backends.py``
covers the dynamics and kinematics methods; the public methods it does not call are checked
here the same way (1e-12, as there): ``link_poses``, ``link_twists`` (with a current),
``generalized_force`` and ``current_velocity``.  (``compiled``, ``dry``, ``perturbed`` and
``smoothed`` build other models; ``weight_and_buoyancy`` and ``task_selection`` take no state.)
"""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from conftest import MODEL_PROBLEMS, assert_close, load_test_problem, random_state

VC = np.array([0.25, -0.1, 0.05])


def _flat(outputs) -> list:
    """The arrays of a method's output (a vector, or a list of (matrix, vector) pairs) in order."""
    if isinstance(outputs, (list, tuple)):
        return [a for o in outputs for a in _flat(o)]
    return [outputs]


def _calls(m):
    """(name, f(q, eta, zeta, wrenches) -> outputs) for the public methods test_backends.py leaves out."""
    return {
        "link_poses": lambda q, e, z, w: m.link_poses(q, e),
        "link_poses (base frame)": lambda q, e, z, w: m.link_poses(q),
        "link_twists": lambda q, e, z, w: m.link_twists(q, e, z, current=VC),
        "generalized_force": lambda q, e, z, w: m.generalized_force(q, w),
        "current_velocity": lambda q, e, z, w: m.current_velocity(e, current=VC),
    }


@pytest.mark.parametrize("name", MODEL_PROBLEMS)
@pytest.mark.parametrize("sym", [ca.SX, ca.MX], ids=["SX", "MX"])
def test_the_other_public_methods_agree_in_numpy_and_casadi(name, sym):
    m = load_test_problem(name).model
    rng = np.random.default_rng(29)
    q, eta, zeta, _ = random_state(rng, m.n_joints)
    wrenches = [rng.normal(size=6) * 10 for _ in range(m.n_joints)]
    n = m.n_joints
    sq, se, sz = sym.sym("q", n), sym.sym("eta", 6), sym.sym("zeta", m.nv)
    sw = [sym.sym(f"w{k}", 6) for k in range(n)]
    for meth, call in _calls(m).items():
        num = _flat(call(q, eta, zeta, wrenches))
        exprs = _flat(call(sq, se, sz, sw))
        assert len(num) == len(exprs) > 0, meth
        # symbolic, or a constant of the model (the base frame {0} in its own frame)
        assert all(isinstance(e, (sym, ca.DM)) for e in exprs), meth
        exprs = [e if isinstance(e, sym) else sym(e) for e in exprs]
        f = ca.Function("f", [sq, se, sz, *sw], exprs, {"allow_free": False} if sym is ca.MX else {})
        out = f(q, eta, zeta, *wrenches)
        out = out if isinstance(out, (list, tuple)) else [out]
        for a, b in zip(num, out):
            a = np.asarray(a, float)
            assert_close(np.array(b).reshape(a.shape), a, 1e-12, f"{meth} {sym.__name__}")
