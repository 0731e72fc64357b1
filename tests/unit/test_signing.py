"""MAVLink 2 signing in the bridge's codec: signs what it sends, believes only signed frames, key files checked.

The far end is the SITL's own codec (a second, independent implementation of
the signature), so both directions are checked against something that is not
the code under test.
"""

import random

import pytest
from pymavlink.dialects.v20 import common as mavlink

from planner.errors import InputError

from mecflight.bridge.codec import MavlinkCodec, read_signing_key, signing_timestamp
from mecflight.bridge.udp import _UdpPipe
from mecflight.cli import main
from sitl.codec import DropCounters, Encoder, FrameParser

KEY = bytes(range(1, 33))


def _heartbeat():
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 3, 3)


def _arm():
    return mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)


def test_bridge_frames_pass_the_sitl_check_and_unsigned_ones_do_not():
    drops = DropCounters()
    vehicle = FrameParser(drops, KEY)
    signed = MavlinkCodec(signing_key=KEY, link_id=7)
    msgs = vehicle.parse(signed.encode(_arm()) + signed.encode(_arm()))
    assert [m.get_type() for m in msgs] == ["COMMAND_LONG", "COMMAND_LONG"] and drops.total() == 0
    assert vehicle.parse(MavlinkCodec().encode(_arm())) == [] and drops.unsigned == 1
    assert vehicle.parse(MavlinkCodec(signing_key=bytes(31) + b"\x01").encode(_arm())) == [] and drops.bad_signature == 1


def test_only_signed_vehicle_frames_are_believed():
    bridge = MavlinkCodec(signing_key=KEY)
    vehicle = Encoder(1, 1, KEY, 0)
    frame = vehicle.pack(_heartbeat())
    assert [m.get_type() for m in bridge.decode(frame)] == ["HEARTBEAT"]
    assert bridge.decode(frame) == []  # the same frame again is a replay
    rogue = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    assert bridge.decode(bytes(_heartbeat().pack(rogue))) == []  # unsigned: not even a HEARTBEAT
    wrong = Encoder(1, 1, bytes(32), 0)
    assert bridge.decode(wrong.pack(_heartbeat())) == []
    d = bridge.signing_drops
    assert (d.accepted, d.replayed, d.unsigned, d.bad_signature) == (1, 1, 1, 1) and d.refused() == 3
    assert [m.get_type() for m in bridge.decode(vehicle.pack(_heartbeat()))] == ["HEARTBEAT"]


def test_a_forged_future_timestamp_cannot_lock_the_vehicle_out():
    bridge = MavlinkCodec(signing_key=KEY)
    vehicle = Encoder(1, 1, KEY, 0)
    assert bridge.decode(vehicle.pack(_heartbeat()))
    forger = Encoder(1, 1, bytes(32), 0)  # same stream (link 0, sysid 1, compid 1), wrong key, far future
    forger.mav.signing.timestamp = signing_timestamp() + 10**12
    forged = bytearray(forger.mav.signing.timestamp.to_bytes(6, "little"))
    frame = bytearray(_heartbeat().pack(forger.mav))
    frame[-12:-6] = forged
    assert bridge.decode(bytes(frame)) == [] and bridge.signing_drops.bad_signature == 1
    assert bridge.decode(vehicle.pack(_heartbeat()))  # the real vehicle's next frame still gets in


def test_a_stale_new_stream_is_refused():
    bridge = MavlinkCodec(signing_key=KEY)
    old = Encoder(1, 1, KEY, 0)
    old.mav.signing.timestamp = signing_timestamp() - 2 * 60 * 100_000
    old.mav.signing.sign_outgoing = True
    frame = bytes(_heartbeat().pack(old.mav))  # packed directly: Encoder.pack would refresh the timestamp
    assert bridge.decode(frame) == [] and bridge.signing_drops.replayed == 1


def test_outgoing_timestamps_increase_and_follow_the_wall_clock():
    codec = MavlinkCodec(signing_key=KEY)
    stamps = [int.from_bytes(codec.encode(_heartbeat())[-12:-6], "little") for _ in range(50)]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert abs(stamps[0] - signing_timestamp()) < 100_000  # within a second of now


def test_garbage_and_truncated_frames_never_swallow_the_next_datagram():
    for key in (None, KEY):
        bridge = MavlinkCodec(signing_key=key)
        vehicle = Encoder(1, 1, key, 0)
        good = vehicle.pack(_heartbeat())
        assert bridge.decode(good[:-5]) == []  # truncated: its tail would otherwise be waited for
        bridge.decode(random.Random(1).randbytes(300))  # seeded noise (ends mid-"frame")
        assert bridge.decode(b"\xfd\xff" + bytes(10)) == []
        assert bridge.decode(b"\xfd\x02\x00\x00\x05\x01\x01\x39\x30\x00\xaa\xbb\x00\x00") == []  # msgid 12345: no CRC
        assert [m.get_type() for m in bridge.decode(vehicle.pack(_heartbeat()))] == ["HEARTBEAT"]
        assert bridge.bad_data >= 2


def test_garbage_does_not_redirect_a_udpin_pipe():
    seen = []
    pipe = _UdpPipe(lambda data: seen.append(data) or data == b"good", None)
    pipe.datagram_received(b"good", ("127.0.0.1", 1000))
    pipe.datagram_received(b"junk", ("127.0.0.1", 2000))
    assert pipe.peer == ("127.0.0.1", 1000) and len(seen) == 2
    legacy = _UdpPipe(lambda data: None, None)  # a callback that returns nothing keeps the old behaviour
    legacy.datagram_received(b"x", ("127.0.0.1", 3000))
    assert legacy.peer == ("127.0.0.1", 3000)


def test_codec_refuses_a_bad_key():
    with pytest.raises(ValueError):
        MavlinkCodec(signing_key=b"short")


@pytest.mark.parametrize("text, problem", [
    (None, "no such file"),
    ("zz" * 32, "not hexadecimal"),
    ("ab" * 31, "expected 64 hex characters (32 bytes), got 62"),
    ("00" * 32, "all zeros"),
])
def test_bad_key_file_is_one_clean_line(tmp_path, text, problem):
    path = tmp_path / "key.hex"
    if text is not None:
        path.write_text(text + "\n")
    with pytest.raises(InputError) as exc:
        read_signing_key(path)
    assert str(exc.value).startswith(f"{path}: signing key: {problem}")


def test_key_file_reads_64_hex_characters_with_whitespace(tmp_path):
    path = tmp_path / "key.hex"
    path.write_text(KEY.hex()[:32] + "\n  " + KEY.hex()[32:].upper() + "\n")
    assert read_signing_key(path) == KEY


def _last_err_line(capsys) -> str:
    return capsys.readouterr().err.strip().splitlines()[-1]


def test_fly_cli_bad_key_file_exits_2(tmp_path, capsys):
    bad = tmp_path / "key.hex"
    bad.write_text("not a key")
    assert main(["fly", "--signing-key-file", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert _last_err_line(capsys).startswith(f"{bad}: signing key: ")
    assert not (tmp_path / "o").exists()


def test_fly_cli_mavsdk_cannot_sign(tmp_path, capsys):
    key = tmp_path / "key.hex"
    key.write_text(KEY.hex())
    assert main(["fly", "--backend", "mavsdk", "--signing-key-file", str(key), "--out", str(tmp_path / "o")]) == 2
    assert _last_err_line(capsys).startswith("--backend: mavsdk: MAVSDK cannot sign MAVLink 2 messages")
