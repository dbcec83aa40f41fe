"""``[sweep]``: the uncertain quantities of a Monte Carlo campaign and how each is drawn.

Each quantity is a constant (a plain number) or a distribution table
``{ distribution = "uniform", low, high }`` or ``{ distribution = "normal", mean, std, low, high }``
(a normal truncated to ``[low, high]`` where given).  Validated like the rest of the file
(see :mod:`uvms_opt.config.problem`): a defect raises a one-line ``ProblemError`` naming the field.

Sampling is reproducible per sample: sample ``index`` of a campaign with ``seed`` uses its own
generator ``np.random.default_rng([seed, index])`` and draws the same count of numbers in the
same order whatever the distributions, so a sample's inputs depend on ``(seed, index)`` only,
never on which worker runs it or on what ran before.  A quantity added later (``mass_scale``)
draws its number after all the others, so the other inputs of an existing campaign's samples
are unchanged by it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import partial
from typing import Any, Literal, get_args

import numpy as np

from uvms_opt.config.scenario import Payload, Scenario
from uvms_opt.config.table import TOML_KEY, Table, field_default

#: the distributions a file may name (a plain number is a constant)
DistributionName = Literal["uniform", "normal"]
DISTRIBUTIONS: tuple[DistributionName, ...] = get_args(DistributionName)
DistributionKind = Literal["constant", DistributionName]
#: smallest probability a truncated normal may keep inside ``[low, high]``
_MIN_TRUNCATED_MASS = 1e-9


@dataclass(frozen=True)
class Distribution:
    """One uncertain quantity: ``kind`` "constant" (``low == high``, the value), "uniform" on
    ``[low, high]``, or "normal" (``mean``, ``std``) truncated to ``[low, high]`` (infinite
    bounds: untruncated).  :meth:`draw` maps one uniform number ``u`` in (0, 1) to a value by the
    inverse CDF, so every kind consumes exactly one number of the sample's stream."""

    kind: DistributionKind = field(metadata={TOML_KEY: "distribution"})
    low: float
    high: float
    mean: float = math.nan
    std: float = math.nan

    @classmethod
    def constant(cls, value: float) -> Distribution:
        return cls("constant", float(value), float(value))

    def draw(self, u: float) -> float:
        if self.kind == "constant":
            return self.low
        if self.kind == "uniform":
            return float(self.low + u * (self.high - self.low))
        from scipy.special import ndtr, ndtri  # imported on first use: scipy.special takes ~0.1 s to load

        a, b = ndtr((self.low - self.mean) / self.std), ndtr((self.high - self.mean) / self.std)
        p = min(max(a + u * (b - a), 1e-300), 1.0 - 2.0**-53)  # u = 0 would give -inf untruncated
        x = self.mean + self.std * float(ndtri(p))
        return float(min(max(x, self.low), self.high))  # rounding at the ends of the interval


@dataclass(frozen=True)
class SweepSettings:
    """The ``[sweep]`` table.  Each distribution gives the plant's value per sample; the
    controller keeps the problem's nominal model (no scale factors, no payload) and, as in any
    closed-loop run, is told the current (the drawn one)."""

    samples: int = 100  #: default campaign size (``--samples`` overrides)
    seed: int = 0  #: campaign seed (``--seed`` overrides)
    duration: float = 10.0  #: s, simulated time of each sample
    current_speed: Distribution = Distribution.constant(0.0)  #: m/s, horizontal
    #: rad, heading the water flows to (0 north, pi/2 east)
    current_direction: Distribution = Distribution.constant(0.0)
    added_mass_scale: Distribution = Distribution.constant(1.0)  #: plant added mass = scale x model, in (0, 2)
    damping_scale: Distribution = Distribution.constant(1.0)  #: plant damping = scale x model, in (0, 2)
    #: plant vehicle and link masses and inertias = scale x model, in (0, 2)
    mass_scale: Distribution = Distribution.constant(1.0)
    payload_mass: Distribution = Distribution.constant(0.0)  #: kg at the end-effector point, plant only
    payload_volume: Distribution = Distribution.constant(0.0)  #: m^3 displaced by the payload
    thruster_failure_probability: float = 0.0  #: each thruster fails independently with this probability
    thruster_failure_time: Distribution = Distribution.constant(0.0)  #: s, when a failing thruster stops
    compile: bool = False  #: compile each sample's plant to C (pays off only for long samples)


# quantity -> (unit, lowest allowed, highest allowed, open interval?)
_RANGES = {
    "current_speed": ("m/s", 0.0, math.inf, False),
    "current_direction": ("rad", -math.inf, math.inf, False),
    "added_mass_scale": ("", 0.0, 2.0, True),
    "damping_scale": ("", 0.0, 2.0, True),
    "mass_scale": ("", 0.0, 2.0, True),
    "payload_mass": ("kg", 0.0, math.inf, False),
    "payload_volume": ("m^3", 0.0, math.inf, False),
    "thruster_failure_time": ("s", 0.0, math.inf, False),
}


def _check_range(t: Table, key: str, lo: float, hi: float) -> None:
    _, rmin, rmax, open_ = _RANGES[key]
    inside = (rmin < lo and hi < rmax) if open_ else (rmin <= lo and hi <= rmax)
    if not inside:
        interval = f"({rmin:g}, {rmax:g})" if open_ else f"[{rmin:g}, {rmax:g}]"
        what = f"value {lo:g}" if lo == hi else f"range [{lo:g}, {hi:g}]"
        hint = " (a normal distribution here needs low and high)" if math.isinf(lo) or math.isinf(hi) else ""
        t.fail(key, f"{what} is outside the allowed {interval}{hint}")


def _distribution(t: Table, key: str, default: Distribution) -> Distribution:
    """A constant (a number) or a distribution table; absent: ``default``."""
    raw = t.get(key, None)
    if raw is None:
        d = default
    elif isinstance(raw, dict):
        dt = t.table(key)
        kind = dt.choice("distribution", DISTRIBUTIONS)
        if kind == "uniform":
            lo, hi = dt.number("low"), dt.number("high")
            if not lo < hi:
                dt.fail("high", f"must be above low ({lo:g}), got {hi:g}")
            d = Distribution("uniform", lo, hi)
        else:
            from scipy.special import ndtr

            mean, std = dt.number("mean"), dt.number("std", positive=True)
            lo, hi = dt.number("low", -math.inf), dt.number("high", math.inf)
            if not lo < hi:
                dt.fail("high", f"must be above low ({lo:g}), got {hi:g}")
            if ndtr((hi - mean) / std) - ndtr((lo - mean) / std) < _MIN_TRUNCATED_MASS:
                dt.fail("", f"[low, high] = [{lo:g}, {hi:g}] holds almost none of normal({mean:g}, {std:g})")
            d = Distribution("normal", lo, hi, mean, std)
        dt.finish()
    else:
        d = Distribution.constant(t.number(key))
    _check_range(t, key, d.low, d.high)
    return d


def parse_sweep(t: Table, scenario: Scenario) -> SweepSettings:
    """Read ``[sweep]``; constants default to the scenario's values (horizontal current speed
    and heading, ``1 + added_mass_error``, ``1 + damping_error``, ``1 + mass_error``, its payload,
    its duration)."""
    d = partial(field_default, SweepSettings)
    cur = np.asarray(scenario.current, float)
    pl = scenario.payload or Payload()
    const = Distribution.constant
    kw: dict[str, Any] = {}
    kw["samples"] = t.integer("samples", d("samples"), lo=1, hi=10**7)
    kw["seed"] = t.integer("seed", d("seed"), lo=0, hi=2**63 - 1)
    kw["duration"] = t.number("duration", scenario.duration, positive=True)
    kw["current_speed"] = _distribution(t, "current_speed", const(float(np.hypot(cur[0], cur[1]))))
    kw["current_direction"] = _distribution(t, "current_direction", const(float(np.arctan2(cur[1], cur[0]))))
    kw["added_mass_scale"] = _distribution(t, "added_mass_scale", const(1.0 + scenario.added_mass_error))
    kw["damping_scale"] = _distribution(t, "damping_scale", const(1.0 + scenario.damping_error))
    kw["mass_scale"] = _distribution(t, "mass_scale", const(1.0 + scenario.mass_error))
    kw["payload_mass"] = _distribution(t, "payload_mass", const(pl.mass))
    kw["payload_volume"] = _distribution(t, "payload_volume", const(pl.volume))
    p = t.number("thruster_failure_probability", d("thruster_failure_probability"))
    if not 0.0 <= p <= 1.0:
        t.fail("thruster_failure_probability", f"must be a probability in [0, 1], got {p:g}")
    kw["thruster_failure_probability"] = p
    kw["thruster_failure_time"] = _distribution(t, "thruster_failure_time", d("thruster_failure_time"))
    kw["compile"] = t.boolean("compile", d("compile"))
    t.finish()
    return SweepSettings(**kw)


def draw_sample(settings: SweepSettings, seed: int, index: int, n_thrusters: int) -> dict:
    """The inputs of sample ``index`` (plain data): its simulation seed (vortex phases) and
    duration, the horizontal current, the plant's scale factors, the payload and the failing thrusters with
    their failure times.  Depends on ``(seed, index)`` and the settings only."""
    rng = np.random.default_rng([seed, index])
    sim_seed = int(rng.integers(0, 2**63 - 1))
    u = rng.random(6 + 2 * n_thrusters).tolist()  # fixed count: the stream layout never depends on the values
    # drawn after the numbers above (it came later): earlier campaigns' other inputs stay the same
    u_mass = float(rng.random())
    s = settings
    fails, times = [], []
    for k in range(n_thrusters):
        if u[6 + 2 * k] < s.thruster_failure_probability:
            fails.append(k)
            times.append(s.thruster_failure_time.draw(u[7 + 2 * k]))
    return {
        "index": int(index),
        "seed": sim_seed,
        "duration_s": s.duration,
        "current_speed_m_s": s.current_speed.draw(u[0]),
        "current_direction_rad": s.current_direction.draw(u[1]),
        "added_mass_scale": s.added_mass_scale.draw(u[2]),
        "damping_scale": s.damping_scale.draw(u[3]),
        "mass_scale": s.mass_scale.draw(u_mass),
        "payload_mass_kg": s.payload_mass.draw(u[4]),
        "payload_volume_m3": s.payload_volume.draw(u[5]),
        "failed_thrusters": fails,
        "failure_times_s": times,
    }
