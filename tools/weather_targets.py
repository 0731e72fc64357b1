#!/usr/bin/env python3
"""Measure the wind-and-sensors targets on the default scenario, in virtual time (docs/results.md).

For each seed: plan the default scenario, fly it in a world with steady wind (8 m/s from the west),
moderate Dryden turbulence and GPS noise σ 0.5 m (turbulence and GPS seeded with the seed), and
report every vehicle's true and estimated tracking at slot boundaries, whether all landed, and the
setpoint speed check. With ``--energy`` it also flies, in steady wind alone, the still-air plan and
the wind-aware plan (the scenario's forecast ``[wind]`` set to the world's), and compares their
planned and flown propulsion energy (the SITL's exact battery energy over the horizon).

    python tools/weather_targets.py --seeds 0-4
    python tools/weather_targets.py --seeds 0-4 --energy
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from planner.scenario import Scenario

from mecflight.flying import fly
from mecflight.planning import plan as plan_mission
from mecflight.world import world_from_dict

WIND = {"speed_m_s": 8.0, "from_deg": 270.0}


def _seeds(text: str) -> list[int]:
    if "-" in text:
        lo, hi = text.split("-")
        return list(range(int(lo), int(hi) + 1))
    return [int(x) for x in text.split(",")]


def _quiet(line: str) -> None:
    pass


def tracking_row(seed: int, out: Path) -> dict:
    world = world_from_dict({"wind": WIND, "turbulence": {"intensity": "moderate", "seed": seed},
                             "gps": {"noise_m": 0.5, "seed": seed}}, source="breeze")
    plan = plan_mission(Scenario.default(), "jtoratc", seed)
    t0 = time.perf_counter()
    report = fly(plan, speedup="max", out_dir=out / f"track{seed}", world=world, say=_quiet)
    data = report.data
    rows = data["weather"]["uavs"]
    return {"seed": seed, "landed": all(u["landed"] for u in data["uavs"]),
            "speed_ok": data["setpoints"]["speed_check"]["ok"],
            "true_rms_m": max(r["tracking_true_rms_m"] for r in rows),
            "true_max_m": max(r["tracking_true_max_m"] for r in rows),
            "est_rms_m": max(r["tracking_estimate_rms_m"] for r in rows),
            "wind_max_m_s": max(r["wind_max_m_s"] for r in rows), "wall_s": time.perf_counter() - t0}


def energy_row(seed: int, out: Path) -> dict:
    world = world_from_dict({"wind": WIND}, source="steady")
    still = plan_mission(Scenario.default(), "jtoratc", seed)
    aware = plan_mission(Scenario.default().replace(wind=WIND), "jtoratc", seed)
    row: dict = {"seed": seed}
    for name, plan in (("still", still), ("aware", aware)):
        report = fly(plan, speedup="max", out_dir=out / f"{name}{seed}", world=world, say=_quiet)
        w = report.data["weather"]["uavs"]
        row[f"{name}_planned_j"] = sum(r["planned_energy_j"] for r in w)
        row[f"{name}_flown_j"] = sum(r["flown_energy_sitl_j"] for r in w)
        row[f"{name}_objective"] = plan.metrics.objective
    return row


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", default="0-4")
    p.add_argument("--energy", action="store_true", help="also compare the still-air and the wind-aware plan")
    p.add_argument("--no-tracking", action="store_true", help="only the energy comparison")
    args = p.parse_args()
    seeds = _seeds(args.seeds)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        print("seed | landed | speed check | true RMS m | true max m | estimate RMS m | max wind m/s | wall s")
        for seed in [] if args.no_tracking else seeds:
            r = tracking_row(seed, out)
            print(f"{r['seed']} | {r['landed']} | {r['speed_ok']} | {r['true_rms_m']:.3f} | {r['true_max_m']:.3f} | "
                  f"{r['est_rms_m']:.3f} | {r['wind_max_m_s']:.2f} | {r['wall_s']:.1f}", flush=True)
        if args.energy:
            print("seed | still-air planned J | flown J | flown/planned | wind-aware planned J | flown J | "
                  "flown/planned | aware/still flown")
            for seed in seeds:
                r = energy_row(seed, out)
                print(f"{seed} | {r['still_planned_j']:.0f} | {r['still_flown_j']:.0f} | "
                      f"{r['still_flown_j'] / r['still_planned_j']:.4f} | {r['aware_planned_j']:.0f} | "
                      f"{r['aware_flown_j']:.0f} | {r['aware_flown_j'] / r['aware_planned_j']:.4f} | "
                      f"{r['aware_flown_j'] / r['still_flown_j']:.4f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
