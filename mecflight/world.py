"""The world file: what happens in flight, as opposed to what the planner was told (docs/design.md §11.8).

The scenario stays what the planner knows; a world (TOML) says what the flight meets. One frozen dataclass
tree, read by :func:`load_world` with the scenario's own key checks (types, bounds in field metadata, unknown
keys), so a bad file fails the same way: ``PATH: key: what is wrong``. :meth:`World.check` then validates it
against the plan it is to be flown with (UAV indices, times inside the mission).

Times are *mission time*: seconds from slot 0 of the plan, as ``--link-faults blackout=…`` counts them.

Tables::

    [tasks]       knowledge = "clairvoyant" | "online", seed
    [channel]     fading, shadowing, seed            (the sampled channel, as a flight without a world)
    [[uav_loss]]  uav, at_s                          (the vehicle goes silent, as if it crashed)
    [[blackout]]  uav, from_s, duration_s            (both directions of one link drop)

Weather and sensors (the built-in SITL's :mod:`sitl.weather` and :mod:`sitl.sensors`)::

    [wind]          speed_m_s, from_deg, up_m_s        (steady; from_deg clockwise from north, where it blows from)
    [turbulence]    intensity = "none" | "light" | "moderate" | "severe", sigma_m_s, seed   (Dryden, MIL-F-8785C)
    [[gust]]        at_s, peak_m_s, duration_s, from_deg                (a 1 − cos gust, every vehicle)
    [gps]           noise_m, bias_m, bias_tau_s, velocity_noise_m_s, seed
    [[gps_glitch]]  uav, at_s, offset_m, toward_deg, duration_s        (the fix jumps; held for duration_s or
                                                                       the rest of the flight)
    [[gps_dropout]] uav, from_s, duration_s                           (no fix: the vehicle's position failsafe)

The scenario's ``[wind]`` is the planner's forecast; the world's is what blows.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

from planner.errors import InputError
from planner.instance import Instance, generate_instance
from planner.plan import Plan
from planner.scenario import Scenario, read_table, read_toml  # the scenario's own reader: both files fail alike
from mecflight.faults import check_uav, check_window
from sitl.config import VehicleConfig
from sitl.sensors import GpsConfig, GpsDropout, GpsGlitch
from sitl.weather import Gust, WeatherConfig

if TYPE_CHECKING:
    from mecflight.dispatch import Task

__all__ = ["KNOWLEDGE", "TURBULENCE", "Blackout", "GpsDropoutWorld", "GpsGlitchWorld", "GpsWorld", "GustWorld",
           "TurbulenceWorld", "WindWorld", "ChannelWorld", "TaskWorld", "UavLoss", "World", "load_world",
           "true_instance", "world_configs", "world_from_dict"]

KNOWLEDGE = ("clairvoyant", "online")
TURBULENCE = ("none", "light", "moderate", "severe")


def _bound(default: Any, *, ge: float | None = None, gt: float | None = None, lt: float | None = None,
           le: float | None = None, doc: str = "") -> Any:
    return field(default=default, metadata={"ge": ge, "gt": gt, "lt": lt, "le": le, "doc": doc})


# Upper bounds on the weather and the receiver: past them no multirotor flies, and the simulated state can leave
# what MAVLink's fields carry (50 m/s of wind with 50 m/s of turbulence flew a vehicle thousands of km off, past
# GLOBAL_POSITION_INT's int32 latitude). Every bound at once flies (the vehicles fail, as they would).
MAX_WIND_M_S = 30.0  # steady wind and gust peaks: hurricane force is 33 m/s
MAX_TURBULENCE_M_S = 10.0  # σ_w; MIL-F-8785C's severe turbulence near the ground is 2.3 m/s (sitl.weather)
MAX_GPS_ERROR_M = 100.0  # noise and bias σ; a consumer receiver's are a few metres
MAX_GPS_VELOCITY_ERROR_M_S = 10.0
MAX_GLITCH_M = 10000.0


@dataclass(frozen=True)
class TaskWorld:
    """The true tasks. ``clairvoyant``: the plan's own; ``online``: drawn with ``seed`` from the scenario's
    distributions (bits, deadlines, task_probability), so they differ from what the plan was made for."""

    knowledge: str = "clairvoyant"
    seed: int = _bound(0, ge=0, doc="seed of the true tasks under online")


@dataclass(frozen=True)
class ChannelWorld:
    """The channel the offloaded tasks upload through: sampled per task (Nakagami fading, log-normal shadowing)
    at the flown position, as a flight without a world; ``seed`` None is the plan's instance seed."""

    fading: bool = True
    shadowing: bool = True
    seed: int | None = _bound(None, ge=0)


@dataclass(frozen=True)
class UavLoss:
    """UAV ``uav`` stops answering at mission time ``at_s``: no telemetry, no replies, its server's work gone."""

    uav: int = _bound(0, ge=0)
    at_s: float = _bound(0.0, ge=0)


@dataclass(frozen=True)
class Blackout:
    """Both directions of UAV ``uav``'s link drop from ``from_s`` for ``duration_s`` (mission time)."""

    uav: int = _bound(0, ge=0)
    from_s: float = _bound(0.0, ge=0)
    duration_s: float = _bound(1.0, gt=0)


@dataclass(frozen=True)
class WindWorld:
    """The steady wind: ``speed_m_s`` blowing from ``from_deg`` (clockwise from north), ``up_m_s`` vertical."""

    speed_m_s: float = _bound(0.0, ge=0, le=MAX_WIND_M_S)
    from_deg: float = _bound(0.0, ge=0, lt=360)
    up_m_s: float = _bound(0.0, ge=-10.0, le=10.0)


@dataclass(frozen=True)
class TurbulenceWorld:
    """Dryden turbulence at the flight altitude: an intensity of MIL-F-8785C, or ``sigma_m_s`` (σ_w) explicitly."""

    intensity: str = "none"
    sigma_m_s: float | None = _bound(None, ge=0, le=MAX_TURBULENCE_M_S)
    seed: int = _bound(0, ge=0)


@dataclass(frozen=True)
class GustWorld:
    at_s: float = _bound(0.0, ge=0)
    peak_m_s: float = _bound(0.0, ge=0, le=MAX_WIND_M_S)
    duration_s: float = _bound(1.0, gt=0)
    from_deg: float = _bound(0.0, ge=0, lt=360)


@dataclass(frozen=True)
class GpsWorld:
    """Every vehicle's receiver: white noise, a Gauss–Markov bias (σ ``bias_m``, ``bias_tau_s``), velocity noise."""

    noise_m: float = _bound(0.0, ge=0, le=MAX_GPS_ERROR_M)
    bias_m: float = _bound(0.0, ge=0, le=MAX_GPS_ERROR_M)
    bias_tau_s: float = _bound(60.0, gt=0)
    velocity_noise_m_s: float = _bound(0.0, ge=0, le=MAX_GPS_VELOCITY_ERROR_M_S)
    seed: int = _bound(0, ge=0)


@dataclass(frozen=True)
class GpsGlitchWorld:
    uav: int = _bound(0, ge=0)
    at_s: float = _bound(0.0, ge=0)
    offset_m: float = _bound(0.0, ge=0, le=MAX_GLITCH_M)
    toward_deg: float = _bound(0.0, ge=0, lt=360)
    duration_s: float | None = _bound(None, gt=0)


@dataclass(frozen=True)
class GpsDropoutWorld:
    uav: int = _bound(0, ge=0)
    from_s: float = _bound(0.0, ge=0)
    duration_s: float = _bound(1.0, gt=0)


_TABLES: dict[str, type] = {"tasks": TaskWorld, "channel": ChannelWorld, "wind": WindWorld,
                            "turbulence": TurbulenceWorld, "gps": GpsWorld}
_ARRAYS: dict[str, type] = {"uav_loss": UavLoss, "blackout": Blackout, "gust": GustWorld,
                            "gps_glitch": GpsGlitchWorld, "gps_dropout": GpsDropoutWorld}
_OPTIONAL_KEYS = {("gps_glitch", "duration_s"), ("gps_glitch", "toward_deg"), ("gust", "from_deg")}  # array keys that may be left out
_CHOICES = {("tasks", "knowledge"): KNOWLEDGE, ("turbulence", "intensity"): TURBULENCE}


@dataclass(frozen=True)
class World:
    """A whole world; ``World()`` is the planner's own (clairvoyant tasks, sampled channel, no faults)."""

    tasks: TaskWorld = TaskWorld()
    channel: ChannelWorld = ChannelWorld()
    uav_loss: tuple[UavLoss, ...] = ()
    blackout: tuple[Blackout, ...] = ()
    wind: WindWorld = WindWorld()
    turbulence: TurbulenceWorld = TurbulenceWorld()
    gust: tuple[GustWorld, ...] = ()
    gps: GpsWorld = GpsWorld()
    gps_glitch: tuple[GpsGlitchWorld, ...] = ()
    gps_dropout: tuple[GpsDropoutWorld, ...] = ()
    source: str = "<world>"  # the file it was read from

    @property
    def online(self) -> bool:
        return self.tasks.knowledge == "online"

    @property
    def has_link_faults(self) -> bool:
        """Needs the built-in SITL: a vehicle to silence or a link to cut."""
        return bool(self.uav_loss or self.blackout)

    def blackouts_of(self, uav: int) -> tuple[tuple[float, float], ...]:
        """(from_s, duration_s) windows of one UAV's link, as :class:`~mecflight.faults.LinkFaults` takes them."""
        return tuple((b.from_s, b.duration_s) for b in self.blackout if b.uav == uav)

    def check(self, plan: Plan) -> None:
        """Raise InputError when the world does not fit the plan: a UAV it does not have, a time past the mission."""
        self.check_scenario(plan.scenario)

    def check_scenario(self, scenario: Scenario) -> None:
        """:meth:`check` against a scenario's fleet and horizon."""
        n_uav, horizon_s = scenario.uav.count, scenario.time.horizon_s
        lost: set[int] = set()
        for i, loss in enumerate(self.uav_loss):
            where = f"uav_loss[{i}]"
            check_uav(loss.uav, n_uav, self.source, f"{where}.uav")
            if loss.uav in lost:
                raise InputError(self.source, f"{where}.uav", f"UAV {loss.uav} is already lost by an earlier uav_loss")
            lost.add(loss.uav)
            if loss.at_s >= horizon_s:
                raise InputError(self.source, f"{where}.at_s", f"{loss.at_s:g} s is past the mission "
                                 f"(horizon_s {horizon_s:g} s)")
        for i, b in enumerate(self.blackout):
            where = f"blackout[{i}]"
            check_uav(b.uav, n_uav, self.source, f"{where}.uav")
            check_window(b.from_s, b.duration_s, horizon_s, self.source, where)
        for name in ("gps_glitch", "gps_dropout"):
            for i, row in enumerate(getattr(self, name)):
                check_uav(row.uav, n_uav, self.source, f"{name}[{i}].uav")
        for name, key in (("gust", "at_s"), ("gps_glitch", "at_s"), ("gps_dropout", "from_s")):
            for i, row in enumerate(getattr(self, name)):
                if getattr(row, key) >= horizon_s:
                    raise InputError(self.source, f"{name}[{i}].{key}", f"{getattr(row, key):g} s is past the "
                                     f"mission (horizon_s {horizon_s:g} s)")

    @property
    def has_weather(self) -> bool:
        """Wind, turbulence, gusts or GPS error: the SITL flies in :mod:`sitl.aero`'s moving air."""
        return (self.weather_config() is not None or self.gps != GpsWorld(seed=self.gps.seed)
                or bool(self.gps_glitch or self.gps_dropout))

    def weather_config(self) -> WeatherConfig | None:
        """The SITL's air (None: still air, the ideal point mass)."""
        w, t = self.wind, self.turbulence
        config = WeatherConfig(wind_speed_m_s=w.speed_m_s, wind_from_deg=w.from_deg, wind_up_m_s=w.up_m_s,
                               turbulence=None if t.intensity == "none" else t.intensity,
                               turbulence_sigma_m_s=t.sigma_m_s,
                               gusts=tuple(Gust(g.at_s, g.peak_m_s, g.duration_s, g.from_deg) for g in self.gust))
        return None if config.still else config

    def gps_config(self, uav: int) -> GpsConfig | None:
        """UAV ``uav``'s receiver (None: a perfect estimate)."""
        g = self.gps
        glitches = tuple(GpsGlitch(x.at_s, (x.offset_m * math.cos(math.radians(x.toward_deg)),
                                            x.offset_m * math.sin(math.radians(x.toward_deg))),
                                   math.inf if x.duration_s is None else x.duration_s)
                         for x in self.gps_glitch if x.uav == uav)
        dropouts = tuple(GpsDropout(x.from_s, x.duration_s) for x in self.gps_dropout if x.uav == uav)
        config = GpsConfig(noise_m=g.noise_m, bias_m=g.bias_m, bias_tau_s=g.bias_tau_s,
                           velocity_noise_m_s=g.velocity_noise_m_s, glitches=glitches, dropouts=dropouts)
        return None if config.perfect else config

    @property
    def sitl_seed(self) -> int:
        """Seeds the vehicles' turbulence and sensor noise (each vehicle draws its own stream from it)."""
        return self.turbulence.seed * 1_000_003 + self.gps.seed

    def record(self, plan: Plan, tasks: "Sequence[Task]", silenced_s: Mapping[int, float],
               channel_seed: int) -> dict[str, Any]:
        """report.json's ``world`` block (:class:`mecflight.report.WorldReport`): what the flight met, from the
        true tasks it dispatched and the mission times the lost vehicles went silent."""
        foreseen, planned = sum(t.foreseen for t in tasks), int((plan.instance.task_bits > 0).sum())
        return {"file": self.source, "knowledge": self.tasks.knowledge, "seed": self.tasks.seed,
                "tasks": {"true": len(tasks), "foreseen": foreseen, "unforeseen": len(tasks) - foreseen,
                          "forecast_only": planned - foreseen},
                "channel": {"fading": self.channel.fading, "shadowing": self.channel.shadowing, "seed": channel_seed},
                "uav_loss": [{"uav": x.uav, "at_s": x.at_s, "silenced_s": silenced_s.get(x.uav)} for x in self.uav_loss],
                "blackouts": [dataclasses.asdict(b) for b in self.blackout]}

    def to_dict(self) -> dict[str, Any]:
        """The file's content (``source`` left out); ``world_from_dict(w.to_dict())`` is ``w``."""
        out: dict[str, Any] = {name: {k: v for k, v in dataclasses.asdict(getattr(self, name)).items() if v is not None}
                               for name in _TABLES}
        for name in _ARRAYS:
            out[name] = [{k: v for k, v in dataclasses.asdict(row).items() if v is not None}
                         for row in getattr(self, name)]
        return out


def _table(cls: type, raw: Any, source: str, where: str, section: str) -> Any:
    """One table read as a scenario section is; an array's entries need their keys (a fault without its UAV or
    time would be a guess)."""
    choices = {key: values for (name, key), values in _CHOICES.items() if name == section}
    kwargs = read_table(cls, raw, source, where, choices)
    if section in _ARRAYS:
        names = [f.name for f in dataclasses.fields(cls)]
        missing = [n for n in names if n not in kwargs and (section, n) not in _OPTIONAL_KEYS]
        if missing:
            raise InputError(source, f"{where}.{missing[0]}", "missing (each entry needs " + ", ".join(names) + ")")
    return cls(**kwargs)


def world_from_dict(data: Mapping[str, Any], source: str = "<world>") -> World:
    """Build and validate a :class:`World`; absent tables take the defaults, array entries need every key."""
    if not isinstance(data, Mapping):
        raise InputError(source, "", "expected a table of sections")
    for name in data:
        if name not in _TABLES and name not in _ARRAYS:
            raise InputError(source, name, f"unknown section (known: {', '.join([*_TABLES, *_ARRAYS])})")
    built: dict[str, Any] = {name: _table(cls, data.get(name, {}), source, name, name) for name, cls in _TABLES.items()}
    for name, cls in _ARRAYS.items():
        rows = data.get(name, [])
        if not isinstance(rows, list):
            raise InputError(source, name, f"expected an array of tables ([[{name}]])")
        built[name] = tuple(_table(cls, row, source, f"{name}[{i}]", name) for i, row in enumerate(rows))
    return World(**built, source=source)


def load_world(path: str | Path) -> World:
    """Read and validate a world TOML file (:class:`InputError` naming the file and key)."""
    return world_from_dict(read_toml(path), source=str(path))


def world_configs(configs: Sequence[VehicleConfig], world: World | None,
                  uav_of: Callable[[VehicleConfig], int] | None = None) -> list[VehicleConfig]:
    """The SITL vehicles with the world's air and receivers; UAV i is ``configs[i]`` unless ``uav_of`` says."""
    if world is None or not world.has_weather:
        return list(configs)
    air = world.weather_config()
    return [dataclasses.replace(c, weather=air, gps=world.gps_config(i if uav_of is None else uav_of(c)),
                                world_seed=world.sitl_seed) for i, c in enumerate(configs)]


def true_instance(plan: Plan, world: World) -> Instance:
    """What the users really ask in ``world``: the plan's instance (clairvoyant), or, online, task sizes and
    deadlines drawn by :func:`planner.instance.generate_instance` with the world's seed, at the users' known
    positions. The plan keeps its own instance: its tasks were the forecast."""
    if not world.online:
        return plan.instance
    drawn = generate_instance(plan.scenario, world.tasks.seed)
    return dataclasses.replace(plan.instance, seed=world.tasks.seed, task_bits=drawn.task_bits,
                               deadline_s=drawn.deadline_s)
