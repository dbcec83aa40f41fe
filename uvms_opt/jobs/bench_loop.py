"""``uvms-opt bench``, closed loop: the feedback-linearisation period against ``pin.aba``.

:func:`fbl_period_benchmarks` times the problem's closed loop with feedback linearisation at
its control rate (one period: reference sample, control law, allocation, plant RK4 step,
bookkeeping) from the run's real-time factor, three ways: the fused period
(:mod:`uvms_opt.sim.fused`) without a result file, the fused period with its result file
(the scenario's log rate), and the unfused period without a file (the path before fusion).
Beside each run Pinocchio's ``aba`` on the dry model (:mod:`uvms_opt.testing.oracle`) is timed
in the same process.  The ratio period / ``aba`` is taken on the process's CPU time (the
period: between the run's first and last logged periods, through ``simulate``'s progress
callback, so that building the run is left out and the file's compression is in; ``aba``:
a loop of calls), which time spent waiting for the CPU on a loaded machine does not
inflate; the figures are medians over the runs of each run's own ratio.  The wall-clock
real-time factor of each run is reported beside it (it does include such waits).
"""
from __future__ import annotations

import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from uvms_opt.jobs.bench import per_call_us

ABA_CALLS = 20000  #: calls of pin.aba per CPU-time measurement

#: the ways :func:`fbl_period_benchmarks` runs the loop: (key, fused, with the result file)
VARIANTS = (("fused", True, False), ("fused_file", True, True), ("unfused", False, False))


def machine() -> str:
    """The CPU (model name from ``/proc/cpuinfo`` where there is one), its logical cores and
    the Python version, for the benchmark's record."""
    name = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{name}, {os.cpu_count()} logical cores, Python {platform.python_version()}"


def aba_call(problem):
    """``f()`` calling ``pin.aba`` once on the problem's dry model (Pinocchio, through the
    oracle) at a fixed random state, or None when Pinocchio is not installed."""
    try:
        import pinocchio as pin

        from uvms_opt.testing.oracle import pinocchio_configuration, pinocchio_model
    except ImportError:
        return None
    m = problem.model
    rng = np.random.default_rng(0)
    q, eta = rng.uniform(-1, 1, m.n_joints), np.r_[rng.uniform(-1, 1, 3), rng.uniform(-0.5, 0.5, 3)]
    zeta, tau = rng.uniform(-0.5, 0.5, m.nv), rng.uniform(-10, 10, m.nv)
    pm = pinocchio_model(problem)
    pd = pm.createData()
    qp = pinocchio_configuration(eta, q)
    return lambda: pin.aba(pm, pd, qp, zeta, tau)


def fbl_period_benchmarks(problem, duration: float = 5.0, runs: int = 5, progress=None) -> dict:
    """The FBL control period of the problem's scenario (``duration`` s per run, ``runs``
    runs of each variant in :data:`VARIANTS`, interleaved), with ``pin.aba`` timed before each run.

    Returns
    -------
    dict
        ``control_rate_hz``, ``log_rate_hz``, ``duration_s``, ``runs``, ``machine``,
        ``pinocchio`` (version or None), ``pin_aba_us`` (median wall time per call) and
        ``pin_aba_cpu_us`` (median CPU time per call); per variant key a dict ``period_us``
        (median CPU time per period), ``real_time_factor`` (median, wall clock) and, with
        Pinocchio, ``period_vs_aba`` (median over the runs of the period's CPU time over the
        CPU time of an aba call measured just before the run).
    """
    from uvms_opt.sim.closed_loop import simulate

    say = progress or (lambda s: None)
    sc = problem.scenario
    rate = sc.control_rate
    aba = aba_call(problem)
    pin_version = None
    if aba is not None:
        import pinocchio as pin

        pin_version = pin.__version__
    out: dict = {"control_rate_hz": rate, "log_rate_hz": sc.log_rate, "duration_s": duration, "runs": runs,
                 "controller": "fbl", "machine": machine(), "pinocchio": pin_version}
    say("closed loop, FBL period (compiling the fused step the first time)")
    for fused in {fused for _, fused, _ in VARIANTS}:
        simulate(problem, controller="fbl", duration=0.05, fused=fused)  # build and compile outside the timing
    samples: dict[str, list[tuple[float, float, float]]] = {key: [] for key, _, _ in VARIANTS}
    walls = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(runs):
            for key, fused, with_file in VARIANTS:
                say(f"closed loop, FBL period: {key} run {r + 1}/{runs}")
                a = _aba_cpu_us(aba) if aba is not None else float("nan")
                if aba is not None:
                    walls.append(per_call_us(aba, 2000, 3))
                clock = _PeriodClock(sc.control_rate)
                f = Path(tmp) / f"{key}{r}.mcap" if with_file else None
                s = simulate(problem, controller="fbl", duration=duration, out=f, fused=fused, progress=clock)
                samples[key].append((clock.period_us(), a, s["real_time_factor"]))
    out["pin_aba_us"] = statistics.median(walls) if walls else float("nan")
    out["pin_aba_cpu_us"] = statistics.median(a for v in samples.values() for _, a, _ in v)
    for key, v in samples.items():
        row = {"period_us": statistics.median(p for p, _, _ in v),
               "real_time_factor": statistics.median(x for _, _, x in v)}
        if aba is not None:
            row["period_vs_aba"] = statistics.median(p / a for p, a, _ in v)
        out[key] = row
    return out


def _aba_cpu_us(aba) -> float:
    """CPU time (us) per ``aba()`` call over a loop of :data:`ABA_CALLS` calls."""
    aba()
    c0 = time.process_time()
    for _ in range(ABA_CALLS):
        aba()
    return (time.process_time() - c0) / ABA_CALLS * 1e6


class _PeriodClock:
    """``simulate``'s progress callback (called at each logged period): the process's CPU
    time per control period between the first and the last call."""

    def __init__(self, rate: float):
        self.rate = rate
        self.first: tuple[float, float] | None = None
        self.last: tuple[float, float] | None = None

    def __call__(self, fraction: float, t: float, wall: float) -> None:
        now = (t, time.process_time())
        if self.first is None:
            self.first = now
        self.last = now

    def period_us(self) -> float:
        if self.first is None or self.last is None or self.last[0] <= self.first[0]:
            return float("nan")
        periods = (self.last[0] - self.first[0]) * self.rate
        return (self.last[1] - self.first[1]) / periods * 1e6


def format_fbl_period(r: dict) -> str:
    """The lines of :func:`fbl_period_benchmarks` for ``uvms-opt bench``."""
    head = (f"closed loop, FBL period at {r['control_rate_hz']:.0f} Hz ({r['duration_s']:g} s runs, medians of "
            f"{r['runs']}; CPU time per period, and its ratio to a pin.aba call timed just before the run)")
    labels = {"fused": "fused, no result file", "fused_file": f"fused, result file at {r['log_rate_hz']:g} Hz",
              "unfused": "unfused (before), no result file"}
    lines = [head]
    for key, label in labels.items():
        v = r[key]
        ratio = f", {v['period_vs_aba']:5.1f}x pin.aba" if "period_vs_aba" in v else ""
        lines.append(f"  {label:<34} {v['period_us']:6.1f} us per period{ratio}, "
                     f"real-time factor {v['real_time_factor']:5.1f} (wall clock)")
    if r.get("pinocchio"):
        lines.append(f"  pin.aba, dry model (Pinocchio {r['pinocchio']}): {r['pin_aba_cpu_us']:.2f} us/call CPU "
                     f"({r['pin_aba_us']:.2f} us wall); machine: {r['machine']}")
    else:
        lines.append("  pin.aba reference: Pinocchio not installed (pip install pin)")
    return "\n".join(lines)


__all__ = ["VARIANTS", "aba_call", "fbl_period_benchmarks", "format_fbl_period", "machine"]
