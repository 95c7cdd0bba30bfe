"""A realtime run's sensor samples start on each sensor's own grid, k / rate + latency, as a
lockstep run's do: the simulator publishes the state at t = 0 with its sensors before its
first step. Before, a realtime run's first samples were taken at its first step, t = dt: a
1 Hz GPS went 0.11, 1.10, 2.10 s, one step off its grid, and the wire proxy's pacing then
held back its second sample (the 12:00:01 fix never reached the controller)."""
from __future__ import annotations

import sys

import msgpack
import pytest

pytestmark = pytest.mark.integration

SCENARIO = """
name = "grid"
duration = 2.5
[initial]
depth = 3.0
speed = 1.0
[[commands]]
t = 0.0
mode = "auto"
heading_deg = 0.0
depth = 3.0
speed = 1.0
"""


def test_a_realtime_runs_sensor_samples_start_on_their_grid(tmp_path):
    from mcap.reader import make_reader

    from tests.conftest import run
    from tests.integration.conftest import user_env

    (tmp_path / "grid.toml").write_text(SCENARIO)
    r = run([sys.executable, "-m", "services.cli", "up", "--clock", "realtime", "--headless",
             "--scenario", "grid.toml", "--record", "rec", "--run-dir", "run"], 120,
            cwd=str(tmp_path), env=user_env(tmp_path))         # (the default: the loop through the wire)
    assert r.returncode == 0, r.stderr[-3000:]
    (f,) = (tmp_path / "rec").glob("*.mcap")
    t: dict[str, list[float]] = {}
    with open(f, "rb") as fh:
        for _, ch, msg in make_reader(fh).iter_messages(topics=["hil/pirajuba/simulator/sensors/gps",
                                                                 "hil/pirajuba/simulator/sensors/compass"]):
            t.setdefault(ch.topic.rsplit("/", 1)[1], []).append(msgpack.unpackb(msg.data)["t"])
    # Pirajuba's GPS: 1 Hz, 0.1 s latency; its compass: 10 Hz, 0.04 s (services/simulator/vehicles)
    assert t["gps"][:3] == pytest.approx([0.1, 1.1, 2.1], abs=1e-9), t["gps"]
    assert t["compass"][:4] == pytest.approx([0.04, 0.14, 0.24, 0.34], abs=1e-9), t["compass"][:6]
