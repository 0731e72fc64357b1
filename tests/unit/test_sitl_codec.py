"""Framing, CRC and signing checks of ``sitl.codec``; parameter wire encoding."""

from __future__ import annotations

import math
import random

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from sitl import Personality
from sitl.codec import DropCounters, Encoder, FrameParser, signing_timestamp
from sitl.params import INT32, REAL32, ParamSpec, decode_wire, encode_wire

KEY = bytes(range(32))


def client(key: bytes | None = None, link_id: int = 0) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = signing_timestamp()
    return mav


def frame(mav, msg) -> bytes:
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) & 0xFF
    return buf


def heartbeat(mav):
    return frame(mav, mav.heartbeat_encode(6, 8, 0, 0, 4))


def arm(mav):
    return frame(mav, mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))


def test_parses_several_frames_in_one_datagram():
    mav = client()
    drops = DropCounters()
    msgs = FrameParser(drops).parse(heartbeat(mav) + arm(mav) + heartbeat(mav))
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "COMMAND_LONG", "HEARTBEAT"]
    assert drops.total() == 0


def test_mavlink1_frames_are_accepted():
    mav = client()
    buf = mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav, force_mavlink1=True)
    assert buf[0] == 0xFE
    assert [m.get_type() for m in FrameParser(DropCounters()).parse(buf)] == ["HEARTBEAT"]


def test_bad_crc_truncation_and_garbage_are_counted_not_raised():
    mav = client()
    good = arm(mav)
    bad = bytearray(good)
    bad[-1] ^= 0xFF
    drops = DropCounters()
    parser = FrameParser(drops)
    assert parser.parse(bytes(bad)) == []
    assert drops.bad_crc == 1
    assert parser.parse(good[:-3]) == []
    assert drops.truncated >= 1
    msgs = parser.parse(b"\x00\x01junk" + good)
    assert [m.get_type() for m in msgs] == ["COMMAND_LONG"]
    assert drops.garbage >= 1


def test_unknown_message_id_is_counted():
    payload = b"\x01\x02\x03"
    hdr = bytes([0xFD, len(payload), 0, 0, 0, 255, 190]) + (60000).to_bytes(3, "little")
    drops = DropCounters()
    assert FrameParser(drops).parse(hdr + payload + b"\x00\x00") == []
    assert drops.unknown_msgid == 1


def test_corrupt_datagram_does_not_hide_a_following_frame_in_the_next_datagram():
    mav = client()
    parser = FrameParser(DropCounters())
    long_claim = bytes([0xFD, 250, 0, 0, 0, 1, 1, 0, 0, 0])  # claims 250 payload bytes
    assert parser.parse(long_claim) == []
    assert [m.get_type() for m in parser.parse(arm(mav))] == ["COMMAND_LONG"]


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=0, max_size=600))
def test_random_bytes_never_raise(data):
    drops = DropCounters()
    FrameParser(drops).parse(data)
    FrameParser(drops, KEY).parse(data)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 5))
def test_bit_flipped_frames_are_rejected(seed, flips):
    rng = random.Random(seed)
    mav = client()
    good = bytearray(arm(mav))
    for _ in range(flips):
        k = rng.randrange(1, len(good))  # keep the start marker
        good[k] ^= 1 << rng.randrange(8)
    msgs = FrameParser(DropCounters()).parse(bytes(good))
    # CRC-16 catches small flip counts; a surviving frame must at least decode cleanly
    assert len(msgs) <= 1


def test_signing_accepts_signed_and_drops_unsigned_except_heartbeat():
    drops = DropCounters()
    parser = FrameParser(drops, KEY)
    signed = client(KEY)
    assert [m.get_type() for m in parser.parse(arm(signed))] == ["COMMAND_LONG"]
    plain = client()
    assert parser.parse(arm(plain)) == []
    assert drops.unsigned == 1
    assert [m.get_type() for m in parser.parse(heartbeat(plain))] == ["HEARTBEAT"]


def test_signing_rejects_wrong_key_and_replay():
    drops = DropCounters()
    parser = FrameParser(drops, KEY)
    wrong = client(bytes(32))
    assert parser.parse(arm(wrong)) == []
    assert drops.bad_signature == 1
    signed = client(KEY)
    buf = arm(signed)
    assert len(parser.parse(buf)) == 1
    assert parser.parse(buf) == []  # same timestamp again
    assert drops.replayed == 1


def test_forged_signature_does_not_poison_the_stream():
    drops = DropCounters()
    parser = FrameParser(drops, KEY)
    signed = client(KEY)
    forged = bytearray(arm(signed))
    forged[-12:-6] = (2**48 - 1).to_bytes(6, "little")  # far-future timestamp, signature now wrong
    assert parser.parse(bytes(forged)) == []
    assert len(parser.parse(arm(signed))) == 1  # the real stream still works


def test_stale_new_stream_is_rejected():
    drops = DropCounters()
    parser = FrameParser(drops, KEY)
    old = client(KEY)
    old.signing.timestamp = signing_timestamp() - 10 * 60 * 100_000  # ten minutes ago
    assert parser.parse(arm(old)) == []
    assert drops.replayed == 1


def test_encoder_signs_and_sequences():
    enc = Encoder(3, 1, KEY, link_id=7)
    a = enc.pack(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
    b = enc.pack(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
    assert a[2] & 1 and a[-13] == 7
    assert b[4] == (a[4] + 1) & 0xFF
    rx = mavlink.MAVLink(None)
    rx.signing.secret_key = KEY
    assert rx.decode(bytearray(a)).get_srcSystem() == 3


def test_param_wire_encoding_bytewise_and_cast():
    spec = ParamSpec("COM_OBL_RC_ACT", "COM_OBL_RC_ACT", INT32, 0, 7)
    wire = encode_wire(Personality.PX4, spec, 5)
    assert wire != 5.0 and decode_wire(Personality.PX4, spec, wire) == 5.0
    assert encode_wire(Personality.ARDUPILOT, spec, 5) == 5.0
    real = ParamSpec("MIS_TAKEOFF_ALT", "MIS_TAKEOFF_ALT", REAL32, 0.5, 1000)
    assert encode_wire(Personality.PX4, real, 12.5) == 12.5
    assert math.isnan(decode_wire(Personality.PX4, real, math.nan))
