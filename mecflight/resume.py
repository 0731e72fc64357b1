"""``fly --resume DIR``: pick up a mission whose ground station died (docs/reliability.md, "Resume").

What a fly job leaves in its out dir for this (:class:`RunLog`):

* ``plan.json``: the plan flown, written at the start;
* ``run.json`` (``mecflight.run/1``, written atomically): the vehicle URLs, the speed-up and the options that
  decide the flight, and one *segment* per controller that flew it: its clock's Unix epoch, its timeline
  ``t0_s`` on its own clock and, per vehicle, ``boot_minus_clock_s``: the vehicle's time_boot (s) minus that
  clock at the same instant (the least-delayed telemetry). The vehicles' boot clocks outlive the controller, so
  ``t0_s + boot_minus_clock_s[i]`` is slot −``mission_start_s`` on vehicle i's own clock, for every later
  controller too;
* ``jobs.csv``, the journal (:mod:`mecflight.journal`), and one tlog per vehicle and segment
  (``uav<i>.tlog``, then ``uav<i>.resume<k>.tlog``).

A resumed controller (:class:`ResumedFlight`) connects as ``fly`` does (heartbeat, rates, clock check, home),
puts the timeline's t = 0 where the vehicles' clocks say it is, starts the dispatcher from the journal
(:meth:`mecflight.dispatch.Dispatcher.resume_from`) and then, per vehicle, by what it finds: armed in a hold mode
(the autopilot's offboard-loss failsafe, COM_OBL_RC_ACT = Hold) → streams the current timeline sample, takes
OFFBOARD/GUIDED back and follows the rest of the timeline; armed and landing or returning (the failsafe acted) →
waits until it is down; on the ground → reported, and with ``relaunch`` armed, taken off and put back on the
timeline. The report's ``resume`` block has the gap (mission time with no controller) and what was found.
"""

from __future__ import annotations

import json
import math
import statistics
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from planner.errors import InputError
from planner.plan import Plan, read_plan, write_plan

from mecflight.atomic import write_text
from mecflight.bridge.common import FlightError, LandedState, PositionVelocityNed, Telemetry, columns, mode_name
from mecflight.bridge.flight import Flight, VehicleRun
from mecflight.bridge.tlog import read_tlog
from mecflight.journal import Journal, JournalState, read_journal

__all__ = ["RUN_FILE", "RUN_SCHEMA", "ResumeContext", "ResumedFlight", "RunLog", "load_resume", "resume_options",
           "run_options"]

RUN_FILE = "run.json"
RUN_SCHEMA = "mecflight.run/1"
HOLD_MODES = frozenset({"AUTO.LOITER", "POSCTL", "ALTCTL", "OFFBOARD", "LOITER", "POSHOLD", "BRAKE", "ALT_HOLD",
                        "GUIDED"})
_RECENT_ROWS = 60  # telemetry rows the clock offset is taken from (3 s at 20 Hz)


def boot_minus_clock_s(tel: Telemetry) -> float:
    """time_boot − mission clock (s) for one vehicle: the largest over recent LOCAL_POSITION_NED rows, since a
    message's delay only makes its arrival later (the least-delayed row is nearest the truth)."""
    rows = columns(tel.local[-_RECENT_ROWS:], PositionVelocityNed)
    if len(rows.t_s) == 0:
        return math.nan
    return float(np.max(rows.boot_s - rows.t_s))


@dataclass(frozen=True)
class ResumeContext:
    """What ``fly --resume`` read from DIR: the run file, the journal's state, which segment this is."""

    out: Path
    run: dict[str, Any]
    journal: JournalState
    relaunch: bool = False

    @property
    def segment(self) -> int:
        return len(self.run["segments"])

    def boot_t0_s(self) -> list[float]:
        """(n_uav,) the timeline's t = 0 on each vehicle's boot clock."""
        first = self.run["segments"][0]
        return [first["t0_s"] + c for c in first["boot_minus_clock_s"]]


def run_options(opts, built_in: bool) -> dict[str, Any]:
    """run.json's record of what decides the flight (a :class:`~mecflight.flying.FlyOptions`), for ``fly --resume``:
    the signing key file's path, never the key."""
    key_file = getattr(opts, "signing_key_file", None)
    return {"vehicles": "built-in" if built_in else "external", "speedup": opts.speedup,
            "backend": opts.backend, "mode": opts.mode, "control": opts.control, "replan_every": opts.replan_every,
            "replan_budget_s": opts.replan_budget_s, "link_loss_s": opts.link_loss_s, "give_up_s": opts.give_up_s,
            "edge_executor": opts.edge_executor or "emulated", "signed": opts.signing_key is not None,
            "signing_key_file": None if key_file is None or opts.signing_key is None else str(key_file)}


class RunLog:
    """run.json and the per-segment file names of one fly job (fresh, or resuming ``resume``)."""

    def __init__(self, out: Path, plan: Plan, connect: Sequence[str], options: dict[str, Any], clock,
                 resume: ResumeContext | None = None) -> None:
        self.out, self.clock, self.resume = out, clock, resume
        if resume is None:
            write_plan(plan, out / "plan.json")
            self.run = {"schema": RUN_SCHEMA, "plan": "plan.json", "connect": list(connect), **options,
                        "segments": [], "finished": False}
        else:
            self.run = dict(resume.run, segments=list(resume.run["segments"]))
        self.write()

    def write(self) -> None:
        write_text(self.out / RUN_FILE, json.dumps(self.run, indent=1, allow_nan=False) + "\n")

    def tlog(self, i: int) -> Path:
        k = self.resume.segment if self.resume is not None else 0
        return self.out / (f"uav{i}.tlog" if k == 0 else f"uav{i}.resume{k}.tlog")

    def journal(self) -> Journal:
        return Journal(self.out / "jobs.csv", append=self.resume is not None)

    def on_timeline(self, t0_s: float, setpoints, runs: list[VehicleRun]) -> None:
        offsets = [boot_minus_clock_s(r.telemetry) for r in runs]
        self.run["segments"].append({
            "unix_epoch_us": self.clock.unix_us(0.0), "speedup": getattr(self.clock, "speedup", 1.0),
            "t0_s": round(t0_s, 6), "mission_start_s": setpoints.mission_start_s,
            "boot_minus_clock_s": [None if not math.isfinite(c) else round(c, 6) for c in offsets],
            "tlogs": [self.tlog(r.index).name for r in runs]})
        self.write()

    def finish(self) -> None:
        self.run["finished"] = True
        self.write()


def load_resume(directory: str | Path, relaunch: bool = False) -> tuple[Plan, ResumeContext]:
    """Read DIR's plan, run file and journal; :class:`InputError` (one line) for anything that cannot be resumed."""
    out = Path(directory)
    path = out / RUN_FILE
    where = f"--resume {out}"
    if not out.is_dir():
        raise InputError(where, "", "no such directory")
    if not path.exists():
        raise InputError(where, RUN_FILE, "missing: not the out dir of a `mecflight fly` (or one from before resume)")
    try:
        run = json.loads(path.read_text(encoding="utf-8"))
        if run.get("schema") != RUN_SCHEMA:
            raise ValueError(f"schema {run.get('schema')!r}, expected {RUN_SCHEMA!r}")
        connect, segments = run["connect"], run["segments"]
        if not (isinstance(connect, list) and all(isinstance(u, str) for u in connect)):
            raise ValueError("connect is not a list of URLs")
        if not isinstance(segments, list) or not all(isinstance(s, dict) for s in segments):
            raise ValueError("segments is not a list")
    except OSError as exc:
        raise InputError(where, RUN_FILE, f"cannot read: {exc.strerror or exc}") from None
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise InputError(where, RUN_FILE, f"corrupt ({type(exc).__name__}: {exc})") from None
    if run.get("vehicles") != "external":
        raise InputError(where, RUN_FILE, "the vehicles were the built-in SITL inside the dead `fly`; only vehicles "
                         "behind --connect outlive it")
    if run.get("finished"):
        raise InputError(where, RUN_FILE, "that flight ended (report.json is its report); nothing to resume")
    plan = read_plan(out / run.get("plan", "plan.json"))
    if not segments or segments[0].get("t0_s") is None or None in segments[0].get("boot_minus_clock_s", [None]):
        raise InputError(where, RUN_FILE, "the controller died before the timeline started (no vehicle was in "
                         "OFFBOARD, or at its run-up point, yet): fly it again instead")
    if len(segments[0]["boot_minus_clock_s"]) != plan.scenario.uav.count:
        raise InputError(where, RUN_FILE, "corrupt (one clock offset per UAV expected)")
    from mecflight.dispatch import tasks_from_plan

    journal = out / "jobs.csv"
    state = read_journal(journal, tasks_from_plan(plan), plan.scenario) if journal.exists() else \
        JournalState({}, {}, frozenset(), 0)
    return plan, ResumeContext(out, run, state, relaunch)


def resume_options(args, options):
    """``fly --resume DIR``: the plan and :class:`~mecflight.flying.FlyOptions` from DIR (the run file decides the
    vehicles, speed-up and control; the command line only its output hooks); InputError for what cannot be."""
    import dataclasses

    if args.resume is None:
        raise InputError("--relaunch", "", "applies to --resume DIR only")
    if args.source is not None or args.connect or args.world or args.link_faults:
        raise InputError("--resume", args.resume, "takes the plan and vehicles from DIR; drop the plan, --connect, "
                         "--world and --link-faults")
    plan, ctx = load_resume(args.resume, args.relaunch)
    run = ctx.run
    signing = _resume_signing(args, options, run)
    edge = run.get("edge_executor", "emulated")
    if args.edge_executor not in ("emulated", edge):
        raise InputError("--edge-executor", args.edge_executor, f"the flight's tasks run on {edge} (run.json); drop "
                         "--edge-executor")
    if args.speedup not in (1.0, run["speedup"]):
        raise InputError("--speedup", str(args.speedup), f"the vehicles run at x{run['speedup']:g}; drop --speedup")
    from mecflight.cli.args import check_reachable
    from mecflight.executor import CONNECT_TIMEOUT_S
    from mecflight.observer import parse_edge_executor

    check_reachable("--edge-executor", parse_edge_executor(edge), CONNECT_TIMEOUT_S, edge)
    for url in run["connect"]:  # before anything is printed or planned: a dead vehicle is one line
        _probe(url, 10.0 / float(run["speedup"]) + 1.0, args.resume)
    options = dataclasses.replace(
        options, connect=run["connect"], speedup=run["speedup"], out_dir=ctx.out, backend=run["backend"],
        mode=run["mode"], control=run["control"], replan_every=run["replan_every"],
        replan_budget_s=run["replan_budget_s"], link_loss_s=run["link_loss_s"], give_up_s=run["give_up_s"],
        edge_executor=edge, method=None, resume=ctx, **signing)
    return plan, options


def _resume_signing(args, options, run: dict[str, Any]) -> dict[str, Any]:
    """The signing key of a signed flight: ``--signing-key-file`` if given, else the file run.json names (read
    again: the key itself is never written); an unsigned flight takes none."""
    from mecflight.bridge.codec import read_signing_key

    if not run.get("signed"):
        if options.signing_key is not None:
            raise InputError("--signing-key-file", str(args.signing_key_file), "the flight was not signed (run.json); "
                             "drop --signing-key-file")
        return {}
    if options.signing_key is not None:
        return {}
    path = run.get("signing_key_file")
    if not path:
        raise InputError("--resume", args.resume, "the flight was MAVLink 2 signed and run.json names no key file; "
                         "pass its --signing-key-file")
    if not Path(path).exists():
        raise InputError("--resume", args.resume, f"the flight was signed with {path}, which is gone; pass its "
                         "--signing-key-file")
    return {"signing_key": read_signing_key(path), "signing_key_file": path}


def _probe(url: str, timeout_s: float, where: str) -> None:
    """For a ``udpin://`` URL: any datagram on its port within ``timeout_s`` wall s (a vehicle sends HEARTBEAT at
    1 Hz of its clock and telemetry faster); ``udpout://`` is left to the flight's own heartbeat wait."""
    import socket

    from mecflight.bridge.udp import parse_url

    mode, host, port = parse_url(url)
    if mode != "in":
        return
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind((host, port))
        except OSError as exc:
            raise InputError("--resume", where, f"{url}: cannot listen ({exc.strerror or exc}); is another "
                             "controller still running?") from None
        sock.settimeout(timeout_s)
        try:
            sock.recv(2048)
        except (TimeoutError, socket.timeout):
            raise InputError("--resume", where, f"{url}: no vehicle heard within {timeout_s:.1f} s wall; start the "
                             "vehicles or check run.json's URLs") from None


class ResumedFlight(Flight):
    """A :class:`Flight` that joins a timeline already under way (see the module docstring)."""

    def __init__(self, *args, resume: ResumeContext, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.resume = resume
        self.found: dict[int, dict[str, Any]] = {}

    def _make_setpoints(self, frames):
        """All vehicles connected: the setpoints (same homes, same timeline) and t = 0 from the vehicles' clocks."""
        sp = super()._make_setpoints(frames)
        estimates = [b - boot_minus_clock_s(run.telemetry) for b, run in
                     zip(self.resume.boot_t0_s(), self.result.vehicles)]
        t0 = statistics.median(e for e in estimates if math.isfinite(e))
        self.result.t0_s = t0
        self.observer.on_timeline(t0, sp, self.result.vehicles)
        return sp

    def _find(self, run: VehicleRun) -> dict[str, Any]:
        tel = run.telemetry
        mode = mode_name(run.info.autopilot if run.info else None, tel.custom_mode)
        local = tel.local[-1] if tel.local else None
        xyz = run.frame.to_area(local.ned_m) if local is not None else None
        battery = tel.battery[-1].energy_consumed_j if tel.battery else math.nan
        sp = self.result.setpoints
        found = {"armed": tel.armed, "mode": mode, "landed_state": int(tel.landed_state),
                 "area_m": None if xyz is None else [round(float(x), 2) for x in xyz],
                 "energy_used_j": None if not math.isfinite(battery) else round(float(battery), 1),
                 "mission_s": round(self.clock.now() - self.result.t0_s - sp.mission_start_s, 3)}
        self.found[run.index] = found
        return found

    def _sample_now(self) -> int:
        sp = self.result.setpoints
        return int(np.searchsorted(sp.t_s, self.clock.now() - self.result.t0_s))

    def _fly_one(self, run: VehicleRun):
        if self.config.mode == "mission":
            from mecflight.resume_mission import resume_mission_vehicle

            return resume_mission_vehicle(self, run)
        return self._vehicle(run)

    async def connect_resumed(self, run: VehicleRun):
        """:meth:`connect_vehicle`; a vehicle that never answers is bad input (run.json's URL), nothing sent."""
        try:
            return await self.connect_vehicle(run)
        except FlightError as exc:
            if run.info is not None:
                raise
            raise InputError("--resume", getattr(run.backend, "url", run.name), f"{exc.problem}: the vehicle is not "
                             f"there (run.json's URL); nothing was sent") from None

    def not_relaunched(self, run: VehicleRun) -> None:
        """A vehicle found on the ground without ``--relaunch``: reported, its tasks go elsewhere; it is out of the
        mission (``lost``, exit 1) though it is safely down."""
        run.landed = run.lost = True
        run.error = "landed while no controller flew it; not relaunched (fly --resume DIR --relaunch)"
        self._event(run, "not relaunched", "on the ground; its tasks go elsewhere")
        self.observer.on_event(run, "lost", "landed meanwhile", self.clock.now())

    async def _vehicle(self, run: VehicleRun) -> None:
        b, clock, config, timeouts = run.backend, self.clock, self.config, self.config.timeouts
        try:
            home = await self.connect_resumed(run)
            sp = await self._home_gate.arrive(run.index, run.frame)
            found = self._find(run)
            airborne = found["armed"] and found["landed_state"] != LandedState.ON_GROUND
            self._event(run, "found", f"{'armed' if found['armed'] else 'disarmed'}, {found['mode']}, "
                        f"at mission t = {found['mission_s']:.1f} s")
            if airborne:
                run.armed_once = True
            if airborne and found["mode"] not in HOLD_MODES:  # its failsafe is landing or returning it
                self._event(run, "waiting", f"{found['mode']}: the vehicle's own end; not taken over")
                await b.wait_landed(self._land_timeout(run), clock)
                airborne = False
                found["action"] = "landed by its failsafe"
            if not airborne and self._sample_now() >= len(sp.t_s):  # the timeline is over: the mission's own end
                run.landed = True
                found["action"] = "landed, mission over"
                self._event(run, "landed", "the timeline ended while no controller flew it")
                return
            if not airborne:
                found.setdefault("action", "on the ground")
                if not self.resume.relaunch:
                    self.not_relaunched(run)
                    return
                run.armed_once = True
                await b.arm(timeouts.arm_s)
                await b.takeoff(config.takeoff_alt_m, home, self.plan.scenario.flight.takeoff_timeout_s)
                found["action"] = "relaunched"
                self._event(run, "relaunched", f"{config.takeoff_alt_m:g} m")
            else:
                found["action"] = "taken back"
            await self._rejoin(run, sp)
            k = self._sample_now()
            self._event(run, "resumed", f"the timeline goes on at sample {k} (t = {clock.now() - self.result.t0_s:.1f} s)")
            run.step = "follow"
            await self._follow(run, sp, self.result.t0_s, k0=k)
            await self.end_timeline(run, sp, self.result.t0_s)
        except BaseException as exc:
            await self.land_on_abort(run, exc)
            raise

    async def _rejoin(self, run: VehicleRun, sp) -> None:
        """Stream the current timeline sample for ``prime_s``, then ask for OFFBOARD/GUIDED (which PX4 grants
        only with a live setpoint stream)."""
        clock, b = self.clock, run.backend
        pos, vel, acc = run.ned
        period = 1.0 / sp.rate_hz
        t = clock.now()
        end = t + self.config.prime_s
        run.step = "offboard"
        while t < end or not b.in_offboard():
            k = min(self._sample_now(), len(sp.t_s) - 1)
            await b.send_setpoint(t, -1, pos[k], vel[k], acc[k])
            run.prime_count += 1
            if t >= end and not b.in_offboard():
                import asyncio

                asking = asyncio.ensure_future(b.start_offboard(self.config.timeouts.offboard_s))
                while not asking.done():  # keep the stream alive while the mode change is acknowledged
                    t += period
                    await clock.sleep_until(t)
                    k = min(self._sample_now(), len(sp.t_s) - 1)
                    await b.send_setpoint(t, -1, pos[k], vel[k], acc[k])
                asking.result()
                self._event(run, "offboard", "taken back")
                return
            t += period
            await clock.sleep_until(t)


def merge_history(ctx: ResumeContext, runs: list[VehicleRun], t0_s: float) -> None:
    """Put the earlier segments' LOCAL_POSITION_NED, GLOBAL_POSITION_INT and BATTERY_STATUS rows (from their
    tlogs) in front of this segment's, on this segment's clock, so tracking and the horizon's flown energy
    (the battery counter runs on through the gap) cover the whole mission. ``--mode mission``: the first
    controller's MAV_CMD_MISSION_START from the start item (in its tlog) becomes the vehicle's start, so the
    report's lateness is the whole mission's."""
    from mecflight.bridge.codec import mavlink

    boot_t0 = ctx.boot_t0_s()
    for run in runs:
        if run.info is None:
            continue
        old = Telemetry()
        mr = run.mission
        first_start = mr.seq(mr.mission.start_index) if mr is not None else None
        started: list[float] = []
        for seg in ctx.run["segments"]:
            names, offsets = seg.get("tlogs") or [], seg.get("boot_minus_clock_s") or []
            if run.index >= len(names) or offsets[run.index] is None:
                continue
            path = ctx.out / names[run.index]
            if not path.exists():
                continue
            # boot = t_old + offset (that segment's clock), ours = boot − (boot_t0 − t0_s).
            shift = offsets[run.index] - (boot_t0[run.index] - t0_s)
            for unix_s, msg in read_tlog(path, ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "BATTERY_STATUS",
                                                "COMMAND_LONG")):
                t_old = unix_s - seg["unix_epoch_us"] / 1e6
                if msg.get_type() != "COMMAND_LONG":
                    old.update(msg, t_old + shift, 0.0, run.info.sysid)
                elif msg.command == mavlink.MAV_CMD_MISSION_START and msg.param1 == first_start:
                    started.append(t_old + shift)
        if started and mr.start_s is not None:
            mr.start_s = min(mr.start_s, started[-1])
        tel = run.telemetry
        for rows, earlier in ((tel.local, old.local), (tel.glob, old.glob), (tel.battery, old.battery)):
            first = rows[0].t_s if rows else math.inf
            rows[:0] = [r for r in earlier if r.t_s < first]


def gap_record(ctx: ResumeContext, flight: ResumedFlight, resumed_at_s: float | None) -> dict[str, Any]:
    """report.json's ``resume`` block: the gap in mission seconds from slot 0, what each vehicle was found doing."""
    last = _last_heard_s(ctx)
    return {"segment": ctx.segment, "controller_last_heard_s": last, "resumed_at_s": resumed_at_s,
            "gap_s": None if last is None or resumed_at_s is None else round(resumed_at_s - last, 3),
            "journal_torn_rows": ctx.journal.torn_rows, "tasks_done_before": len(ctx.journal.results),
            "vehicles": [dict(flight.found.get(i, {}), uav=i) for i in range(len(flight.result.vehicles))]}


def _last_heard_s(ctx: ResumeContext) -> float | None:
    """When the last controller last wrote a tlog record, in mission s from slot 0 (its tlogs are flushed each
    second, so this is at most a second early)."""
    seg = ctx.run["segments"][-1]
    last = -math.inf
    for name in seg.get("tlogs") or []:
        path = ctx.out / name
        try:
            data = path.read_bytes()
        except OSError:
            continue
        last = max(last, _last_stamp_s(data))
    if not math.isfinite(last):
        return None
    return round(last - seg["unix_epoch_us"] / 1e6 - seg["t0_s"] - seg["mission_start_s"], 3)


def _last_stamp_s(data: bytes) -> float:
    """The Unix time (s) of a tlog's last whole record: walk the records (8-byte stamp, then a MAVLink frame: v2 is
    a 10-byte header, the payload, 2 CRC bytes and, signed, 13; v1 a 6-byte header, the payload, the CRC)."""
    i, last = 0, -math.inf
    while i + 11 <= len(data):
        stamp = int.from_bytes(data[i:i + 8], "big")
        magic = data[i + 8]
        if magic == 0xFD:
            size = 12 + data[i + 9] + (13 if data[i + 10] & 1 else 0)
        elif magic == 0xFE:
            size = 8 + data[i + 9]
        else:
            break
        if i + 8 + size > len(data):
            break
        last, i = stamp / 1e6, i + 8 + size
    return last
