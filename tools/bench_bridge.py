"""Benchmark the bridge's setpoint stream against MAVSDK's, measured the same way at the wire.

    python tools/bench_bridge.py                  # 10 vehicles at 50 Hz, 60 s of mission time, speed-up 1
    python tools/bench_bridge.py --duration 10    # a quick run
    python tools/bench_bridge.py --json bench.json

Set-up (three processes, loopback only):

* the built-in SITL (``mecflight sitl``) with ``vehicles + 2`` instances in use, at speed-up 1
  (instance 10 is skipped: on PX4's port layout its API port is the GCS port 14550);
* a *wire tap* process: a plain ``selectors`` relay between every client and its
  vehicle that stamps each datagram carrying SET_POSITION_TARGET_LOCAL_NED with
  ``time.monotonic_ns()`` on arrival, before forwarding it unchanged;
* this process, running in one asyncio loop:
  - the bridge (pymavlink backend) flying a ``vehicles``-UAV plan at ``rate`` Hz
    on instances 0 … vehicles−1;
  - the MAVSDK backend flying a one-UAV plan at ``rate`` Hz on instance
    ``vehicles`` (the official client path: each setpoint through MAVSDK's
    offboard plugin);
  - MAVSDK's *own* offboard stream on instance ``vehicles + 1``: one hover
    setpoint set, ``Offboard.start()``, and MAVSDK re-sends it from its C++
    timer (20 Hz) for the same time.

For every stream, over its follow phase: achieved rate (Hz, wall) and the
inter-arrival jitter |Δt − 1/rate| p50/p99 (ms), at the tap. The bridge's own
send-side figures (from its report) are printed beside them. Target: p99 ≤ 5 ms
and no worse than MAVSDK's.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import selectors
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SETPOINT_MSGID = 84  # SET_POSITION_TARGET_LOCAL_NED


def _msgids(data: bytes) -> list[int]:
    """Message ids in a datagram of MAVLink 1/2 frames (header parsing only)."""
    ids, i = [], 0
    while i + 8 <= len(data):
        if data[i] == 0xFD:  # v2: magic len incompat compat seq sys comp msgid(3) payload crc(2) [sig 13]
            n = data[i + 1]
            ids.append(data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16)
            i += 12 + n + (13 if data[i + 2] & 1 else 0)
        elif data[i] == 0xFE:  # v1: magic len seq sys comp msgid payload crc(2)
            ids.append(data[i + 5])
            i += 8 + data[i + 1]
        else:
            break
    return ids


def instances(n_bridge: int) -> list[int]:
    """SITL instances per stream: the bridge's, then MAVSDK's two. Instance 10 is skipped: PX4's port layout puts
    its API port 14540+10 on the GCS port 14550, where every instance's GCS link sends."""
    pool = [i for i in range(n_bridge + 3) if i != 10]
    return pool[:n_bridge + 2]


def tap_main(inst: list[int], port_offset: int, client_base: int, conn, stop) -> None:
    """Relay stream k: SITL instance inst[k] (sends to 14540+inst+offset) ↔ client on client_base+k; stamp setpoints."""
    n = len(inst)
    sel = selectors.DefaultSelector()
    vehicle_socks, client_socks = [], []
    vehicle_addr: list[tuple | None] = [None] * n
    stamps: list[list[int]] = [[] for _ in range(n)]
    for i in range(n):
        vs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        port = 14540 + inst[i] + port_offset
        try:
            vs.bind(("127.0.0.1", port))
        except (OSError, OverflowError) as exc:  # in use, or past 65535: the parent says it in one line
            conn.send(f"cannot listen on 127.0.0.1:{port}: {getattr(exc, 'strerror', None) or exc}")
            return
        vs.setblocking(False)
        cs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        cs.bind(("127.0.0.1", 0))
        cs.setblocking(False)
        sel.register(vs, selectors.EVENT_READ, ("v", i))
        sel.register(cs, selectors.EVENT_READ, ("c", i))
        vehicle_socks.append(vs)
        client_socks.append(cs)
    conn.send("ready")
    while not stop.is_set():
        for key, _ in sel.select(timeout=0.2):
            side, i = key.data
            sock = key.fileobj
            while True:
                try:
                    data, addr = sock.recvfrom(65536)
                except BlockingIOError:
                    break
                now = time.monotonic_ns()
                if side == "v":
                    vehicle_addr[i] = addr
                    client_socks[i].sendto(data, ("127.0.0.1", client_base + i))
                else:
                    if SETPOINT_MSGID in _msgids(data):
                        stamps[i].append(now)
                    if vehicle_addr[i] is not None:
                        vehicle_socks[i].sendto(data, vehicle_addr[i])
    conn.send(stamps)


def _stream_stats(stamps_ns: list[int], rate_hz: float, window: tuple[float, float]) -> dict:
    t = np.asarray(stamps_ns, dtype=float) * 1e-9
    t = t[(t >= window[0]) & (t <= window[1])]
    if len(t) < 3:
        return {"n": int(len(t)), "rate_hz": None, "jitter_p50_ms": None, "jitter_p99_ms": None, "max_ms": None}
    d = np.diff(t)
    jitter = np.abs(d - 1.0 / rate_hz) * 1e3
    return {"n": int(len(t)), "seconds": round(float(t[-1] - t[0]), 2), "rate_hz": round((len(t) - 1) / (t[-1] - t[0]), 3),
            "jitter_p50_ms": round(float(np.percentile(jitter, 50)), 3),
            "jitter_p99_ms": round(float(np.percentile(jitter, 99)), 3), "max_ms": round(float(jitter.max()), 3)}


async def _mavsdk_own_stream(url: str, duration_s: float, altitude_m: float) -> tuple[float, float]:
    """Arm, take off, set one hover setpoint, start offboard and let MAVSDK stream it; returns the wall window."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import AccelerationNed, OffboardAsync, PositionNedYaw, VelocityNedYaw
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    from mecflight.bridge.mavsdk_backend import route_mavsdk_logs

    route_mavsdk_logs()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        await sdk.add_any_connection(url)
        system = await sdk.first_autopilot(timeout_s=20.0)
        if system is None:
            raise RuntimeError(f"MAVSDK found no autopilot on {url}")
        action, offboard, telemetry = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)
        for _ in range(50):  # wait until the vehicle reports ready to arm
            try:
                await action.arm()
                break
            except Exception:  # noqa: BLE001 - not ready yet
                await asyncio.sleep(0.2)
        await action.set_takeoff_altitude(altitude_m)
        await action.takeoff()
        await asyncio.sleep(altitude_m / 2.0 + 2.0)
        await offboard.set_position_velocity_acceleration_ned(PositionNedYaw(0.0, 0.0, -altitude_m, 0.0),
                                                              VelocityNedYaw(0.0, 0.0, 0.0, 0.0), AccelerationNed(0.0, 0.0, 0.0))
        await offboard.start()
        start = time.monotonic() + 1.0
        await asyncio.sleep(duration_s + 1.0)
        end = time.monotonic()
        await action.land()
        for plugin in (offboard, action, telemetry):
            plugin.destroy()
        return start, end
    finally:
        sdk.destroy()


def _plan(n_uav: int, duration_s: float, rate_hz: float, altitude_m: float):
    from mecflight.planning import plan as plan_mission
    from planner.scenario import Scenario

    n_slots = max(6, int(round(duration_s / 2.0)))
    s = Scenario().replace(uav={"count": n_uav, "altitude_m": altitude_m, "speed_min_m_s": 5.0},
                           time={"horizon_s": 2.0 * n_slots, "n_slots": n_slots}, flight={"setpoint_rate_hz": rate_hz})
    return plan_mission(s, "local", 0)


def _wall_window(result) -> tuple[float, float]:
    """The follow phase in time.monotonic() seconds, from the bridge's own send records."""
    rows = [r for run in result.vehicles for r in run.telemetry.setpoints if r[2] >= 0]
    perf = np.array([r[0] for r in rows])
    shift = time.monotonic() - time.perf_counter()  # same clock on Linux; keep it exact anyway
    return float(perf.min() + shift), float(perf.max() + shift)


async def _run(args) -> dict:
    from mecflight.bridge import Flight, FlightConfig, MissionClock, PymavlinkBackend, Timeouts
    from mecflight.bridge.mavsdk_backend import MavsdkBackend
    from mecflight.flying import build_report

    n, rate, k = args.vehicles, args.rate, args.speedup
    base = args.client_base
    clock = MissionClock(k)
    # the first heartbeat waits 10 wall s at any speed-up: the SITL process may start slowly on a loaded machine
    config = FlightConfig(speedup=k, timeouts=Timeouts(heartbeat_s=10.0 * max(1.0, k), land_s=120), progress_interval_s=1e9)
    bridge_plan = _plan(n, args.duration, rate, args.altitude)
    mavsdk_plan = _plan(1, args.duration, rate, args.altitude)
    bridge = Flight(bridge_plan, [PymavlinkBackend(f"uav{i}", f"udpin://127.0.0.1:{base + i}", clock) for i in range(n)],
                    clock, config)
    via_mavsdk = Flight(mavsdk_plan, [MavsdkBackend(f"uav{n}", f"udpin://127.0.0.1:{base + n}", clock)], clock, config)
    own = _mavsdk_own_stream(f"udpin://127.0.0.1:{base + n + 1}", args.duration, args.altitude)
    import gc

    pauses: list[float] = []
    started: list[float] = []

    def on_gc(phase: str, info: dict) -> None:
        if info.get("generation") == 2:
            if phase == "start":
                started.append(time.perf_counter())
            elif started:
                pauses.append(time.perf_counter() - started.pop())

    gc.callbacks.append(on_gc)
    r_bridge, r_mavsdk, own_window = await asyncio.gather(bridge.run(), via_mavsdk.run(), own)
    gc.callbacks.remove(on_gc)
    print("gen-2 GC passes during the run (ms; the first is the bridge's own collect before freezing the heap): "
          + ", ".join(f"{p * 1e3:.1f}" for p in pauses), file=sys.stderr)
    for r in (r_bridge, r_mavsdk):
        if r.error is not None:
            raise RuntimeError(f"flight failed: {r.error}")
    return {"bridge": (r_bridge, build_report(r_bridge, "pymavlink", []).to_json()),
            "mavsdk": (r_mavsdk, build_report(r_mavsdk, "mavsdk", []).to_json()), "own_window": own_window}


def rerun_overhead(speedup: float, repeats: int, port_offset: int) -> int:
    """The default mission flown with and without ``--rerun save:`` (alternating); setpoint rate and jitter."""
    import statistics
    import tempfile

    from mecflight.flying import fly

    runs: dict[str, list[tuple[float, float]]] = {"without": [], "with": []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats):
            for label in ("without", "with"):
                sink = f"save:{tmp}/run{i}.rrd" if label == "with" else None
                report = fly(None, method="local", speedup=speedup, out_dir=f"{tmp}/{label}{i}", rerun=sink,
                             sitl_port_offset=port_offset)
                rates = [u["setpoint_rate_hz"] for u in report.data["uavs"]]
                p99 = [u["setpoint_jitter_p99_ms"] for u in report.data["uavs"]]
                runs[label].append((min(rates), max(p99)))
                print(f"run {i} {label:>7} --rerun save: rate {min(rates):.3f} Hz, p99 jitter {max(p99):.2f} ms", flush=True)
    rate = {k: statistics.median(r for r, _ in v) for k, v in runs.items()}
    jitter = {k: statistics.median(j for _, j in v) for k, v in runs.items()}
    ratio = rate["with"] / rate["without"]
    print(f"median setpoint rate: without {rate['without']:.3f} Hz, with {rate['with']:.3f} Hz, ratio {ratio:.4f} "
          f"({'within' if abs(ratio - 1) <= 0.05 else 'OUTSIDE'} 5 %); p99 jitter {jitter['without']:.2f} vs {jitter['with']:.2f} ms")
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--rerun-overhead", action="store_true",
                   help="instead: fly the default mission with and without --rerun save: and compare setpoint rates")
    p.add_argument("--repeats", type=int, default=2, help="with --rerun-overhead: pairs of flights (default 2)")
    p.add_argument("--vehicles", type=int, default=10)
    p.add_argument("--rate", type=float, default=50.0, help="setpoint rate, Hz (default 50)")
    p.add_argument("--duration", type=float, default=60.0, help="mission seconds of slots to fly (default 60)")
    p.add_argument("--speedup", type=float, default=1.0)
    p.add_argument("--altitude", type=float, default=20.0, help="mission altitude, m (low, to keep the climb short)")
    p.add_argument("--port-offset", type=int, default=500, help="SITL port offset (default 500)")
    p.add_argument("--client-base", type=int, default=16600, help="first loopback port the clients listen on")
    p.add_argument("--json", default=None, help="write the figures here too")
    p.add_argument("--epoll", action="store_true", help="use asyncio's default (epoll, ms timers) loop instead of the bridge's")
    args = p.parse_args(argv)
    if args.rerun_overhead:
        return rerun_overhead(args.speedup if args.speedup != 1.0 else 5.0, args.repeats, args.port_offset)
    if not 1 <= args.vehicles <= 20:
        p.error("--vehicles must be in 1..20")
    inst = instances(args.vehicles)
    n_total = max(inst) + 1

    # The SITL's homes where the plans start, so no vehicle has a long transit before its run-up.
    import shutil
    import tempfile

    from planner.scenario import Scenario

    bridge_starts = [list(q) for q in _plan(args.vehicles, args.duration, args.rate, args.altitude).scenario.uav.start_pos_m]
    mavsdk_start = list(_plan(1, args.duration, args.rate, args.altitude).scenario.uav.start_pos_m[0])
    starts = [[50.0 * i, 50.0] for i in range(n_total)]  # unused instances out of the way
    for k, i in enumerate(inst):
        starts[i] = bridge_starts[k] if k < args.vehicles else (mavsdk_start if k == args.vehicles else [100.0, 100.0])
    field = Path(tempfile.mkdtemp(prefix="bench_bridge_")) / "field.toml"
    field.write_text(Scenario().replace(uav={"count": n_total, "start_pos_m": starts, "separation_min_m": 0.0}).to_toml())
    sitl = subprocess.Popen([sys.executable, "-m", "mecflight", "sitl", "--scenario", str(field), "--count", str(n_total),
                             "--speedup", str(args.speedup), "--port-offset", str(args.port_offset)], cwd=ROOT,
                            stdout=subprocess.DEVNULL)
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    stop = ctx.Event()
    tap = ctx.Process(target=tap_main, args=(inst, args.port_offset, args.client_base, child, stop), daemon=True)
    tap.start()
    try:
        reply = parent.recv() if parent.poll(20) else "did not start within 20 s"
        if reply != "ready":
            print(f"--port-offset: {args.port_offset}: the wire tap {reply}", file=sys.stderr)
            return 2
        t_start = time.monotonic()
        cpu_start = time.process_time()
        from mecflight.bridge.clock import precise_loop

        with asyncio.Runner(loop_factory=precise_loop if not args.epoll else None) as runner:
            out = runner.run(_run(args))
        wall = time.monotonic() - t_start
        cpu = time.process_time() - cpu_start
        stop.set()
        if not parent.poll(30):
            raise RuntimeError("the wire tap did not report")
        stamps = parent.recv()
    finally:
        stop.set()
        tap.join(10)
        sitl.terminate()
        try:
            sitl.wait(10)
        except subprocess.TimeoutExpired:
            sitl.kill()
        shutil.rmtree(field.parent, ignore_errors=True)

    r_bridge, rep_bridge = out["bridge"]
    r_mavsdk, rep_mavsdk = out["mavsdk"]
    w_bridge, w_mavsdk = _wall_window(r_bridge), _wall_window(r_mavsdk)
    rows = []
    for i in range(args.vehicles):
        rows.append({"stream": f"bridge uav{i}", **_stream_stats(stamps[i], args.rate * args.speedup, w_bridge),
                     "send_p99_ms": rep_bridge["uavs"][i]["setpoint_jitter_p99_ms"]})
    rows.append({"stream": "MAVSDK offboard (our calls)", **_stream_stats(stamps[args.vehicles], args.rate * args.speedup, w_mavsdk),
                 "send_p99_ms": rep_mavsdk["uavs"][0]["setpoint_jitter_p99_ms"]})
    rows.append({"stream": "MAVSDK own 20 Hz resend", **_stream_stats(stamps[args.vehicles + 1], 20.0, out["own_window"]),
                 "send_p99_ms": None})
    bridge_p99 = [r["jitter_p99_ms"] for r in rows[:args.vehicles] if r["jitter_p99_ms"] is not None]
    summary = {"vehicles": args.vehicles, "rate_hz": args.rate, "duration_s": args.duration, "speedup": args.speedup,
               "wall_s": round(wall, 1), "bridge_process_cpu_s": round(cpu, 1), "bridge_worst_p99_ms": max(bridge_p99) if bridge_p99 else None,
               "mavsdk_calls_p99_ms": rows[-2]["jitter_p99_ms"], "mavsdk_own_p99_ms": rows[-1]["jitter_p99_ms"],
               "streams": rows}
    print(f"{'stream':<30}{'n':>7}{'s':>8}{'rate Hz':>10}{'p50 ms':>9}{'p99 ms':>9}{'max ms':>9}{'send p99':>10}")
    for r in rows:
        def f(x):
            return "-" if x is None else f"{x:g}"
        print(f"{r['stream']:<30}{r['n']:>7}{f(r.get('seconds')):>8}{f(r['rate_hz']):>10}{f(r['jitter_p50_ms']):>9}"
              f"{f(r['jitter_p99_ms']):>9}{f(r['max_ms']):>9}{f(r['send_p99_ms']):>10}")
    print(f"bridge worst p99 {summary['bridge_worst_p99_ms']} ms; MAVSDK (our calls) p99 {summary['mavsdk_calls_p99_ms']} ms; "
          f"MAVSDK own stream p99 {summary['mavsdk_own_p99_ms']} ms; wall {summary['wall_s']} s, "
          f"bridge process CPU {summary['bridge_process_cpu_s']} s")
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
