"""A scenario without an [initial] depth starts the vehicle floating at rest at its
waterline.  It started with its CB at the mean level, half the hull out of the water:
Pirajuba dropped to 1.1 m within 7.5 s and came back, where the README said "at rest at
the surface"."""
from __future__ import annotations

import logging

import numpy as np
import pytest

from services.base.deploy import load_deploy
from services.base.scenario import load_scenario
from services.simulator.model import VehicleModel, make_env
from services.simulator.role import Simulation
from vehicle_util import variant


def idle(m, depth, seconds=20.0, dt=0.01):
    env = make_env(m.d.rho)
    rows, _ = m.simulate(m.initial_state(depth=depth), np.tile(m.neutral_command(), (int(seconds / dt), 1)),
                         dt, env, every=10)
    return rows[:, 8]


def test_the_floating_depth_is_where_the_vehicle_rests():
    m = VehicleModel(variant())
    z0 = m.floating_depth()
    assert 0.09 < z0 < m.vehicle.hull.diameter / 2          # awash: its top a few mm out
    assert np.ptp(idle(m, z0)) < 2e-3                        # at rest, it stays
    assert np.max(idle(m, 0.0)) > 0.5                        # from the mean level: the drop


def test_a_vehicle_that_does_not_float_has_no_floating_depth():
    probe = VehicleModel(variant())
    heavy = VehicleModel(variant(mass__mass=1.01 * probe.d.rho * probe.d.volume))
    assert heavy.floating_depth() is None


def test_a_scenario_without_initial_depth_starts_afloat(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("duration = 10.0\n")
    sim = Simulation(load_deploy(), load_scenario(p), 0.01, logging.getLogger("test"))
    surface = make_env(rho=sim.envm.water_column.rho_at(0.0), g=sim.envm.g)      # the scenario's water
    assert sim.x[8] == pytest.approx(sim.model.floating_depth(surface), abs=1e-12)
    assert sim.x[8] != sim.model.floating_depth()              # (not the vehicle file's rho)
    p.write_text("duration = 10.0\n[environment.water]\nsalinity_psu = 30.0\n")      # fresher: lower
    fresher = Simulation(load_deploy(), load_scenario(p), 0.01, logging.getLogger("test"))
    assert fresher.x[8] > sim.x[8] + 2e-3
    p.write_text("duration = 10.0\n[initial]\ndepth = 0.0\n")          # given: as given
    assert Simulation(load_deploy(), load_scenario(p), 0.01, logging.getLogger("test")).x[8] == 0.0
