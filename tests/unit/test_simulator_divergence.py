"""A diverged model is caught once per step and named: the first non-finite
state field (or the first absurd body velocity) and the simulation time.  The
fins in reversed flow (going astern) dissipate energy, so full reverse no
longer drives the model to NaN."""
import logging
import math

import numpy as np
import pytest

from services.base.deploy import load_deploy
from services.base.scenario import load_scenario
from services.simulator.model import NU_DIVERGED, NX, X_NAMES, VehicleModel, fin_efforts, make_env, rotation_matrix
from services.simulator.role import Simulation
from services.simulator.vehicle import load_vehicle


@pytest.fixture(scope="module")
def model():
    return VehicleModel(load_vehicle())


def test_state_names_follow_the_state_vector():
    assert len(X_NAMES) == NX
    assert X_NAMES[0:6] == ("u", "v", "w", "p", "q", "r") and X_NAMES[8] == "z" and X_NAMES[21] == "prop_rps"


def test_a_sane_state_passes_and_a_bad_one_is_named(model):
    x = model.initial_state(depth=5.0, speed=1.0)
    assert model.divergence(x) is None
    y = x.copy()
    y[8] = np.nan                     # z
    y[20] = np.inf                    # a later element: the first one is named
    assert model.divergence(y) == "state field 'z' = nan is not finite"
    y = x.copy()
    y[1] = -np.inf
    assert model.divergence(y) == "state field 'v' = -inf is not finite"
    y = x.copy()
    y[3] = 284.9                      # roll rate: finite, but a blow-up under way
    msg = model.divergence(y)
    assert msg.startswith("state field 'p' = 284.9 rad/s: beyond +-100 rad/s")
    y[3] = NU_DIVERGED                # the limit itself is still a state
    assert model.divergence(y) is None


def _sim(tmp_path, text="duration = 10.0\n[initial]\ndepth = 5.0\nspeed = 1.0\n"):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return Simulation(load_deploy(), load_scenario(p), 0.01, logging.getLogger("test"))


def test_simulation_names_the_time_and_field_of_a_forced_non_finite_state(tmp_path):
    sim = _sim(tmp_path)
    for k in range(50):
        sim.fill_env(k * sim.dt)
        sim.step(sim.cmd, k * sim.dt)
        assert sim.divergence(k + 1) is None
    sim.x[0] = math.nan               # forced: u
    msg = sim.divergence(51)
    assert msg == ("the model diverged at t=0.510 s (step 51): state field 'u' = nan is not finite; "
                   "the run is stopped (last sane state: step 50)")
    sim.fill_env(0.51)
    sim.step(sim.cmd, 0.51)           # NaN spreads through the whole state: 'u' still comes first
    assert "'u' = nan" in sim.divergence(52)


def test_a_step_too_long_for_the_model_is_caught_before_any_nan(tmp_path):
    """At dt = 1 s the fixed-step RK4 does not resolve the roll and pitch damping:
    the state blows up within a few steps; the check stops it while still finite."""
    p = tmp_path / "s.toml"
    p.write_text("duration = 10.0\n[initial]\ndepth = 5.0\nspeed = 3.0\n")
    sim = Simulation(load_deploy(), load_scenario(p), 1.0, logging.getLogger("test"))
    for k in range(10):
        sim.fill_env(k * sim.dt)
        sim.step(sim.cmd, k * sim.dt)
        msg = sim.divergence(k + 1)
        if msg:
            break
    assert msg is not None and "beyond +-100" in msg and np.isfinite(sim.x).all(), (k, sim.x)


def test_fins_in_reversed_flow_dissipate_and_mirror_forward_flow(model):
    """A fin at rest deflection never does positive work on the motion, ahead or astern;
    astern (u < 0) it is the mirror image in x of the fin at -delta ahead."""
    x = model.initial_state(depth=5.0)
    R = rotation_matrix(x[9:13]).ravel()
    rng = np.random.default_rng(1)
    for _ in range(200):
        u = rng.uniform(0.2, 3.0) * rng.choice([-1.0, 1.0])
        v, w = rng.uniform(-0.3, 0.3, 2)
        p, q, r = rng.uniform(-1.0, 1.0, 3)
        f = fin_efforts(u, v, w, p, q, r, 5.0, R, x, model.F, 4, 1025.0)
        power = f[0] * u + f[1] * v + f[2] * w + f[3] * p + f[4] * q + f[5] * r
        assert power <= 1e-9, (u, v, w, p, q, r, power)
    # mirror, fin by fin: (u, delta) astern against (-u, -delta) ahead; X changes sign, Y, Z and
    # the roll moment K (about x) do not
    xd = x.copy()
    xd[13:17] = np.radians([5.0, -3.0, 2.0, 4.0])
    xm = x.copy()
    xm[13:17] = -xd[13:17]
    fa = np.array(fin_efforts(-1.2, 0.1, -0.05, 0.0, 0.0, 0.0, 5.0, R, xd, model.F, 4, 1025.0))
    ff = np.array(fin_efforts(1.2, 0.1, -0.05, 0.0, 0.0, 0.0, 5.0, R, xm, model.F, 4, 1025.0))
    assert fa[0] == pytest.approx(-ff[0]) and fa[1:3] == pytest.approx(ff[1:3]) and fa[3] == pytest.approx(ff[3])


def test_full_reverse_stays_finite(model):
    """Full reverse from rest, 60 s at 100 Hz: going astern at about 1 m/s, no blow-up
    (the fins' reversed-flow lift used to feed the roll until the state was NaN)."""
    x = model.initial_state(depth=5.0)
    c = model.command(prop_rps=-25.0)
    e = make_env()
    for k in range(6000):
        model.step(x, c, 0.01, e)
        assert model.divergence(x) is None, (k, model.divergence(x))
    assert -1.2 < x[0] < -0.8
