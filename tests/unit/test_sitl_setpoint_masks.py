"""``model.make_setpoint``: the unrolled checks of a setpoint that uses every axis (the bridge's pos+vel+acc
stream) give what the per-vector checks (``model._pick``) give, on finite, out-of-range, NaN and infinite
fields of each vector, with and without yaw."""

from __future__ import annotations

import math
import random

from sitl import model

_BOUNDS = {1: 1.0e6, 8: 500.0, 64: 200.0}


def _by_pick(t_s, mask, pos, vel, acc, yaw, yaw_rate):
    """The setpoint as the per-vector path makes it (``_pick`` on each vector, then yaw and yaw rate)."""
    picked = [model._pick(vec, mask, bit, bound) for vec, (bit, bound) in zip((pos, vel, acc), _BOUNDS.items())]
    for got, what in zip(picked, ("position", "velocity", "acceleration")):
        if got is None:
            return None, what
    yaw_v = None if mask & 1024 else (yaw if math.isfinite(yaw) and abs(yaw) <= 100.0 else "bad")
    rate_v = None if mask & 2048 else (yaw_rate if math.isfinite(yaw_rate) and abs(yaw_rate) <= 100.0 else "bad")
    if yaw_v == "bad" or rate_v == "bad":
        return None, "yaw"
    return model.Setpoint(t_s, *picked, yaw_v, rate_v), ""


def _value(rng, bound):
    return rng.choice([0.0, -0.0, rng.uniform(-bound, bound), bound, -bound, bound * 1.0000001, math.nan,
                       math.inf, -math.inf])


def test_every_axis_used_matches_the_per_vector_checks():
    rng = random.Random(5)
    kinds = {"": 0, "position": 0, "velocity": 0, "acceleration": 0, "yaw": 0}
    for _ in range(4000):
        mask = rng.choice([0, 1024, 2048, 1024 | 2048])
        vecs = [tuple(_value(rng, b) if rng.random() < 0.15 else rng.uniform(-b, b) for _ in range(3))
                for b in _BOUNDS.values()]
        yaw, rate = (rng.choice([0.3, math.nan, 101.0]) for _ in range(2))
        got, why = model.make_setpoint(2.5, mask, *vecs, yaw, rate)
        want, want_why = _by_pick(2.5, mask, *vecs, yaw, rate)
        assert got == want, (mask, vecs, yaw, rate)
        assert want_why in why
        kinds[want_why] += 1
    assert min(kinds.values()) > 50  # each outcome reached
