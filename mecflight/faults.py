"""A seeded loopback UDP proxy that injects link faults between two MAVLink peers.

    vehicle ──▶ [listen] proxy [upstream] ──▶ bridge
    vehicle ◀── [listen] proxy [upstream] ◀── bridge

The vehicle sends to the proxy's ``listen`` address (as it would to the
bridge); the proxy forwards to ``target`` (the bridge's listening port) from
its own ephemeral socket and sends replies back to whoever last talked to
``listen``. Every datagram in either direction passes :meth:`LinkFaults.fate`,
a pure function of the seeded RNG and the mission time: dropped (loss or a
blackout window), delayed (fixed + jitter, which also reorders), duplicated.
"""

from __future__ import annotations

import asyncio
import math
import random
from dataclasses import dataclass, field
from typing import Any, Callable

from planner.errors import InputError

__all__ = ["FaultProxy", "LinkFaults", "ProxyStats", "parse_link_faults"]


@dataclass(frozen=True)
class LinkFaults:
    loss: float = 0.0  # probability a datagram is dropped
    delay_ms: float = 0.0
    jitter_ms: float = 0.0  # uniform extra delay in [0, jitter]; reorders datagrams closer than it
    duplicate: float = 0.0  # probability a datagram is sent twice
    reorder: float = 0.0  # probability a datagram is held back an extra 2×jitter (or 20 ms)
    blackouts: tuple[tuple[float, float], ...] = ()  # (start_s, duration_s) in mission time
    seed: int = 0
    uav: int | None = None  # `fly` applies these faults to this UAV's link only (None: every link)

    def check(self, n_uav: int, horizon_s: float, source: str = "--link-faults") -> None:
        """Refuse what the plan cannot have: a UAV it does not fly, a blackout past its horizon (as a world's)."""
        if self.uav is not None:
            check_uav(self.uav, n_uav, source, "uav")
        for start_s, length_s in self.blackouts:
            check_window(start_s, length_s, horizon_s, source, "blackout")

    def applies_to(self, uav: int) -> bool:
        return self.uav is None or self.uav == uav

    def in_blackout(self, t_s: float) -> bool:
        return any(start <= t_s < start + length for start, length in self.blackouts)

    def fate(self, rng: random.Random, t_s: float) -> list[float]:
        """Delays in seconds of the copies to send (empty: dropped)."""
        if self.in_blackout(t_s) or rng.random() < self.loss:
            return []
        copies = 2 if rng.random() < self.duplicate else 1
        out = []
        for _ in range(copies):
            delay = self.delay_ms + rng.uniform(0.0, self.jitter_ms)
            if rng.random() < self.reorder:
                delay += 2 * self.jitter_ms or 20.0
            out.append(delay / 1000.0)
        return out


def parse_link_faults(spec: str, source: str = "--link-faults") -> LinkFaults:
    """``loss=0.1,delay_ms=20,jitter_ms=30,duplicate=0.01,reorder=0.05,blackout=20s+3s,seed=1,uav=1``.

    ``blackout`` may repeat; each is START+DURATION in mission seconds (the ``s`` is optional).
    ``uav=I`` puts every fault of the spec on UAV I's link only.
    """
    values: dict[str, float] = {}
    blackouts: list[tuple[float, float]] = []
    for part in filter(None, (p.strip() for p in spec.split(","))):
        key, sep, raw = part.partition("=")
        if not sep:
            raise InputError(source, part, "expected key=value")
        key = key.strip()
        if key == "blackout":
            start, plus, length = raw.replace("s", "").partition("+")
            try:
                window = (float(start), float(length))
            except ValueError:
                raise InputError(source, "blackout", f"expected START+DURATION seconds, got {raw!r}") from None
            if not plus or window[0] < 0 or window[1] <= 0 or not all(map(math.isfinite, window)):
                raise InputError(source, "blackout", f"expected START+DURATION seconds, got {raw!r}")
            blackouts.append(window)
            continue
        if key not in ("loss", "delay_ms", "jitter_ms", "duplicate", "reorder", "seed", "uav"):
            raise InputError(source, key, "unknown fault (loss, delay_ms, jitter_ms, duplicate, reorder, blackout, seed, uav)")
        if key in values:
            raise InputError(source, key, "given twice (only blackout may repeat)")
        try:
            value = float(raw)
        except ValueError:
            raise InputError(source, key, f"expected a number, got {raw!r}") from None
        if not math.isfinite(value) or value < 0 or (key in ("loss", "duplicate", "reorder") and value > 1):
            raise InputError(source, key, f"out of range: {raw}")
        values[key] = value
    seed = int(values.pop("seed", 0))
    uav = values.pop("uav", None)
    if uav is not None and uav != int(uav):
        raise InputError(source, "uav", f"expected a UAV index, got {uav:g}")
    return LinkFaults(**values, blackouts=tuple(blackouts), seed=seed, uav=None if uav is None else int(uav))


def check_uav(uav: int, n_uav: int, source: str, key: str) -> None:
    """InputError unless UAV ``uav`` is one of the plan's ``n_uav`` (a fault's or a world event's target)."""
    if uav >= n_uav:
        raise InputError(source, key, f"UAV {uav} does not exist: the plan has {n_uav} (0-{n_uav - 1})")


def check_window(start_s: float, duration_s: float, horizon_s: float, source: str, key: str) -> None:
    """InputError unless the window ``start_s`` + ``duration_s`` ends within the mission's ``horizon_s``."""
    if start_s + duration_s > horizon_s:
        raise InputError(source, key, f"{start_s:g} s + {duration_s:g} s ends past the mission "
                         f"(horizon_s {horizon_s:g} s)")


@dataclass
class ProxyStats:
    forwarded: dict[str, int] = field(default_factory=lambda: {"up": 0, "down": 0})
    dropped: dict[str, int] = field(default_factory=lambda: {"up": 0, "down": 0})
    duplicated: dict[str, int] = field(default_factory=lambda: {"up": 0, "down": 0})


class _Side(asyncio.DatagramProtocol):
    def __init__(self, on_datagram: Callable[[bytes, tuple], None]) -> None:
        self.on_datagram = on_datagram

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        self.on_datagram(data, addr)


class FaultProxy:
    """``up`` is vehicle → bridge, ``down`` is bridge → vehicle."""

    def __init__(self, listen: tuple[str, int], target: tuple[str, int], faults: LinkFaults,
                 clock_now: Callable[[], float], down_faults: LinkFaults | None = None, speedup: float = 1.0,
                 create_endpoint: Callable[..., Any] | None = None) -> None:
        for host, _ in (listen, target):
            if not host.startswith("127."):
                raise ValueError(f"the fault proxy is loopback-only, got {host}")
        self.listen, self.target = listen, target
        self.faults = {"up": faults, "down": down_faults or faults}
        self.now = clock_now  # mission seconds; delays and blackouts are in mission time
        self.speedup = speedup
        self.create_endpoint = create_endpoint  # loop.create_datagram_endpoint's signature; default: UDP sockets
        self.stats = ProxyStats()
        self._rng = {"up": random.Random(faults.seed * 2 + 1), "down": random.Random(faults.seed * 2 + 2)}
        self._peer: tuple | None = None
        self._listen_tr: asyncio.DatagramTransport | None = None
        self._up_tr: asyncio.DatagramTransport | None = None
        self._timers: set[asyncio.TimerHandle] = set()

    async def start(self) -> "FaultProxy":
        create = self.create_endpoint or asyncio.get_running_loop().create_datagram_endpoint
        self._listen_tr, _ = await create(lambda: _Side(self._from_vehicle), local_addr=self.listen)
        self._up_tr, _ = await create(lambda: _Side(self._from_bridge), local_addr=("127.0.0.1", 0),
                                      remote_addr=self.target)
        return self

    async def stop(self) -> None:
        for timer in self._timers:
            timer.cancel()
        self._timers.clear()
        for tr in (self._listen_tr, self._up_tr):
            if tr is not None:
                tr.close()

    async def __aenter__(self) -> "FaultProxy":
        return await self.start()

    async def __aexit__(self, *exc) -> None:
        await self.stop()

    def _from_vehicle(self, data: bytes, addr: tuple) -> None:
        self._peer = addr
        self._forward("up", data, lambda d: self._up_tr.sendto(d))

    def _from_bridge(self, data: bytes, addr: tuple) -> None:
        if self._peer is not None:
            peer = self._peer
            self._forward("down", data, lambda d: self._listen_tr.sendto(d, peer))

    def _forward(self, direction: str, data: bytes, send: Callable[[bytes], None]) -> None:
        if self._up_tr is None or self._listen_tr is None:
            return
        delays = self.faults[direction].fate(self._rng[direction], self.now())
        if not delays:
            self.stats.dropped[direction] += 1
            return
        self.stats.forwarded[direction] += 1
        self.stats.duplicated[direction] += len(delays) - 1
        loop = asyncio.get_running_loop()
        for delay in delays:
            if delay <= 0:
                send(data)
                continue
            holder: dict[str, asyncio.TimerHandle] = {}

            def fire(d: bytes = data, holder: dict = holder) -> None:
                self._timers.discard(holder["handle"])
                try:
                    send(d)
                except OSError:
                    pass  # the far side went away: the datagram is lost, as on a real link

            holder["handle"] = loop.call_later(delay / self.speedup, fire)
            self._timers.add(holder["handle"])
