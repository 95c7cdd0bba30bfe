"""The simulator role, a real process, refuses a step rate its fixed-step RK4 cannot
integrate (services/simulator/step_rate.py): one error line naming the rate, the
vehicle, the fin servos and the rate to use; exit status 2, at once, no traceback."""
from __future__ import annotations

import pytest

from services.simulator.step_rate import min_step_rate
from tests.integration.conftest import role_argv, wait_until, write_scenario

pytestmark = pytest.mark.integration


def _refused(sim, timeout: float = 60.0) -> str:
    assert wait_until(lambda: sim.poll() is not None, timeout), sim.log()[-3000:]
    log = sim.log()
    assert sim.returncode == 2, log[-3000:]
    assert "Traceback" not in log, log[-3000:]
    errors = [ln for ln in log.splitlines() if " error: " in ln]
    assert len(errors) == 1, log[-3000:]
    return errors[0]


def test_a_too_low_step_rate_is_refused_at_start(spawn, mesh):
    m = mesh(["simulator"])
    sim = spawn(role_argv("simulator", "--rate", "5", "--clock", "lockstep"), env=m.env("simulator"))
    try:
        line = _refused(sim)
    finally:
        if sim.poll() is None:
            spawn.kill(sim)
    s = min_step_rate()
    assert " simulator error: step rate 5 Hz is below pirajuba's lowest stable rate of " in line, line
    assert "the fin servos" in line and f"use --rate {s.rate_to_use} or more" in line, line
    assert sim.poll() is not None                       # nothing left running


def test_the_scenarios_own_vehicle_sets_the_bound(spawn, mesh, tmp_path):
    """20 Hz integrates Pirajuba but not the scenario's own vehicle, Pirajuba with an
    8 Hz fin servo (its bound ~24 Hz)."""
    from services.simulator.vehicle import DEFAULT_VEHICLE

    veh = tmp_path / "fast_servo.toml"
    veh.write_text(DEFAULT_VEHICLE.read_text().replace("servo_frequency_hz = 4.0", "servo_frequency_hz = 8.0"))
    sc = write_scenario(tmp_path / "sc.toml", 'duration = 10.0\nvehicle = "fast_servo.toml"\n[initial]\ndepth = 5.0\n')
    m = mesh(["simulator"])
    sim = spawn(role_argv("simulator", "--rate", "20", "--clock", "lockstep", "--scenario", sc),
                env=m.env("simulator"))
    try:
        line = _refused(sim)
    finally:
        if sim.poll() is None:
            spawn.kill(sim)
    assert "step rate 20 Hz is below fast_servo's lowest stable rate" in line, line
    assert sim.poll() is not None
