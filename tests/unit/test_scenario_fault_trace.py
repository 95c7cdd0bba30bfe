"""A scenario's [[faults]] leave a trace, and a fault's value has a bound.

* Each scenario fault is noted when it begins and when it ends (FaultInjector.events, with
  where it came from), said by the simulator as it says an applied fault command
  (role.fault_event: Fault.describe) and kept in its config's fault_log (role.FaultLog,
  ``source`` "scenario" / "bus"); hil up's summary counts those that acted.
* A bias or noise value is held, where the fault is parsed (scenario and bus alike), to
  the full scale its sensor declares, else to its unit's bound (an angle within one turn);
  the refusal names the file (or the command), the fault's index and field, value and bound.
"""
from __future__ import annotations

import logging
import math

import pytest

from services.base.deploy import load_deploy
from services.base.faultcmd import parse_fault_words
from services.base.scenario import load_scenario
from services.base.supervisor import Supervisor
from services.simulator.faults import FaultError, FaultInjector, parse_fault
from services.simulator.role import FaultLog, Simulation

SCENARIO = """
name = "fault trace"
duration = 8.0
[initial]
depth = 2.0
speed = 1.0
[[faults]]
t_s = 6.0
duration_s = 1.0
target = "compass"
kind = "bias"
field = "heading"
value = {bias}
[[faults]]
t_s = 2.0
duration_s = 1.0
target = "prop"
kind = "power_loss"
[[faults]]
t_s = 4.0
target = "leak"
kind = "leak"
"""


def _sim(tmp_path, bias="0.1", text=None):
    p = tmp_path / "trace.toml"
    p.write_text(text if text is not None else SCENARIO.format(bias=bias))
    return Simulation(load_deploy(), load_scenario(p), 0.01, logging.getLogger("test")), p


def _run(sim, t_end, k=0):
    """Step and sample as the role does (the sensors consulted, so their faults act), from step k."""
    while k * sim.dt < t_end - 1e-9:
        t = k * sim.dt
        sim.fill_env(t)
        sim.step(sim.cmd, t)
        k += 1
        s = sim.state_sample(k, False)
        sim.other_samples(k, k * sim.dt, sim.cmd, False, s)
    return k


# --- bounds -------------------------------------------------------------------------------
def test_a_compass_bias_of_1e9_rad_is_refused_naming_the_file_index_value_and_bound(tmp_path):
    with pytest.raises(FaultError) as e:
        _sim(tmp_path, bias="1e9")
    msg = str(e.value)
    assert msg.startswith(f"{tmp_path / 'trace.toml'}: faults[0].value = 1e+09 rad: "), msg
    assert "compass.heading" in msg and "+-6.28319 rad" in msg and "one turn" in msg, msg
    _sim(tmp_path, bias="-6.0")                   # within one turn: taken


@pytest.mark.parametrize("cmd, bound", [
    ({"target": "imu", "kind": "bias", "field": "gz", "value": 8.0}, "+-7.85398 rad/s"),          # 450 deg/s
    ({"target": "imu", "kind": "noisy", "field": "ax", "value": 200.0}, "up to 176.52 m/s^2"),      # 18 g
    ({"target": "imu", "kind": "bias", "value": 8.0}, "imu.gx's bound is the tightest"),           # every field
    ({"target": "depth", "kind": "bias", "field": "pressure", "value": 2e6}, "+-1.1e+06 Pa"),     # p_max_pa
    ({"target": "depth", "kind": "bias", "field": "depth", "value": 150.0}, "+-99.53"),           # its depth
    ({"target": "analog", "kind": "noisy", "field": "i_fin_3", "value": 4.0}, "up to 3 A"),
    ({"target": "analog", "kind": "bias", "field": "i_motor", "value": -11.0}, "+-10 A"),
    ({"target": "compass", "kind": "bias", "field": "pitch", "value": 7.0}, "+-6.28319 rad"),
])
def test_a_bus_fault_beyond_its_sensors_full_scale_is_refused_and_nothing_applied(tmp_path, cmd, bound):
    sim, _ = _sim(tmp_path)
    n = len(sim.suite.faults.faults)
    with pytest.raises(FaultError) as e:
        sim.apply_fault(cmd, 1.0)
    msg = str(e.value)
    assert msg.startswith(f"fault command.value = {cmd['value']:g}"), msg
    assert bound in msg, msg
    if "field" in cmd:
        assert f"{cmd['target']}.{cmd['field']}" in msg, msg
    assert len(sim.suite.faults.faults) == n
    ok = dict(cmd, value=cmd["value"] / 2 if cmd["target"] != "imu" or "field" in cmd else 1.0)
    assert sim.apply_fault(ok, 1.0) is not None          # within it: applied


def test_a_scenario_fault_beyond_the_full_scale_is_refused_with_the_file(tmp_path):
    text = SCENARIO.format(bias="0.1") + ('[[faults]]\nt_s = 1.0\ntarget = "imu"\nkind = "noisy"\n'
                                          'field = "gy"\nvalue = 9.0\n')
    with pytest.raises(FaultError) as e:
        _sim(tmp_path, text=text)
    msg = str(e.value)
    assert msg.startswith(f"{tmp_path / 'trace.toml'}: faults[3].value = 9 rad/s: "), msg
    assert "imu.gy" in msg and "7.85398 rad/s" in msg and "gyro_range_deg_s = 450" in msg, msg


def test_a_declared_full_scale_sets_the_bound(tmp_path):
    text = SCENARIO.format(bias="0.1") + ('[sensors.imu]\ngyro_range_deg_s = 1000.0\n[[faults]]\nt_s = 1.0\n'
                                          'target = "imu"\nkind = "bias"\nfield = "gz"\nvalue = 9.0\n')
    sim, _ = _sim(tmp_path, text=text)                   # 9 rad/s < 1000 deg/s
    with pytest.raises(FaultError, match=r"gyro_range_deg_s = 1000"):
        sim.apply_fault({"target": "imu", "kind": "bias", "field": "gz", "value": 18.0}, 1.0)


@pytest.mark.parametrize("d, match", [
    ({"target": "compass", "kind": "bias", "field": "heading", "value": 1e9}, r"value = 1e\+09 rad: .*\+-6\.28319 rad"),
    ({"target": "gps", "kind": "noisy", "field": "lat", "value": 7.0}, r"gps\.lat: noise .* up to 6\.28319 rad"),
    ({"target": "gps", "kind": "bias", "field": "north", "value": 2e4}, r"\+-11000 m"),
    ({"target": "dvl", "kind": "bias", "field": "vx", "value": 500.0}, r"\+-100 m/s"),
    ({"target": "gps", "kind": "bias", "field": "hdop", "value": 1e3}, r"\+-100 \(a number without unit"),
    ({"target": "compass", "kind": "bias", "value": -7.0}, r"every float field"),
])
def test_without_a_declared_full_scale_the_units_bound_holds(d, match):
    """parse_fault alone (no sensor: hil fault's own check, a scenario parsed by itself)."""
    with pytest.raises(FaultError, match=match):
        parse_fault({"t_s": 1.0, **d}, "faults[0]")
    with pytest.raises(FaultError, match=match):
        FaultInjector().apply(d, 0.0)


def test_the_bound_is_the_last_value_taken_and_the_values_in_use_pass():
    ok = {"target": "compass", "kind": "bias", "field": "heading", "value": 2 * math.pi}
    assert FaultInjector().apply(ok, 0.0) is not None
    with pytest.raises(FaultError, match=r"beyond the bound of compass.heading"):
        FaultInjector().apply(dict(ok, value=-2 * math.pi * 1.001), 0.0)
    for d in ({"target": "compass", "kind": "bias", "field": "heading", "value": 2 * math.pi},
              {"target": "imu", "kind": "bias", "value": 1.0}, {"target": "gps", "kind": "noisy", "value": 3.0},
              {"target": "depth", "kind": "bias", "field": "pressure", "value": 100.0},
              {"target": "imu", "kind": "noisy", "field": "ax", "value": 0.5}):
        assert FaultInjector().apply(d, 0.0) is not None


def test_hil_fault_words_refuse_an_unbounded_value_before_sending():
    with pytest.raises(FaultError) as e:
        parse_fault_words("fault compass bias field=heading value=1e9".split())
    assert str(e.value).startswith("value = 1e+09 rad: beyond the bound of compass.heading: a bias within "
                                   "+-6.28319 rad"), str(e.value)


# --- the trace ----------------------------------------------------------------------------
def test_each_scenario_fault_is_noted_when_it_begins_and_ends(tmp_path):
    sim, _ = _sim(tmp_path)
    k = _run(sim, 8.0)
    fi = sim.suite.faults
    assert [(round(t, 6), what, f.source) for t, what, f in fi.events] == [
        (2.0, "began", "scenario faults[1]"), (3.0, "ended", "scenario faults[1]"),
        (4.0, "began", "scenario faults[2]"), (6.0, "began", "scenario faults[0]"),
        (7.0, "ended", "scenario faults[0]")]
    assert [f.origin for f in fi.faults] == ["scenario"] * 3
    # the run ends at 8 s: the leak, with no set end, ends with it
    assert [f.source for f in fi.close(k * sim.dt)] == ["scenario faults[2]"]
    assert fi.events[-1][1:] == ("ended", fi.faults[2])
    assert fi.close(k * sim.dt) == []                   # (once)
    assert fi.acted() == {"scenario": 3, "bus": 0}


def test_the_simulators_word_and_its_fault_log_entries(tmp_path):
    """As the role does: the events so far said and kept, a bus command handled at 2.5 s, the
    rest of the run, the run's end (close)."""
    from services.simulator.role import fault_event, fault_reply

    sim, _ = _sim(tmp_path)
    fi = sim.suite.faults
    cfg = {"k_end": 800, "dt": 0.01, "duration": 8.0}
    fl, lines, seen = FaultLog(), [], [0]

    def said():
        for ev in fi.events[seen[0]:]:
            line, entry = fault_event(ev, cfg)
            lines.append(line)
            if entry is not None:
                fl.add_scenario(entry)
        seen[0] = len(fi.events)

    k = _run(sim, 2.5)
    said()
    cmd = {"target": "imu", "kind": "dropout", "duration_s": 1.0}
    fl.add({"n": 1, "seq": 0, "t": 2.5, "command": cmd, "result": "applied",
            "fault": fault_reply(sim.apply_fault(cmd, 2.5), cmd, cfg)})
    _run(sim, 8.0, k)
    fi.close(8.0)
    said()
    assert lines[0] == "t=2.00 s: scenario faults[1] began: power_loss on prop from t=2 s for 1 s"
    assert "t=3.00 s: scenario faults[1] ended: power_loss on prop from t=2 s for 1 s" in lines
    assert "t=6.00 s: scenario faults[0] began: bias on compass.heading value=0.1 rad from t=6 s for 1 s" in lines
    assert "t=7.00 s: scenario faults[0] ended: bias on compass.heading value=0.1 rad from t=6 s for 1 s" in lines
    assert lines[-1] == "t=8.00 s: scenario faults[2] ended: leak on leak from t=4 s, ended with the run at t=8 s"
    # a bus fault's begin and end are said too, but its command has its entry already
    assert "t=2.51 s: fault from the bus began: dropout on imu from t=2.5 s for 1 s" in lines
    assert "t=3.50 s: fault from the bus ended: dropout on imu from t=2.5 s for 1 s" in lines
    log = fl.entries()
    assert [e["source"] for e in log] == ["scenario", "bus"] + ["scenario"] * 5
    assert log[1]["n"] == 1 and log[1]["result"] == "applied" and fl.handled == 1    # (hil fault's count: bus only)
    sc = [e for e in log if e["source"] == "scenario"]
    assert sc[0] == {"source": "scenario", "index": 1, "event": "began", "t": 2.0,
                     "fault": "power_loss on prop from t=2 s for 1 s"}
    assert [(e["index"], e["event"]) for e in sc] == [(1, "began"), (1, "ended"), (2, "began"), (0, "began"),
                                                      (0, "ended"), (2, "ended")]
    assert fi.acted() == {"scenario": 3, "bus": 1}
    # the scenario's entries are all kept, however many bus commands came after
    for i in range(40):
        fl.add({"n": i + 2, "result": "refused", "why": "x"})
    assert len([e for e in fl.entries() if e["source"] == "scenario"]) == 6
    assert len([e for e in fl.entries() if e["source"] == "bus"]) == FaultLog.KEEP


def test_every_fault_of_a_target_is_noted_also_under_a_dropout_or_a_second_leak():
    """A dropout drops the sample before the later faults of that sensor were looked at, and
    the leak alarm stopped at the first leak: their starts and ends went unnoted."""
    fi = FaultInjector.from_config([{"t_s": 1.0, "duration_s": 5.0, "target": "gps", "kind": "dropout"},
                                    {"t_s": 2.0, "duration_s": 1.0, "target": "gps", "kind": "bias",
                                     "field": "north", "value": 5.0},
                                    {"t_s": 1.0, "target": "leak", "kind": "leak"},
                                    {"t_s": 2.0, "target": "leak", "kind": "leak"}])
    for k in range(80):
        t = k * 0.1
        fi.filter_sample(t, "gps", {"north": 0.0})
        fi.leak(t)
    got = [(round(t, 6), what, f.index) for t, what, f in fi.events]
    assert (2.0, "began", 1) in got and (3.0, "ended", 1) in got and (2.0, "began", 3) in got, got


def test_hil_ups_summary_counts_the_faults_that_acted(capsys):
    from services.base.supervisor import faults_line

    def rep(cfg):
        return {"ok": True, "exit": 0, "wall_time": 1.0, "clock": "lockstep",
                "roles": {"simulator": {"config": cfg, "health": None, "alive": True, "died": False,
                                        "samples_in": 1, "samples_out": 1}}}

    class _Quiet:
        quiet = False

    Supervisor.summary(_Quiet(), rep({"faults_acted": {"scenario": 3, "bus": 1}}))
    line = next(ln for ln in capsys.readouterr().err.splitlines() if "faults:" in ln)
    assert "faults: 3 from the scenario ([[faults]]) and 1 from the bus" in line, line
    assert "roles.simulator.config.fault_log" in line
    for cfg in ({"faults_acted": {"scenario": 0, "bus": 0}}, {}, {"faults_acted": "forged"}, None):
        Supervisor.summary(_Quiet(), rep(cfg))
        assert "faults:" not in capsys.readouterr().err
    assert faults_line({"faults_acted": {"scenario": True, "bus": -1}}) is None
