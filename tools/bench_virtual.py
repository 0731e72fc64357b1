"""Benchmark virtual-time flights (``mecflight fly --speedup max``) against real time.

    python tools/bench_virtual.py                        # default mission at max vs x20, then 2, 6, 10, 20 UAVs
    python tools/bench_virtual.py --vehicles 2,6 --no-realtime
    python tools/bench_virtual.py --json bench.json

1. The default scenario (2 UAVs, ``local`` plan) flown on the built-in SITL at ``--speedup max`` and at
   ``--speedup 20`` (loopback UDP): wall time of the flight (take-off to landing, as the report's
   ``clock.wall_s``), mission time, the ratio, and the tracking RMS. Target: ≤ 4 s wall at max on a
   quiet machine, tracking RMS ≤ 0.5 m.
2. The default scenario with N UAVs (start points spread by the scenario, no separation limit) at
   max: vehicle-mission-seconds per wall second, N × mission_s / wall_s. Past 10 UAVs the in-process
   network takes instances 11+ (instance 10's API port is PX4's GCS port).

Each flight runs in this process, one after the other; the wall times include the bridge, the
dispatcher and the SITL, not planning. Run it on a quiet machine for the target figures.
"""

from __future__ import annotations

import argparse
import json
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
    from mecflight.planning import make_plan
    from planner.scenario import Scenario

    if n_uav is None:
        return make_plan(None, "local", 0)
    return make_plan(Scenario().replace(uav={"count": n_uav, "separation_min_m": 0.0}), "local", 0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicles", default="2,6,10,20", help="UAV counts for the scaling runs (default 2,6,10,20)")
    ap.add_argument("--realtime", type=float, default=20.0, help="the real-time speed-up to compare with (default 20)")
    ap.add_argument("--no-realtime", action="store_true", help="skip the real-time flight")
    ap.add_argument("--json", default=None, metavar="PATH", help="also write the figures as JSON")
    args = ap.parse_args(argv)
    counts = [int(x) for x in args.vehicles.split(",") if x.strip()]
    out: dict = {"default": {}, "scaling": []}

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

    print("scaling at --speedup max (vehicle-mission-seconds per wall second)")
    for n in counts:
        r = _flight(_plan(n), "max")
        r["vehicle_mission_s_per_wall_s"] = round(n * r["mission_s"] / r["wall_s"], 1)
        out["scaling"].append(r)
        print(f"  {n:3d} UAVs: {r['mission_s']:6.1f} s mission in {r['wall_s']:6.2f} s wall -> "
              f"{r['vehicle_mission_s_per_wall_s']:7.1f} vehicle-s/s  RMS <= {r['rms_max_m']:.3f} m  ok={r['ok']}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
