"""The lowest step rate of the fixed-step RK4 (services/simulator/step_rate.py):
found from the vehicle's data, limited by the fin servos for Pirajuba, and the
rate it names is one at which a rudder step really settles (below the linear
bound it does not)."""
import math
import os

import numpy as np
import pytest

from services.simulator.model import VehicleModel, make_env
from services.simulator.step_rate import (SAFETY, StepRate, check_step_rate, format_eigenvalue, min_step_rate,
                                          rk4_stability, rk4_step_limits)
from services.simulator.vehicle import DEFAULT_VEHICLE, load_vehicle


def servo_variant(path, hz: float):
    """Pirajuba's file with another servo bandwidth."""
    text = DEFAULT_VEHICLE.read_text()
    assert text.count("servo_frequency_hz = 4.0") == 1
    path.write_text(text.replace("servo_frequency_hz = 4.0", f"servo_frequency_hz = {hz}"))
    return path


@pytest.fixture(scope="module")
def fast_servo(tmp_path_factory):
    return servo_variant(tmp_path_factory.mktemp("veh") / "fast_servo.toml", 8.0)


def rudder_step(vehicle_file, rate_hz: float, deg: float = 10.0, duration: float = 5.0) -> float:
    """The measurement of the brief: at 1.5 m/s, propeller at 60 % of its top speed, a
    rudder step of ``deg``; fin 1's angle (deg) after ``duration`` s at ``rate_hz``."""
    v = load_vehicle(vehicle_file)
    m = VehicleModel(v)
    env = make_env(m.d.rho)
    x = m.initial_state(depth=20.0, speed=1.5)
    c = m.command(delta_r=math.radians(deg), prop_rps=0.6 * v.motor.max_rpm / 60.0)
    dt = 1.0 / rate_hz
    n = int(round(duration / dt))
    _, x = m.simulate(x, np.tile(c, (n, 1)), dt, env, every=n)
    return math.degrees(float(x[13]))


# --- the stability region ------------------------------------------------------------
def test_rk4_stability_region_on_the_axes():
    """RK4's region reaches z = -2.785 on the real axis and |z| = 2 sqrt 2 on the
    imaginary axis (Hairer & Wanner II, §IV.2)."""
    h = rk4_step_limits([-1.0, 1j, -1j, -10.0])
    assert h[0] == pytest.approx(2.7853, abs=1e-4)
    assert h[1] == pytest.approx(2 * math.sqrt(2), abs=1e-9) and h[2] == pytest.approx(h[1])
    assert h[3] == pytest.approx(h[0] / 10)
    assert rk4_stability(-2.78) < 1 < rk4_stability(-2.79)


# --- Pirajuba ----------------------------------------------------------------------
def test_pirajuba_is_limited_by_its_fin_servos():
    """The fastest damped mode is the fin servo: lambda = wn (-zeta +- j sqrt(1 - zeta^2)),
    wn = 2 pi 4 Hz, zeta = 0.7 (the vehicle file), -17.59 +- 17.95j 1/s; the linear
    bound 1/h_max = 9.32 Hz.  The minimum lies above 9.8 Hz (below it the 10 deg step
    settles wrong, next test) and at most 20 Hz (twice the lowest correct rate
    measured): the check must not refuse sensible rates."""
    s = min_step_rate()
    assert isinstance(s, StepRate)
    v = load_vehicle()
    wn, ze = v.fins.servo_frequency, v.fins.servo_damping
    assert s.lam.real == pytest.approx(-ze * wn, rel=1e-4)
    assert s.lam.imag == pytest.approx(wn * math.sqrt(1 - ze * ze), rel=1e-4)
    assert abs(s.lam) == pytest.approx(2 * math.pi * 4.0, rel=1e-4)
    assert s.state.startswith("delta_") and s.mode == "the fin servos"
    assert 1 / s.h_max == pytest.approx(9.32, abs=0.01)
    assert s.rate_hz == pytest.approx(SAFETY / s.h_max)
    assert 9.8 < s.rate_hz <= 20.0
    assert s.name == "pirajuba" and s.rate_to_use == math.ceil(s.rate_hz)


def test_default_names_the_same_vehicle():
    assert min_step_rate(None) is min_step_rate("pirajuba") is min_step_rate(DEFAULT_VEHICLE)


def test_a_faster_servo_needs_a_proportionally_higher_rate(fast_servo):
    base, fast = min_step_rate(), min_step_rate(fast_servo)
    assert fast.mode == "the fin servos"
    assert abs(fast.lam) == pytest.approx(2 * math.pi * 8.0, rel=1e-4)
    assert fast.rate_hz / base.rate_hz == pytest.approx(2.0, rel=0.02)
    assert fast.name == "fast_servo"


# --- the evidence: the rate named is one at which the fins settle ------------------
@pytest.mark.parametrize("which", ["pirajuba", "fast_servo"])
def test_at_the_minimum_rate_a_rudder_step_settles_and_below_the_bound_it_does_not(which, fast_servo):
    f = None if which == "pirajuba" else fast_servo
    s = min_step_rate(f)
    ok_rate = s.rate_to_use
    assert rudder_step(f, ok_rate) == pytest.approx(10.0, abs=0.1)
    # a full-stop step (the servo's rate limit most active): the margin SAFETY covers it too
    lim = math.degrees(load_vehicle(f).fins.max_angle)
    assert rudder_step(f, ok_rate, deg=lim, duration=8.0) == pytest.approx(lim, abs=0.1)
    # below the linear bound the fin stays far from its command, silently (finite)
    low = 0.9 / s.h_max
    got = rudder_step(f, low)
    assert math.isfinite(got) and abs(got - 10.0) > 5.0, got


# --- the check ---------------------------------------------------------------------
def test_check_names_rate_vehicle_mode_eigenvalue_and_the_rate_to_use():
    s = min_step_rate()
    msg = check_step_rate(5.0)
    assert msg is not None and "\n" not in msg
    assert msg.startswith("step rate 5 Hz is below pirajuba's lowest stable rate of ")
    assert f"{s.rate_hz:.1f} Hz" in msg
    assert "dt = 0.2 s" in msg and "the fin servos" in msg
    assert f"eigenvalue {format_eigenvalue(s.lam)} 1/s" in msg and "-17.6±17.9j" in msg
    assert f"use --rate {s.rate_to_use} or more" in msg and "clock.rate" in msg


def test_check_passes_sensible_rates(fast_servo):
    s = min_step_rate()
    assert check_step_rate(100.0) is None
    assert check_step_rate(float(s.rate_to_use)) is None
    assert check_step_rate(s.rate_to_use - 1.0) is not None
    assert check_step_rate(100.0, fast_servo) is None
    msg = check_step_rate(20.0, fast_servo)                  # fine for Pirajuba, not for this one
    assert msg is not None and "fast_servo's lowest stable rate" in msg


def test_eigenvalue_format():
    assert format_eigenvalue(complex(-17.5929, 17.9484)) == "-17.6±17.9j"
    assert format_eigenvalue(complex(-4.0, 0.0)) == "-4.00"
    assert format_eigenvalue(complex(-251.3, -10.2)) == "-251±10j"


# --- the cache ---------------------------------------------------------------------
def test_cached_per_file_and_modification_time(tmp_path):
    f = servo_variant(tmp_path / "v.toml", 4.0)
    a = min_step_rate(f)
    assert min_step_rate(f) is a
    st = os.stat(f)
    servo_variant(f, 8.0)
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))     # a new modification time
    b = min_step_rate(f)
    assert b is not a and b.rate_hz == pytest.approx(2 * a.rate_hz, rel=0.02)


def test_a_missing_file_is_a_vehicle_error(tmp_path):
    from services.simulator.vehicle import VehicleError
    with pytest.raises(VehicleError, match="cannot read vehicle file"):
        min_step_rate(tmp_path / "nope.toml")


def test_stable_is_not_accurate_and_a_run_between_the_two_is_warned(tmp_path):
    """At its lowest stable rate a stiff, rate-limited servo barely moves its fin (the clipped
    RK4 stages): 400 Hz servo, a 10 deg step stays near 0 for seconds.  From the accurate rate
    (ACCURACY / h_max) it follows; between the two, step_rate_note warns, naming the rate."""
    from services.simulator.step_rate import ACCURACY, step_rate_note

    stiff = servo_variant(tmp_path / "stiff.toml", 400.0)
    s = min_step_rate(stiff)
    assert s.accurate_hz == pytest.approx(ACCURACY / s.h_max) and s.accurate_hz > s.rate_hz
    assert rudder_step(stiff, s.rate_to_use, duration=1.0) < 1.0                  # stable, and wrong
    assert rudder_step(stiff, math.ceil(s.accurate_hz), duration=1.0) == pytest.approx(10.0, abs=0.1)
    note = step_rate_note(float(s.rate_to_use), stiff)
    assert note is not None and "stiff" in note and f"--rate {math.ceil(s.accurate_hz)} or more" in note
    assert step_rate_note(math.ceil(s.accurate_hz), stiff) is None
    assert step_rate_note(s.rate_to_use - 1.0, stiff) is None      # below the stable rate: check_step_rate's
    assert step_rate_note(100.0) is None and step_rate_note(20.0) is not None    # Pirajuba: 27.9 Hz
