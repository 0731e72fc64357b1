"""The weather and GPS errors of many vehicles as arrays: :class:`sitl.environment.Environment` for a fleet.

:meth:`AirFleet.advance` does for every row at once what ``Environment.advance`` does for one vehicle:
draw the step's standard normals, step the Dryden filters, add the steady wind and the gusts, step the GPS
bias and the estimator's share of the white noise, and return the air each vehicle flies in. State is held
as structure-of-arrays, one row per vehicle (N rows):

* ``turbulence`` (N, 5): u, v1, v2, w1, w2 of :class:`~sitl.weather.TurbulenceState`;
* ``wind`` (N, 3), ``offset`` (N, 3), ``vel_offset`` (N, 3), ``position_ok`` (N,): the last step's air;
* ``bias`` (N, 3), ``smoothed`` (N, 6): the GPS bias and the estimator's noise (position 3, velocity 3);
* ``wind_sum`` (N, 3), ``wind_steps`` (N,), ``wind_max`` (N,): what each vehicle met in the air.

Noise streams: each row keeps its vehicle's own generator and draws from it exactly as the single vehicle
does (blocks of ``_BLOCK`` normals; every draw of k that does not fit starts a new block), so a vehicle meets
the same turbulence and GPS errors whether it flies alone or in a fleet of any size or order. The arithmetic
is the single vehicle's, in the same order; where numpy's ``exp``/``hypot`` may differ from ``math``'s in the
last bit, the fleet agrees with the single steps to floating-point tolerance (tests/unit/test_fleet_step.py).
The Dryden parameters and the Jordan chain's coefficients come from the same cached scalar functions, once
per distinct height and quantised filter rate, so those agree to the bit.

Each :class:`Environment` stays the vehicle's record (truth log, gusts and glitches timed from its
``mission_origin_s``, GPS_RAW_INT's receiver): once attached it reads its air and bias from here.
"""

from __future__ import annotations

import math

import numpy as np

from .environment import _BLOCK, ESTIMATOR_TAU_S, GPS_RATE_HZ, LOG_RATE_HZ, Environment
from .sensors import _dropped, _glitch_ned_m
from .weather import _SQRT3, MIN_AIRSPEED_M_S, _chain, _from_to_ned, dryden_params, steady_ned_m_s

__all__ = ["AirFleet"]


class _Table:
    """Values of a cached scalar function of an integer key, looked up for many keys at once.

    The Dryden parameters (per height) and the Jordan chains (per quantised rate) are scalar functions the
    single vehicle calls through ``functools.lru_cache``; a fleet asks for hundreds of keys a step, mostly
    the ones it asked for before, so the values are kept in a sorted array and found by ``searchsorted``,
    and only a key never seen calls the function (the same function: the values agree to the bit)."""

    _HEIGHT_BIAS = 1 << 31  # heights (m, rounded) may be negative below home

    def __init__(self, width: int) -> None:
        self.keys = np.empty(0, dtype=np.int64)
        self.values = np.empty((0, width))

    @classmethod
    def keys_of(cls, groups: np.ndarray, heights: np.ndarray) -> np.ndarray:
        return (groups << 32) + (heights.astype(np.int64) + cls._HEIGHT_BIAS)

    @classmethod
    def split(cls, key: int) -> tuple[int, float]:
        return key >> 32, float((key & 0xFFFFFFFF) - cls._HEIGHT_BIAS)

    def lookup(self, keys: np.ndarray, fn) -> np.ndarray:
        """(len(keys), width): ``fn(key)`` per key."""
        idx = np.searchsorted(self.keys, keys)
        found = idx < len(self.keys)
        found[found] = self.keys[idx[found]] == keys[found]
        if not found.all():
            new = np.unique(keys[~found])
            rows = np.array([fn(k) for k in new.tolist()]).reshape(len(new), self.values.shape[1])
            merged = np.concatenate([self.keys, new])
            order = np.argsort(merged, kind="stable")
            self.keys, self.values = merged[order], np.concatenate([self.values, rows])[order]
            idx = np.searchsorted(self.keys, keys)
        return self.values[idx]


class AirFleet:
    """The environments of N vehicles, stepped together; ``envs[k]`` is row k's :class:`Environment`."""

    def __init__(self, envs: list[Environment]) -> None:
        self.envs = envs
        n = len(envs)
        self.n = n
        self.turbulence = np.zeros((n, 5))
        self.started = np.zeros(n, dtype=bool)
        self.wind = np.zeros((n, 3))
        self.offset = np.zeros((n, 3))
        self.vel_offset = np.zeros((n, 3))
        self.position_ok = np.ones(n, dtype=bool)
        self.bias = np.zeros((n, 3))
        self.smoothed = np.zeros((n, 6))
        self.wind_sum = np.zeros((n, 3))
        self.wind_steps = np.zeros(n, dtype=np.int64)
        self.wind_max = np.zeros(n)
        self.next_log = np.zeros(n)
        self._buf = np.zeros((n, _BLOCK))
        self._next = np.full(n, _BLOCK, dtype=np.int64)  # an empty buffer: the first draw fills it
        self._rngs = [e._rng for e in envs]
        for k, e in enumerate(envs):  # take over where the vehicle's own stepping left off
            t = e._turbulence
            self.turbulence[k] = (t.u, t.v1, t.v2, t.w1, t.w2)
            self.started[k] = e._turbulence_started
            self.wind[k] = e.wind_ned_m_s
            air = e.air
            self.offset[k], self.vel_offset[k], self.position_ok[k] = (air.est_offset_ned_m,
                                                                       air.est_vel_offset_ned_m_s, air.position_ok)
            self.bias[k] = e._gps_state.bias_ned_m
            self.smoothed[k] = e._smoothed
            self.wind_sum[k], self.wind_steps[k], self.wind_max[k] = e._wind_sum, e._wind_steps, e.wind_max_m_s
            self.next_log[k] = e._next_log_s
            if e._buffer:
                self._buf[k, :len(e._buffer)] = e._buffer
                self._next[k] = e._next
            e._attach(self, k)
        weathers = [e.weather for e in envs]
        gpss = [e.gps for e in envs]
        self.turbulent = np.array([w.turbulent for w in weathers])
        self.steady = np.array([steady_ned_m_s(w) for w in weathers]).reshape(n, 3)
        heading = [math.atan2(s[1], s[0]) if (s[0] or s[1]) else 0.0 for s in self.steady.tolist()]
        self.cos_h, self.sin_h = np.cos(heading), np.sin(heading)
        self._gusty = [k for k, w in enumerate(weathers) if w.gusts]
        self.has_bias = np.array([g.bias_m != 0.0 for g in gpss])
        self.has_noise = np.array([bool(g.noise_m or g.velocity_noise_m_s) for g in gpss])
        self.perfect = np.array([g.perfect for g in gpss])
        self._timed = [k for k, g in enumerate(gpss) if g.glitches or g.dropouts]
        f = np.array([g.vertical_factor for g in gpss])
        noise, vel = np.array([g.noise_m for g in gpss]), np.array([g.velocity_noise_m_s for g in gpss])
        self.noise_scales = np.stack([noise, noise, f * noise, vel, vel, f * vel], axis=1).reshape(n, 6)
        self.vertical_factor = f
        self._bias_m = np.array([g.bias_m for g in gpss])
        self._bias_tau_s = np.array([g.bias_tau_s for g in gpss])
        self._bias_dt = None  # (dt, phi (N,), scale (N,)): the bias step's coefficients for the fleet's step
        # the Dryden parameters per row at a height: rows grouped by (intensity, σ), looked up per distinct metre
        keys = [(w.turbulence, w.turbulence_sigma_m_s) for w in weathers]
        self._dryden_groups = sorted(set(keys), key=repr)
        self._dryden_group = np.array([self._dryden_groups.index(k) for k in keys], dtype=np.int64)
        self._dryden_table = _Table(6)
        self._chain_table, self._chain_dt = _Table(6), None

    # ------------------------------------------------------------ noise
    def _draw(self, mask: np.ndarray, k: int) -> np.ndarray:
        """(N, k) standard normals for the rows in ``mask`` (zeros elsewhere), from each row's own stream."""
        nxt = self._next
        refill = np.flatnonzero(mask & (nxt + k > _BLOCK))
        for r in refill.tolist():
            self._buf[r] = self._rngs[r].standard_normal(_BLOCK)
            nxt[r] = 0
        idx = np.minimum(nxt[:, None] + np.arange(k), _BLOCK - 1)
        out = np.take_along_axis(self._buf, idx, axis=1)
        out[~mask] = 0.0
        nxt[mask] += k
        return out

    # ------------------------------------------------------------ turbulence
    def _dryden(self, alt_m: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """(len(rows), 6): σ_u, σ_v, σ_w, L_u, L_v, L_w at each row's height rounded to the metre."""
        heights = np.round(alt_m[rows])
        groups = self._dryden_group[rows]
        keys = self._dryden_table.keys_of(groups, heights)

        def params(key: int) -> tuple:
            g, h = self._dryden_table.split(key)
            d = dryden_params(h, *self._dryden_groups[g])
            return d.sigma_u_m_s, d.sigma_v_m_s, d.sigma_w_m_s, d.length_u_m, d.length_v_m, d.length_w_m

        return self._dryden_table.lookup(keys, params)

    def _chains(self, a: np.ndarray, dt_s: float) -> np.ndarray:
        """(M, 6) Jordan-chain coefficients of ``weather._chain`` at the quantised rates."""
        if self._chain_dt != dt_s:
            self._chain_table, self._chain_dt = _Table(6), dt_s
        grid = np.round(np.log(a) * 1000.0).astype(np.int64)
        return self._chain_table.lookup(grid, lambda g: _chain(math.exp(g / 1000.0), dt_s))

    def _turbulence_step(self, rows: np.ndarray, params: np.ndarray, airspeed: np.ndarray, dt_s: float,
                         noise: np.ndarray) -> np.ndarray:
        """Step the filters of ``rows``; returns (len(rows), 3) u, v, w in m/s (``weather.turbulence_step``)."""
        state = self.turbulence[rows]
        speed = np.maximum(airspeed[rows], MIN_AIRSPEED_M_S)
        phi = np.exp(-(speed / params[:, 3]) * dt_s)
        u = phi * state[:, 0] + np.sqrt(np.maximum(1.0 - phi * phi, 0.0)) * noise[:, 0]
        out_v = self._chain_step(state[:, 1], state[:, 2], speed / params[:, 4], dt_s, noise[:, 1], noise[:, 2])
        out_w = self._chain_step(state[:, 3], state[:, 4], speed / params[:, 5], dt_s, noise[:, 3], noise[:, 4])
        self.turbulence[rows] = np.stack([u, out_v[0], out_v[1], out_w[0], out_w[1]], axis=1)
        return np.stack([params[:, 0] * u, params[:, 1] * out_v[2], params[:, 2] * out_w[2]], axis=1)

    def _chain_step(self, z1, z2, a, dt_s, n1, n2):
        """``weather._second_order`` on arrays: the new (z1, z2) and the unit-variance output y."""
        e, l11, l12, l22, r1, r2 = self._chains(a, dt_s).T
        x1, x2 = z1 / r1, z2 / r2
        new1 = e * (x1 + dt_s * x2) + l12 * n2 + l11 * n1
        new2 = e * x2 + l22 * n2
        z1, z2 = new1 * r1, new2 * r2
        return z1, z2, 0.5 * (1.0 - _SQRT3) * z1 + math.sqrt(1.5) * z2

    # ------------------------------------------------------------ the step
    def advance(self, t_s: np.ndarray, pos_ned_m: np.ndarray, vel_ned_m_s: np.ndarray, energy_j: np.ndarray,
                in_air: np.ndarray, dt_s: float) -> None:
        """The air and estimate errors of every row for the step from the given true states (draws the noise).

        ``t_s``, ``energy_j``, ``in_air``: (N,); ``pos_ned_m``, ``vel_ned_m_s``: (N, 3). Leaves the step's
        air in ``wind``, ``offset``, ``vel_offset`` and ``position_ok``."""
        n = self.n
        origin = np.array([math.nan if e.mission_origin_s is None else e.mission_origin_s for e in self.envs],
                          dtype=float)
        t_mission = np.where(np.isnan(origin), -math.inf, t_s - origin)
        rel = vel_ned_m_s - self.wind
        airspeed = np.sqrt(rel[:, 0] ** 2 + rel[:, 1] ** 2 + rel[:, 2] ** 2)
        turbulent = self.turbulent
        fresh = turbulent & ~self.started
        if fresh.any():  # start in steady turbulence: a draw from the filters' stationary distribution
            z = self._draw(fresh, 5)
            r = math.sqrt(0.5)
            start = np.stack([z[:, 0], r * z[:, 2] + r * z[:, 1], z[:, 2], r * z[:, 4] + r * z[:, 3], z[:, 4]], 1)
            self.turbulence[fresh] = start[fresh]
            self.started |= fresh
        wind = self.steady.copy()
        for k in self._gusty:  # few rows have gusts: the scalar sum, per row
            g = self.envs[k].weather.gusts
            north = east = 0.0
            for gust in g:
                phase = (float(t_mission[k]) - gust.at_s) / gust.duration_s
                if 0.0 <= phase <= 1.0:
                    gn, ge = _from_to_ned(0.5 * gust.peak_m_s * (1.0 - math.cos(2.0 * math.pi * phase)), gust.from_deg)
                    north += gn
                    east += ge
            wind[k, 0] += north
            wind[k, 1] += east
        if turbulent.any():
            noise = self._draw(turbulent, 5)
            rows = np.flatnonzero(turbulent)
            uvw = self._turbulence_step(rows, self._dryden(-pos_ned_m[:, 2], rows), airspeed, dt_s, noise[rows])
            ch, sh = self.cos_h[rows], self.sin_h[rows]
            u, v, w = uvw[:, 0], uvw[:, 1], uvw[:, 2]
            wind[rows, 0] = wind[rows, 0] + ch * u - sh * v
            wind[rows, 1] = wind[rows, 1] + sh * u + ch * v
            wind[rows, 2] = wind[rows, 2] - w
        self.wind = wind
        self.wind_steps += in_air
        self.wind_sum[in_air] += wind[in_air]
        self.wind_max = np.where(in_air, np.maximum(self.wind_max, np.hypot(wind[:, 0], wind[:, 1])), self.wind_max)
        log = np.flatnonzero(t_s >= self.next_log)
        if len(log):  # the truth, which no MAVLink message carries, for the report
            rows_out = np.concatenate([t_s[log, None], pos_ned_m[log], energy_j[log, None], wind[log]], 1).tolist()
            for r, row in zip(log.tolist(), rows_out):
                self.envs[r].truth_log.append(tuple(row))
            self.next_log[log] = t_s[log] + 1.0 / LOG_RATE_HZ
        if self.has_bias.any():
            if self._bias_dt is None or self._bias_dt[0] != dt_s:
                phi = np.array([math.exp(-dt_s / tau) for tau in self._bias_tau_s.tolist()])
                scale = self._bias_m * np.array([math.sqrt(max(-math.expm1(-2.0 * dt_s / tau), 0.0))
                                                 for tau in self._bias_tau_s.tolist()])
                self._bias_dt = (dt_s, phi, scale)
            _dt, phi, scale = self._bias_dt
            z = self._draw(self.has_bias, 3)
            b = self.bias
            stepped = np.stack([phi * b[:, 0] + scale * z[:, 0], phi * b[:, 1] + scale * z[:, 1],
                                phi * b[:, 2] + self.vertical_factor * scale * z[:, 2]], 1)
            self.bias = np.where(self.has_bias[:, None], stepped, b)
        if self.has_noise.any():
            phi = math.exp(-dt_s / ESTIMATOR_TAU_S)
            keep = math.sqrt(max(1.0 - phi * phi, 0.0)) * math.sqrt(1.0 / (2.0 * ESTIMATOR_TAU_S * GPS_RATE_HZ))
            z = self._draw(self.has_noise, 6)
            self.smoothed = np.where(self.has_noise[:, None], phi * self.smoothed + keep * self.noise_scales * z,
                                     self.smoothed)
        glitch = np.zeros((n, 2))
        fix = np.ones(n, dtype=bool)
        for k in self._timed:  # glitches and dropouts are per vehicle and few
            gps, t = self.envs[k].gps, float(t_mission[k])
            fix[k] = not _dropped(gps, t)
            glitch[k] = _glitch_ned_m(gps, t)
        b, sm = self.bias, self.smoothed
        offset = np.stack([b[:, 0] + glitch[:, 0] + sm[:, 0], b[:, 1] + glitch[:, 1] + sm[:, 1], b[:, 2] + sm[:, 2]], 1)
        update = ~self.perfect & fix  # dead reckoning without a fix: the estimate keeps its last error
        self.offset = np.where(self.perfect[:, None], 0.0, np.where(update[:, None], offset, self.offset))
        self.vel_offset = np.where(self.perfect[:, None], 0.0, np.where(update[:, None], sm[:, 3:], self.vel_offset))
        self.position_ok = self.perfect | fix
