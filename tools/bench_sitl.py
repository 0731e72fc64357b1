#!/usr/bin/env python3
"""Benchmark the built-in SITL: vehicles at real time on one core, and speed-up for 2.

The fleet runs in this process, pinned to one CPU. A second process, pinned
to another CPU when there is one, plays the bridge for every vehicle: it
listens on the vehicle's API port (and the GCS port), drains all telemetry
and streams SET_POSITION_TARGET_LOCAL_NED (position + velocity + acceleration
of a 30 m/s circle) at 20 Hz of *sim* time, so the SITL parses setpoints,
tracks them in OFFBOARD, runs physics at 50 Hz and sends its default
telemetry (123 messages per vehicle per sim second) — the real workload.

A run *keeps up* when the sim clock advanced by ≥ 99 % of speed-up × wall
time, the physics never hit its catch-up cap (max(0.25 s sim, 50 ms wall)
per tick), the lag behind the clock was under that cap at the end, every vehicle
stayed in OFFBOARD and ≥ 95 % of the expected telemetry frames went out. A
point that falls behind is measured once more, since other work on a shared
machine can steal the pinned CPU. PX4's port layout fits 40 instances per
port offset, so more vehicles run as several fleets in this one process.

    python tools/bench_sitl.py               # both searches
    python tools/bench_sitl.py --quick       # shorter runs, fewer points
    python tools/bench_sitl.py --vehicles 20 --speedup 1   # one run
    python tools/bench_sitl.py --weather     # every vehicle in 8 m/s wind, moderate turbulence, GPS noise and bias
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import select
import socket
import subprocess
import sys
import time
from dataclasses import replace

PHYSICS_HZ = 50.0
SETPOINT_HZ_SIM = 20.0
DRAIN_PER_ROUND = 64  # datagrams read per socket between two looks at the setpoint schedule
WEATHER = False  # --weather: the world of the wind-and-sensors target for every vehicle


# ------------------------------------------------------------------ bridge process


def bridge_main(groups: list[tuple[int, int]], speedup: float, duration_s: float) -> None:
    """Listen where the vehicles send (PX4 ports), drain, and stream setpoints back, until a line on stdin
    (the measuring process is done) or ``duration_s`` (a hard limit, should it die without saying so).

    ``groups``: (vehicles, port offset) per fleet. With more than 10
    instances, instance 10's API target is the GCS port 14550 (PX4 SITL's
    layout), so sockets are shared by port and each vehicle is recognised
    by the port it sends from (14580+i+offset)."""
    from pymavlink.dialects.v20 import common as mavlink

    listen = sorted({14540 + i + off for n, off in groups for i in range(n)} | {14550 + off for _n, off in groups})
    socks = []
    for port in listen:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        s.bind(("127.0.0.1", port))
        s.setblocking(False)
        socks.append(s)
    api_source = {}  # the port a vehicle sends from -> (key, sysid)
    for g, (n, off) in enumerate(groups):
        for i in range(n):
            api_source[14580 + i + off] = ((g, i), i + 1)
    peers: dict[tuple, tuple[socket.socket, tuple, int]] = {}
    mavs = {key: mavlink.MAVLink(None, srcSystem=255, srcComponent=190) for key, _sysid in api_source.values()}
    print("ready", flush=True)
    rx_datagrams = 0
    rx_bytes = 0
    sent = 0
    t0 = time.monotonic()
    period = 1.0 / (SETPOINT_HZ_SIM * speedup)
    next_send = t0
    radius, speed = 200.0, 30.0
    omega = speed / radius
    while True:
        now = time.monotonic()
        if now - t0 > duration_s:
            break
        timeout = max(0.0, min(next_send - now, 0.05))
        readable, _, _ = select.select(socks + [sys.stdin], [], [], timeout)
        if sys.stdin in readable:
            break
        for s in readable:
            # a bounded drain per socket and round: on a loaded CPU the telemetry of a few hundred vehicles can
            # arrive faster than this loop reads it, and draining until empty would then never send a setpoint
            # (the vehicles' offboard failsafes fire); the kernel drops what is not read, the SITL counts it sent
            for _ in range(DRAIN_PER_ROUND):
                try:
                    data, addr = s.recvfrom(65536)
                except BlockingIOError:
                    break
                rx_datagrams += 1
                rx_bytes += len(data)
                hit = api_source.get(addr[1])
                if hit is not None and hit[0] not in peers:
                    peers[hit[0]] = (s, addr, hit[1])
        now = time.monotonic()
        if now >= next_send:
            t = (now - t0) * speedup
            c, s_ = math.cos(omega * t), math.sin(omega * t)
            p = (radius * c - radius, radius * s_, -20.0)
            v = (-speed * s_, speed * c, 0.0)
            a = (-speed * omega * c, -speed * omega * s_, 0.0)
            for key, (sock, peer, sysid) in peers.items():
                mav = mavs[key]
                msg = mav.set_position_target_local_ned_encode(
                    0, sysid, 1, 1, 0b110000000000, *p, *v, *a, 0.0, 0.0)
                sock.sendto(msg.pack(mav), peer)
                mav.seq = (mav.seq + 1) & 0xFF
                sent += 1
            next_send += period
            if next_send < now:
                next_send = now + period
    print(json.dumps({"rx_datagrams": rx_datagrams, "rx_bytes": rx_bytes, "setpoints_sent": sent,
                      "wall_s": time.monotonic() - t0}), flush=True)


# ------------------------------------------------------------------ one measured run


async def measure(n_vehicles: int, speedup: float, port_offset: int, warmup_s: float, window_s: float,
                  bridge_cpu: int | None) -> dict:
    from sitl import Fleet, Mode, VehicleConfig
    from sitl.vehicle import API_RATES_HZ, GCS_RATES_HZ

    # PX4 SITL's port layout fits 40 instances per port offset: larger counts run as
    # several fleets (offsets 100 apart, so no group sends to another one's socket) in this one process.
    groups = [(min(40, n_vehicles - g), port_offset + 100 * (g // 40)) for g in range(0, n_vehicles, 40)]
    from sitl.sensors import GpsConfig
    from sitl.weather import WeatherConfig

    air = dict(weather=WeatherConfig(wind_speed_m_s=8.0, wind_from_deg=270.0, turbulence="moderate"),
               gps=GpsConfig(noise_m=0.5, bias_m=1.0, velocity_noise_m_s=0.1)) if WEATHER else {}
    fleets = [Fleet([VehicleConfig(instance=i, param_defaults={"COM_OF_LOSS_T": 5.0}, **air) for i in range(n)],
                    speedup=speedup, port_offset=off, physics_hz=PHYSICS_HZ) for n, off in groups]
    setup_s = setup_timeout_s(n_vehicles)
    cmd = [sys.executable, __file__, "--bridge", json.dumps(groups), str(speedup),
           str(setup_s + warmup_s + window_s + 60.0)]
    preexec = (lambda: os.sched_setaffinity(0, {bridge_cpu})) if bridge_cpu is not None else None
    bridge = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, preexec_fn=preexec)
    vehicles = [v for f in fleets for v in f.vehicles]
    loop = asyncio.get_running_loop()
    try:
        ready = await asyncio.wait_for(loop.run_in_executor(None, bridge.stdout.readline), setup_s)
        if ready.strip() != "ready":
            raise SetupFailed(f"the bridge stand-in did not start (said {ready.strip()!r})")
        for fleet in fleets:
            await fleet.start()
        # start airborne in Hold at 20 m; OFFBOARD once the setpoint stream is there
        for v in vehicles:
            v.state = replace(v.state, armed=True, landed=False, pos_ned_m=(0.0, 0.0, -20.0),
                              hold_ned_m=(0.0, 0.0, -20.0), mode=Mode.HOLD)
        deadline = loop.time() + setup_s
        while not all(v.state.mode is Mode.OFFBOARD for v in vehicles):
            for v in vehicles:
                if v.state.mode is not Mode.OFFBOARD and v.state.setpoint is not None:
                    v.command(176, 1, 6, 0)
            if loop.time() > deadline:
                fed = sum(v.state.setpoint is not None for v in vehicles)
                offboard = sum(v.state.mode is Mode.OFFBOARD for v in vehicles)
                raise SetupFailed(f"{offboard} of {n_vehicles} vehicles entered OFFBOARD within {setup_s:.0f} s "
                                  f"({fed} had a setpoint)")
            await asyncio.sleep(0.05)
        await asyncio.sleep(warmup_s)
        frames0 = sum(link.frames_sent for v in vehicles for link in v.links)
        sims0 = [f.sim_time_s for f in fleets]
        wall0, cpu0 = time.monotonic(), time.process_time()
        capped0 = sum(f.stats.catchup_limited for f in fleets)
        await asyncio.sleep(window_s)
        sims1 = [f.sim_time_s for f in fleets]
        wall1, cpu1 = time.monotonic(), time.process_time()
        frames1 = sum(link.frames_sent for v in vehicles for link in v.links)
        lag_end = max(f.clock.now() - f.sim_time_s for f in fleets)
        capped = sum(f.stats.catchup_limited for f in fleets) - capped0
        offboard = sum(v.state.mode is Mode.OFFBOARD for v in vehicles)
        track = max(math.hypot(v.state.pos_ned_m[0] + 200.0, v.state.pos_ned_m[1]) for v in vehicles)
        for fleet in fleets:
            await fleet.stop()
        out, _ = bridge.communicate("stop\n", timeout=30)
    finally:
        for fleet in fleets:
            await fleet.stop()
        if bridge.poll() is None:
            bridge.kill()
            bridge.wait()
    bridge_stats = json.loads(out.strip().splitlines()[-1])
    wall = wall1 - wall0
    sim = min(b - a for a, b in zip(sims0, sims1))
    per_vehicle_hz = sum(API_RATES_HZ.values()) + sum(GCS_RATES_HZ.values())
    expected_frames = sum(per_vehicle_hz * n * (b - a) for (n, _off), a, b in zip(groups, sims0, sims1))
    result = {
        "vehicles": n_vehicles,
        "speedup": speedup,
        "sim_per_wall": sim / wall,
        "cpu_fraction": (cpu1 - cpu0) / wall,
        "frames_per_wall_s": (frames1 - frames0) / wall,
        "frames_ratio": (frames1 - frames0) / expected_frames if expected_frames else 0.0,
        "setpoints_in_per_wall_s": bridge_stats["setpoints_sent"] / bridge_stats["wall_s"],
        "fleets": len(fleets),
        "lag_end_s": lag_end,
        "catchup_capped": capped,
        "offboard": offboard,
        "radius_err_max_m": abs(track - 200.0),
    }
    result["keeps_up"] = (result["sim_per_wall"] >= 0.99 * speedup and capped == 0
                          and lag_end < max(0.25, 0.05 * speedup)
                          and result["frames_ratio"] >= 0.95 and offboard == n_vehicles)
    return result


class SetupFailed(RuntimeError):
    """The run could not start measuring: the bridge stand-in or the vehicles were not ready in time."""


def setup_timeout_s(n_vehicles: int) -> float:
    """How long the bridge and the vehicles' OFFBOARD entry may take: binding 2·N sockets, N setpoint streams
    and, on a loaded machine, a fleet that falls behind take longer the more vehicles there are."""
    return 10.0 + 0.1 * n_vehicles


def run_one(n: int, k: float, offset: int, warmup: float, window: float, bridge_cpu, tries: int = 2) -> dict:
    """One point; a point that falls behind or fails to start is measured once more (the machine may be
    shared). A point that fails twice prints why and counts as falling behind."""
    for attempt in range(tries):
        try:
            r = asyncio.run(measure(n, k, offset, warmup, window, bridge_cpu))
        except (SetupFailed, asyncio.TimeoutError, subprocess.TimeoutExpired, OSError) as exc:
            why = str(exc) or type(exc).__name__
            if isinstance(exc, asyncio.TimeoutError):
                why = f"the bridge stand-in was not ready within {setup_timeout_s(n):.0f} s"
            print(f"  {n:3d} vehicles x{k:<6g} FAILED to start: {why}", flush=True)
            r = {"vehicles": n, "speedup": k, "keeps_up": False, "failed": why}
            if attempt < tries - 1:
                continue
            return r
        if r["keeps_up"] or attempt == tries - 1:
            break
        print(f"  ({n} vehicles x{k:g} fell behind; measuring again)", flush=True)
    print(f"  {r['vehicles']:3d} vehicles x{r['speedup']:<6g} sim/wall {r['sim_per_wall']:7.2f}  "
          f"cpu {100 * r['cpu_fraction']:5.1f}%  out {r['frames_per_wall_s']:8.0f} frames/s "
          f"({100 * r['frames_ratio']:5.1f}% of default rates)  in {r['setpoints_in_per_wall_s']:6.0f} sp/s  "
          f"lag {r['lag_end_s']:.3f} s  {'keeps up' if r['keeps_up'] else 'FALLS BEHIND'}", flush=True)
    return r


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--bridge":
        bridge_main([tuple(g) for g in json.loads(sys.argv[2])], float(sys.argv[3]), float(sys.argv[4]))
        return 0
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="shorter windows, fewer points")
    p.add_argument("--vehicles", type=int, help="a single run with this many vehicles")
    p.add_argument("--speedup", type=float, default=1.0, help="speed-up for --vehicles")
    p.add_argument("--port-offset", type=int, default=6000)
    p.add_argument("--json", metavar="FILE", help="also write all results as JSON")
    p.add_argument("--weather", action="store_true", help="wind, turbulence and GPS errors on every vehicle")
    args = p.parse_args()
    global WEATHER
    WEATHER = args.weather

    cpus = sorted(os.sched_getaffinity(0))
    sitl_cpu, bridge_cpu = cpus[0], (cpus[1] if len(cpus) > 1 else None)
    os.sched_setaffinity(0, {sitl_cpu})
    print(f"SITL on CPU {sitl_cpu}, bridge stand-in on CPU {bridge_cpu}; physics {PHYSICS_HZ:g} Hz, "
          f"setpoints {SETPOINT_HZ_SIM:g} Hz sim per vehicle, default telemetry rates"
          f"{'; weather and GPS errors on' if WEATHER else ''}", flush=True)
    warmup, window = (0.5, 2.0) if args.quick else (1.0, 4.0)
    results = []
    offset = args.port_offset
    if args.vehicles:
        results.append(run_one(args.vehicles, args.speedup, offset, warmup, window, bridge_cpu))
    else:
        print("real time (speed-up 1):", flush=True)
        best_n = 0
        for n in ([10, 20, 50, 100] if args.quick else [10, 20, 40, 80, 120, 160, 200, 250, 300]):
            r = run_one(n, 1.0, offset, warmup, window, bridge_cpu)

            results.append(r)
            if not r["keeps_up"]:
                break
            best_n = n
        print("2 vehicles:", flush=True)
        best_k = 0.0
        for k in ([10, 20, 50, 100] if args.quick else [5, 10, 20, 40, 60, 80, 100, 130, 160, 200]):
            r = run_one(2, float(k), offset, warmup, window, bridge_cpu)

            results.append(r)
            if not r["keeps_up"]:
                break
            best_k = float(k)
        print(f"RESULT: {best_n} vehicles sustained at real time on one core (target >= 20); "
              f"2 vehicles up to x{best_k:g} (target >= 20)", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
