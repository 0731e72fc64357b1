"""Follower.steady: the follow loop's one-look step does exactly what Follower.step does, or nothing."""

from __future__ import annotations

import math
import random

from mecflight.bridge.common import Timeouts
from mecflight.bridge.follow import Follower, Heard, Verdict


def _state(f: Follower) -> dict:
    return {k: v for k, v in vars(f).items()}


def test_steady_matches_step_on_random_histories():
    rng = random.Random(7)
    timeouts = Timeouts(link_loss_s=3.0, give_up_s=10.0)
    took_fast = took_slow = 0
    for trial in range(300):
        fast, slow = Follower(timeouts, 0.0), Follower(timeouts, 0.0)
        last_msg = last_hb = 0.0
        silences: list[tuple[float, float]] = []
        for i in range(1, 80):
            now = i * 0.5
            if rng.random() < 0.8:  # the vehicle spoke (sometimes after a long silence)
                if now - last_msg > 0.5:
                    silences.append((last_msg, now))
                last_msg = now
                if rng.random() < 0.5:
                    last_hb = now
            elif rng.random() < 0.1:
                last_msg, last_hb = -math.inf, -math.inf if rng.random() < 0.5 else last_hb
            offboard = rng.random() < 0.85
            resuming = rng.random() < 0.1
            mode = "OFFBOARD" if offboard else rng.choice(["AUTO.LOITER", "POSCTL", "AUTO.LAND"])
            heard = Heard(last_msg, last_hb, offboard, mode, tuple(silences), (), resuming)
            if fast.steady(now, last_msg, last_hb, offboard, resuming):
                took_fast += 1
                step = slow.step(now, heard)
                assert step.verdict is Verdict.FOLLOW and not step.events and not step.resume, (trial, i)
            else:
                took_slow += 1
                a, b = fast.step(now, heard), slow.step(now, heard)
                assert (a.verdict, a.events, a.resume) == (b.verdict, b.events, b.resume), (trial, i)
                if a.verdict is not Verdict.FOLLOW:
                    break
            assert _state(fast) == _state(slow) or _nan_equal(_state(fast), _state(slow)), (trial, i)
    assert took_fast > 1000 and took_slow > 200  # both paths exercised


def _nan_equal(a: dict, b: dict) -> bool:
    return repr(a) == repr(b)  # LinkWatch fields may be NaN, which is not == itself
