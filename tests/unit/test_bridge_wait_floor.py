"""A bridge step's wait has a wall-clock floor on a wall clock (a fast flight on a loaded machine) and none in
virtual time.

The clocks here are injected: a :class:`MissionClock` at ×20 whose timer is a virtual-time loop's time (so the
"wall" seconds it waits are loop seconds, measured exactly), and the virtual flight's
:class:`VirtualMissionClock` on the same kind of loop.
"""

import asyncio

import numpy as np
import pytest

from mecflight.bridge import Autopilot, FlightError, MissionClock, PymavlinkBackend
from mecflight.bridge.clock import STEP_WAIT_FLOOR_WALL_S, step_wait_s
from mecflight.bridge.codec import mavlink
from mecflight.bridge.virtual import VirtualMissionClock, virtual_loop
from mecflight.frames import Geodetic
from tests.support.fake_vehicle import FakeNetwork, FakeVehicle

HOME = Geodetic(47.397742, 8.545594, 488.0)


class _Timer:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_step_wait_is_floored_on_a_wall_clock_only():
    fast, real = MissionClock(20.0, timer=_Timer()), MissionClock(1.0, timer=_Timer())
    assert STEP_WAIT_FLOOR_WALL_S == 2.0
    assert step_wait_s(fast, 3.0) == 40.0  # 2 wall s at ×20, not 0.15
    assert fast.wall_s(step_wait_s(fast, 3.0)) == 2.0
    assert step_wait_s(fast, 60.0) == 60.0  # a limit above the floor is kept
    assert step_wait_s(real, 3.0) == 3.0  # at ×1 every step limit is above the floor
    assert step_wait_s(fast, 0.1, floor_wall_s=0.5) == 10.0
    assert step_wait_s(fast, float("inf")) == float("inf")

    class Bare:  # an injected clock with only now/sleep/speedup: no floor
        speedup = 20.0

    assert step_wait_s(Bare(), 3.0) == 3.0

    async def virtual():
        clock = VirtualMissionClock()
        return step_wait_s(clock, 3.0), step_wait_s(clock, 3.0, floor_wall_s=0.5)

    assert _run(virtual()) == (3.0, 3.0)


def _run(coro):
    with asyncio.Runner(loop_factory=virtual_loop) as runner:
        return runner.run(coro)


def _fail_after(kind: str, faults: set[str], step) -> tuple[float, FlightError]:
    """Loop seconds from the step's start to its FlightError, against a fake vehicle with ``faults``."""

    async def main():
        loop = asyncio.get_running_loop()
        clock = MissionClock(20.0, timer=loop.time) if kind == "x20" else VirtualMissionClock()
        vehicle = FakeVehicle(1, HOME, clock, autopilot=Autopilot.PX4, faults=faults)
        net = FakeNetwork({"fake:0": vehicle})
        backend = PymavlinkBackend("uav0", "fake:0", clock, factory=net.factory)
        await backend.open()
        try:
            if "silent" not in faults:
                await backend.connect(10.0)
            t0 = loop.time()
            with pytest.raises(FlightError) as info:
                await step(backend)
            return loop.time() - t0, info.value
        finally:
            await backend.close()
            await net.stop()

    return _run(main())


# Each step's limit is 3 mission s: 0.15 wall s at ×20 without the floor.
STEPS = [
    ({"silent"}, lambda b: b.connect(3.0), "heartbeat"),  # link.wait
    ({"arm"}, lambda b: b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), "arm", 3.0), "arm"),  # tries
    ({"offboard"}, lambda b: b.start_offboard(3.0), "offboard"),  # accepted, then the mode wait (_wait_state)
]


@pytest.mark.parametrize("faults, step, name", STEPS)
def test_a_fast_wall_clock_waits_the_floor(faults, step, name):
    waited_s, err = _fail_after("x20", faults, step)
    assert err.step == name
    assert STEP_WAIT_FLOOR_WALL_S - 1e-6 <= waited_s < STEP_WAIT_FLOOR_WALL_S + 0.3, waited_s


@pytest.mark.parametrize("faults, step, name", STEPS)
def test_virtual_time_keeps_the_mission_limit(faults, step, name):
    waited_s, err = _fail_after("virtual", faults, step)
    assert err.step == name
    assert 3.0 - 1e-6 <= waited_s < 3.3, waited_s
    assert not np.isclose(waited_s, STEP_WAIT_FLOOR_WALL_S)
