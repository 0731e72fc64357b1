"""mecflight.bridge.mission_client against the built-in SITL over loopback UDP: upload, verify, resends, refusals."""

from __future__ import annotations

import numpy as np
import pytest

from planner.scenario import Scenario
from sitl import Fleet

from mecflight.bridge.clock import MissionClock
from mecflight.bridge.common import FlightError
from mecflight.bridge.mission_client import MISSION_TYPES, UploadStatus, same_items, wire_items
from mecflight.bridge.pymavlink_backend import PymavlinkBackend
from mecflight.export import MissionItem, flight_missions
from mecflight.planning import plan as plan_mission
from mecflight.vehicles import vehicle_configs

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

SPEEDUP = 5.0


@pytest.fixture(scope="module")
def plan():
    return plan_mission(Scenario().replace(time={"horizon_s": 40.0, "n_slots": 10}), "local", 0)


class Dropper:
    """Wraps a backend's link.send: drops the first message each predicate matches (once per predicate)."""

    def __init__(self, link, *preds) -> None:
        self.link, self.preds, self.dropped = link, list(preds), []
        self._send = link.send
        link.send = self.send

    def send(self, msg) -> None:
        for k, pred in enumerate(self.preds):
            if pred is not None and pred(msg):
                self.preds[k] = None
                self.dropped.append(msg.get_type())
                return
        self._send(msg)


async def _backend(port_offset: int, personality: str = "px4"):
    clock = MissionClock(SPEEDUP)
    b = PymavlinkBackend("uav0", f"udpin://127.0.0.1:{14540 + port_offset}", clock)
    await b.open()
    await b.connect(10.0)
    return b


def _lists(fm, home=None):
    return {MISSION_TYPES["mission"]: wire_items(fm.mission.mission, home),
            MISSION_TYPES["fence"]: wire_items(fm.mission.fence), MISSION_TYPES["rally"]: wire_items(fm.mission.rally)}


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
async def test_upload_verify_of_a_flight_mission(plan, port_offset, personality):
    async with Fleet(vehicle_configs(plan.scenario, personality)[:1], speedup=SPEEDUP, port_offset=port_offset) as fleet:
        b = await _backend(port_offset, personality)
        try:
            fm = flight_missions(plan)[0]
            home = fm.mission.home if personality == "ardupilot" else None
            status = await b.upload_verified(_lists(fm, home))
            assert set(status.values()) == {UploadStatus.ACCEPTED}
            stored = fleet.vehicles[0].plans
            assert len(stored.mission) == len(fm.mission.mission) + (personality == "ardupilot")
            assert len(stored.fence) == len(fm.mission.fence) and len(stored.rally) == len(fm.mission.rally)
            assert b.mission_client.stats.resends == 0
        finally:
            await b.close()


async def test_a_dropped_item_is_re_requested_and_a_dropped_count_resent(plan, port_offset):
    async with Fleet(vehicle_configs(plan.scenario)[:1], speedup=SPEEDUP, port_offset=port_offset):
        b = await _backend(port_offset)
        try:
            b.mission_client.item_timeout_s = 2.0  # mission s: 0.4 s wall at x5
            drop = Dropper(b.link, lambda m: m.get_type() == "MISSION_COUNT",
                           lambda m: m.get_type() == "MISSION_ITEM_INT" and m.seq == 5)
            fm = flight_missions(plan)[0]
            items = wire_items(fm.mission.mission)
            assert await b.mission_client.upload_verified(items, 0) is UploadStatus.ACCEPTED
            assert drop.dropped == ["MISSION_COUNT", "MISSION_ITEM_INT"]
            stats = b.mission_client.stats
            assert stats.resends >= 1  # the lost MISSION_COUNT went out again after the silence
            assert stats.repeated_requests >= 1  # the vehicle asked again for item 5
            assert same_items(items, await b.mission_client.download(0)) is None
        finally:
            await b.close()


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
async def test_a_resent_item_the_vehicle_has_does_not_end_the_upload(plan, port_offset, personality):
    """The vehicle's request for item 4 is lost, so after its silence we resend item 3, which it already has: PX4
    drops it (and has asked again within 250 ms, before our resend), ArduPilot answers MISSION_ACK INVALID_SEQUENCE
    and goes on waiting for item 4, which it asks for again after a second. Either way the upload completes."""
    async with Fleet(vehicle_configs(plan.scenario, personality)[:1], speedup=SPEEDUP, port_offset=port_offset):
        b = await _backend(port_offset, personality)
        try:
            client = b.mission_client
            client.item_timeout_s = 2.0  # mission s: 0.4 s wall at x5
            hear, lost = client._from_vehicle, []  # noqa: SLF001

            def from_vehicle(m) -> bool:
                if not lost and m.get_type() == "MISSION_REQUEST_INT" and m.seq == 4:
                    lost.append(m)
                    return False
                return hear(m)

            client._from_vehicle = from_vehicle  # noqa: SLF001
            fm = flight_missions(plan)[0]
            items = wire_items(fm.mission.mission, fm.mission.home if personality == "ardupilot" else None)
            assert await client.upload(items, 0) is UploadStatus.ACCEPTED
            stats = client.stats
            if personality == "ardupilot":  # resent after 0.4 s of silence, answered INVALID_SEQUENCE (re-request: 1 s)
                assert lost and stats.resends >= 1 and stats.out_of_sequence >= 1
            else:  # PX4 never answers an item it did not ask for
                assert lost and stats.out_of_sequence == 0
            assert same_items(items, await client.download(0)) is None
        finally:
            await b.close()


async def test_a_refused_item_fails_the_upload_and_keeps_the_old_mission(plan, port_offset):
    async with Fleet(vehicle_configs(plan.scenario)[:1], speedup=SPEEDUP, port_offset=port_offset) as fleet:
        b = await _backend(port_offset)
        try:
            fm = flight_missions(plan)[0]
            good = wire_items(fm.mission.mission)
            await b.mission_client.upload_verified(good, 0)
            bad = wire_items((*fm.mission.mission[:3], MissionItem(31000, 3, lat_deg=47.4, lon_deg=8.5, alt_m=10.0)))
            with pytest.raises(FlightError, match="mission refused: UNSUPPORTED"):
                await b.mission_client.upload(bad, 0)
            assert len(fleet.vehicles[0].plans.mission) == len(good)
            assert same_items(good, await b.mission_client.download(0)) is None
        finally:
            await b.close()


def test_same_items_works_at_the_wire_precision():
    a = wire_items((MissionItem(16, 3, 0.0, 2.0, lat_deg=47.1234567, lon_deg=8.7654321, alt_m=100.1),))
    f32 = [type(a[0])(a[0].frame, a[0].command, tuple(float(np.float32(p)) for p in a[0].params), a[0].x, a[0].y,
                      float(np.float32(a[0].z)))]
    assert same_items(a, f32) is None
    moved = [type(a[0])(a[0].frame, a[0].command, a[0].params, a[0].x + 1, a[0].y, a[0].z)]
    assert "item 0" in same_items(a, moved)
    assert "0 items on the vehicle" in same_items(a, [])
