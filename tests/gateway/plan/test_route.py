"""On-vehicle route: position, look-ahead, off-route states, loaders."""

from __future__ import annotations

import numpy as np
import pytest

from gateway.errors import InputFormatError
from gateway.plan.road import Route, RouteState, RouteTracker


def hill_route() -> Route:
    s = np.arange(0.0, 10_001.0, 10.0)
    z = 100.0 + 30.0 * np.exp(-(((s - 5000.0) / 800.0) ** 2))
    lim = np.where(s < 6000.0, 25.0, 20.0)
    return Route.from_arrays(s, z, lim, name="hill")


def test_slope_and_altitude():
    s = np.arange(0.0, 2001.0, 100.0)
    r = Route.from_arrays(s, np.minimum(s, 1000.0) * 0.02)  # 2 % up to 1 km, then flat
    assert r.altitude(500.0) == pytest.approx(10.0)
    assert r.slope(200.0) == pytest.approx(np.arctan(0.02))
    assert r.slope(1900.0) == pytest.approx(0.0)
    np.testing.assert_allclose(r.slope(np.array([100.0, 1900.0])), [np.arctan(0.02), 0.0])


def test_from_grade_matches_vecto_convention():
    s = np.arange(0.0, 101.0)
    r = Route.from_grade(s, np.full(101, 2.0), z0=5.0)
    assert r.altitude(100.0) == pytest.approx(7.0)


def test_position_with_odometer_offset():
    r = hill_route()
    tr = RouteTracker.from_odometer(r, odometer_at_route_start_m=1_000_000.0,
                                    odometer_now_m=1_002_000.0, trip_s_now=500.0)
    assert tr.offset_m == pytest.approx(1500.0)
    pos = tr.position(500.0)
    assert pos.s == pytest.approx(2000.0) and pos.state is RouteState.ON_ROUTE
    assert tr.position(-2000.0).state is RouteState.BEFORE_START
    assert tr.position(9000.0).state is RouteState.PAST_END
    assert tr.slope_at_trip(3500.0) == pytest.approx(r.slope(5000.0))


def test_lookahead_resolution_and_limits():
    r = hill_route()
    la = RouteTracker(r).lookahead(4000.0)
    assert la.state is RouteState.ON_ROUTE and la.complete
    assert la.s.shape == (61,) and la.z.shape == (61,) and la.theta.shape == (60,)
    np.testing.assert_allclose(la.s[[0, 1, -1]], [0.0, 50.0, 3000.0])
    assert la.z[20] == pytest.approx(r.altitude(5000.0))
    assert la.theta[19] == pytest.approx(r.slope(5000.0), abs=1e-6)
    assert la.v_limit[0] == 25.0 and la.v_limit[-1] == 20.0
    # no limit on the route -> inf
    la2 = RouteTracker(Route.from_arrays([0, 5000], [0, 0])).lookahead(0.0)
    assert np.all(np.isinf(la2.v_limit))


def test_lookahead_near_end_and_off_route():
    r = hill_route()
    tr = RouteTracker(r)
    near = tr.lookahead(9000.0)
    assert near.state is RouteState.NEAR_END and not near.complete
    assert near.n_on_route == 20
    assert np.all(near.theta[20:] == 0.0) and np.all(near.z[21:] == near.z[20])
    past = tr.lookahead(10_050.0)
    assert past.state is RouteState.PAST_END and past.n_on_route == 0
    assert np.all(np.isnan(past.z))
    assert tr.lookahead(-10.0).state is RouteState.BEFORE_START


def test_csv_loader(tmp_path):
    p = tmp_path / "route.csv"
    p.write_text("s,altitude,speed_limit\n0,10,22\n100,12,22\n200,11,20\n")
    r = Route.from_csv(p)
    assert r.name == "route" and r.altitude(150.0) == pytest.approx(11.5)
    assert r.limit(np.array([50.0, 250.0])).tolist() == [22.0, 20.0]
    bad = tmp_path / "bad.csv"
    bad.write_text("s,z\n0,1\nx,2\n")
    with pytest.raises(InputFormatError, match="non-numeric"):
        Route.from_csv(bad)
    with pytest.raises(InputFormatError, match="expected columns"):
        (tmp_path / "c.csv").write_text("a,b\n1,2\n")
        Route.from_csv(tmp_path / "c.csv")
    with pytest.raises(InputFormatError):
        Route.from_csv(tmp_path / "missing.csv")


def test_route_validation():
    with pytest.raises(InputFormatError):
        Route.from_arrays([0, 0, 1], [1, 2, 3])
    with pytest.raises(InputFormatError):
        Route.from_arrays([0], [1])
    with pytest.raises(InputFormatError):
        Route.from_arrays([0, 1], [0, np.nan])
    with pytest.raises(InputFormatError):
        Route.from_arrays([0, 1], [0, 1], speed_limit=[0, 10])


def test_lookahead_head_is_the_first_points_with_their_state():
    tr = RouteTracker(hill_route())
    long = tr.lookahead(4000.0, 120)
    head = long.head(60)
    short = tr.lookahead(4000.0)
    for a, b in ((head.s, short.s), (head.z, short.z), (head.theta, short.theta),
                 (head.v_limit, short.v_limit)):
        np.testing.assert_array_equal(a, b)
    assert head.state is RouteState.ON_ROUTE and head.n_on_route == 60
    assert long.head(120) is long and long.head(200) is long
    # the long one runs past the end, its first 60 points do not
    near = tr.lookahead(5500.0, 120)
    assert near.state is RouteState.NEAR_END and near.n_on_route == 90
    assert near.head(60).state is RouteState.ON_ROUTE and near.head(60).complete
    assert tr.lookahead(9000.0, 120).head(60).state is RouteState.NEAR_END
    past = tr.lookahead(10_050.0, 120).head(60)
    assert past.state is RouteState.PAST_END and past.theta.shape == (60,)
