"""A vehicle that survived hostile input stays discoverable by every client: two MAVSDK instances, one process.

Before, a fuzzed SET_MESSAGE_INTERVAL(HEARTBEAT, 1e38 µs) was accepted: the API link
then sent its HEARTBEAT once every 1e32 s, and MAVSDK, which takes a system for an
autopilot only on a HEARTBEAT from its component 1, never found vehicle 0 again
(its other streams kept flowing). A NAV_RETURN_TO_LAUNCH on the ground also put the
parked vehicle into AUTO.RTL.
"""

from __future__ import annotations

import asyncio
import math
import random

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl import Fleet, Mode, default_configs
from sitl.model import Result
from tests.integration.test_sitl_fuzz import mutate
from tests.integration.test_sitl_mavsdk import fly_mission

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]

SPEEDUP = 4.0
N_HOSTILE_UDP = 4000
HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
NAN, INF = math.nan, math.inf
# ARM, TAKEOFF, LAND, RTL, DO_SET_MODE, SET_MESSAGE_INTERVAL, REQUEST_MESSAGE, capabilities, GET_MESSAGE_INTERVAL
COMMANDS = (400, 22, 21, 20, 176, 511, 512, 520, 510)
PARAMS = ([NAN] * 7, [INF] * 7, [-INF] * 7, [-INF, NAN, 1e38, -1e38, 0, 0, 0], [1e38] * 7, [-1e38] * 7,
          [0, 1e38, 0, 0, 0, 0, 0], [0, -1, 0, 0, 0, 0, 0], [0, NAN, 0, 0, 0, 0, 0], [0, 5e6, 0, 0, 0, 0, 0],
          [NAN, 1e38, NAN, NAN, NAN, NAN, 1e38], [1, 4, 5, 0, 0, 0, 0], [-1.0] * 7)


def hostile_datagrams(seed: int = 28) -> list[bytes]:
    """Garbage, hostile COMMAND_LONG/COMMAND_INTs, weird setpoints, and mutations of them."""
    rng = random.Random(seed)
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    msgs = []
    for cmd in COMMANDS:
        for p in PARAMS:
            if cmd == 400 and p[0] == 1:
                continue  # a well-formed ARM is not hostile: the vehicle rightly obeys it
            msgs.append(mav.command_long_encode(1, 1, cmd, 0, *p))
            msgs.append(mav.command_int_encode(1, 1, 6, cmd, 0, 0, *p[:4], 2**31 - 1, -2**31, p[6]))
    for frame in (1, 7, 8):
        for mask in (0, 0xFFFF, 512, 3576):
            msgs.append(mav.set_position_target_local_ned_encode(0, 1, 1, frame, mask, NAN, INF, -INF, 1e38, NAN,
                                                                 0, 0, 0, 0, NAN, INF))
    msgs.append(mav.set_mode_encode(1, 1, 0xFFFFFFFF))
    msgs.append(mav.set_mode_encode(1, 1, (5 << 24) | (4 << 16)))  # SET_MODE AUTO.RTL
    frames = []
    for msg in msgs:
        frames.append(msg.pack(mav))
        mav.seq = (mav.seq + 1) & 0xFF
    grams = list(frames)
    while len(grams) < N_HOSTILE_UDP:
        kind = rng.random()
        if kind < 0.2:
            grams.append(bytes(rng.randrange(256) for _ in range(rng.randint(1, 280))))
        elif kind < 0.5:
            grams.append(mutate(rng, rng.choice(frames)))
        else:
            grams.append(rng.choice(frames))
    rng.shuffle(grams)
    return grams


async def test_hostile_commands_cannot_silence_or_move_a_parked_vehicle(port_offset):
    async with Fleet(default_configs(1), speedup=SPEEDUP, port_offset=port_offset) as fleet:
        v = fleet.vehicles[0]
        before = v.api_link.interval_us(HEARTBEAT)
        for params in ((HEARTBEAT, 1e38), (HEARTBEAT, -1), (HEARTBEAT, 5e6), (HEARTBEAT, 0)):
            assert v.command(511, *params).result is Result.DENIED, params
        assert v.command(511, mavlink.MAVLINK_MSG_ID_ATTITUDE, 1e38).result is Result.DENIED
        assert v.command(511, mavlink.MAVLINK_MSG_ID_ATTITUDE, 3.6e9).result is Result.ACCEPTED  # once an hour
        assert v.command(20).result is Result.DENIED and v.command(21).result is Result.DENIED
        assert v.command(176, 1, 4, 5).result is Result.DENIED  # DO_SET_MODE AUTO.RTL
        assert v.api_link.interval_us(HEARTBEAT) == before and v.state.mode is Mode.HOLD


async def test_two_mavsdk_instances_fly_both_vehicles_after_one_was_fuzzed(port_offset, mav_client, mavsdk_autopilot):
    async with Fleet(default_configs(2), speedup=SPEEDUP, port_offset=port_offset) as fleet:
        v0, v1 = fleet.vehicles
        start = v0.state
        api = ("127.0.0.1", 14580 + port_offset)
        # from MAVSDK's own port (before it listens there) and from a stranger's
        senders = [await mav_client(14540 + port_offset), await mav_client(14540 + port_offset + 37)]
        for k, data in enumerate(hostile_datagrams()):
            senders[k % 2].send_raw(data, to=api)
            if k % 10 == 9:
                # paced, so loopback buffers do not drop them: the vehicle reads one datagram per loop turn, and on
                # a slow or loaded machine 40 per 2 ms outran it (1000 frames were never reached)
                await asyncio.sleep(0.002)
        await senders[0].until(lambda: v0.api_link.frames_received >= 1000, timeout=20)
        await asyncio.sleep(0.3)
        for sender in senders:
            sender.close()
        await asyncio.sleep(0.1)

        drops = v0.drops
        assert drops.internal_error == 0 and drops.command_denied > 200, drops
        s = v0.state
        assert not s.armed and s.landed and s.mode is start.mode and s.pos_ned_m == start.pos_ned_m
        assert v0.api_link.interval_us(HEARTBEAT) == v1.api_link.interval_us(HEARTBEAT) == 1_000_000

        # one MAVSDK instance per vehicle, in this process, as a fleet ground station runs them
        a = await mavsdk_autopilot(14540 + port_offset, timeout_s=15)
        b = await mavsdk_autopilot(14541 + port_offset, timeout_s=15)
        assert [await a.system.get_system_id(), await b.system.get_system_id()] == [1, 2]
        await asyncio.gather(fly_mission(a, v0, 15.0), fly_mission(b, v1, -15.0))
        assert v0.drops.internal_error == 0 and v1.drops.internal_error == 0
