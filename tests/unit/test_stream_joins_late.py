"""A setpoint stream that joins its timeline late (``fly --resume``) books the samples it sends by their index in
the timeline, and names the slot it joins at: the fleet status line reads the sample from ``run.sample``."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from mecflight.bridge.common import Timeouts
from mecflight.bridge.flight import VehicleRun
from mecflight.bridge.stream import SetpointStream
from mecflight.setpoints import Phase, Setpoints

RATE_HZ = 10.0
MISSION_START_S = 2.0
SLOT_S = 2.0


class _Flight:
    """What a stream asks of its flight: the clock, the timeouts, the observer, the event log."""

    def __init__(self) -> None:
        self.clock = SimpleNamespace(now=lambda: 0.0)
        self.config = SimpleNamespace(timeouts=Timeouts())
        self.observer = SimpleNamespace(on_setpoint=lambda run, k, t_s: self.booked.append(k))
        self.booked: list[int] = []
        self.events: list[tuple[str, str]] = []

    def _event(self, run, step: str, detail: str = "", set_step: bool = True) -> None:
        self.events.append((step, detail))


def _stream(k0: int) -> tuple[SetpointStream, VehicleRun, _Flight]:
    n = 200  # 20 s: take-off until 2 s, then slots of 2 s
    t_s = np.arange(n) / RATE_HZ
    phase = np.where(t_s < MISSION_START_S, Phase.TAKEOFF, Phase.MISSION)[None, :]
    sp = SimpleNamespace(t_s=t_s, rate_hz=RATE_HZ, phase=phase, mission_start_s=MISSION_START_S, slot_s=SLOT_S)
    sp.slot_at = lambda t: Setpoints.slot_at(sp, t)  # the timeline's own method, on this double's two fields
    telemetry = SimpleNamespace(last_message_t=0.0, last_heartbeat_t=0.0)
    backend = SimpleNamespace(telemetry=telemetry, in_offboard=lambda: True)
    run = VehicleRun(index=0, name="uav0", backend=backend)
    run.ned = (np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)))
    flight = _Flight()
    return SetpointStream(flight, run, sp, t0=0.0, k0=k0), run, flight


@pytest.mark.parametrize("k0, slot", [(0, 0), (75, 2), (121, 5)])
def test_advance_books_the_timeline_index_and_the_slot_joined_at(k0, slot):
    stream, run, flight = _stream(k0)
    assert run.sample == -1
    for _ in range(30):
        stream.advance()
    assert run.sample == k0 + 29 and run.sent == 30 and flight.booked == list(range(k0, k0 + 30))
    [mission] = [detail for step, detail in flight.events if step == "mission"]
    first = max(k0, int(MISSION_START_S * RATE_HZ))
    assert mission == f"slot {slot} at t = {first / RATE_HZ:.1f} s"


def test_run_due_books_as_advance_does():
    stream, run, flight = _stream(121)
    sent: list[int] = []
    ended = stream.run_due(12.95, sent.append, None)
    assert not ended and sent == list(range(121, 130)) and run.sample == 129 and flight.booked == sent
    assert [d for s, d in flight.events if s == "mission"] == ["slot 5 at t = 12.1 s"]
