"""The scenario: one frozen dataclass tree, loaded from and written to TOML.

Every key carries its unit in its name. The paper's defaults (Table 4, and the
values docs/design.md §4 marks *assumed*) live here and nowhere else. Unknown keys,
wrong types and out-of-range values raise :class:`InputError` naming the file
and the dotted key.
"""

from __future__ import annotations

import dataclasses
import math
import operator
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from planner import keepout
from planner.errors import InputError

__all__ = [
    "Wind",
    "NoFlyZone",
    "read_table",
    "read_text",
    "read_toml",
    "Area",
    "Channel",
    "Compute",
    "Flight",
    "Objective",
    "Origin",
    "Propulsion",
    "Scenario",
    "Solver",
    "Time",
    "Uav",
    "Users",
    "DEADLINES",
    "OCCUPANCIES",
    "default_start_positions",
    "load_scenario",
    "scenario_from_dict",
]


def _bound(default: Any, *, gt: float | None = None, ge: float | None = None,
           le: float | None = None, lt: float | None = None, doc: str = "") -> Any:
    return field(default=default, metadata={"gt": gt, "ge": ge, "le": le, "lt": lt, "doc": doc})


@dataclass(frozen=True)
class Area:
    size_x_m: float = _bound(2500.0, gt=0, doc="east extent of the area")
    size_y_m: float = _bound(3000.0, gt=0, doc="north extent of the area")


@dataclass(frozen=True)
class Origin:
    """Geodetic position of area coordinate (0, 0); x is east, y north."""

    lat_deg: float = _bound(47.397742, ge=-90, le=90)
    lon_deg: float = _bound(8.545594, ge=-180, le=180)
    alt_m: float = _bound(488.0, ge=-500, le=9000)


@dataclass(frozen=True)
class Time:
    # the upper bounds catch a typo before it allocates: a day of mission, and slots of 10 ms at a 100 s horizon
    horizon_s: float = _bound(100.0, gt=0, le=86400.0)
    n_slots: int = _bound(50, ge=2, le=10000)

    @property
    def slot_s(self) -> float:
        return self.horizon_s / self.n_slots


def default_start_positions(count: int, size_x_m: float, size_y_m: float) -> tuple[tuple[float, float], ...]:
    """The paper's two start points, and more UAVs spread evenly (assumed).

    With two or fewer UAVs the paper's q_I; beyond that, points on a centred
    ellipse at 60 % of the area, which keeps them well apart and inside.
    """
    paper = ((800.0, 1200.0), (2000.0, 1000.0))
    if count <= 2:
        return paper[:count]
    return tuple(
        (
            round(size_x_m / 2 + 0.3 * size_x_m * math.cos(2 * math.pi * k / count + math.pi), 3),
            round(size_y_m / 2 + 0.3 * size_y_m * math.sin(2 * math.pi * k / count + math.pi), 3),
        )
        for k in range(count)
    )


@dataclass(frozen=True)
class Uav:
    count: int = _bound(2, ge=1, le=250)  # MAVLink system ids are 1-255
    altitude_m: float = _bound(100.0, gt=0, le=2000)
    # Empty means "the default for count" (see default_start_positions).
    start_pos_m: tuple[tuple[float, float], ...] = ((800.0, 1200.0), (2000.0, 1000.0))
    # q_F, where each UAV's last slot is; empty (the default) means q_F = q_I, the paper's closed loop. A
    # replan of the remaining horizon (mecflight/replan.py) starts where a UAV is and still ends at its q_F.
    end_pos_m: tuple[tuple[float, float], ...] = ()
    speed_min_m_s: float = _bound(20.0, ge=0)
    speed_max_m_s: float = _bound(60.0, gt=0)
    accel_max_m_s2: float = _bound(5.0, gt=0)
    jerk_max_m_s3: float = _bound(20.0, gt=0)
    separation_min_m: float = _bound(10.0, ge=0)
    cpu_max_hz: float = _bound(1.2e9, gt=0)
    switched_capacitance: float = _bound(1e-27, ge=0, doc="kappa_m, J/(cycle Hz^2)")
    tasks_per_slot_max: int = _bound(4, ge=1)


@dataclass(frozen=True)
class Propulsion:
    """Rotary-wing propulsion power model (Zeng 2019)."""

    blade_profile_power_w: float = _bound(79.86, ge=0)
    induced_power_w: float = _bound(88.63, ge=0)
    tip_speed_m_s: float = _bound(120.0, gt=0)
    induced_velocity_m_s: float = _bound(4.03, gt=0)
    fuselage_drag_ratio: float = _bound(0.6, ge=0)
    air_density_kg_m3: float = _bound(1.225, ge=0)
    rotor_solidity: float = _bound(0.05, ge=0)
    rotor_disc_area_m2: float = _bound(0.503, ge=0)


@dataclass(frozen=True)
class Users:
    count: int = _bound(8, ge=1, le=10000)
    cpu_hz: float = _bound(340e6, gt=0)
    switched_capacitance: float = _bound(1e-27, ge=0)
    transmit_power_dbm: float = _bound(30.0, ge=-50, le=60)
    task_bits_min: float = _bound(4e6, gt=0)
    task_bits_max: float = _bound(12e6, gt=0)
    task_probability: float = _bound(1.0, ge=0, le=1, doc="chance a user makes a task in a slot")
    cycles_per_bit: float = _bound(200.0, gt=0)
    deadline_min_s: float = _bound(0.1, gt=0)
    deadline_max_s: float = _bound(75.0, gt=0)
    # Fixed ground positions [[x, y], ...]; empty means drawn uniformly per seed.
    pos_m: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class Channel:
    bandwidth_hz: float = _bound(20e6, gt=0)
    noise_power_dbm: float = _bound(-100.0, ge=-200, le=50)
    carrier_hz: float = _bound(2e9, gt=0)
    reference_distance_m: float = _bound(1.0, gt=0)
    pathloss_exp_los: float = _bound(2.0, gt=0)
    pathloss_exp_nlos: float = _bound(3.0, gt=0)
    los_a: float = _bound(9.61, gt=0)
    los_b: float = _bound(0.16, gt=0)
    nakagami_los: float = _bound(3.0, gt=0)
    nakagami_nlos: float = _bound(1.0, gt=0)
    shadowing_los_db: float = _bound(2.0, ge=0)
    shadowing_nlos_db: float = _bound(6.0, ge=0)


@dataclass(frozen=True)
class Compute:
    """How processors are shared over time (docs/model.md, planner/queueing.py).

    ``occupancy = "per-slot"`` is the paper's eq. (4): every slot gets a fresh
    f_max per server and each task runs on its device on its own.
    ``"queued"``: a task holds its share from start to finish and later tasks
    wait (FIFO with planned shares), on servers and on devices.
    """

    occupancy: str = "queued"


@dataclass(frozen=True)
class Objective:
    weight_delay: float = _bound(1.0, ge=0)
    weight_energy: float = _bound(1.0, ge=0)
    weight_bits: float = _bound(1.0, ge=0)
    # Penalty per missed deadline; normalised by the number of tasks (0 = the paper's ρ).
    weight_miss: float = _bound(0.0, ge=0, doc="penalty per missed deadline, over the task count")
    # "hard": a miss costs more than any other term can gain (planner.model.HARD_MISS_FACTOR), and a
    # task that meets its deadline nowhere is listed in the plan's details.infeasible_tasks.
    deadlines: str = "soft"
    # false: weights apply to raw SI totals (per s, per J, per bit, per miss).
    normalise: bool = True


@dataclass(frozen=True)
class Solver:
    rounding_threshold: float = _bound(0.5, gt=0, lt=1)
    outer_tolerance: float = _bound(1e-4, gt=0)
    outer_iterations_max: int = _bound(20, ge=1)
    sca_iterations_max: int = _bound(8, ge=1)
    trust_region_m: float = _bound(200.0, gt=0)
    backend: str = "clarabel"


@dataclass(frozen=True)
class Wind:
    """The forecast steady wind the planner prices propulsion in: ``speed_m_s`` blowing *from* ``from_deg``
    (clockwise from north). Flight energy is then P(‖v − w‖) at the airspeed (docs/model.md, "Wind")."""

    speed_m_s: float = _bound(0.0, ge=0, le=60)
    from_deg: float = _bound(0.0, ge=0, lt=360)

    @property
    def vector_m_s(self) -> tuple[float, float]:
        """The air's velocity (x east, y north), m/s: it moves towards from_deg + 180°."""
        theta = math.radians(self.from_deg)
        return (-self.speed_m_s * math.sin(theta), -self.speed_m_s * math.cos(theta))


@dataclass(frozen=True)
class Flight:
    setpoint_rate_hz: float = _bound(20.0, ge=2, le=1000)
    speed_tolerance_m_s: float = _bound(1.0, ge=0)
    takeoff_timeout_s: float = _bound(60.0, gt=0)
    end_action: str = "land"


@dataclass(frozen=True)
class NoFlyZone:
    """One ``[[no_fly]]`` zone in the area frame: a circle (``center_m``, ``radius_m``) or a convex
    ``polygon_m`` (vertices in either order). The planner keeps every trajectory ``margin_m`` clear of it
    (docs/design.md §5, "No-fly zones"); the mission's geofence is the zone itself, so the margin is the
    room the flight has for tracking errors before the autopilot's fence action."""

    center_m: tuple[float, float] | None = None
    radius_m: float | None = _bound(None, gt=0)
    polygon_m: tuple[tuple[float, float], ...] = ()
    margin_m: float = _bound(20.0, ge=0, doc="the plan's clearance from the zone")


_SECTIONS = {
    "area": Area,
    "origin": Origin,
    "time": Time,
    "uav": Uav,
    "propulsion": Propulsion,
    "users": Users,
    "compute": Compute,
    "channel": Channel,
    "objective": Objective,
    "solver": Solver,
    "flight": Flight,
    "wind": Wind,
}

OCCUPANCIES = ("per-slot", "queued")
DEADLINES = ("soft", "hard")

_CHOICES = {
    ("compute", "occupancy"): OCCUPANCIES,
    ("objective", "deadlines"): DEADLINES,
    # planner.solvers.BACKENDS (ECOS was never called); cvxpy: P1.2 and P1.3 through planner.cvx_reference
    ("solver", "backend"): ("clarabel", "osqp", "scs", "cvxpy"),
    ("flight", "end_action"): ("land", "rtl"),
}


@dataclass(frozen=True)
class Scenario:
    """A whole mission set-up; the one source of truth for parameters."""

    area: Area = Area()
    origin: Origin = Origin()
    time: Time = Time()
    uav: Uav = Uav()
    propulsion: Propulsion = Propulsion()
    users: Users = Users()
    compute: Compute = Compute()
    channel: Channel = Channel()
    objective: Objective = Objective()
    solver: Solver = Solver()
    flight: Flight = Flight()
    wind: Wind = Wind()
    no_fly: tuple[NoFlyZone, ...] = ()  # [[no_fly]] tables; none by default

    @classmethod
    def default(cls) -> "Scenario":
        """The embedded default: the paper's parameters with the queued compute model."""
        return cls()

    @classmethod
    def load(cls, path: "str | Path") -> "Scenario":
        """A validated scenario from a TOML file (:func:`load_scenario`)."""
        return load_scenario(path)

    @classmethod
    def paper(cls) -> "Scenario":
        """The paper's exact setting: the defaults with its per-slot compute model (eq. 4)."""
        return cls(compute=Compute(occupancy="per-slot"))

    def to_dict(self) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        for name in _SECTIONS:
            section = getattr(self, name)
            out[name] = {f.name: _plain(getattr(section, f.name)) for f in dataclasses.fields(section)}
        if not self.uav.end_pos_m:
            del out["uav"]["end_pos_m"]  # the default: files without it stay as they were
        if self.wind.speed_m_s == 0:
            del out["wind"]  # calm, the default: files without it stay as they were
        if self.no_fly:  # TOML has no null: an unset key is left out
            out["no_fly"] = [{f.name: _plain(getattr(z, f.name)) for f in dataclasses.fields(z)
                              if getattr(z, f.name) not in (None, ())} for z in self.no_fly]
        return out

    def to_toml(self) -> str:
        return tomli_w.dumps(self.to_dict())

    def replace(self, **sections: dict[str, Any]) -> "Scenario":
        """A validated copy with some keys changed: ``s.replace(uav={"count": 4})``."""
        merged = self.to_dict()
        for name, changes in sections.items():
            if name == "no_fly":  # a list of zones, replaced whole
                merged[name] = list(changes)
                continue
            merged.setdefault(name, {}).update(changes)
        if "uav" in sections and "count" in sections["uav"] and "start_pos_m" not in sections["uav"]:
            merged["uav"]["start_pos_m"] = []
            if "end_pos_m" not in sections["uav"]:
                merged["uav"].pop("end_pos_m", None)
        return scenario_from_dict(merged, source="<replace>")


def _plain(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def _coerce(value: Any, annotation: Any, source: str, key: str) -> Any:
    """Check ``value`` against a field annotation; ints are accepted as floats."""
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(source, key, f"expected a number, got {type(value).__name__} {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise InputError(source, key, f"must be finite, got {value}")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise InputError(source, key, f"expected an integer, got {type(value).__name__} {value!r}")
        return value
    if annotation is bool:
        if not isinstance(value, bool):
            raise InputError(source, key, f"expected true or false, got {value!r}")
        return value
    if annotation is str:
        if not isinstance(value, str):
            raise InputError(source, key, f"expected a string, got {type(value).__name__} {value!r}")
        return value
    origin = typing.get_origin(annotation)
    if origin is tuple and typing.get_args(annotation) == (float, float):  # one [x, y] point
        if not isinstance(value, (list, tuple)) or len(value) != 2:
            raise InputError(source, key, f"expected [x, y], got {value!r}")
        return tuple(_coerce(c, float, source, key) for c in value)
    if origin is tuple:
        # Otherwise tuple[tuple[float, float], ...]: a list of 2-D points.
        if not isinstance(value, (list, tuple)):
            raise InputError(source, key, f"expected a list of [x, y] pairs, got {value!r}")
        points = []
        for i, point in enumerate(value):
            if not isinstance(point, (list, tuple)) or len(point) != 2:
                raise InputError(source, f"{key}[{i}]", f"expected [x, y], got {point!r}")
            points.append(tuple(_coerce(c, float, source, f"{key}[{i}]") for c in point))
        return tuple(points)
    raise TypeError(f"unsupported annotation {annotation!r}")  # a bug here, not bad input


def _check_bounds(value: Any, meta: typing.Mapping[str, Any], source: str, key: str) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return
    shown = str(value) if isinstance(value, int) else f"{value:g}"  # a count as typed, not as 1e+07
    for name, holds, sign in (("gt", operator.gt, ">"), ("ge", operator.ge, ">="), ("lt", operator.lt, "<"),
                              ("le", operator.le, "<=")):
        if meta.get(name) is not None and not holds(value, meta[name]):
            raise InputError(source, key, f"must be {sign} {meta[name]:g}, got {shown}")


def read_table(cls: type, raw: Any, source: str, where: str,
               choices: typing.Mapping[str, typing.Sequence[str]] | None = None) -> dict[str, Any]:
    """One TOML table as ``cls``'s keyword arguments: known keys only, each coerced to its field's type (an
    optional ``T | None`` field takes a T) and held to the bounds in its field metadata and to ``choices``.
    InputError ``source: where.key: what is wrong``. The scenario's sections and the world file's tables
    (mecflight.world) are read by it, so both fail alike."""
    if not isinstance(raw, typing.Mapping):
        raise InputError(source, where, "expected a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in raw.items():
        dotted = f"{where}.{key}"
        if key not in fields:
            raise InputError(source, dotted, f"unknown key (known: {', '.join(fields)})")
        annotation = hints[key]
        if type(None) in typing.get_args(annotation):  # an optional key (T | None): absent means its default
            annotation = next(a for a in typing.get_args(annotation) if a is not type(None))
        value = _coerce(value, annotation, source, dotted)
        _check_bounds(value, fields[key].metadata, source, dotted)
        allowed = (choices or {}).get(key)
        if allowed is not None and value not in allowed:
            raise InputError(source, dotted, f"must be one of {', '.join(allowed)}, got {value!r}")
        kwargs[key] = value
    return kwargs


def read_text(path: str | Path) -> str:
    """A file's UTF-8 text; InputError ``PATH: what is wrong`` for a missing or unreadable file."""
    try:
        return Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(str(path), "", "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(str(path), "", f"cannot read: {exc}") from None


def read_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file's tables; InputError ``PATH: what is wrong`` for a missing, unreadable or invalid file."""
    source = str(path)
    text = read_text(path)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(source, "", f"invalid TOML: {exc}") from None


def scenario_from_dict(data: typing.Mapping[str, Any], source: str = "<scenario>") -> Scenario:
    """Build and validate a :class:`Scenario`; missing keys take the defaults."""
    if not isinstance(data, typing.Mapping):
        raise InputError(source, "", "expected a table of sections")
    for name in data:
        if name not in _SECTIONS and name != "no_fly":
            raise InputError(source, name, f"unknown section (known: {', '.join(_SECTIONS)}, no_fly)")
    built: dict[str, Any] = {}
    for name, cls in _SECTIONS.items():
        choices = {key: values for (section, key), values in _CHOICES.items() if section == name}
        built[name] = cls(**read_table(cls, data.get(name, {}), source, name, choices))
    uav: Uav = built["uav"]
    if "start_pos_m" not in data.get("uav", {}) or not uav.start_pos_m:
        area = built["area"]
        uav = dataclasses.replace(uav, start_pos_m=default_start_positions(uav.count, area.size_x_m, area.size_y_m))
        built["uav"] = uav
    scenario = Scenario(**built, no_fly=_read_no_fly(data.get("no_fly", []), source))
    _check_cross(scenario, source)
    _check_no_fly(scenario, source)
    return scenario


def _read_no_fly(raw: Any, source: str) -> tuple[NoFlyZone, ...]:
    """The ``[[no_fly]]`` tables; errors ``SOURCE: [[no_fly]] #k key: what is wrong`` (k from 1)."""
    if not isinstance(raw, (list, tuple)):
        raise InputError(source, "no_fly", "expected [[no_fly]] tables")
    zones = []
    for k, table in enumerate(raw, start=1):
        where = f"[[no_fly]] #{k}"
        try:
            kwargs = read_table(NoFlyZone, table, source, where)
        except InputError as exc:  # read_table words the key as where.key
            raise InputError(source, exc.key.replace(f"{where}.", f"{where} ", 1), exc.problem) from None
        circle = "center_m" in kwargs or "radius_m" in kwargs
        if circle == ("polygon_m" in kwargs) or (circle and not ("center_m" in kwargs and "radius_m" in kwargs)):
            raise InputError(source, where, "give either center_m and radius_m (a circle) or polygon_m (a convex polygon)")
        if "polygon_m" in kwargs:
            problem = _polygon_problem(kwargs["polygon_m"])
            if problem:
                raise InputError(source, f"{where} polygon_m", problem)
        zones.append(NoFlyZone(**kwargs))
    return tuple(zones)


def _polygon_problem(poly: tuple[tuple[float, float], ...]) -> str:
    """Why ``poly`` is not a strictly convex polygon with ≥ 3 vertices ('' if it is)."""
    if len(poly) < 3:
        return f"needs at least 3 vertices, got {len(poly)}"
    n = len(poly)
    turns = []
    for i in range(n):
        (ax, ay), (bx, by), (cx, cy) = poly[i], poly[(i + 1) % n], poly[(i + 2) % n]
        turns.append((bx - ax) * (cy - by) - (by - ay) * (cx - bx))
    area2 = sum(poly[i][0] * poly[(i + 1) % n][1] - poly[(i + 1) % n][0] * poly[i][1] for i in range(n))
    scale = max(abs(c) for p in poly for c in p) or 1.0
    if abs(area2) <= 1e-9 * scale**2:
        return "has no area"
    sign = 1.0 if area2 > 0 else -1.0
    if any(t * sign <= 0 for t in turns):
        return "is not convex (or repeats a vertex)"
    return ""


def _check_no_fly(s: Scenario, source: str) -> None:
    """Each zone touches the area and keeps its margin clear of every UAV's start and end point."""
    points = [("start", m, p) for m, p in enumerate(s.uav.start_pos_m)]
    points += [("end", m, p) for m, p in enumerate(s.uav.end_pos_m)]
    xy = [p for _, _, p in points]
    for k, zone in enumerate(s.no_fly, start=1):
        where = f"[[no_fly]] #{k}"
        if not keepout.touches_box(zone, (s.area.size_x_m, s.area.size_y_m)):
            raise InputError(source, where, f"lies outside the area [0, {s.area.size_x_m:g}] x [0, {s.area.size_y_m:g}] m")
        clear = keepout.point_clearance_m(zone, xy)
        bad = [i for i, c in enumerate(clear) if c < zone.margin_m]
        if bad:
            kind, m, (x, y) = points[bad[0]]
            raise InputError(source, where, f"covers UAV {m + 1}'s {kind} point ({x:g}, {y:g}) with its margin "
                             f"({clear[bad[0]]:.1f} m from the zone, margin_m {zone.margin_m:g} m)")


def _check_cross(s: Scenario, source: str) -> None:
    """Relations between keys that single-key bounds cannot express."""
    if s.uav.speed_min_m_s > s.uav.speed_max_m_s:
        raise InputError(source, "uav.speed_min_m_s",
                         f"{s.uav.speed_min_m_s:g} exceeds uav.speed_max_m_s {s.uav.speed_max_m_s:g}")
    if s.users.task_bits_min > s.users.task_bits_max:
        raise InputError(source, "users.task_bits_min",
                         f"{s.users.task_bits_min:g} exceeds users.task_bits_max {s.users.task_bits_max:g}")
    if s.users.deadline_min_s > s.users.deadline_max_s:
        raise InputError(source, "users.deadline_min_s",
                         f"{s.users.deadline_min_s:g} exceeds users.deadline_max_s {s.users.deadline_max_s:g}")
    if len(s.uav.start_pos_m) != s.uav.count:
        raise InputError(source, "uav.start_pos_m",
                         f"has {len(s.uav.start_pos_m)} positions but uav.count is {s.uav.count}")
    for i, (x, y) in enumerate(s.uav.start_pos_m):
        if not (0 <= x <= s.area.size_x_m and 0 <= y <= s.area.size_y_m):
            raise InputError(source, f"uav.start_pos_m[{i}]",
                             f"({x:g}, {y:g}) is outside the area [0, {s.area.size_x_m:g}] x [0, {s.area.size_y_m:g}] m")
    for i in range(s.uav.count):
        for j in range(i + 1, s.uav.count):
            (xi, yi), (xj, yj) = s.uav.start_pos_m[i], s.uav.start_pos_m[j]
            if math.hypot(xi - xj, yi - yj) < s.uav.separation_min_m:
                raise InputError(source, f"uav.start_pos_m[{j}]",
                                 f"closer than uav.separation_min_m ({s.uav.separation_min_m:g} m) to UAV {i}")
    if s.uav.end_pos_m and len(s.uav.end_pos_m) != s.uav.count:
        raise InputError(source, "uav.end_pos_m", f"has {len(s.uav.end_pos_m)} positions but uav.count is {s.uav.count}")
    for i, (x, y) in enumerate(s.uav.end_pos_m):
        if not (0 <= x <= s.area.size_x_m and 0 <= y <= s.area.size_y_m):
            raise InputError(source, f"uav.end_pos_m[{i}]", f"({x:g}, {y:g}) is outside the area")
    if s.users.pos_m and len(s.users.pos_m) != s.users.count:
        raise InputError(source, "users.pos_m", f"has {len(s.users.pos_m)} positions but users.count is {s.users.count}")
    for i, (x, y) in enumerate(s.users.pos_m):
        if not (0 <= x <= s.area.size_x_m and 0 <= y <= s.area.size_y_m):
            raise InputError(source, f"users.pos_m[{i}]", f"({x:g}, {y:g}) is outside the area")


def load_scenario(path: str | Path | None) -> Scenario:
    """Read a scenario TOML file; ``None`` gives the embedded default."""
    if path is None:
        return Scenario()
    return scenario_from_dict(read_toml(path), source=str(path))

