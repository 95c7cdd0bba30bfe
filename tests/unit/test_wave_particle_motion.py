"""A neutral vehicle idle in a deep regular wave moves as the water's particles do: an
orbit of radius a e^(-kd) about a fixed depth and the Stokes drift, U_s = w k a^2 e^(-2kd)
(a few mm/s with the waves).  Two faults made it drift and sink instead: started at rest
over ground it kept the orbital velocity it lacked as a relative velocity that only the
drag wears down (0.14 m/s against the waves), and the water's acceleration was the local
du/dt, not Du/Dt (the mean set-down's pressure gradient missing: it sank 3 m in 90 s)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from services.simulator.environment import Environment, Waves
from services.simulator.model import ENV, VehicleModel
from services.simulator.role import step_in_water
from vehicle_util import variant

A, T, D = 0.5, 10.0, 8.0   # amplitude (m), period (s), depth (m)


def idle_in_the_wave(direction=0.0, with_water=True, seconds=90.0, dt=0.01, a=A, period=T, depth=D,
                     midpoint=True):
    """A neutral Pirajuba idle at ``depth`` under a regular wave, stepped as the simulator role
    steps it (``step_in_water``: the water at each step's midpoint; ``midpoint`` False: held
    at the step's start, as before); (environment, positions, times)."""
    envm = Environment(waves=Waves.regular(2 * a, period, direction))
    probe = VehicleModel(variant())
    m = VehicleModel(variant(mass__mass=envm.water_column.rho_at(depth) * probe.d.volume))  # neutral there
    x = m.initial_state(depth=depth)
    env, env_mid = np.zeros(ENV.SIZE), np.zeros(ENV.SIZE)
    if with_water:
        m.move_with_water(x, env, lambda e: envm.fill(e, 0.0, x[6:9]))
    cmd = m.neutral_command()
    n = int(round(seconds / dt))
    pos = np.zeros((n, 3))
    for k in range(n):
        if midpoint:
            step_in_water(m, envm, x, cmd, k * dt, dt, env, env_mid)
        else:
            envm.fill(env, k * dt, x[6:9])
            m.step(x, cmd, dt, env)
        pos[k] = x[6:9]
    return envm, pos, np.arange(1, n + 1) * dt


def period_mean(pos, t, start):
    s = (t > start) & (t <= start + T)
    return pos[s].mean(axis=0)


@pytest.mark.parametrize("direction", [0.0, math.pi])
def test_a_neutral_vehicle_moves_as_the_waters_particles(direction):
    envm, pos, t = idle_in_the_wave(direction)
    w = 2 * math.pi / T
    k = w * w / envm.g
    orbit = A * math.exp(-k * D)
    stokes = w * k * A * A * math.exp(-2 * k * D)          # 3.3 mm/s
    first, last = period_mean(pos, t, 10.0), period_mean(pos, t, 80.0)
    along = math.cos(direction) * (last[0] - first[0]) + math.sin(direction) * (last[1] - first[1])
    assert along / 70.0 == pytest.approx(stokes, rel=0.3)   # with the waves, at the Stokes drift
    assert abs(last[2] - first[2]) < 0.05                   # neither sinks nor rises
    s = t > 80.0
    assert np.ptp(pos[s, 2]) == pytest.approx(2 * orbit, rel=0.05)   # the orbit's height


def test_started_at_rest_over_ground_it_would_keep_a_relative_velocity():
    """What ``move_with_water`` is for: at rest over ground at the crest the hull lacks the
    orbital velocity a e^(-kd) w (0.23 m/s) and keeps most of it, against the waves."""
    _, pos, t = idle_in_the_wave(with_water=False)
    first, last = period_mean(pos, t, 10.0), period_mean(pos, t, 80.0)
    assert (last[0] - first[0]) / 70.0 < -0.05


def test_in_a_short_steep_wave_the_water_at_the_steps_midpoint_keeps_the_depth():
    """H = 1 m, T = 5 s at 3 m (a particle's orbit 0.31 m): the water held at each step's start
    made the forcing first order in dt, a mean force that sank the neutral hull 1.35 mm/s at
    100 Hz and slowed its drift; held at the midpoint it keeps its depth and drifts as a
    particle does (Stokes: w k a^2 e^(-2kd) = 20 mm/s, less the finite orbit's correction)."""
    kw = dict(a=0.5, period=5.0, depth=3.0, seconds=60.0)
    envm, pos, t = idle_in_the_wave(**kw)
    _, old, _ = idle_in_the_wave(midpoint=False, **kw)
    P = 5.0
    sink = (period_mean(pos, t, 50.0)[2] - period_mean(pos, t, 5.0)[2]) / 45.0
    sink_old = (period_mean(old, t, 50.0)[2] - period_mean(old, t, 5.0)[2]) / 45.0
    assert sink_old > 1e-3                     # (what it was: over a millimetre a second)
    assert abs(sink) < 1e-4
    w = 2 * math.pi / P
    k = w * w / envm.g
    drift = (period_mean(pos, t, 50.0)[0] - period_mean(pos, t, 5.0)[0]) / 45.0
    assert drift == pytest.approx(w * k * 0.25 * math.exp(-2 * k * 3.0), rel=0.2)


def test_in_uniform_water_the_step_is_the_models_own_bit_for_bit():
    """No waves, a current constant in depth and time: the water is the same at the midpoint,
    so step_in_water is model.step on env itself (and costs no second fill)."""
    envm = Environment(current_speed=0.3, current_dir=1.0)
    assert envm.uniform and not Environment(waves=Waves.regular(1.0, 8.0)).uniform
    assert not Environment(current_speed=0.3, current_profile=[[0.0, 1.0], [10.0, 0.5]]).uniform
    m = VehicleModel(variant())
    a, b = m.initial_state(depth=5.0, speed=1.0), m.initial_state(depth=5.0, speed=1.0)
    env_a, env_b, env_mid = np.zeros(ENV.SIZE), np.zeros(ENV.SIZE), np.zeros(ENV.SIZE)
    cmd = m.command(delta_r=0.1, prop_rps=m.cruise_rps(1.0))
    for k in range(200):
        envm.fill(env_a, k * 0.01, a[6:9])
        envm.fill(env_b, k * 0.01, b[6:9])
        m.step(a, cmd, 0.01, env_a)
        step_in_water(m, envm, b, cmd, k * 0.01, 0.01, env_b, env_mid)
    assert np.array_equal(a, b)
