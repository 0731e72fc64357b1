"""One vehicle's world: the wind it meets and the errors of its position estimate, seeded.

The thin stateful wrapper around the pure steps of :mod:`sitl.weather` and :mod:`sitl.sensors`:
each physics step :meth:`Environment.advance` draws the step's normals from the vehicle's own
generator and returns the :class:`~sitl.state.AirInputs` that :func:`sitl.model.step` flies in.

What the controller flies on (and LOCAL_POSITION_NED / GLOBAL_POSITION_INT report) is the
*estimate*: truth + GPS bias + glitch + the receiver's white noise as an estimator smooths it. The
estimator is modelled as a first-order low-pass with time constant :data:`ESTIMATOR_TAU_S` over
fixes at :data:`GPS_RATE_HZ`, which leaves ``noise·√(T_fix / (2τ))`` of the white noise (and the
same of the velocity noise). GPS_RAW_INT reports the raw fix: truth + bias + glitch + white noise,
drawn from a second generator so that how often telemetry is sent never changes the flight.

Seeds: one generator per vehicle, from the world's seed and the vehicle's instance (numpy's, drawn in blocks of
:data:`_BLOCK` normals: Python's ``random.gauss`` per draw was a third of a step's cost), so vehicles meet
independent turbulence and two runs of one world are identical.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pymap3d

from .codec import mavlink as M
from .sensors import GpsConfig, GpsFix, GpsState, gps_fix, gps_step
from .state import AirInputs, VehicleState
from .weather import TurbulenceState, WeatherConfig, dryden_params, stationary_state, wind_step

__all__ = ["ESTIMATOR_TAU_S", "GPS_RATE_HZ", "Environment", "gps_raw_int"]

_BLOCK = 4096
ESTIMATOR_TAU_S = 1.0
LOG_RATE_HZ = 10.0
GPS_RATE_HZ = 5.0


class Environment:
    """Weather and GPS for one vehicle; ``wind_ned_m_s`` and ``air`` hold the last step's values."""

    def __init__(self, weather: WeatherConfig | None, gps: GpsConfig | None, seed: int, instance: int) -> None:
        self.weather = weather or WeatherConfig()
        self.gps = gps or GpsConfig()
        self._rng = np.random.default_rng([seed, instance, 0])
        self._fix_rng = random.Random(f"mecflight-gps:{seed}:{instance}")
        self._buffer: list[float] = []  # standard normals drawn in blocks: one numpy call per few hundred steps
        self._next = 0
        self._turbulence = TurbulenceState()
        self._turbulence_started = False
        self._gps_state = GpsState()
        self._smoothed = (0.0,) * 6  # the estimator's share of position (3) and velocity (3) noise
        self._last_fix: GpsFix | None = None
        # sim time of mission time 0: gusts, glitches and dropouts are timed from it, and none happens before it
        self.mission_origin_s: float | None = None
        self.wind_ned_m_s = (0.0, 0.0, 0.0)
        self._air = AirInputs()
        self.wind_max_m_s = 0.0
        self._wind_sum = [0.0, 0.0, 0.0]
        self._wind_steps = 0
        self.truth_log: list[tuple[float, ...]] = []  # (sim s, true N, E, D, battery J, wind N, E, D) at LOG_RATE_HZ
        self._next_log_s = 0.0

    def _normals(self, k: int) -> tuple[float, ...]:
        i = self._next
        if i + k > len(self._buffer):
            self._buffer, i = self._rng.standard_normal(_BLOCK).tolist(), 0
        self._next = i + k
        return tuple(self._buffer[i:i + k])

    def _attach(self, fleet, row: int) -> None:
        """From now on :class:`sitl.airfleet.AirFleet` ``fleet`` steps this environment as its ``row``."""
        self._fleet, self._row = fleet, row

    _fleet = None  # the AirFleet stepping this environment, once attached
    _row = 0

    @property
    def air(self) -> AirInputs:
        """The last step's air and estimate errors."""
        f = self._fleet
        if f is None:
            return self._air
        k = self._row
        return AirInputs(tuple(f.wind[k].tolist()), tuple(f.offset[k].tolist()), tuple(f.vel_offset[k].tolist()),
                         bool(f.position_ok[k]))

    def advance(self, state: VehicleState, dt_s: float) -> AirInputs:
        """The air and estimate errors for the step from ``state`` (draws the step's noise)."""
        if self._fleet is not None:
            raise RuntimeError("this environment is stepped by its fleet (sitl.airfleet.AirFleet)")
        weather, gps = self.weather, self.gps
        params = None
        if weather.turbulent:
            # at the metre: the scale lengths barely change within one, and the parameters cache
            params = dryden_params(float(round(state.altitude_m)), weather.turbulence, weather.turbulence_sigma_m_s)
        vn, ve, vd = state.vel_ned_m_s
        wn, we, wd = self.wind_ned_m_s
        airspeed = math.sqrt((vn - wn) ** 2 + (ve - we) ** 2 + (vd - wd) ** 2)
        if params is not None and not self._turbulence_started:
            self._turbulence = stationary_state(self._normals(5))
            self._turbulence_started = True
        noise = self._normals(5) if params is not None else (0.0,) * 5
        t_mission = -math.inf if self.mission_origin_s is None else state.t_s - self.mission_origin_s
        self._turbulence, wind = wind_step(weather, params, self._turbulence, t_mission, airspeed, dt_s, noise)
        self.wind_ned_m_s = wind
        if state.in_air:
            self._wind_steps += 1
            for k in range(3):
                self._wind_sum[k] += wind[k]
            self.wind_max_m_s = max(self.wind_max_m_s, math.hypot(wind[0], wind[1]))
        if state.t_s >= self._next_log_s:  # the truth, which no MAVLink message carries, for the report
            self.truth_log.append((state.t_s, *state.pos_ned_m, state.energy_used_j, *self.wind_ned_m_s))
            self._next_log_s = state.t_s + 1.0 / LOG_RATE_HZ
        if gps.bias_m:
            self._gps_state = gps_step(self._gps_state, gps, dt_s, self._normals(3))
        if gps.noise_m or gps.velocity_noise_m_s:
            phi = math.exp(-dt_s / ESTIMATOR_TAU_S)
            keep = math.sqrt(max(1.0 - phi * phi, 0.0)) * math.sqrt(1.0 / (2.0 * ESTIMATOR_TAU_S * GPS_RATE_HZ))
            draws = self._normals(6)
            f = gps.vertical_factor
            scales = (gps.noise_m, gps.noise_m, f * gps.noise_m, gps.velocity_noise_m_s, gps.velocity_noise_m_s,
                      f * gps.velocity_noise_m_s)
            self._smoothed = tuple(phi * x + keep * s * z for x, s, z in zip(self._smoothed, scales, draws))
        if gps.perfect:  # weather alone: the estimate is the truth
            self._air = AirInputs(wind)
            return self._air
        fix = gps_fix(gps, self._gps_state, t_mission, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0,) * 6)
        if fix.fix:
            sm = self._smoothed
            offset = (fix.pos_ned_m[0] + sm[0], fix.pos_ned_m[1] + sm[1], fix.pos_ned_m[2] + sm[2])
            self._air = AirInputs(wind, offset, (sm[3], sm[4], sm[5]), True)
        else:  # dead reckoning: the estimate keeps its last error
            self._air = AirInputs(wind, self._air.est_offset_ned_m, self._air.est_vel_offset_ned_m_s, False)
        return self._air

    def raw_fix(self, state: VehicleState) -> GpsFix:
        """The receiver's report for GPS_RAW_INT at the state's time."""
        gauss = self._fix_rng.gauss
        t_mission = -math.inf if self.mission_origin_s is None else state.t_s - self.mission_origin_s
        bias = self._gps_state if self._fleet is None else GpsState(tuple(self._fleet.bias[self._row].tolist()))
        fix = gps_fix(self.gps, bias, t_mission, state.pos_ned_m, state.vel_ned_m_s,
                      tuple(gauss(0.0, 1.0) for _ in range(6)), self._last_fix)
        self._last_fix = fix
        return fix

    @property
    def wind_mean_ned_m_s(self) -> tuple[float, float, float]:
        """The mean wind met in the air."""
        f = self._fleet
        steps, total = (self._wind_steps, self._wind_sum) if f is None else (
            int(f.wind_steps[self._row]), f.wind_sum[self._row].tolist())
        n = max(steps, 1)
        return total[0] / n, total[1] / n, total[2] / n

    @property
    def wind_max_m_s(self) -> float:
        """The strongest horizontal wind met in the air."""
        return self._wind_max_m_s if self._fleet is None else float(self._fleet.wind_max[self._row])

    @wind_max_m_s.setter
    def wind_max_m_s(self, value: float) -> None:
        self._wind_max_m_s = value

    @property
    def wind_ned_m_s(self) -> tuple[float, float, float]:
        """The last step's wind."""
        return self._wind_ned_m_s if self._fleet is None else tuple(self._fleet.wind[self._row].tolist())

    @wind_ned_m_s.setter
    def wind_ned_m_s(self, value: tuple[float, float, float]) -> None:
        self._wind_ned_m_s = value


_HDOP_X100 = 80  # the receiver's geometry: constant, the error budget is in h_acc/v_acc
_NO_FIX, _FIX_3D = 1, 3


def gps_raw_int(fix: GpsFix, config, time_usec: int, geodetic: tuple[float, float, float] | None = None):
    """GPS_RAW_INT for a fix (:data:`sitl.codec.Fields`), with the honest 1-σ accuracies in ``h_acc``/``v_acc`` (mm).

    ``geodetic``: the fix's (lat °, lon °, alt m) when the caller converted many at once (``sitl.fleet``)."""
    if geodetic is None:
        n, e, d = fix.pos_ned_m
        geodetic = pymap3d.ned2geodetic(n, e, d, config.home_lat_deg, config.home_lon_deg, config.home_alt_m)
    lat, lon, alt = geodetic
    vn, ve, _vd = fix.vel_ned_m_s
    speed = math.hypot(vn, ve)
    cog = int(math.degrees(math.atan2(ve, vn)) * 100) % 36000 if speed > 0.5 else 65535
    # time_usec, fix_type, lat, lon, alt, eph, epv, vel, cog, satellites_visible, alt_ellipsoid, h_acc, v_acc
    return (M.MAVLink_gps_raw_int_message,
            (time_usec, _FIX_3D if fix.fix else _NO_FIX, int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)),
             int(round(float(alt) * 1000)), _HDOP_X100 if fix.fix else 65535, 120 if fix.fix else 65535,
             min(int(speed * 100), 65534), cog, fix.satellites, 0, int(round(fix.h_acc_m * 1000)),
             int(round(fix.v_acc_m * 1000))))
