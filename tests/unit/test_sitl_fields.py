"""Telemetry as ``Fields`` (class, constructor arguments) packs to pymavlink's bytes, signed or not.

``sitl.wire.FrameCodec.framer`` builds the frame of ``cls(*args)`` without the message object; the vehicle's
telemetry builders return ``Fields``, and ``sitl.codec.Encoder`` packs those. Held against pymavlink on every
message class without a char field of both dialects, and on every builder of a vehicle.
"""

from __future__ import annotations

import random

import pytest
from pymavlink.dialects.v20 import common

from sitl import VehicleConfig
from sitl.codec import Encoder
from sitl.environment import Environment
from sitl.sensors import GpsConfig
from sitl.vehicle import Vehicle
from sitl.wire import FrameCodec
from tests.unit.test_frame_codec import DIALECTS, random_message


def _args(msg) -> tuple:
    return tuple(getattr(msg, name) for name in type(msg).fieldnames)


@pytest.mark.parametrize("dialect", sorted(DIALECTS))
def test_framer_matches_pymavlink_on_every_message_without_text(dialect):
    mod = DIALECTS[dialect]
    codec = FrameCodec(mod)
    rng = random.Random(22)
    mav = mod.MAVLink(None, srcSystem=9, srcComponent=1)
    checked = 0
    for cls in mod.mavlink_map.values():
        if "char" in cls.fieldtypes:
            with pytest.raises(ValueError, match="char field"):
                codec.framer(cls)
            continue
        for _ in range(3):
            msg = random_message(cls, rng)
            mav.seq = rng.randint(0, 255)
            assert codec.framer(cls)(mav.seq, 9, 1, *_args(msg)) == bytes(msg.pack(mav)), cls.msgname
        checked += 1
    assert checked > 150  # nearly every message: the test is not vacuous


def test_framer_fills_the_constructor_defaults():
    """Extension fields left out take the constructor's defaults, as ``cls(*args)`` does."""
    codec = FrameCodec(common)
    mav = common.MAVLink(None, srcSystem=2, srcComponent=1)
    args = (10, 3, 1, 2, 3, 4, 5, 6, 7, 8)  # GPS_RAW_INT without alt_ellipsoid … yaw
    msg = common.MAVLink_gps_raw_int_message(*args)
    assert codec.framer(type(msg))(0, 2, 1, *args) == bytes(msg.pack(mav))


def _vehicle(weather: bool) -> Vehicle:
    config = VehicleConfig(instance=3, gps=GpsConfig(noise_m=0.5) if weather else None)
    v = Vehicle(config, lambda: 12.5)
    v.make_links("127.0.0.1", 0)
    v.set_geo(47.1, 8.2, 500.0)
    return v


@pytest.mark.parametrize("weather", [False, True])
@pytest.mark.parametrize("key", [None, bytes(range(1, 33))])
def test_every_builder_packs_as_its_message(weather, key):
    """Each telemetry builder's frame equals pymavlink's of the message made from its fields (the signed
    frames with pymavlink's own signature, checked by a receiving pymavlink)."""
    v = _vehicle(weather)
    assert isinstance(v.env, Environment) == weather
    link = v.api_link
    rx = common.MAVLink(None)
    if key is not None:
        rx.signing.secret_key = key
    fields_seen = 0
    for msgid, builder in v._builders.items():
        out = builder(link)
        msg = out[0](*out[1]) if type(out) is tuple else out
        fields_seen += type(out) is tuple
        ours, theirs = Encoder(v.sysid, 1, key, 0), Encoder(v.sysid, 1, key, 0)
        ours.mav.seq = theirs.mav.seq = 77
        got = ours.pack(out)
        if key is None:
            assert got == theirs.pack(msg), msg.get_type()
        decoded = rx.decode(bytearray(got))
        assert decoded.get_msgId() == msgid and decoded.get_seq() == 77
        assert decoded.to_dict() == common.MAVLink(None).decode(bytearray(theirs.pack(msg))).to_dict()
        assert (decoded.get_signed() if key is not None else True)
    assert fields_seen >= 11  # the streamed telemetry goes the fast way
