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
from vehicle_util import variant

A, T, D = 0.5, 10.0, 8.0   # amplitude (m), period (s), depth (m)


def idle_in_the_wave(direction=0.0, with_water=True, seconds=90.0, dt=0.01):
    envm = Environment(waves=Waves.regular(2 * A, T, direction))
    probe = VehicleModel(variant())
    m = VehicleModel(variant(mass__mass=envm.water_column.rho_at(D) * probe.d.volume))  # neutral at D
    x = m.initial_state(depth=D)
    env = np.zeros(ENV.SIZE)
    if with_water:
        m.move_with_water(x, env, lambda e: envm.fill(e, 0.0, x[6:9]))
    cmd = m.neutral_command()
    n = int(round(seconds / dt))
    pos = np.zeros((n, 3))
    for k in range(n):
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
