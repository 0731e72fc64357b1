"""Cost of rerun logging in the fly loop: per-call overhead at 20 Hz × M UAVs.

    python tools/bench_viz.py                     # M = 2, 6, 16; 120 s of mission at 20 Hz
    python tools/bench_viz.py --uavs 4 --seconds 600 --sink save:/tmp/bench.rrd

Each tick logs, per UAV, what the fly loop logs: a setpoint, a flown position and
a tracking error (3 calls), plus a queue length per UAV once a second and a link
event every few seconds. The loop runs as fast as it can, but the recorder's
flush clock is the mission clock, so batches are as large as they are in a real
1× flight. Three variants: ``null`` (no --rerun), ``buffered`` (mecflight.viz,
the real thing) and ``naive`` (one ``rr.log`` per sample with ``set_time``, what
the recorder avoids). Reported per call: mean, median, p99 and max (a flush
lands on one call), and the share of one core the logging takes in real time.

For the bridge benchmark: :func:`compare_setpoint_rates` runs the caller's
flight with a NullRecorder and with a real recorder, alternately, and reports
both setpoint rates and whether they agree within 5 %::

    from tools.bench_viz import compare_setpoint_rates
    result = compare_setpoint_rates(lambda rec: run_sitl_flight(recorder=rec), sink="save:/tmp/b.rrd")
    print(result.line()); assert result.ok
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from planner.scenario import Scenario
from mecflight.planning import plan as plan_mission
from mecflight.viz import NullRecorder, make_recorder

__all__ = ["CallStats", "RateComparison", "compare_setpoint_rates", "measure_call_overhead", "main"]


@dataclass(frozen=True)
class CallStats:
    variant: str
    n_uav: int
    rate_hz: float
    calls: int
    mean_us: float
    median_us: float
    p99_us: float
    max_us: float
    max_warm_us: float  # worst call after the first 2 s (first uses inside rerun excluded)
    close_s: float  # final flush + sink finish
    core_share: float  # fraction of one core spent logging at 1× speed

    def line(self) -> str:
        return (f"{self.variant:9s} M={self.n_uav:<3d} {self.calls:8d} calls  mean {self.mean_us:7.2f} µs  "
                f"median {self.median_us:5.2f}  p99 {self.p99_us:7.2f}  max {self.max_us:8.1f}  "
                f"max after 2 s {self.max_warm_us:7.1f} µs  "
                f"close {self.close_s * 1e3:6.1f} ms  core {100 * self.core_share:6.3f} %")


class _MissionClock:
    def __init__(self) -> None:
        self.t_s = 0.0

    def __call__(self) -> float:
        return self.t_s


class _NaiveRecorder:
    """One rr.log per sample: the baseline the buffered recorder is measured against."""

    def __init__(self, path: Path) -> None:
        import rerun as rr

        self._rr = rr
        self._rec = rr.RecordingStream("mecflight-bench", recording_id=uuid.uuid4())
        self._rec.save(path)

    def _at(self, t_s: float) -> None:
        self._rec.set_time("mission_time", duration=t_s)

    def log_setpoint(self, m, t_s, pos):
        self._at(t_s)
        self._rec.log(f"world/uav/{m}/setpoint", self._rr.Points3D([pos]))

    def log_flown(self, m, t_s, pos):
        self._at(t_s)
        self._rec.log(f"world/uav/{m}/flown", self._rr.Points3D([pos]))

    def log_tracking_error(self, m, t_s, err):
        self._at(t_s)
        self._rec.log(f"metrics/tracking_error_m/{m}", self._rr.Scalars(err))

    def log_queue(self, m, t_s, n):
        self._at(t_s)
        self._rec.log(f"metrics/queue/{m}", self._rr.Scalars(n))

    def log_link(self, u, m, t_s):
        pass

    def close(self):
        self._rec.flush()
        self._rec.disconnect()


def _bench_plan(n_uav: int):
    sc = Scenario().replace(uav={"count": n_uav}, users={"count": max(8, 2 * n_uav)})
    return plan_mission(sc, "local", 0)


def measure_call_overhead(variant: str, n_uav: int, *, rate_hz: float = 20.0, seconds: float = 120.0,
                          sink: str | None = None) -> CallStats:
    """Time every logging call of a synthetic flight; ``variant`` is null, buffered or naive."""
    plan = _bench_plan(n_uav)
    clock = _MissionClock()
    tmp = None
    if sink is None and variant != "null":
        tmp = tempfile.TemporaryDirectory()
        sink = f"save:{Path(tmp.name) / f'bench_{variant}_{n_uav}.rrd'}"
    if variant == "null":
        rec = NullRecorder()
    elif variant == "buffered":
        rec = make_recorder(sink, layout="flight", clock=clock)
        rec.log_plan(plan, planned_links=False)
    elif variant == "naive":
        rec = _NaiveRecorder(Path(sink.split(":", 1)[1]))
    else:
        raise ValueError(f"variant must be null, buffered or naive, got {variant!r}")

    rng = np.random.default_rng(0)
    altitude = plan.scenario.uav.altitude_m
    n_tick = int(seconds * rate_hz)
    pos = np.concatenate([plan.decisions.pos_m, np.full(plan.decisions.pos_m.shape[:2] + (1,), altitude)], axis=2)
    slot_of_tick = np.minimum((np.arange(n_tick) / rate_hz // plan.scenario.time.slot_s).astype(int),
                              plan.scenario.time.n_slots - 1)
    noise = rng.normal(0.0, 1.0, (n_tick, n_uav, 3))
    n_user = plan.scenario.users.count
    per_link = max(1, int(3 * rate_hz))
    samples: list[float] = []
    warm_from = 0
    perf = time.perf_counter_ns
    for k in range(n_tick):
        t_s = k / rate_hz
        clock.t_s = t_s
        if k == int(2 * rate_hz):
            warm_from = len(samples)
        n = slot_of_tick[k]
        for m in range(n_uav):
            sp = pos[m, n]
            fl = sp + noise[k, m]
            err = float(np.linalg.norm(noise[k, m]))
            t0 = perf()
            rec.log_setpoint(m, t_s, sp)
            t1 = perf()
            rec.log_flown(m, t_s, fl)
            t2 = perf()
            rec.log_tracking_error(m, t_s, err)
            t3 = perf()
            samples += [(t1 - t0) / 1e3, (t2 - t1) / 1e3, (t3 - t2) / 1e3]
            if k % int(rate_hz) == 0:
                t0 = perf()
                rec.log_queue(m, t_s, k % 5)
                samples.append((perf() - t0) / 1e3)
        if k % per_link == 0:
            u = (k // per_link) % n_user
            t0 = perf()
            rec.log_link(u, (k // per_link) % n_uav, t_s)
            samples.append((perf() - t0) / 1e3)
        elif k % per_link == per_link // 2:
            t0 = perf()
            rec.log_link(((k - per_link // 2) // per_link) % n_user, None, t_s)
            samples.append((perf() - t0) / 1e3)
    t0 = time.perf_counter()
    rec.close()
    close_s = time.perf_counter() - t0
    if tmp is not None:
        tmp.cleanup()
    arr = np.asarray(samples)
    total_s = arr.sum() / 1e6 + close_s
    return CallStats(variant, n_uav, rate_hz, arr.size, float(arr.mean()), float(np.median(arr)),
                     float(np.percentile(arr, 99)), float(arr.max()), float(arr[warm_from:].max()), close_s,
                     total_s / seconds)


@dataclass(frozen=True)
class RateComparison:
    rate_without_hz: float
    rate_with_hz: float
    sink: str
    tolerance: float

    @property
    def change(self) -> float:
        """Relative change of the setpoint rate when logging (negative = slower)."""
        return self.rate_with_hz / self.rate_without_hz - 1.0

    @property
    def ok(self) -> bool:
        return abs(self.change) <= self.tolerance

    def line(self) -> str:
        return (f"setpoint rate without --rerun {self.rate_without_hz:.3f} Hz, with --rerun {self.sink} "
                f"{self.rate_with_hz:.3f} Hz ({100 * self.change:+.2f} %, limit ±{100 * self.tolerance:g} %): "
                f"{'ok' if self.ok else 'TOO SLOW'}")


def compare_setpoint_rates(run_flight: Callable[[NullRecorder], float], *, sink: str = "save:",
                           repeats: int = 3, tolerance: float = 0.05,
                           layout: str = "flight") -> RateComparison:
    """Run ``run_flight(recorder) -> achieved setpoint rate [Hz]`` with and without a recorder.

    Runs alternate (without, with, without, ...) so drift hits both; the medians are compared.
    ``run_flight`` must log through the recorder it is given and must not close it. A sink of
    ``"save:"`` writes to a temporary file.
    """
    without, with_ = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats):
            without.append(float(run_flight(NullRecorder())))
            spec = f"save:{Path(tmp) / f'run{i}.rrd'}" if sink == "save:" else sink
            rec = make_recorder(spec, layout=layout)  # type: ignore[arg-type]
            try:
                with_.append(float(run_flight(rec)))
            finally:
                rec.close()
    return RateComparison(statistics.median(without), statistics.median(with_), sink, tolerance)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--uavs", type=int, nargs="+", default=[2, 6, 16])
    parser.add_argument("--seconds", type=float, default=120.0, help="mission seconds per run")
    parser.add_argument("--rate-hz", type=float, default=20.0)
    parser.add_argument("--variants", nargs="+", default=["null", "buffered", "naive"])
    parser.add_argument("--sink", default=None, help="recorder sink (default: a temporary save:...rrd)")
    args = parser.parse_args(argv)
    print(f"{args.seconds:g} s of mission at {args.rate_hz:g} Hz; per call: setpoint, flown, tracking error "
          f"per UAV and tick, queue per UAV per second, a link event every 1.5 s")
    for n_uav in args.uavs:
        for variant in args.variants:
            print(measure_call_overhead(variant, n_uav, rate_hz=args.rate_hz, seconds=args.seconds,
                                        sink=args.sink).line(), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
