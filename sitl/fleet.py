"""A fleet of simulated vehicles in one asyncio task, on an injected clock.

One task runs the loop: advance every vehicle's physics in fixed steps of
``1/physics_hz`` sim seconds up to the clock's now; after each step, encode
every telemetry stream that is due at that step's time; at the end of the
tick send what each link collected, batched into datagrams. Inbound
datagrams are handled as they arrive (asyncio protocol callbacks), so
commands are acknowledged immediately. The geodetic position of every
vehicle that needs one this tick is computed in one vectorised pymap3d call.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import math
from collections.abc import Awaitable, Callable, Iterable
from dataclasses import dataclass
from typing import Optional, Protocol

import numpy as np
import pymap3d

from .clock import ScaledClock
from .config import VehicleConfig
from .fleetstep import FleetStep
from .streams import COLUMN, StreamTable
from .wire import MAX_WIDE_INSTANCE, PortLayout, ports_of
from .vehicle import GLOBAL_IDS, Vehicle

__all__ = ["Fleet", "FleetStats", "Clock", "ports_of"]

_GPS_COLUMN = COLUMN[24]  # MAVLINK_MSG_ID_GPS_RAW_INT
_GEO_COLUMNS = frozenset(COLUMN[msgid] for msgid in GLOBAL_IDS if msgid in COLUMN)  # those reporting a geodetic position


class Clock(Protocol):
    min_tick_s: float

    def start(self) -> None: ...

    def now(self) -> float: ...

    async def sleep(self, sim_s: float) -> None: ...


@dataclass(slots=True)
class FleetStats:
    """How the loop kept up: a fleet keeps real time while ``max_lag_s`` stays
    near one physics step and ``catchup_limited`` stays 0."""

    ticks: int = 0
    steps: int = 0
    max_lag_s: float = 0.0
    catchup_limited: int = 0



class Fleet:
    """Vehicles plus the loop that flies them; ``async with Fleet(...) as fleet``.

    ``configs``: one :class:`VehicleConfig` per vehicle (distinct instances).
    ``speedup``: sim seconds per wall second for the default clock.
    ``bind``: local address of every socket (targets stay 127.0.0.1).
    ``port_offset``: added to every port, so tests can run side by side.
    ``clock``: an object with ``start()``, ``now()``, ``async sleep(s)`` and
    ``min_tick_s`` (default :class:`~sitl.clock.ScaledClock` (``speedup``)).
    ``signing_key``: 32-byte MAVLink 2 signing key, or None for no signing.
    ``physics_hz``: physics rate in sim Hz (≥ 50).
    ``learn_partner``: links start without a partner and keep the first valid
    sender (PX4 without ``-o``); default False: the PX4 SITL ports are fixed.
    ``create_endpoint``: opens the links' datagram endpoints, with the signature of
    ``loop.create_datagram_endpoint`` (default: that, i.e. UDP sockets); an in-process
    network can be passed instead (``mecflight fly --speedup max`` does).
    ``layout``: the port layout (:class:`~sitl.wire.PortLayout`): PX4 SITL's by default (instances 0–9 and
    11–39, whose ports do not meet), ``WIDE`` for instances 0–253 (the in-process network's).
    """

    def __init__(
        self,
        configs: Iterable[VehicleConfig],
        speedup: float = 1.0,
        bind: str = "127.0.0.1",
        port_offset: int = 0,
        clock: Optional[Clock] = None,
        signing_key: Optional[bytes] = None,
        *,
        physics_hz: float = 50.0,
        learn_partner: bool = False,
        create_endpoint: Optional[Callable[..., Awaitable[tuple]]] = None,
        layout: PortLayout = PortLayout.PX4,
    ) -> None:
        configs = list(configs)
        if not configs:
            raise ValueError("a fleet needs at least one vehicle")
        instances = [c.instance for c in configs]
        if len(set(instances)) != len(instances):
            raise ValueError(f"vehicle instances must be distinct (got {instances})")
        try:
            addr = ipaddress.ip_address(bind)
        except ValueError:
            raise ValueError(f"bind address {bind!r} is not an IP address") from None
        if addr.version != 4:
            raise ValueError(f"bind address {bind!r} must be IPv4")
        if not isinstance(port_offset, int) or isinstance(port_offset, bool):
            raise ValueError("port_offset must be an integer")
        layout = PortLayout(layout)
        if layout is PortLayout.WIDE and max(instances) > MAX_WIDE_INSTANCE:
            raise ValueError(f"instances must be at most {MAX_WIDE_INSTANCE} (sysid {MAX_WIDE_INSTANCE + 1}; 255 is "
                             f"the ground station's), got {max(instances)}")
        local: set[int] = set()
        remote: set[int] = set()
        for i in instances:
            for name, port in ports_of(i, port_offset, layout).items():
                if not 1 <= port <= 65535:
                    raise ValueError(f"port offset {port_offset} puts {name} of instance {i} at {port}")
                (local if name.endswith("local") else remote).add(port)
        if local & remote:
            raise ValueError("instances 40 and above would send to instance 0's own port (PX4 SITL port "
                             "layout: 14540+i vs 14580+i); run several fleets with different port offsets, or "
                             "use the wide port layout")
        if signing_key is not None and (not isinstance(signing_key, (bytes, bytearray)) or len(signing_key) != 32):
            raise ValueError("signing_key must be 32 bytes")
        if not (math.isfinite(physics_hz) and 50.0 <= physics_hz <= 2000.0):
            raise ValueError(f"physics_hz must be in [50, 2000] (got {physics_hz})")
        self.clock: Clock = clock if clock is not None else ScaledClock(speedup)
        self.create_endpoint = create_endpoint
        self.speedup = float(getattr(self.clock, "speedup", speedup))
        self.bind = bind
        self.port_offset = port_offset
        self.layout = layout
        self.signing_key = bytes(signing_key) if signing_key is not None else None
        self.dt_s = 1.0 / physics_hz
        self.learn_partner = bool(learn_partner)
        self.vehicles: list[Vehicle] = [Vehicle(c, self.clock.now, self.signing_key) for c in configs]
        for v in self.vehicles:
            v.step_s = self.dt_s
            v.speedup = float(getattr(self.clock, "speedup", 1.0))
        self._step = FleetStep(self.vehicles)  # the vehicles in weather step together, in one numpy pass
        self.stats = FleetStats()
        self._t_phys = 0.0
        self._task: Optional[asyncio.Task] = None
        self._transports: list[asyncio.BaseTransport] = []
        self._lat0 = np.array([c.home_lat_deg for c in configs])
        self._lon0 = np.array([c.home_lon_deg for c in configs])
        self._alt0 = np.array([c.home_alt_m for c in configs])
        self._index = {id(v): k for k, v in enumerate(self.vehicles)}
        self._links: list = []
        self._table = StreamTable(0)

    @property
    def sim_time_s(self) -> float:
        """Sim time of the physics (what time_boot_ms reports)."""
        return self._t_phys

    @property
    def running(self) -> bool:
        return self._task is not None and not self._task.done()

    async def start(self) -> None:
        """Bind every socket and start the loop; OSError names a port that cannot be bound."""
        if self._task is not None:
            raise RuntimeError("fleet already started")
        create = self.create_endpoint or asyncio.get_running_loop().create_datagram_endpoint
        try:
            for v in self.vehicles:
                for link in v.make_links(self.bind, self.port_offset, self.learn_partner, self.layout):
                    try:
                        transport, _ = await create(lambda link=link: link, local_addr=link.local)
                    except OSError as exc:
                        raise OSError(exc.errno, f"cannot bind UDP {link.local[0]}:{link.local[1]} "
                                                 f"({exc.strerror or exc})") from None
                    self._transports.append(transport)
        except BaseException:
            self._close()
            raise
        self._links = [link for v in self.vehicles for link in v.links]
        self._table = StreamTable(len(self._links))  # every link's schedule, so a step finds what is due at once
        for row, link in enumerate(self._links):
            link.attach(self._table, row)
        self.clock.start()
        self._task = asyncio.create_task(self._run(), name="sitl-fleet")

    async def stop(self) -> None:
        """Cancel the loop, wait for it, close every socket. Idempotent."""
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._close()

    def _close(self) -> None:
        for transport in self._transports:
            transport.close()
        self._transports.clear()

    async def __aenter__(self) -> "Fleet":
        await self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.stop()

    def silence(self, index: int) -> None:
        """Vehicle ``index`` goes silent, as if it crashed: it stops sending and stops answering on every link
        (its sockets stay bound, so senders see no error, as with a vehicle that fell out of the sky)."""
        for link in self.vehicles[index].links:
            link.silent = True
            link.out.clear()

    def set_mission_origin(self) -> None:
        """Mission time 0 is now: the vehicles' gusts, GPS glitches and dropouts are timed from here."""
        for v in self.vehicles:
            if v.env is not None:
                v.env.mission_origin_s = v.state.t_s

    async def wait_closed(self) -> None:
        """Wait until the loop ends (it only ends by :meth:`stop` or an error)."""
        if self._task is not None:
            await self._task

    # ------------------------------------------------------------ loop
    def step(self) -> None:
        """One physics step of every vehicle and the telemetry due at its end, collected on the links (sent by
        :meth:`flush`). The loop calls it; a benchmark or test may drive a fleet whose loop does not run."""
        self._step.advance(self.dt_s)
        self._t_phys += self.dt_s
        self._telemetry(self._t_phys)  # a snapshot of every step, so rates hold when steps batch

    def flush(self) -> None:
        """Send what every link collected, batched into datagrams."""
        for link in self._links:
            if link.out:  # most links have nothing most ticks
                link.flush()

    async def _run(self) -> None:
        dt = self.dt_s
        clock = self.clock
        stats = self.stats
        # Catch up at most max(0.25 s sim, 50 ms wall) per tick, so an overloaded
        # fleet still serves its sockets between ticks.
        cap_s = max(0.25, 0.05 * float(getattr(clock, "speedup", 1.0)))
        max_steps = max(1, int(math.ceil(cap_s / dt)))
        while True:
            now = clock.now()
            steps = 0
            while self._t_phys + dt <= now + 1e-9 and steps < max_steps:
                self.step()
                steps += 1
            stats.ticks += 1
            stats.steps += steps
            if steps:
                self.flush()
            lag = clock.now() - self._t_phys
            if lag > stats.max_lag_s:
                stats.max_lag_s = lag
            if steps == max_steps:
                stats.catchup_limited += 1
                await asyncio.sleep(0)
                continue
            wait = self._t_phys + dt - clock.now()
            await clock.sleep(max(wait, clock.min_tick_s))

    def _telemetry(self, t_s: float) -> None:
        rows, columns = self._table.due(t_s)  # row-major: link by link, a vehicle's links side by side
        if not rows:
            return
        links, geo_columns = self._links, _GEO_COLUMNS
        work: list[tuple[Vehicle, list]] = []  # per vehicle, its due (link, columns) in sending order
        need: list[Vehicle] = []
        gps: list[Vehicle] = []  # one entry per GPS_RAW_INT due from a vehicle in weather, in sending order
        k, n = 0, len(rows)
        while k < n:  # (a Python scan: at some 60 due streams a step, faster than numpy's run boundaries)
            row = rows[k]
            j = k + 1
            while j < n and rows[j] == row:
                j += 1
            cols = columns[k:j]
            k = j
            link = links[row]
            # Link.unheard, inlined (asked for every link with streams due: some 90 a step at 100 vehicles)
            if link.silent:
                continue
            reaches, remote = link._reaches, link.remote  # noqa: SLF001
            if reaches is not None and remote is not None and not reaches(remote, len(cols)):
                link.frames_unheard += len(cols)
                continue
            v = link.vehicle
            if work and work[-1][0] is v:
                work[-1][1].append((link, cols))
            else:
                work.append((v, [(link, cols)]))
            if not geo_columns.isdisjoint(cols):  # a message with a geodetic position is due
                if (not need or need[-1] is not v) and v.geo_stale():
                    need.append(v)
                if v.env is not None:
                    gps.extend(v for c in cols if c == _GPS_COLUMN)
        # the receivers' raw fixes for GPS_RAW_INT (weather only), drawn in the order the messages go out
        fixes = [(v, v.env.raw_fix(v.state)) for v in gps]
        if need or fixes:  # every geodetic position of the step in one vectorised call
            idx = [self._index[id(v)] for v in need] + [self._index[id(v)] for v, _fix in fixes]
            flat = [c for v in need for c in v.seen.pos_ned_m] + [c for _v, fix in fixes for c in fix.pos_ned_m]
            ned = np.array(flat, dtype=float).reshape(-1, 3)
            lat, lon, alt = pymap3d.ned2geodetic(ned[:, 0], ned[:, 1], ned[:, 2], self._lat0[idx],
                                                 self._lon0[idx], self._alt0[idx])
            geo = np.stack([np.atleast_1d(lat), np.atleast_1d(lon), np.atleast_1d(alt)], 1).tolist()
            for v, (la, lo, al) in zip(need, geo):
                v.set_geo(la, lo, al)
            for (v, fix), g in zip(fixes, geo[len(need):]):
                v.raw_fixes.append((fix, tuple(g)))
        for v, due in work:
            v.emit_due(due)
