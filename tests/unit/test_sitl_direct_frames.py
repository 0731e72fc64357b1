"""``sitl.telemetry.direct``: the streamed messages framed in one call, byte for byte the builder's frame.

A vehicle's LOCAL_POSITION_NED, ATTITUDE and GLOBAL_POSITION_INT skip their builder and the encoder on an
unsigned link, the other Fields builders the encoder (GPS_RAW_INT in weather, which draws a fix, excepted);
the frame must be the one the builder's ``Fields`` pack to (``sitl.codec.Encoder``), at states
that reach every branch of the values (negative and large velocities, saturated int16, wrapped time, a
payload with trailing zeros trimmed), with the encoder's sequence number advanced as by ``pack``.
"""

from __future__ import annotations

import math
import random

import pytest

from sitl import VehicleConfig
from sitl.codec import Encoder
from sitl.sensors import GpsConfig
from sitl.state import Estimate
from sitl.telemetry import direct
from sitl.vehicle import Vehicle


def _states(v, rng):
    base = v.state
    yield base  # at rest: zeros to trim
    for _ in range(40):
        d = {"t_s": rng.choice([0.0, 12.5, rng.uniform(0, 5e6)]),
             "pos_ned_m": tuple(rng.uniform(-3e3, 3e3) for _ in range(3)),
             "vel_ned_m_s": tuple(rng.choice([0.0, rng.uniform(-400, 400), rng.uniform(-30, 30)]) for _ in range(3)),
             "acc_ned_m_s2": tuple(rng.uniform(-9, 9) for _ in range(3)),
             "yaw_rad": rng.uniform(-math.pi, math.pi), "yaw_rate_rad_s": rng.uniform(-1.6, 1.6)}
        new = object.__new__(type(base))
        object.__setattr__(new, "__dict__", {**base.__dict__, **d})
        yield new


@pytest.mark.parametrize("weather", [False, True])
def test_direct_frames_equal_the_builders_packed(weather):
    config = VehicleConfig(instance=4, gps=GpsConfig(noise_m=0.5) if weather else None)
    v = Vehicle(config, lambda: 3.0)
    v.make_links("127.0.0.1", 0)
    frames = direct(v)
    assert len(frames) == (8 if weather else 9)
    rng = random.Random(23)
    seen = 0
    for s in _states(v, rng):
        v.state = s
        v.seen = s if not weather else Estimate(tuple(x + 0.3 for x in s.pos_ned_m),
                                                tuple(x - 0.1 for x in s.vel_ned_m_s))
        for msgid, frame in frames.items():
            ours, theirs = Encoder(v.sysid, 1), Encoder(v.sysid, 1)
            ours.mav.seq = theirs.mav.seq = rng.randint(0, 255)
            want = theirs.pack(v._builders[msgid](v.api_link))
            assert frame(ours.mav) == want, msgid
            assert ours.mav.seq == theirs.mav.seq
            seen += 1
    assert seen == 41 * len(frames)


def test_a_signed_link_packs_through_the_builders():
    """Signing: the encoder is not plain, so emit_due takes the builders and pymavlink's signature."""
    assert Encoder(1, 1).plain and not Encoder(1, 1, bytes(range(1, 33)), 0).plain
