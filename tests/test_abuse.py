"""Physics under abuse: standstill, stopping, reversing, wheel lock, wheel spin, friction steps, full lock.

Every run must stay finite and physically sensible (friction bounds, signs, no creeping backwards).
"""

import math

import pytest

from evesc.physics.body import axle_loads, wheel_loads
from evesc.physics.parameters import RoadParams, VehicleParams
from plant import inputs, simulate_plant

pytestmark = pytest.mark.pure_python

P = VehicleParams()
G = P.body.gravity
DRY = RoadParams(mu=0.8, mu_sliding=0.75)
ICE = RoadParams(mu=0.1, mu_sliding=0.07)


def finite(run):
    return all(math.isfinite(v) for s in run.states for v in s)


def test_start_from_standstill_with_torque():
    run = simulate_plant(P, DRY, inputs(motor=(200.0,) * 4), duration=3.0, speed=0.0, output_step=0.01)
    assert finite(run)
    vx = run.state("vx")
    # 800 N m at the wheels less rolling resistance over the effective mass (drag is small below 6 m/s)
    drive = 800.0 / P.wheel.wheel_radius - P.body.rolling_resistance * P.body.mass * G
    expected = drive / (P.body.mass + 4 * P.wheel.wheel_inertia / P.wheel.wheel_radius ** 2)
    assert vx[-1] == pytest.approx(expected * 3.0, rel=0.02)
    assert min(vx) >= -1e-6


def test_braking_to_a_stop_and_standing_still():
    run = simulate_plant(P, DRY, inputs(brake=(1000.0,) * 4), duration=6.0, speed=10.0, output_step=0.01)
    assert finite(run)
    vx = run.state("vx")
    stopped = [v for t, v in zip(run.times, vx) if t > 4.0]
    assert max(abs(v) for v in stopped) < 1e-4          # at rest
    x = run.state("x")
    stop = next(k for k, v in enumerate(vx) if v <= 0.0)
    assert min(x[stop:]) > x[stop] - 0.01               # rocks back on its tyres by millimetres, never rolls back
    for w in ("omega_fl", "omega_fr", "omega_rl", "omega_rr"):
        assert min(run.state(w)) > -0.2


def test_reversing_turns_the_other_way():
    run = simulate_plant(P, DRY, lambda t, y: inputs(delta=0.1 if t > 2.0 else 0.0, motor=(-150.0,) * 4),
                         duration=4.0, speed=0.0, output_step=0.01)
    assert finite(run)
    assert run.state("vx")[-1] < -2.0
    # backwards with the wheels steered left: the car yaws clockwise (r = Vx delta / L < 0)
    assert run.state("yaw_rate")[-1] < 0.0


def test_full_braking_locks_the_wheels_and_decelerates_at_sliding_friction():
    run = simulate_plant(P, DRY, inputs(brake=(2500.0,) * 4), duration=1.5, speed=25.0, output_step=0.005)
    assert finite(run)
    omegas = [run.state(w)[-1] for w in ("omega_fl", "omega_fr", "omega_rl", "omega_rr")]
    assert max(omegas) < 1.0                                  # locked (or nearly)
    ax = run.signal("ax")
    i = run.times.index(1.0)
    # locked at about 20 m/s: friction has fallen to its sliding value; drag adds a little
    assert -ax[i] == pytest.approx(DRY.mu_sliding * G, rel=0.06)
    assert max(-a for a in ax) <= DRY.mu * G * 1.05


def test_full_torque_on_ice_spins_the_wheels_but_cannot_exceed_friction():
    run = simulate_plant(P, ICE, inputs(motor=(P.motor.motor_torque_max,) * 4), duration=2.0, speed=10.0,
                         output_step=0.005)
    assert finite(run)
    assert max(run.signal("slip_ratio_rl")) > 0.5            # spinning
    assert max(run.signal("ax")) <= ICE.mu * G * 1.05         # friction-limited acceleration
    power = max(run.signal("motor_power"))
    assert power <= 4 * P.motor.motor_power_max / P.motor.motor_efficiency * 1.01


def test_friction_falling_from_1_to_0_1_in_mid_turn():
    road = RoadParams(mu=1.0, mu_sliding=0.9, patch_mu=0.1, patch_mu_sliding=0.07, patch_x_start=40.0,
                      patch_x_end=1e6)
    run = simulate_plant(P, road, inputs(delta=0.04), duration=5.0, speed=20.0, output_step=0.005)
    assert finite(run)
    on_patch = [abs(a) for a, x in zip(run.signal("ay"), run.state("x")) if x > 60.0]
    before = [abs(a) for a, x in zip(run.signal("ay"), run.state("x")) if 20.0 < x < 38.0]
    assert min(before) > 3.0
    assert max(on_patch) <= 0.1 * G * 1.1


def test_full_lock_at_speed():
    run = simulate_plant(P, DRY, inputs(delta=0.6), duration=3.0, speed=25.0, output_step=0.005)
    assert finite(run)
    assert max(abs(a) for a in run.signal("ay")) <= DRY.mu * G * 1.05
    assert all(fz >= 0.0 for fz in run.signal("fz_fl"))
    # The axle loads share the weight normal to the road exactly (eqs 4-5), on a grade too.
    for grade in (0.0, 0.1, -0.2):
        for ax_load, drag in ((0.0, 0.0), (-6.0, 300.0), (3.0, 50.0)):
            front, rear = axle_loads(P.body, ax_load, drag, grade)
            assert front + rear == pytest.approx(P.body.mass * G * math.cos(grade), rel=1e-12)
    # While no wheel is lifted the four wheel loads carry that weight; the lateral transfer moves load
    # off the inner (left) wheels onto the outer ones, beyond what the static loads are.
    wheel = [run.signal(n) for n in ("fz_fl", "fz_fr", "fz_rl", "fz_rr")]
    grounded = [loads for loads in zip(*wheel) if min(loads) > 0.0]
    assert len(grounded) > 0.9 * len(run.times)
    for loads in grounded:
        assert sum(loads) == pytest.approx(P.body.mass * G * math.cos(DRY.grade), rel=1e-9)
    static_fl, static_fr, static_rl, static_rr = wheel_loads(P.body, *axle_loads(P.body, 0.0, 0.0, DRY.grade), 0.0)
    assert min(wheel[0]) < 0.8 * static_fl and max(wheel[1]) > 1.2 * static_fr
    assert min(wheel[2]) < 0.8 * static_rl and max(wheel[3]) > 1.1 * static_rr


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")  # scipy meets the inf first
def test_a_diverging_run_stops_naming_the_time_and_the_signal(monkeypatch):
    from evesc import api
    from evesc.cosim import monolithic
    from evesc.cosim.scenario import Scenario
    from evesc.physics import vehicle
    real = vehicle.derivatives

    def blows_up(state, inputs_, p, road):
        d = real(state, inputs_, p, road)
        if state[3] > 10.0:            # past x = 10 m the yaw acceleration becomes infinite
            d[2] = math.inf
        return d
    monkeypatch.setattr(vehicle, "derivatives", blows_up)
    with pytest.raises(monolithic.DivergenceError) as info:
        api.run(Scenario().with_overrides({"duration": 2.0}), mode="mono")
    message = str(info.value)
    assert "t = 0.4" in message or "t = 0.5" in message, message   # 10 m at 22 m/s
    assert "yaw_rate" in message or "solver" in message
    # The message names the first derivative that blew up, not merely some state or the solver.
    assert message.startswith("the run diverged at t = 0.4") or message.startswith("the run diverged at t = 0.5"), \
        message
    assert "d(yaw_rate)/dt = inf" in message, message
