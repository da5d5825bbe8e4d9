"""Driver: the FMVSS 126 sine with dwell, the ISO 3888-2 lane change, steering tables, cruise control."""

from __future__ import annotations

import dataclasses
import math

import pytest

from evesc.control import driver
from evesc.physics.parameters import DriverParams

pytestmark = pytest.mark.pure_python

A = 3.5        # steering-wheel amplitude (rad)
F = 0.7        # Hz
DWELL = 0.5    # s


def swd(tau):
    return driver.sine_with_dwell(tau, A, F, DWELL)


# --------------------------------------------------------------------------- FMVSS 126 sine with dwell

def test_sine_with_dwell_is_zero_before_beginning_of_steer():
    for tau in (-5.0, -1e-9, 0.0):
        assert swd(tau) == 0.0


def test_sine_with_dwell_first_peak_and_dwell():
    assert swd(0.25 / F) == pytest.approx(A, rel=1e-12)
    assert swd(0.5 / F) == pytest.approx(0.0, abs=1e-12)
    assert swd(0.75 / F) == pytest.approx(-A, rel=1e-12)
    for fraction in (0.0, 0.25, 0.5, 0.99, 0.9999):
        assert swd(0.75 / F + fraction * DWELL) == pytest.approx(-A, rel=1e-9)


def test_sine_with_dwell_follows_the_sine_outside_the_dwell():
    for tau in (0.1, 0.3, 0.6, 1.0):
        assert swd(tau) == pytest.approx(A * math.sin(2 * math.pi * F * tau), rel=1e-12, abs=1e-12)
    for tau in (0.75 / F + DWELL + 0.05, 0.75 / F + DWELL + 0.2, 1.0 / F + DWELL - 0.01):
        assert swd(tau) == pytest.approx(A * math.sin(2 * math.pi * F * (tau - DWELL)), rel=1e-12, abs=1e-12)


def test_sine_with_dwell_ends_at_completion_of_steer():
    cos = 1.0 / F + DWELL
    assert cos == pytest.approx(1.929, abs=5e-4)
    # The library's COS for these parameters is the documented 1.929 s after the start of steer.
    p = DriverParams(start_time=0.0, frequency=F, dwell=DWELL, amplitude=A)
    assert driver.completion_of_steer(p) == pytest.approx(1.929, abs=5e-4)
    assert driver.completion_of_steer(p) == pytest.approx(cos, rel=1e-12)
    assert driver.completion_of_steer(dataclasses.replace(p, start_time=2.5)) == pytest.approx(2.5 + 1.929, abs=5e-4)
    assert driver.completion_of_steer(dataclasses.replace(p, dwell=0.0)) == pytest.approx(1.0 / F, rel=1e-12)
    assert swd(cos - 1e-6) == pytest.approx(0.0, abs=1e-4)
    for tau in (cos, cos + 1e-6, cos + 1.0, 100.0):
        assert swd(tau) == 0.0
    assert driver.completion_of_steer(DriverParams(start_time=1.0)) == pytest.approx(1.0 + cos, rel=1e-12)


def test_sine_with_dwell_is_continuous():
    """The robot never jumps: sample-to-sample change bounded by the peak rate 2 pi f A."""
    h = 1e-4
    values = [swd(k * h) for k in range(-10, round(2.2 / h))]
    max_step = 2 * math.pi * F * A * h
    assert max(abs(b - a) for a, b in zip(values, values[1:])) <= max_step * 1.001


def test_sine_with_dwell_direction_and_start_time():
    left = DriverParams(maneuver="sine_with_dwell", direction=1.0, start_time=1.0, amplitude=A)
    right = DriverParams(maneuver="sine_with_dwell", direction=-1.0, start_time=1.0, amplitude=A)
    for t in (0.0, 0.99, 1.2, 1.5, 2.2, 2.6, 3.0):
        lft = driver.steering_wheel_angle(t, (22.0, 0.0, 0.0, 0.0), left)
        rgt = driver.steering_wheel_angle(t, (22.0, 0.0, 0.0, 0.0), right)
        assert rgt == -lft
        assert lft == pytest.approx(swd(t - 1.0), rel=1e-12, abs=1e-15)
    assert driver.steering_wheel_angle(1.0 + 0.25 / F, (22.0, 0, 0, 0), left) > 0.0   # first steer to the left


def test_driver_delta_is_steering_wheel_angle_over_ratio():
    p = DriverParams(maneuver="sine_with_dwell", amplitude=A, steering_ratio=16.0, start_time=0.0)
    _, (swa, delta, drive, brake) = driver.sample(driver.DriverState(), 0.25 / F, (22.0, 0, 0, 0), p)
    assert swa == pytest.approx(A, rel=1e-12)
    assert delta == pytest.approx(A / 16.0, rel=1e-12)
    assert drive == 0.0 and brake == 0.0   # coasting


def test_steering_clipped_to_robot_limit():
    p = DriverParams(maneuver="sine_with_dwell", amplitude=10.0, steering_wheel_max=5.0, start_time=0.0)
    assert driver.steering_wheel_angle(0.25 / F, (22.0, 0, 0, 0), p) == 5.0


def test_constant_steer_holds_road_wheel_angle():
    p = DriverParams(maneuver="constant", steer=0.02, steering_ratio=16.0)
    _, (swa, delta, _, _) = driver.sample(driver.DriverState(), 3.0, (22.0, 0, 0, 0), p)
    assert delta == pytest.approx(0.02, rel=1e-12)
    assert swa == pytest.approx(0.32, rel=1e-12)


# --------------------------------------------------------------------------- ISO 3888-2 lane change

@pytest.mark.parametrize("width", [1.6, 1.9, 2.0])
def test_lane_change_offsets_follow_iso_3888_2(width):
    p = DriverParams(vehicle_width=width)
    entry = 1.1 * width + 0.25
    side = width + 1.0
    exit_ = max(3.0, 1.3 * width + 0.25)
    # Side lane: its right edge 1 m to the left of the entry lane's left edge.
    expected_side = entry / 2 + 1.0 + side / 2
    # Exit lane: right-hand cones in line with the entry lane's.
    expected_exit = -entry / 2 + exit_ / 2
    side_offset, exit_offset = driver.lane_change_offsets(p)
    assert side_offset == pytest.approx(expected_side, rel=1e-12)
    assert exit_offset == pytest.approx(expected_exit, rel=1e-12)


def test_lane_change_centerline_sections():
    p = DriverParams(lane_change_start=20.0, vehicle_width=1.9)
    side, exit_ = driver.lane_change_offsets(p)
    x0 = 20.0
    for x in (0.0, x0, x0 + 11.99):                      # entry lane (12 m)
        assert driver.lane_change_centerline(x, p) == 0.0
    for x in (x0 + 25.5, x0 + 30.0, x0 + 36.49):         # side lane after 12 + 13.5 m, 11 m long
        assert driver.lane_change_centerline(x, p) == pytest.approx(side, rel=1e-12)
    for x in (x0 + 49.0, x0 + 55.0, x0 + 200.0):         # exit lane after 12.5 m more
        assert driver.lane_change_centerline(x, p) == pytest.approx(exit_, rel=1e-12)
    # Smooth and monotone in between: up to the side lane, then back.
    xs = [x0 + 12.0 + 0.01 * k for k in range(1351)]
    ys = [driver.lane_change_centerline(x, p) for x in xs]
    assert all(b >= a for a, b in zip(ys, ys[1:]))
    assert max(abs(b - a) for a, b in zip(ys, ys[1:])) < 0.01 * side / 13.5 * math.pi / 2 * 1.01
    xs = [x0 + 36.5 + 0.01 * k for k in range(1251)]
    ys = [driver.lane_change_centerline(x, p) for x in xs]
    assert all(b <= a for a, b in zip(ys, ys[1:]))


def test_path_follower_steers_towards_the_path():
    p = DriverParams(maneuver="double_lane_change", lane_change_start=0.0)
    # Car on the entry lane centre, the side lane ahead to the left: steer left.
    assert driver.steering_wheel_angle(0.0, (22.0, 10.0, 0.0, 0.0), p) > 0.0
    # Car in the side lane but displaced to its left: steer right.
    side, _ = driver.lane_change_offsets(p)
    assert driver.steering_wheel_angle(0.0, (22.0, 28.0, side + 1.0, 0.0), p) < 0.0
    # On the centreline, heading along it, on a straight section: no steer.
    assert driver.steering_wheel_angle(0.0, (22.0, 100.0, driver.lane_change_centerline(100.0, p), 0.0),
                                       p) == pytest.approx(0.0, abs=1e-12)


# --------------------------------------------------------------------------- steering tables

def write(tmp_path, text, name="steer.csv"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_table_interpolates_linearly_and_holds_ends(tmp_path):
    table = driver.load_steering_table(write(tmp_path, "time,steering_wheel_angle\n0,0\n1,2\n3,-2\n"))
    assert table.times == (0.0, 1.0, 3.0)
    assert driver.interpolate(table, 0.5) == pytest.approx(1.0)
    assert driver.interpolate(table, 2.0) == pytest.approx(0.0)
    assert driver.interpolate(table, 2.5) == pytest.approx(-1.0)
    assert driver.interpolate(table, -1.0) == 0.0
    assert driver.interpolate(table, 10.0) == -2.0
    p = DriverParams(maneuver="table")
    assert driver.steering_wheel_angle(0.5, (0, 0, 0, 0), p, table) == pytest.approx(1.0)


def test_table_without_header_and_with_comments(tmp_path):
    table = driver.load_steering_table(write(tmp_path, "# robot input\n0,0.1\n\n2,0.3\n"))
    assert driver.interpolate(table, 1.0) == pytest.approx(0.2)


@pytest.mark.parametrize("text, message", [
    ("time,angle\n0,0\n1,abc\n", ":3:"),            # not a number, with the line number
    ("time,angle\n0,0\n1\n", ":3:"),                # a missing column
    ("0,0\n1,1\n1,2\n", "does not increase"),
    ("0,0\n2,1\n1,2\n", "does not increase"),
    ("0,0\n1,nan\n", "non-finite"),
    ("time,angle\n", "no data rows"),
    ("", "no data rows"),
])
def test_malformed_table_raises_clear_error(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(ValueError) as info:
        driver.load_steering_table(path)
    assert message in str(info.value)
    assert path in str(info.value)


def test_table_maneuver_without_table_is_an_error():
    with pytest.raises(ValueError, match="table"):
        driver.steering_wheel_angle(0.0, (0, 0, 0, 0), DriverParams(maneuver="table"))


# --------------------------------------------------------------------------- speed control

def test_cruise_control_pushes_towards_target_speed():
    p = DriverParams(speed_control="cruise", speed=22.0)
    _, (_, _, slow_drive, _) = driver.sample(driver.DriverState(), 0.0, (20.0, 0, 0, 0), p)
    _, (_, _, fast_drive, _) = driver.sample(driver.DriverState(), 0.0, (24.0, 0, 0, 0), p)
    assert slow_drive > 0.0 > fast_drive
    state, (_, _, big, _) = driver.sample(driver.DriverState(), 0.0, (0.0, 0, 0, 0), p)
    assert big == p.drive_torque_max


def test_cruise_integral_removes_steady_error():
    p = DriverParams(speed_control="cruise", speed=22.0)
    state = driver.DriverState()
    drives = []
    for k in range(6):
        state, out = driver.sample(state, 0.5 * k, (21.0, 0, 0, 0), p)
        drives.append(out[2])
    assert all(b > a for a, b in zip(drives, drives[1:]))   # a persistent 1 m/s deficit builds up torque
    assert drives[-1] == pytest.approx(p.cruise_gain * 1.0 + p.cruise_integral_gain * 1.0 * 2.5, rel=1e-12)
