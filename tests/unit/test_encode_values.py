"""MavlinkCodec.encode_values: the same frame bytes as encoding the message object, signed or not."""

from __future__ import annotations

import random

import numpy as np
import pytest

from mecflight.bridge.codec import MavlinkCodec, mavlink, pack_rows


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


def test_payloads_packed_at_once_are_the_frames_of_one_pack_each():
    """pack_rows: a timeline's payloads in one numpy pass make, with encode_payload, encode_values' frames (random
    values, zeros of both signs, tiny floats and an all-zero row among them)."""
    rng = random.Random(5)
    cls = mavlink.MAVLink_set_position_target_local_ned_message
    rows = [_values(rng) for _ in range(300)] + [(0, 0, 0, 0, 0) + (0.0,) * 11]
    columns = tuple(np.array([r[i] for r in rows]) for i in range(len(rows[0])))
    buf, size, lengths = pack_rows(cls, columns)
    a, b = MavlinkCodec(), MavlinkCodec()
    extra = bytes((cls.crc_extra,))
    for k, values in enumerate(rows):
        assert a.encode_payload(cls.id, extra, buf[k * size:k * size + lengths[k]]) == b.encode_values(cls, values)
    scalars = pack_rows(cls, (np.arange(3), 7, 1, 1, 3000) + (np.linspace(-1, 1, 3),) * 11)  # scalars broadcast
    assert scalars[2] == [size] * 3


def test_values_a_frame_cannot_carry_are_refused_when_packed_at_once():
    cls = mavlink.MAVLink_set_position_target_local_ned_message
    with pytest.raises(ValueError, match="float32"):
        pack_rows(cls, (0, 1, 1, 1, 0, np.array([1e39]), *(0.0,) * 10))
    with pytest.raises(ValueError, match="uint8"):
        pack_rows(cls, (0, 256, 1, 1, 0, *(0.0,) * 11))
