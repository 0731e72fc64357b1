"""Benchmark virtual-time flights (``mecflight fly --speedup max``) against real time.

    python tools/bench_virtual.py                        # default mission at max vs x20, then 2, 6, 10, 20 UAVs
    python tools/bench_virtual.py --vehicles 2,6 --no-realtime
    python tools/bench_virtual.py --json bench.json
    python tools/bench_virtual.py --fleet 10,39,100 --no-default --vehicles ""   # the fleet-scale flights only

1. The default scenario (2 UAVs, ``local`` plan) flown on the built-in SITL at ``--speedup max`` and at
   ``--speedup 20`` (loopback UDP): wall time of the flight (take-off to landing, as the report's
   ``clock.wall_s``), mission time, the ratio, and the tracking RMS. Target: ≤ 4 s wall at max on a
   quiet machine, tracking RMS ≤ 0.5 m.
2. The default scenario with N UAVs (start points spread by the scenario, no separation limit) at
   max: vehicle-mission-seconds per wall second, N × mission_s / wall_s. Past 10 UAVs the in-process
   network takes instances 11+ (instance 10's API port is PX4's GCS port).

3. ``--fleet``: the fleet-scale scenarios of issue 23, each in a child process of its own (so its peak memory
   is its own): the default scenario with ``uav.count`` M, ``users.count`` 4·M and
   ``users.task_probability`` 0.6, start points by the scenario's rule, planned with ``local`` (the flight's
   cost does not depend on the method; M > 64 is built with ``dataclasses.replace``, past the scenario
   file's bound). Printed: wall and CPU time of the flight, mission seconds, × real time on both, the
   network's datagrams sent / dropped for want of an endpoint, the telemetry frames not built because
   nobody listened (the GCS links'), peak RSS, and whether every vehicle landed and none was lost.
   Targets: M39 ≥ 20× real time, M100 completes at ≥ 5×. The CPU-time ratio is what a quiet machine's
   wall-clock ratio would be; on a loaded one the wall time is longer, the flight the same.

Each flight runs in this process, one after the other (``--fleet`` ones in child processes); the wall
times include the bridge, the dispatcher and the SITL, not planning. Run it on a quiet machine for the
target figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _quiet(line: str) -> None:
    pass


def _flight(plan, speedup, port_offset: int = 0) -> dict:
    from mecflight.flying import fly

    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        report = fly(plan, speedup=speedup, out_dir=out, sitl_port_offset=port_offset, say=_quiet)
        total_s = time.perf_counter() - t0
    d = report.data
    rms = [u["tracking_rms_m"] for u in d["uavs"]]
    return {"speedup": speedup, "uavs": len(d["uavs"]), "ok": report.ok, "mission_s": d["clock"]["mission_s"],
            "wall_s": d["clock"]["wall_s"], "call_s": round(total_s, 3),
            "rms_max_m": max(r for r in rms if r is not None) if all(r is not None for r in rms) else None,
            "jumps": d["clock"].get("jumps")}


def _plan(n_uav: int | None):
    from mecflight.planning import plan as plan_mission
    from planner.scenario import Scenario

    if n_uav is None:
        return plan_mission(None, "local", 0)
    return plan_mission(Scenario().replace(uav={"count": n_uav, "separation_min_m": 0.0}), "local", 0)


FLEET_TARGETS = {39: 20.0, 100: 5.0}  # × real time (issue 23)


def fleet_scenario(n_uav: int):
    """The default scenario with M UAVs, 4·M users at task probability 0.6 (the offered load ≈ 0.75 of the fleet's
    compute); past the scenario file's bound on ``uav.count`` by ``dataclasses.replace``."""
    from planner.scenario import Scenario, default_start_positions

    s = Scenario().replace(users={"count": 4 * n_uav, "task_probability": 0.6})
    starts = default_start_positions(n_uav, s.area.size_x_m, s.area.size_y_m)
    return dataclasses.replace(s, uav=dataclasses.replace(s.uav, count=n_uav, start_pos_m=starts))


def fleet_flight(n_uav: int) -> dict:
    """One fleet-scale flight in this process: the figures of item 3 of the module docstring."""
    from mecflight.flying import fly
    from mecflight.planning import plan as plan_mission

    plan = plan_mission(fleet_scenario(n_uav), "local", 0)
    with tempfile.TemporaryDirectory() as out:
        wall0, cpu0 = time.perf_counter(), time.process_time()
        report = fly(plan, speedup="max", out_dir=out, say=_quiet)
        wall_s, cpu_s = time.perf_counter() - wall0, time.process_time() - cpu0
    d = report.data
    mission_s = d["clock"]["mission_s"]
    return {"uavs": n_uav, "ok": report.ok, "mission_s": mission_s, "wall_s": round(wall_s, 2),
            "cpu_s": round(cpu_s, 2), "x_wall": round(mission_s / wall_s, 2), "x_cpu": round(mission_s / cpu_s, 2),
            "datagrams": d["clock"]["datagrams"], "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024,
            "landed": sum(bool(u["landed"]) for u in d["uavs"]), "lost": sum(bool(u["lost"]) for u in d["uavs"])}


def _fleet_in_child(n_uav: int) -> dict:
    run = subprocess.run([sys.executable, __file__, "--one-fleet", str(n_uav)], capture_output=True, text=True,
                         check=False, timeout=7200)
    if run.returncode != 0:
        raise SystemExit(f"M{n_uav}: the flight failed: {run.stderr.strip().splitlines()[-1:]}")
    return json.loads(run.stdout.strip().splitlines()[-1])


def _print_fleet(r: dict) -> None:
    n, dg = r["uavs"], r["datagrams"]
    target = FLEET_TARGETS.get(n)
    verdict = "" if target is None else (f"  {'PASS' if r['x_cpu'] >= target and r['ok'] else 'MISS'} "
                                         f"(target >= {target:g}x on a quiet machine: the CPU ratio)")
    print(f"  M{n:<3d} U{4 * n:<3d}: {r['mission_s']:6.1f} s mission  wall {r['wall_s']:7.1f} s ({r['x_wall']:5.2f}x)  "
          f"CPU {r['cpu_s']:7.1f} s ({r['x_cpu']:5.2f}x)  datagrams {dg['sent']} sent, {dg['no_endpoint']} to no "
          f"endpoint, {dg.get('unheard_frames', 0)} frames unheard  peak {r['peak_rss_mib']} MiB  "
          f"landed {r['landed']}/{n}, lost {r['lost']}  ok={r['ok']}{verdict}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicles", default="2,6,10,20", help="UAV counts for the scaling runs (default 2,6,10,20)")
    ap.add_argument("--realtime", type=float, default=20.0, help="the real-time speed-up to compare with (default 20)")
    ap.add_argument("--no-realtime", action="store_true", help="skip the real-time flight")
    ap.add_argument("--json", default=None, metavar="PATH", help="also write the figures as JSON")
    ap.add_argument("--fleet", default="", help="fleet-scale flights, UAV counts (e.g. 10,39,100; default none)")
    ap.add_argument("--no-default", action="store_true", help="skip the default mission")
    ap.add_argument("--one-fleet", type=int, default=None, help=argparse.SUPPRESS)  # the child of --fleet
    args = ap.parse_args(argv)
    if args.one_fleet is not None:
        print(json.dumps(fleet_flight(args.one_fleet)))
        return 0
    counts = [int(x) for x in args.vehicles.split(",") if x.strip()]
    fleet = [int(x) for x in args.fleet.split(",") if x.strip()]
    out: dict = {"default": {}, "scaling": [], "fleet": []}
    if not args.no_default:
        _default(args, out)
    if counts:
        print("scaling at --speedup max (vehicle-mission-seconds per wall second)")
    for n in counts:
        r = _flight(_plan(n), "max")
        r["vehicle_mission_s_per_wall_s"] = round(n * r["mission_s"] / r["wall_s"], 1)
        out["scaling"].append(r)
        print(f"  {n:3d} UAVs: {r['mission_s']:6.1f} s mission in {r['wall_s']:6.2f} s wall -> "
              f"{r['vehicle_mission_s_per_wall_s']:7.1f} vehicle-s/s  RMS <= {r['rms_max_m']:.3f} m  ok={r['ok']}")
    if fleet:
        print("fleet scale at --speedup max (default scenario, 4 users per UAV, task probability 0.6, local plan)")
    for n in fleet:
        r = _fleet_in_child(n)
        out["fleet"].append(r)
        _print_fleet(r)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


def _default(args, out: dict) -> None:
    plan = _plan(None)
    virtual = _flight(plan, "max")
    out["default"]["max"] = virtual
    print(f"default mission (2 UAVs, {virtual['mission_s']:.1f} s mission time incl. take-off and landing)")
    print(f"  --speedup max : {virtual['wall_s']:6.2f} s wall  ({virtual['mission_s'] / virtual['wall_s']:6.1f}x real time)"
          f"  tracking RMS <= {virtual['rms_max_m']:.3f} m  ok={virtual['ok']}"
          f"  {'PASS' if virtual['wall_s'] <= 4.0 and virtual['rms_max_m'] <= 0.5 else 'MISS'} (target <= 4 s, <= 0.5 m)")
    if not args.no_realtime:
        real = _flight(plan, args.realtime, port_offset=700)
        out["default"]["realtime"] = real
        print(f"  --speedup {args.realtime:g}  : {real['wall_s']:6.2f} s wall  ({real['mission_s'] / real['wall_s']:6.1f}x real time)"
              f"  tracking RMS <= {real['rms_max_m']:.3f} m  ok={real['ok']}")
        print(f"  max is {real['wall_s'] / virtual['wall_s']:.1f}x faster than x{args.realtime:g}")


if __name__ == "__main__":
    raise SystemExit(main())
