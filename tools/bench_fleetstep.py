#!/usr/bin/env python3
"""Benchmark the SITL fleet's step in-process: CPU time per vehicle and step, no sockets, no clock.

The honest in-process measure of what ``tools/bench_sitl.py`` measures over UDP in real time: N vehicles
airborne in OFFBOARD track a 30 m/s circle from pos+vel+acc SET_POSITION_TARGET_LOCAL_NED setpoints at
20 Hz of sim time (encoded here, untimed, and handed to each vehicle's API link as datagrams, so parsing
is timed), physics at 50 Hz, the default telemetry encoded and sent to a transport that drops it. Timed
(``time.process_time``, so other load on the machine does not count): the datagrams' handling, every
:meth:`sitl.Fleet.step` and :meth:`sitl.Fleet.flush`. Each point runs with weather and GPS errors off
(still air) and on (8 m/s wind, moderate turbulence, GPS noise 0.5 m, bias 1 m, velocity noise 0.1 m/s:
bench_sitl's ``--weather``), and once more with every telemetry stream off (physics and setpoints only).

Printed per point: µs of CPU per vehicle and physics step, and the % of one core the fleet needs to keep
real time (CPU seconds per sim second; ≤ 100 % keeps up on a core of this machine's speed).

    python tools/bench_fleetstep.py                      # N = 100, 150, 200, 250, 4 s of sim time each
    python tools/bench_fleetstep.py --vehicles 200 --seconds 2
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PHYSICS_HZ = 50.0
SETPOINT_HZ_SIM = 20.0
RADIUS_M, SPEED_M_S, ALT_M = 200.0, 30.0, 20.0


class _Sink:
    """A datagram transport that drops what it is given (the telemetry is encoded, not delivered)."""

    def __init__(self) -> None:
        self.datagrams = 0

    def sendto(self, data: bytes, addr=None) -> None:
        self.datagrams += 1

    def is_closing(self) -> bool:
        return False

    def close(self) -> None:
        pass


class _FollowClock:
    """The fleet's clock, one physics step ahead of its physics (as in real time); never wakes the loop."""

    min_tick_s = 0.0

    def __init__(self) -> None:
        self.t_s = 0.0

    def start(self) -> None:
        pass

    def now(self) -> float:
        return self.t_s

    async def sleep(self, sim_s: float) -> None:
        await asyncio.get_running_loop().create_future()  # the benchmark steps the fleet itself


async def _sink_endpoint(factory, local_addr=None, **_kw):
    protocol = factory()
    transport = _Sink()
    protocol.connection_made(transport)
    return transport, protocol


def _world(weather: bool) -> dict:
    from sitl.sensors import GpsConfig
    from sitl.weather import WeatherConfig

    if not weather:
        return {}
    return dict(weather=WeatherConfig(wind_speed_m_s=8.0, wind_from_deg=270.0, turbulence="moderate"),
                gps=GpsConfig(noise_m=0.5, bias_m=1.0, velocity_noise_m_s=0.1))


async def measure(n: int, weather: bool, telemetry: bool, warmup_s: float, window_s: float) -> dict:
    """One point: N vehicles for ``warmup_s`` untimed, then ``window_s`` of sim time timed."""
    from pymavlink.dialects.v20 import common as mavlink

    from sitl import Fleet, Mode, VehicleConfig
    from sitl.wire import PortLayout

    configs = [VehicleConfig(instance=i, param_defaults={"COM_OF_LOSS_T": 5.0}, **_world(weather)) for i in range(n)]
    clock = _FollowClock()
    fleet = Fleet(configs, clock=clock, physics_hz=PHYSICS_HZ, create_endpoint=_sink_endpoint,
                  layout=PortLayout.WIDE)
    await fleet.start()  # its loop task never runs a step: it is not awaited until stop()
    try:
        vehicles = fleet.vehicles
        if not telemetry:
            for v in vehicles:
                for link in v.links:
                    for msgid in list(link.streams):
                        link.set_interval(msgid, -1)
        for v in vehicles:
            v.state = replace(v.state, armed=True, landed=False, pos_ned_m=(0.0, 0.0, -ALT_M),
                              hold_ned_m=(0.0, 0.0, -ALT_M), mode=Mode.HOLD)
        mavs = [mavlink.MAVLink(None, srcSystem=255, srcComponent=190) for _ in vehicles]
        sender = ("127.0.0.1", 14540)
        omega = SPEED_M_S / RADIUS_M
        dt = fleet.dt_s
        period = 1.0 / SETPOINT_HZ_SIM
        next_sp = 0.0
        steps_warm, steps_timed = int(round(warmup_s / dt)), int(round(window_s / dt))
        cpu = 0.0
        for k in range(steps_warm + steps_timed):
            t = fleet.sim_time_s
            datagrams = []
            if t >= next_sp - 1e-9:  # the bridge's 20 Hz setpoints, encoded outside the timing
                next_sp += period
                c, s = math.cos(omega * t), math.sin(omega * t)
                p = (RADIUS_M * c - RADIUS_M, RADIUS_M * s, -ALT_M)
                vel = (-SPEED_M_S * s, SPEED_M_S * c, 0.0)
                acc = (-SPEED_M_S * omega * c, -SPEED_M_S * omega * s, 0.0)
                for v, mav in zip(vehicles, mavs):
                    msg = mav.set_position_target_local_ned_encode(0, v.sysid, 1, 1, 0b110000000000, *p, *vel, *acc,
                                                                    0.0, 0.0)
                    datagrams.append((v.api_link, msg.pack(mav)))
            clock.t_s = t + dt
            c0 = time.process_time()
            for link, data in datagrams:
                link.datagram_received(data, sender)
            fleet.step()
            fleet.flush()
            c1 = time.process_time()
            if k >= steps_warm:
                cpu += c1 - c0
            if k == 5:  # the setpoint stream is there: OFFBOARD (PX4 custom mode 6)
                for v in vehicles:
                    v.command(176, 1, 6, 0)
        offboard = sum(v.state.mode is Mode.OFFBOARD for v in vehicles)
        radius_err = max(abs(math.hypot(v.state.pos_ned_m[0] + RADIUS_M, v.state.pos_ned_m[1]) - RADIUS_M)
                         for v in vehicles)
    finally:
        await fleet.stop()
    sim_s = steps_timed * dt
    return {"vehicles": n, "weather": weather, "telemetry": telemetry, "sim_s": sim_s, "cpu_s": cpu,
            "us_per_vehicle_step": 1e6 * cpu / (n * steps_timed), "core_percent": 100.0 * cpu / sim_s,
            "offboard": offboard, "radius_err_max_m": radius_err}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--vehicles", default="100,150,200,250", help="comma-separated fleet sizes")
    p.add_argument("--seconds", type=float, default=4.0, help="sim seconds timed per point (after 1 s untimed)")
    p.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = p.parse_args()
    try:
        sizes = [int(x) for x in args.vehicles.split(",") if x.strip()]
    except ValueError:
        print("bench_fleetstep: --vehicles takes comma-separated integers", file=sys.stderr)
        return 2
    if not sizes or min(sizes) < 1 or max(sizes) > 254 or not args.seconds > 0:
        print("bench_fleetstep: --vehicles in 1..254, --seconds > 0", file=sys.stderr)
        return 2
    print(f"in-process fleet step, CPU time: physics {PHYSICS_HZ:g} Hz, setpoints {SETPOINT_HZ_SIM:g} Hz sim per "
          f"vehicle, default telemetry to a sink; {args.seconds:g} s sim per point", flush=True)
    results = []
    for n in sizes:
        for weather in (False, True):
            row = {}
            for telemetry in (True, False):
                r = asyncio.run(measure(n, weather, telemetry, 1.0, args.seconds))
                results.append(r)
                row[telemetry] = r
            full, bare = row[True], row[False]
            ok = full["offboard"] == n and bare["offboard"] == n
            print(f"  {n:3d} vehicles {'weather   ' if weather else 'still air '} "
                  f"{full['us_per_vehicle_step']:6.1f} us/vehicle-step  {full['core_percent']:6.1f}% of one core"
                  f"   (physics+setpoints only: {bare['us_per_vehicle_step']:6.1f} us, {bare['core_percent']:6.1f}%)"
                  f"{'' if ok else '  NOT ALL IN OFFBOARD'}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
