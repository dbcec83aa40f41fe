"""``uvms-opt bench``: performance figures, with references measured in the same run.

Machines are noisy: every figure is the median over repeats of a timed loop, and where a
reference exists (Pinocchio on the dry model) the ratio is reported beside it.
"""
from __future__ import annotations

import statistics
import time

import numpy as np


def per_call_us(fn, calls: int, repeats: int = 7) -> float:
    """Median over ``repeats`` of the mean time per call of ``fn()`` in a loop of ``calls`` (us)."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - t0) / calls * 1e6)
    return statistics.median(times)


def model_benchmarks(problem, batch: int = 1000, progress=None, quick: bool = False) -> dict:
    """Forward and inverse dynamics through the compiled fast path, single and batched, and
    Pinocchio's ``aba``/``rnea`` on the dry model (if ``pin`` is installed), all from Python.
    ``quick`` shortens the loops (for smoke tests; the figures are then rougher)."""
    k = 20 if quick else 1
    m = problem.model
    rng = np.random.default_rng(0)
    n = m.n_joints
    q, eta = rng.uniform(-1, 1, n), np.r_[rng.uniform(-1, 1, 3), rng.uniform(-0.5, 0.5, 3)]
    zeta, tau, zd = rng.uniform(-0.5, 0.5, m.nv), rng.uniform(-10, 10, m.nv), rng.uniform(-1, 1, m.nv)
    Vc = np.array([0.2, 0.0, 0.0])
    say = progress or (lambda s: None)
    say("compiling the model (cached after the first run)")
    cm = m.compiled()
    out = {"problem": problem.name, "degrees_of_freedom": m.nv, "compiled": cm.compiled}
    say("forward / inverse dynamics")
    fd, idn = cm.forward_dynamics, cm.inverse_dynamics
    out["forward_dynamics_us"] = per_call_us(lambda: fd(q, eta, zeta, tau, Vc), 20000 // k)
    out["inverse_dynamics_us"] = per_call_us(lambda: idn(q, eta, zeta, zd, Vc), 20000 // k)
    fb = cm.batched("forward_dynamics", batch)
    for i, a in enumerate((q, eta, zeta, tau, Vc)):
        fb.inputs[i][:] = a + 0.01 * rng.standard_normal((batch, a.size))
    out["forward_dynamics_batch"] = batch
    out["forward_dynamics_batched_us_per_state"] = per_call_us(fb.eval, 200 // k) / batch
    out["forward_dynamics_numpy_us"] = per_call_us(lambda: m.forward_dynamics(q, eta, zeta, tau, Vc), 50 // k + 1, 5)
    try:
        import pinocchio as pin

        from .oracle import pinocchio_configuration, pinocchio_model
    except ImportError:
        out["pinocchio"] = None
        return out
    say("Pinocchio reference (dry model)")
    pm = pinocchio_model(problem)
    pd = pm.createData()
    qp = pinocchio_configuration(eta, q)
    out["pinocchio"] = pin.__version__
    out["pin_aba_us"] = per_call_us(lambda: pin.aba(pm, pd, qp, zeta, tau), 20000 // k)
    out["pin_rnea_us"] = per_call_us(lambda: pin.rnea(pm, pd, qp, zeta, zd), 20000 // k)
    out["forward_dynamics_vs_pin_aba"] = out["forward_dynamics_us"] / out["pin_aba_us"]
    out["inverse_dynamics_vs_pin_rnea"] = out["inverse_dynamics_us"] / out["pin_rnea_us"]
    return out


def format_model_benchmarks(r: dict) -> str:
    rows = [("hydrodynamic forward dynamics (ABA), fast path", f"{r['forward_dynamics_us']:.2f} us/call"),
            (f"  batched x{r['forward_dynamics_batch']}", f"{r['forward_dynamics_batched_us_per_state']:.3f} us/state"),
            ("  numpy (interpreted model code)", f"{r['forward_dynamics_numpy_us']:.0f} us/call"),
            ("hydrodynamic inverse dynamics (RNEA), fast path", f"{r['inverse_dynamics_us']:.2f} us/call")]
    if r.get("pinocchio"):
        rows += [(f"pin.aba, dry model (Pinocchio {r['pinocchio']})", f"{r['pin_aba_us']:.2f} us/call"),
                 ("pin.rnea, dry model", f"{r['pin_rnea_us']:.2f} us/call"),
                 ("ratio forward dynamics / pin.aba", f"{r['forward_dynamics_vs_pin_aba']:.2f}x"),
                 ("ratio inverse dynamics / pin.rnea", f"{r['inverse_dynamics_vs_pin_rnea']:.2f}x")]
    else:
        rows.append(("Pinocchio reference", "not installed (pip install pin)"))
    w = max(len(a) for a, _ in rows)
    head = f"model: {r['problem']} ({r['degrees_of_freedom']} DOF), compiled={r['compiled']}, medians"
    return "\n".join([head] + [f"  {a:<{w}}  {b}" for a, b in rows])
