"""A scenario's [[faults]] through ``hil up --headless --report`` (real processes): the
simulator says each one's begin and end in its log and keeps them in its config's
``fault_log`` (source "scenario"), which the report carries; hil up's summary counts
them; a bias beyond its bound never starts the run."""
from __future__ import annotations

import pytest

from tests.integration.conftest import write_scenario

pytestmark = pytest.mark.integration

SCENARIO = """
name = "scenario faults seen"
duration = 6.0
[initial]
depth = 2.0
speed = 1.0
[[commands]]
t = 0.0
mode = "auto"
heading_deg = 0.0
depth = 2.0
speed = 1.0
[[faults]]
t_s = 2.0
duration_s = 1.0
target = "compass"
kind = "bias"
field = "heading"
value = {bias}
[[faults]]
t_s = 1.0
duration_s = 1.0
target = "prop"
kind = "power_loss"
[[faults]]
t_s = 3.0
target = "leak"
kind = "leak"
"""


def test_the_reports_fault_log_shows_each_scenario_fault_begin_and_end(hil_up, tmp_path):
    sc = write_scenario(tmp_path / "faults.toml", SCENARIO.format(bias="0.1"))
    rc, rep, p = hil_up(["--clock", "lockstep", "--scenario", sc], timeout=120)
    assert rep is not None, p.log()[-3000:]
    assert rc == 0, p.log()[-3000:]
    cfg = rep["roles"]["simulator"]["config"]
    seen = [(e["index"], e["event"], e["t"], e["fault"]) for e in cfg["fault_log"] if e.get("source") == "scenario"]
    # (in the order they came; at one time the step's actuators before the step's sensors)
    assert sorted(seen, key=lambda e: (e[2], e[0])) == [
        (1, "began", 1.0, "power_loss on prop from t=1 s for 1 s"),
        (0, "began", 2.0, "bias on compass.heading value=0.1 rad from t=2 s for 1 s"),
        (1, "ended", 2.0, "power_loss on prop from t=1 s for 1 s"),
        (0, "ended", 3.0, "bias on compass.heading value=0.1 rad from t=2 s for 1 s"),
        (2, "began", 3.0, "leak on leak from t=3 s"),
        (2, "ended", 6.0, "leak on leak from t=3 s, ended with the run at t=6 s"),
    ], cfg["fault_log"]
    events = [e[:2] for e in seen]
    assert all(events.index((i, "began")) < events.index((i, "ended")) for i in range(3)), seen
    assert cfg["faults_acted"] == {"scenario": 3, "bus": 0}
    assert not cfg.get("fault_commands")                    # (no command came on the bus)
    log = (tmp_path / "run1" / "simulator.log").read_text()
    assert "t=1.00 s: scenario faults[1] began: power_loss on prop from t=1 s for 1 s" in log, log[-3000:]
    assert "t=3.00 s: scenario faults[0] ended: bias on compass.heading value=0.1 rad" in log, log[-3000:]
    assert "faults: 3 from the scenario ([[faults]]) and 0 from the bus" in p.log(), p.log()[-3000:]


def test_a_bias_beyond_its_bound_stops_the_run_before_it_starts_naming_the_file(hil_up, tmp_path):
    sc = write_scenario(tmp_path / "big.toml", SCENARIO.format(bias="1e9"))
    rc, rep, p = hil_up(["--clock", "lockstep", "--scenario", sc], timeout=120)
    assert rc != 0, p.log()[-3000:]
    out = p.log()
    for d in (tmp_path / "run1").glob("*.log"):
        out += d.read_text()
    assert f"{sc}: faults[0].value = 1e+09 rad: beyond the bound of compass.heading: a bias within +-6.28319 rad" \
        in out, out[-3000:]
