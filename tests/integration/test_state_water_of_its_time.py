"""Each published state is taken with the water of its own time and place: its velocity
relative to the water, u_r, is u - (R^T v_w)_x with v_w the waves' at the state's t and
position.  It was the water of the step before (one step, 10 ms, of a wave's motion
behind), and so was every sensor sample built from it."""
from __future__ import annotations

import json
import sys

import msgpack
import numpy as np
import pytest

pytestmark = pytest.mark.integration

SCENARIO = """
name = "deep in a swell"
duration = 3.0
[initial]
depth = 8.0
speed = 1.0
[environment.waves]
spectrum = "pm"
hs_m = 1.5
tp_s = 8.0
[[commands]]
t = 0.0
mode = "auto"
heading_deg = 0.0
depth = 8.0
speed = 1.0
"""


def test_a_states_relative_velocity_is_with_the_water_of_its_own_time(tmp_path):
    from mcap.reader import make_reader

    from services.base.deploy import load_deploy
    from services.base.scenario import load_scenario
    from services.simulator.environment import Environment
    from services.simulator.model import ENV, rotation_matrix
    from tests.conftest import run
    from tests.integration.conftest import bus_config, user_env

    cfg = bus_config(tmp_path / "bus.toml")
    (tmp_path / "swell.toml").write_text(SCENARIO)
    r = run([sys.executable, "-m", "services.cli", "up", "--clock", "lockstep", "--headless", "--config", str(cfg),
             "--scenario", "swell.toml", "--record", "rec", "--report", "r.json", "--run-dir", "run"], 120,
            cwd=str(tmp_path), env=user_env(tmp_path))
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads((tmp_path / "r.json").read_text())["final_state"]["z"] > 7.0
    (f,) = (tmp_path / "rec").glob("*.mcap")
    states = []
    with open(f, "rb") as fh:
        for _, ch, msg in make_reader(fh).iter_messages(topics=["hil/pirajuba/simulator/state"]):
            states.append(msgpack.unpackb(msg.data))
    assert len(states) > 250
    sc = load_scenario(tmp_path / "swell.toml")
    water = Environment.from_config(sc.environment, load_deploy(cfg).seed)   # the run's sea, same seed
    e = np.zeros(ENV.SIZE)
    gap = []
    for s in states[::10]:
        water.fill(e, s["t"], (s["x"], s["y"], s["z"]))          # deep: the CB's water, e[0:3]
        vc = rotation_matrix((s["qw"], s["qx"], s["qy"], s["qz"])).T @ e[0:3]
        assert s["u_r"] == pytest.approx(s["u"] - vc[0], abs=1e-9), s["t"]
        gap.append(abs(vc[0]))
    assert max(gap) > 0.05          # (a sea that moves the water there: the check has teeth)
