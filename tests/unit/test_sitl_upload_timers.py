"""A vehicle waits for the items of a mission upload on its autopilot's timers (``sitl.services.UPLOAD_TIMERS``): it
re-requests a missing item every 250 ms (PX4) or every second (ArduPilot) and cancels the upload only once the
partner has been silent for 5 s (PX4) or 8 s (ArduPilot), all on the partner's wall clock. So a slow ground station
(a loaded machine) still completes its upload, and a silent one is given up. Driven on a hand-set clock."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl import VehicleConfig, services
from sitl.codec import Encoder
from sitl.vehicle import Vehicle

TICK_S = 0.01  # the partner's wall seconds between two calls of mission_tick (the fleet calls it every step)


class _Rig:
    """One vehicle, its clock in vehicle seconds, and the GCS's side of its API link."""

    def __init__(self, personality: str, speedup: float) -> None:
        self.now_s = 0.0
        self.vehicle = Vehicle(VehicleConfig(instance=0, personality=personality), lambda: self.now_s)
        self.vehicle.make_links("127.0.0.1", 0)
        self.vehicle.speedup = speedup
        self.speedup = speedup
        self.gcs = Encoder(255, 190)
        self.parser = mavlink.MAVLink(None)
        self.heard: list[tuple[float, object]] = []  # (vehicle s, message) from the vehicle, in order

    def send(self, msg) -> None:
        link = self.vehicle.api_link
        for m in link.parser.parse(self.gcs.pack(msg)):
            self.vehicle.handle(link, m)
        self._collect()

    def wait(self, wall_s: float) -> None:
        """``wall_s`` of the partner's wall clock, the vehicle's mission timer ticking."""
        for _ in range(round(wall_s / TICK_S)):
            self.now_s += TICK_S * self.speedup
            services.mission_tick(self.vehicle)
            self._collect()

    def _collect(self) -> None:
        link = self.vehicle.api_link
        for frame in link.out:
            for m in self.parser.parse_buffer(frame) or ():
                self.heard.append((self.now_s, m))
        link.out.clear()

    def of(self, mtype: str) -> list[tuple[float, object]]:
        return [(t, m) for t, m in self.heard if m.get_type() == mtype]


def _items(v: Vehicle) -> list:
    """Three items each personality takes: (ArduPilot's home,) a take-off, a waypoint near home, a landing."""
    c = v.config
    lat, lon = round(c.home_lat_deg * 1e7), round(c.home_lon_deg * 1e7)
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    return [mavlink.MAVLink_mission_item_int_message(1, 1, seq, frame, cmd, 0, 1, 0.0, 0.0, 0.0, 0.0, x, y, z, 0)
            for seq, (frame, cmd, x, y, z) in enumerate([
                (rel, 22, lat, lon, 20.0), (rel, 16, lat + 5000, lon, 20.0), (rel, 21, lat + 5000, lon, 0.0)])]


@pytest.mark.parametrize("speedup", [1.0, 4.0])
@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_a_silent_partner_is_re_requested_then_given_up(personality, speedup):
    rig = _Rig(personality, speedup)
    timers = services.UPLOAD_TIMERS[rig.vehicle.personality]
    items = _items(rig.vehicle)
    rig.send(mavlink.MAVLink_mission_count_message(1, 1, len(items), 0))
    rig.wait(0.1)
    rig.send(items[0])
    answered_s = rig.now_s
    rig.wait(timers.give_up_s + 2 * timers.rerequest_s)
    requests = [t for t, m in rig.of("MISSION_REQUEST_INT") if m.seq == 1]
    acks = rig.of("MISSION_ACK")
    assert [m.type for _t, m in acks] == [mavlink.MAV_MISSION_OPERATION_CANCELLED]
    cancelled_s = acks[0][0]
    wall = lambda t: (t - answered_s) / speedup  # noqa: E731  (the partner's wall seconds after its last item)
    assert timers.give_up_s <= wall(cancelled_s) <= timers.give_up_s + timers.rerequest_s + 2 * TICK_S
    # every re-request on the personality's period, none after the cancel
    gaps = [(b - a) / speedup for a, b in zip(requests, requests[1:])]
    assert gaps and all(timers.rerequest_s <= g <= timers.rerequest_s + 2 * TICK_S for g in gaps), gaps
    assert len(requests) == int(timers.give_up_s / timers.rerequest_s) and requests[-1] < cancelled_s
    assert [m.text for _t, m in rig.of("STATUSTEXT")] == [timers.timeout_text]
    assert rig.vehicle.upload is None and rig.vehicle.plans.mission == ()  # the old (empty) mission stays


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_a_slow_partner_completes_its_upload(personality):
    rig = _Rig(personality, 2.0)
    timers = services.UPLOAD_TIMERS[rig.vehicle.personality]
    items = _items(rig.vehicle)
    rig.send(mavlink.MAVLink_mission_count_message(1, 1, len(items), 0))
    for it in items:  # each item answered just inside the give-up time, after many re-requests
        rig.wait(timers.give_up_s - 3 * timers.rerequest_s)
        rig.send(it)
    acks = rig.of("MISSION_ACK")
    assert [m.type for _t, m in acks] == [mavlink.MAV_MISSION_ACCEPTED]
    assert len(rig.vehicle.plans.mission) == len(items)
    assert len(rig.of("MISSION_REQUEST_INT")) > 3 * len(items)  # it was re-requested all along


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_an_item_out_of_sequence_is_dropped_and_the_session_goes_on(personality):
    """PX4 ignores it (its timer asks again), ArduPilot answers INVALID_SEQUENCE; neither asks again at once, which
    would answer every duplicate a partner sends with a request, and every request with another duplicate."""
    rig = _Rig(personality, 1.0)
    timers = services.UPLOAD_TIMERS[rig.vehicle.personality]
    items = _items(rig.vehicle)
    rig.send(mavlink.MAVLink_mission_count_message(1, 1, len(items), 0))
    rig.send(items[0])
    asked = len(rig.of("MISSION_REQUEST_INT"))
    rig.send(items[0])  # a duplicate
    rig.send(items[2])  # ahead of its turn
    assert len(rig.of("MISSION_REQUEST_INT")) == asked
    acks = [m.type for _t, m in rig.of("MISSION_ACK")]
    assert acks == ([mavlink.MAV_MISSION_INVALID_SEQUENCE] * 2 if personality == "ardupilot" else [])
    rig.wait(timers.rerequest_s + 2 * TICK_S)
    assert [m.seq for _t, m in rig.of("MISSION_REQUEST_INT")][asked:] == [1]  # the timer's
    rig.send(items[1])
    rig.send(items[2])
    assert rig.of("MISSION_ACK")[-1][1].type == mavlink.MAV_MISSION_ACCEPTED
    assert len(rig.vehicle.plans.mission) == len(items)
