"""MavlinkCodec.encode_values: the same frame bytes as encoding the message object, signed or not."""

from __future__ import annotations

import random

import pytest

from mecflight.bridge.codec import MavlinkCodec, mavlink


def _values(rng: random.Random) -> tuple:
    floats = [rng.choice([0.0, -0.0, rng.uniform(-500, 500), rng.uniform(-1e-3, 1e-3)]) for _ in range(11)]
    return (rng.randrange(0, 2**32), rng.randrange(1, 255), rng.randrange(0, 255), mavlink.MAV_FRAME_LOCAL_NED,
            rng.randrange(0, 2**16), *floats)


def test_setpoint_frames_are_byte_identical():
    rng = random.Random(3)
    a, b = MavlinkCodec(), MavlinkCodec()
    cls = mavlink.MAVLink_set_position_target_local_ned_message
    for _ in range(500):
        values = _values(rng)
        assert a.encode_values(cls, values) == b.encode(cls(*values))
    assert a.mav.seq == b.mav.seq
    zeros = (0, 0, 0, 0, 0) + (0.0,) * 11  # an all-zero payload keeps one byte, as pymavlink does
    assert a.encode_values(cls, zeros) == b.encode(cls(*zeros))


def test_signed_link_frames_decode_on_the_vehicle_side():
    key = bytes(range(32))
    tx, rx = MavlinkCodec(signing_key=key), MavlinkCodec(sysid=1, compid=1, signing_key=key)
    cls = mavlink.MAVLink_set_position_target_local_ned_message
    values = _values(random.Random(1))
    msgs = rx.decode(tx.encode_values(cls, values))
    assert len(msgs) == 1 and msgs[0].get_type() == "SET_POSITION_TARGET_LOCAL_NED" and msgs[0].time_boot_ms == values[0]


def test_array_messages_are_refused():
    with pytest.raises(ValueError, match="array"):
        MavlinkCodec().encode_values(mavlink.MAVLink_battery_status_message, (0,) * 10)
