"""[initial] depth in waves is below the local free surface at the start: a start at the
surface in a trough (the surface 0.12 m below the mean level) had the hull begin in the air,
fall in and stay under for 45 s."""
from __future__ import annotations

import logging

import pytest

from services.base.deploy import load_deploy
from services.base.scenario import load_scenario
from services.simulator.role import Simulation

WAVES = "[environment.waves]\nspectrum = \"pm\"\nhs_m = 1.0\ntp_s = 10.0\n"


def _sim(tmp_path, extra=""):
    p = tmp_path / "s.toml"
    p.write_text(f"duration = 10.0\n[initial]\ndepth = 0.1\n{extra}")
    return Simulation(load_deploy(), load_scenario(p), 0.01, logging.getLogger("test"))


def test_a_start_in_waves_is_below_the_local_surface_and_without_them_below_the_mean_level(tmp_path):
    still = _sim(tmp_path)
    assert still.x[8] == 0.1                                    # no waves: exactly as given
    sim = _sim(tmp_path, WAVES)
    eta0 = sim.envm.surface_elevation(0.0, sim.x[6], sim.x[7])
    assert abs(eta0) > 0.01                                     # (a sea that moves the surface here)
    assert sim.x[8] + eta0 == pytest.approx(0.1, abs=1e-12)     # 0.1 m below the surface at the start


def test_the_vehicle_starts_moving_with_the_water(tmp_path):
    """[initial] speed is through the water: the body velocity at t = 0 is the speed plus
    the water's there (current, wave orbits), as the dynamics take it; still water: as given."""
    import numpy as np

    from services.simulator.model import rotation_matrix

    still = _sim(tmp_path, "speed = 1.0\n")
    assert list(still.x[0:3]) == [1.0, 0.0, 0.0]
    sim = _sim(tmp_path, "speed = 1.0\nheading_deg = 90.0\n[environment.current]\nspeed_m_s = 0.3\n"
                         "direction_deg = 0.0\n")
    assert sim.x[0:3] == pytest.approx([1.0, -0.3, 0.0], abs=1e-12)   # heading east, current north: to port
    sim = _sim(tmp_path, WAVES)
    sim.fill_env(0.0)       # at the surface: the water averaged along the hull (ENV.VN_H..VD_H)
    v_w = rotation_matrix(sim.x[9:13]).T @ sim.env[14:17]
    assert np.linalg.norm(v_w) > 0.05                            # (a sea that moves the water here)
    assert sim.x[0:3] == pytest.approx(v_w, abs=1e-12)
