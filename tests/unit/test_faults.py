"""Faults on demand: sensors stick, drop out, jump in bias, go noisy; actuators jam or lose
power; a fault appears at its time and the truth does not change."""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from services.simulator.environment import Environment
from services.simulator.faults import FaultError, FaultInjector, parse_fault
from services.simulator.sensors import SensorSuite
from services.simulator.vehicle import load_vehicle

from test_sensors import gravity_sf, only, run, state  # tests/unit is on sys.path (pytest prepend mode)


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle(None)


def imu_series(vehicle, faults, n=600, dt=0.01, seed=3, ideal=False):
    sc = only("imu", {"latency_s": 0.0})
    sc["faults"] = faults
    suite = SensorSuite(vehicle, sc, seed, ideal=ideal)
    out = run(suite, Environment.from_config({}, 0), [state(r=0.05)] * n, dt)["imu"]
    return out, suite


def test_bias_fault_appears_at_its_time_and_ends(vehicle):
    clean, _ = imu_series(vehicle, [])
    faulty, suite = imu_series(vehicle, [{"t_s": 2.0, "duration_s": 1.5, "target": "imu", "kind": "bias",
                                          "field": "gz", "value": 0.1}])
    for a, b in zip(clean, faulty):
        expect = 0.1 if 2.0 <= a["t"] < 3.5 else 0.0
        assert b["gz"] - a["gz"] == pytest.approx(expect, abs=1e-12), a["t"]
        assert b["gx"] == a["gx"] and b["ax"] == a["ax"]  # only the named field
    assert [m for _, m in suite.faults.log] == ["on: bias on imu.gz value=0.1 rad/s from t=2 s for 1.5 s",
                                                "off: bias on imu.gz value=0.1 rad/s from t=2 s for 1.5 s"]
    assert suite.faults.log[0][0] == pytest.approx(2.0)


def test_stick_dropout_and_noisy(vehicle):
    clean, _ = imu_series(vehicle, [])
    stuck, _ = imu_series(vehicle, [{"t_s": 1.0, "duration_s": 1.0, "target": "imu", "kind": "stick"}])
    held = [f for f in stuck if 1.0 <= f["t"] < 2.0]
    before = [f for f in stuck if f["t"] < 1.0][-1]
    assert held and all({k: f[k] for k in ("gx", "gy", "gz", "ax")} ==
                        {k: before[k] for k in ("gx", "gy", "gz", "ax")} for f in held)
    assert [f["t"] for f in stuck] == [f["t"] for f in clean]  # still published, values frozen
    after = [f for f in stuck if f["t"] >= 2.0]
    assert after[0]["gx"] == [f for f in clean if f["t"] >= 2.0][0]["gx"]  # healthy again

    dropped, _ = imu_series(vehicle, [{"t_s": 1.0, "duration_s": 0.5, "target": "imu", "kind": "dropout"}])
    ts = [round(f["t"], 6) for f in dropped]
    assert not any(1.0 <= t < 1.5 for t in ts) and 0.99 in ts and 1.5 in ts
    assert len(dropped) == len(clean) - 50

    noisy, _ = imu_series(vehicle, [{"t_s": 2.0, "target": "imu", "kind": "noisy", "value": 0.05}])
    d = np.array([n["gx"] - c["gx"] for n, c in zip(noisy, clean)])
    t = np.array([c["t"] for c in clean])
    assert np.all(d[t < 2.0] == 0.0)
    assert d[t >= 2.0].std() == pytest.approx(0.05, rel=0.15)


def test_truth_is_not_changed_by_sensor_faults(vehicle):
    """Run the vehicle model with and without every kind of sensor fault: identical truth."""
    from services.simulator import model as model_mod   # always present: a missing module is a failure, not a skip
    model = model_mod.VehicleModel(vehicle)
    envm = Environment.from_config({"seabed_depth_m": 30.0}, 0)
    faults = [{"t_s": 0.5, "target": "imu", "kind": "bias", "value": 1.0},
              {"t_s": 0.5, "target": "depth", "kind": "stick"},
              {"t_s": 0.2, "target": "dvl", "kind": "dropout"},
              {"t_s": 0.3, "target": "compass", "kind": "noisy", "value": 0.5}]
    truths, samples = [], []
    for fl in ([], faults):
        suite = SensorSuite(vehicle, {"faults": fl}, 1)
        x = model.initial_state(depth=5.0, speed=1.0)
        cmd = model.command(delta_r=0.1, prop_rps=model.cruise_rps(1.0))
        env = np.zeros(8)
        tr, sm = [], []
        for k in range(300):
            t = k * 0.01
            envm.fill(env, t, x[6:9])
            s = model.state_dict(x, env)
            s0 = copy.deepcopy(s)
            sm += suite.step(t, s, None, envm)  # None: the suite estimates the specific force
            assert s == s0  # the suite never writes into the truth it is given
            tr.append(x.copy())
            model.step(x, cmd, 0.01, env)
        truths.append(np.array(tr))
        samples.append(sm)
    assert np.array_equal(truths[0], truths[1])
    assert samples[0] != samples[1]  # while the measurements did change
    dvl_after = [f for s, f in samples[1] if s.endswith("dvl") and f["t"] > 0.25]
    assert dvl_after == []


def test_bus_command_applies_now_and_clear_ends_it(vehicle):
    sc = only("imu", {"latency_s": 0.0})
    suite = SensorSuite(vehicle, sc, 0, ideal=True)
    envm = Environment.from_config({}, 0)
    s = state(r=0.05)
    got = []
    for k in range(300):
        t = k * 0.01
        if k == 100:
            suite.apply_fault({"target": "imu", "kind": "bias", "field": "gz", "value": 0.2}, t)
        if k == 200:
            suite.apply_fault({"clear": "imu"}, t)
        got += [f for _, f in suite.step(t, s, gravity_sf(s), envm)]
    gz = np.array([f["gz"] for f in got])
    ts = np.array([f["t"] for f in got])
    assert np.allclose(gz[ts < 1.0 - 1e-9], 0.05) and np.allclose(gz[(ts >= 1.0 - 1e-9) & (ts < 2.0 - 1e-9)], 0.25)
    assert np.allclose(gz[ts >= 2.0 - 1e-9], 0.05)


@pytest.mark.parametrize("cmd, match", [
    ({"target": "imu", "kind": "explode"}, r"kind = 'explode': expected one of \['stick'"),
    ({"target": "sonar", "kind": "stick"}, r"target = 'sonar'"),
    ({"target": "imu", "kind": "bias"}, r"needs 'value'"),
    ({"target": "imu", "kind": "bias", "value": 1.0, "field": "lat"}, r"field = 'lat': expected one of imu's"),
    ({"target": "imu", "kind": "stick", "duration_s": -1.0}, r"duration_s = -1.0: expected a number >= 0"),
    ({"target": "imu", "kind": "noisy", "value": float("nan")}, r"value = nan: expected a finite number"),
    ({"target": "rudder", "kind": "stick"}, r"expected one of \['jam', 'power_loss'\] for target 'rudder'"),
    ({"target": "imu", "kind": "dropout", "when": 3}, r"unknown field\(s\) \['when'\]"),
    ({"clear": "imu", "target": "gps"}, r"'clear' takes no other field"),
    ("stick the imu", r"is a str, expected a table"),
])
def test_bad_fault_commands_are_rejected_whole(cmd, match):
    inj = FaultInjector([], 0)
    with pytest.raises(FaultError, match=match):
        inj.apply(cmd, 1.0)
    assert inj.faults == []


def test_scenario_table_needs_a_start_time():
    with pytest.raises(FaultError, match=r"faults\[1\]: missing field 't_s'"):
        FaultInjector.from_config([{"t_s": 1.0, "target": "gps", "kind": "dropout"},
                                   {"target": "gps", "kind": "dropout"}])
    with pytest.raises(FaultError, match=r"faults: is a dict"):
        FaultInjector.from_config({"target": "gps"})


def test_actuator_jam_holds_and_power_loss_stops():
    inj = FaultInjector.from_config([
        {"t_s": 1.0, "target": "rudder", "kind": "jam"},
        {"t_s": 2.0, "target": "prop", "kind": "power_loss"},
        {"t_s": 0.5, "duration_s": 1.0, "target": "elevator", "kind": "jam", "angle_deg": 10.0},
        {"t_s": 1.0, "target": "fin_3", "kind": "jam"},
    ])
    cmds = []
    for k in range(30):
        t = k * 0.1
        cmd = {"delta_r": 0.01 * k, "delta_e": -0.02 * k, "delta_a": 0.0, "prop_rps": 12.0}
        achieved = {"delta_r": 0.01 * k - 0.003}
        cmds.append((t, cmd, inj.transform_command(t, cmd, achieved)))
    for t, c, o in cmds:
        assert o["delta_r"] == pytest.approx(c["delta_r"] if t < 1.0 - 1e-9 else 0.10 - 0.003)  # held where it was
        assert o["prop_rps"] == (12.0 if t < 2.0 - 1e-9 else 0.0)
        assert o["delta_e"] == pytest.approx(math.radians(10.0) if 0.5 - 1e-9 <= t < 1.5 - 1e-9 else c["delta_e"])
        assert o["delta_a"] == c["delta_a"]
        assert c["prop_rps"] == 12.0  # the caller's command is not modified
    fins = inj.transform_fins(0.5, [0.1, 0.2, 0.3, 0.4], [0.1, 0.2, 0.25, 0.4])
    assert list(fins) == [0.1, 0.2, 0.3, 0.4]
    fins = inj.transform_fins(1.2, [0.1, 0.2, 0.3, 0.4], [0.1, 0.2, 0.25, 0.4])
    assert list(fins) == [0.1, 0.2, 0.25, 0.4]
    assert list(inj.transform_fins(2.0, [0.0, 0.0, -0.3, 0.0])) == [0.0, 0.0, 0.25, 0.0]


def test_leak_alarm_fault_drives_the_analog_node(vehicle):
    sc = only("analog", {"latency_s": 0.0})
    sc["faults"] = [{"t_s": 1.0, "target": "leak", "kind": "leak"}]
    out = run(SensorSuite(vehicle, sc, 0), Environment.from_config({}, 0), [state()] * 200, 0.01)["analog"]
    for f in out:
        assert f["leak"] is (f["t"] >= 1.0 - 1e-9)


def test_parse_fault_values():
    f = parse_fault({"target": "fin_2", "kind": "jam", "angle_deg": 5.0}, t_now=3.0)
    assert f.t_start == 3.0 and f.value == pytest.approx(math.radians(5.0)) and math.isinf(f.duration)
    assert f.active(3.0) and f.active(1e6) and not f.active(2.99)


def test_fixed_schema_bus_form_of_commands():
    inj = FaultInjector([], 0)
    f = inj.apply({"t": 9.0, "seq": 4, "target": "gps", "kind": "noisy", "field": "", "value": 3.0}, 10.0)
    assert f.t_start == 10.0 and f.field is None and f.value == 3.0
    inj.apply({"t": 12.0, "seq": 5, "target": "gps", "kind": "clear"}, 12.0)
    assert f.active(11.0) and not f.active(12.0)
    with pytest.raises(FaultError, match="kind 'clear' takes only a target"):
        inj.apply({"target": "gps", "kind": "clear", "value": 1.0}, 13.0)


def test_stick_by_bus_command_freezes_the_last_published_sample(vehicle):
    suite = SensorSuite(vehicle, only("depth", {"latency_s": 0.0, "rate_hz": 10.0}), 0)
    envm = Environment.from_config({}, 0)
    got = []
    for k in range(300):
        t = k * 0.01
        if k == 150:
            suite.apply_fault({"target": "depth", "kind": "stick"}, t)
        got += [f for _, f in suite.step(t, state(z=1.0 + 0.01 * k), None, envm)]  # diving
    before = [f for f in got if f["t"] < 1.5 - 1e-9]
    after = [f for f in got if f["t"] >= 1.5 - 1e-9]
    assert after and all(f["depth"] == before[-1]["depth"] and f["pressure"] == before[-1]["pressure"]
                         for f in after)
    assert before[-1]["depth"] > before[0]["depth"] + 1.0  # it was moving before the stick
