"""Signed flights, rogue senders and garbage floods on loopback (issue 9, part B).

The built-in SITL with a signing key flies a short plan driven by the signing
pymavlink backend, on one event loop in this process; a rogue (same loop) or a
flood (subprocess, so it does not share the GIL) runs alongside. The signed and
rogue flights run in virtual time on the in-process network (the rogue too), so
their tracking limits hold on a loaded machine; the floods come from another
process over loopback UDP, in real time. Ports come from the ``port_offset``
allocator. Every wait is bounded.
"""

from __future__ import annotations

import asyncio
import json
import random
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from mecflight.planning import plan as plan_mission
from mecflight.bridge.clock import MissionClock, precise_loop
from mecflight.bridge.flight import Flight, FlightConfig
from mecflight.bridge.pymavlink_backend import PymavlinkBackend
from mecflight.bridge.virtual import VirtualMissionClock, VirtualNetwork, virtual_loop
from mecflight.flying import build_report, sitl_configs
from planner.scenario import Scenario
from sitl import Fleet, ports_of
from sitl.clock import LoopClock

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

KEY = bytes.fromhex("5f1d0c2a9e7b44e6a3c1f0b8d2e6a7c49b1e3f5a7c9d0e2f4a6b8c0d1e3f5a7b")
SPEEDUP = 10.0  # x20 lets the in-process SITL lag in bursts on a busy 2-core machine (tracking 3-4 m)
# The real-time (flood) flights' limit: with two busy loops beside them on 2 cores, x10 tracked at up to 8 m RMS.
REALTIME_RMS_M = 20.0


@pytest.fixture(scope="module")
def short_plan():
    """Two UAVs, 10 slots of 2 s at 20 m (a closed loop at a 5 m/s minimum speed): a real plan, flown in seconds.

    Signing and the rogue act on every frame from the first heartbeat to landing, the flood on 3 s of them: a longer
    mission would only repeat the same frames."""
    scenario = Scenario().replace(time={"horizon_s": 20.0, "n_slots": 10}, uav={"altitude_m": 20.0, "speed_min_m_s": 5.0})
    return plan_mission(scenario, "local", 0)


async def _fly_signed(plan, port_offset: int, during=None, tmp_path=None, key: bytes | None = KEY, virtual=False):
    """Fleet with ``key`` + signing backends; ``during(fleet, backends)`` runs as a task while the plan is flown.

    ``virtual``: on a virtual-time loop (see :func:`_run`) over an in-process network, as ``fly --speedup max``."""
    if virtual:
        net = VirtualNetwork()
        fleet = Fleet(sitl_configs(plan), clock=LoopClock(), port_offset=port_offset, signing_key=key,
                      create_endpoint=net.create_datagram_endpoint)
        clock, speedup, extra = VirtualMissionClock(), 1.0, {"factory": net.connection_factory()}
    else:
        fleet = Fleet(sitl_configs(plan), speedup=SPEEDUP, port_offset=port_offset, signing_key=key)
        clock, speedup, extra = MissionClock(SPEEDUP), SPEEDUP, {}
    await fleet.start()
    urls = [f"udpin://127.0.0.1:{ports_of(i, port_offset)['api_remote']}" for i in range(plan.scenario.uav.count)]
    backends = [PymavlinkBackend(f"uav{i}", url, clock, signing_key=key, link_id=i,
                                 tlog_path=str(tmp_path / f"uav{i}.tlog") if tmp_path else None, **extra)
                for i, url in enumerate(urls)]
    side = None
    try:
        flight = Flight(plan, backends, clock, FlightConfig(speedup=speedup, end_action="land"))
        if during is not None:
            side = asyncio.create_task(during(fleet, backends))
        result = await asyncio.wait_for(flight.run(), 150)
        side_out = None
        if side is not None:
            side.cancel()
            side_out = await asyncio.gather(side, return_exceptions=True)
        return build_report(result, "pymavlink", urls).to_json(), fleet, backends, side_out
    finally:
        if side is not None and not side.done():
            side.cancel()
        await fleet.stop()


def _run(coro, virtual: bool = False):
    with asyncio.Runner(loop_factory=virtual_loop if virtual else precise_loop) as runner:
        return runner.run(coro)


def _check_flown(data: dict, rms_m: float = 0.5) -> None:
    assert data["error"] is None and not data["interrupted"], data["error"]
    for u in data["uavs"]:
        assert u["landed"] and not u["lost"], u
        assert u["slots_tracked"] == 10 and u["tracking_rms_m"] <= rms_m, u


# ---------------------------------------------------------------------------
# signed flight, end to end


def test_signed_flight_end_to_end(short_plan, tmp_path, port_offset):
    data, fleet, backends, _ = _run(_fly_signed(short_plan, port_offset, tmp_path=tmp_path, virtual=True), virtual=True)
    _check_flown(data)
    for v, b in zip(fleet.vehicles, backends):
        assert b.signing and b.signing_drops.accepted > 500 and b.signing_drops.refused() == 0
        assert v.drops.unsigned == 0 and v.drops.bad_signature == 0 and v.drops.replayed == 0
        assert abs(v.state.pos_ned_m[2]) < 0.5  # on the ground
    print(json.dumps({"signed_flight": [{k: u[k] for k in ("tracking_rms_m", "tracking_max_m", "setpoint_rate_hz")}
                                        for u in data["uavs"]]}))


def test_signed_vehicle_ignores_an_unsigned_bridge(short_plan, port_offset):
    """Half a key is no key: an unsigned bridge cannot even get the stream rates set, so it fails at the first step."""
    async def go():
        async with Fleet(sitl_configs(short_plan)[:1], speedup=SPEEDUP, port_offset=port_offset, signing_key=KEY) as fleet:
            clock = MissionClock(SPEEDUP)
            b = PymavlinkBackend("uav0", f"udpin://127.0.0.1:{ports_of(0, port_offset)['api_remote']}", clock, command_retries=1)
            await b.open()
            try:
                await b.connect(5.0)  # signed heartbeats are read by an unsigned decoder
                with pytest.raises(Exception, match="no COMMAND_ACK"):
                    await b.arm(2.0)
            finally:
                await b.close()
            return fleet.vehicles[0]
    v = _run(go())
    assert not v.state.armed and v.drops.unsigned >= 1


# ---------------------------------------------------------------------------
# a rogue on loopback without the key


class _Rogue(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)  # poses as the bridge's own GCS id
        self.transport = None

    def connection_made(self, transport) -> None:  # type: ignore[override]
        self.transport = transport

    def send(self, msg, to) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        self.transport.sendto(buf, to)


def _rogue_salvo(rogue: _Rogue, vehicle_ports: list[tuple[str, int]], sysid: int, t_ms: int) -> int:
    """ARM, DISARM (force), DO_SET_MODE to manual/land, and a setpoint 500 m off; returns how many were sent."""
    msgs = [
        mavlink.MAVLink_command_long_message(sysid, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
        mavlink.MAVLink_command_long_message(sysid, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0),
        mavlink.MAVLink_command_long_message(sysid, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                             mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 1, 0, 0, 0, 0, 0),
        mavlink.MAVLink_command_long_message(sysid, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                             mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 6, 0, 0, 0, 0),
        mavlink.MAVLink_set_mode_message(sysid, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 1 << 16),
        mavlink.MAVLink_set_position_target_local_ned_message(
            t_ms, sysid, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000, 500.0, -500.0, -30.0, 0, 0, 0, 0, 0, 0, 0, 0),
    ]
    for to in vehicle_ports:
        for m in msgs:
            rogue.send(m, to)
    return len(msgs) * len(vehicle_ports)


def _vehicle_ports(port_offset: int, i: int) -> list[tuple[str, int]]:
    p = ports_of(i, port_offset)
    return [("127.0.0.1", p["api_local"]), ("127.0.0.1", p["gcs_local"])]


def test_rogue_on_the_ground_changes_nothing(short_plan, port_offset):
    """Disarmed, on the ground: the rogue's ARM, DO_SET_MODE, SET_MODE and setpoints are dropped and counted."""
    async def go():
        async with Fleet(sitl_configs(short_plan)[:1], speedup=SPEEDUP, port_offset=port_offset, signing_key=KEY) as fleet:
            v = fleet.vehicles[0]
            _, rogue = await asyncio.get_running_loop().create_datagram_endpoint(_Rogue, local_addr=("127.0.0.1", 0))
            await asyncio.sleep(0.2)
            before = (v.state.armed, v.state.mode, np.array(v.state.pos_ned_m, dtype=float).copy(), v.drops.unsigned)
            sent = 0
            for k in range(20):
                sent += _rogue_salvo(rogue, _vehicle_ports(port_offset, 0), v.sysid, k * 50)
                await asyncio.sleep(0.02)
            # Until every frame is read (a loaded machine leaves some in the socket buffer), then a little longer.
            deadline = time.monotonic() + 10.0
            while v.drops.unsigned - before[3] < sent and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
            await asyncio.sleep(0.3)
            rogue.transport.close()
            return v, before, sent
    v, (armed, mode, pos, unsigned0), sent = _run(go())
    assert not armed and not v.state.armed
    assert v.state.mode == mode
    assert np.allclose(np.asarray(v.state.pos_ned_m, dtype=float), pos)
    assert v.drops.unsigned - unsigned0 == sent
    print(json.dumps({"rogue_ground": {"sent": sent, "unsigned_dropped": v.drops.unsigned - unsigned0}}))


def test_rogue_during_a_signed_flight_changes_nothing(short_plan, port_offset):
    """In flight: the rogue commands, mode changes and 500 m-off setpoints at 50 Hz to both vehicles (and spoofed
    unsigned HEARTBEAT/LOCAL_POSITION_NED to the bridge); the plan is still tracked, both land, every frame counted."""
    spoofed = {"sent": 0}

    async def rogue_task(fleet, backends):
        _, rogue = await fleet.create_endpoint(_Rogue, local_addr=("127.0.0.1", 0))  # on the flight's network
        loop = asyncio.get_running_loop()
        sent = 0
        try:
            while True:
                for i, v in enumerate(fleet.vehicles):
                    sent += _rogue_salvo(rogue, _vehicle_ports(port_offset, i), v.sysid, int(loop.time() * 1000) & 0xFFFFFFFF)
                    bridge = ("127.0.0.1", ports_of(i, port_offset)["api_remote"])
                    spoof = mavlink.MAVLink(None, srcSystem=v.sysid, srcComponent=1)
                    for m in (mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3),  # disarmed, mode 0
                              mavlink.MAVLink_local_position_ned_message(0, 900.0, 900.0, -5.0, 0, 0, 0)):
                        rogue.transport.sendto(bytes(m.pack(spoof)), bridge)
                        spoofed["sent"] += 1
                await asyncio.sleep(0.02)
        finally:
            rogue.transport.close()
            fleet.rogue_sent = sent

    data, fleet, backends, _ = _run(_fly_signed(short_plan, port_offset, during=rogue_task, virtual=True), virtual=True)
    _check_flown(data)
    sent = fleet.rogue_sent
    assert sent > 1000
    dropped = sum(v.drops.unsigned for v in fleet.vehicles)
    assert dropped == sent  # every rogue frame was refused for want of a signature, none acted on
    bridge_refused = sum(b.signing_drops.unsigned for b in backends)
    # the bridge closes its sockets before the rogue is cancelled: at most the last round (2 per UAV) misses it
    assert spoofed["sent"] - 4 <= bridge_refused <= spoofed["sent"]
    for u in data["uavs"]:
        assert not u["left_offboard"], u  # no rogue mode change reached the vehicle or fooled the bridge
    print(json.dumps({"rogue_flight": {"sent_to_vehicles": sent, "vehicle_unsigned_drops": dropped,
                                       "spoofed_to_bridge": spoofed["sent"], "bridge_unsigned_drops": bridge_refused,
                                       "tracking_rms_m": [u["tracking_rms_m"] for u in data["uavs"]],
                                       "tracking_max_m": [u["tracking_max_m"] for u in data["uavs"]]}}))


# ---------------------------------------------------------------------------
# a garbage flood during a flight

def _garbage_pool(seed: int) -> list[bytes]:
    """Noise, frames that start like MAVLink 2/1 but lie about their length or CRC, and truncated headers."""
    rnd = random.Random(seed)
    pool = []
    for _ in range(512):
        kind = rnd.random()
        body = rnd.randbytes(rnd.randint(1, 280))
        if kind < 0.4:
            pool.append(body)
        elif kind < 0.7:
            pool.append(b"\xfd" + bytes([rnd.randint(0, 255), 0, 0, rnd.randint(0, 255), 1, 1]) + body)
        elif kind < 0.9:
            pool.append(b"\xfe" + body)
        else:
            pool.append(b"\xfd" + body[:5])
    return pool


@pytest.mark.parametrize("target", ["vehicle", "bridge"])
def test_garbage_flood_during_a_signed_flight(short_plan, target, port_offset):
    """10 000 datagrams/s of garbage for 3 s at the vehicle's API port (or the bridge's): the flight still completes.

    In virtual time, on the flight's in-process network: every datagram arrives (no socket buffer to overflow), and
    the verdict does not depend on the machine's load. Parsing garbage costs CPU, not mission time, so this checks
    what the flood must not do (redirect a link, swallow a frame, stop a vehicle), not how fast a core keeps up."""
    rate, seconds = 10_000.0, 3.0
    port = ports_of(0, port_offset)["api_local" if target == "vehicle" else "api_remote"]
    pool = _garbage_pool(9)

    async def flood(fleet, backends):
        # start once the vehicles are in the air, so the flood overlaps take-off, the timeline and landing
        while not fleet.vehicles[0].state.armed:
            await asyncio.sleep(0.05)
        sender, _ = await fleet.create_endpoint(asyncio.DatagramProtocol, local_addr=("127.0.0.1", 0))
        loop = asyncio.get_running_loop()
        t0, sent, tick_s = loop.time(), 0, 0.005
        try:
            while (now := loop.time()) - t0 < seconds:
                while sent < min(int((now - t0 + tick_s) * rate), int(rate * seconds)):
                    sender.sendto(pool[sent % len(pool)], ("127.0.0.1", port))
                    sent += 1
                await asyncio.sleep(tick_s)
        finally:
            sender.close()
        fleet.flood = (sent, loop.time() - t0)
        await asyncio.Event().wait()

    data, fleet, backends, _ = _run(_fly_signed(short_plan, port_offset, during=flood, virtual=True), virtual=True)
    _check_flown(data)
    sent, wall_s = fleet.flood
    assert sent == int(rate * seconds) and sent / wall_s >= 9_900  # mission seconds: exactly the rate asked for
    v, b = fleet.vehicles[0], backends[0]
    junk_seen = v.drops.total() if target == "vehicle" else b.link.codec.bad_data + b.signing_drops.refused()
    assert junk_seen >= 0.5 * sent  # every datagram reaches the parser (mostly one refusal each)
    print(json.dumps({"flood": {"target": target, "datagrams": sent, "rate_hz": round(sent / wall_s),
                                "vehicle_drops": v.drops.as_dict() if target == "vehicle" else None,
                                "bridge_bad_data": b.link.codec.bad_data, "bridge_refused": b.signing_drops.as_dict(),
                                "tracking_rms_m": [u["tracking_rms_m"] for u in data["uavs"]],
                                "tracking_max_m": [u["tracking_max_m"] for u in data["uavs"]]}}))
