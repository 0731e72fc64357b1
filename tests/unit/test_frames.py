"""Area frame ↔ LOCAL_NED: round trips, pymap3d as the oracle, a displaced home, a local-origin offset."""

import numpy as np
import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mecflight.frames import Geodetic, VehicleFrame, area_from_geodetic, geodetic_from_area

ORIGIN = Geodetic(47.397742, 8.545594, 488.0)
_xy = st.floats(-500, 3500, allow_nan=False)
_z = st.floats(-50, 500, allow_nan=False)


def _home_at(x: float, y: float, z: float = 0.0) -> Geodetic:
    lat, lon, alt = geodetic_from_area(ORIGIN, np.array([x, y, z]))
    return Geodetic(float(lat), float(lon), float(alt))


@settings(max_examples=50, deadline=None)
@given(hx=_xy, hy=_xy, x=_xy, y=_xy, z=_z)
def test_round_trip_and_pymap3d_oracle(hx, hy, x, y, z):
    frame = VehicleFrame.from_home(ORIGIN, _home_at(hx, hy))
    p = np.array([x, y, z])
    ned = frame.to_local_ned(p)
    assert np.allclose(frame.to_area(ned), p, atol=1e-6)
    # The same point the long way round: area → geodetic → NED at the home, all in pymap3d.
    lat, lon, alt = pymap3d.enu2geodetic(x, y, z, ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m)
    oracle = pymap3d.geodetic2ned(lat, lon, alt, frame.home.lat_deg, frame.home.lon_deg, frame.home.alt_m)
    assert np.allclose(ned, oracle, atol=1e-5)


def test_home_at_origin_is_plain_axis_swap():
    frame = VehicleFrame.from_home(ORIGIN, ORIGIN)
    assert np.allclose(frame.to_local_ned([30.0, 40.0, 100.0]), [40.0, 30.0, -100.0], atol=1e-3)
    assert np.allclose(frame.home_area_m, 0.0, atol=1e-9)


def test_displaced_home_is_measured_not_assumed():
    # The plan expects UAV 0 at (800, 1200); its home is 30 m east and 20 m south of that.
    frame = VehicleFrame.from_home(ORIGIN, _home_at(830.0, 1180.0))
    assert np.allclose(frame.home_area_m, [830.0, 1180.0, 0.0], atol=1e-6)
    ned = frame.to_local_ned([800.0, 1200.0, 100.0])
    assert np.allclose(ned, [20.0, -30.0, -100.0], atol=0.05)  # meridian convergence over 1 km: centimetres
    assert np.linalg.norm(ned[:2]) == pytest.approx(np.hypot(30.0, 20.0), abs=1e-3)


def test_home_local_offset_shifts_the_target():
    # PX4/ArduPilot keep LOCAL_NED about the EKF origin; HOME_POSITION.x/y/z says where home is in it.
    offset = np.array([5.0, -3.0, 0.25])
    plain = VehicleFrame.from_home(ORIGIN, _home_at(100, 200))
    shifted = VehicleFrame.from_home(ORIGIN, _home_at(100, 200), offset)
    p = np.array([[150.0, 260.0, 80.0], [0.0, 0.0, 0.0]])
    assert np.allclose(shifted.to_local_ned(p) - plain.to_local_ned(p), offset)
    assert np.allclose(shifted.to_area(shifted.to_local_ned(p)), p, atol=1e-6)
    assert np.allclose(shifted.home_area_m, plain.home_area_m, atol=1e-9)


def test_vectors_rotate_without_offset():
    frame = VehicleFrame.from_home(ORIGIN, _home_at(2000.0, 1000.0))
    v = np.array([[18.0, -7.0, 0.0], [0.0, 0.0, 1.0]])
    ned = frame.vector_to_ned(v)
    assert np.allclose(np.linalg.norm(ned, axis=1), np.linalg.norm(v, axis=1))
    assert np.allclose(ned[0], [-7.0, 18.0, 0.0], atol=0.01)
    assert np.allclose(frame.vector_to_area(ned), v)


def test_geodetic_round_trip_arrays():
    pts = np.array([[0.0, 0.0, 0.0], [2500.0, 3000.0, 100.0], [-10.0, 5.0, 3.0]])
    lat, lon, alt = geodetic_from_area(ORIGIN, pts)
    assert np.allclose(area_from_geodetic(ORIGIN, lat, lon, alt), pts, atol=1e-6)
