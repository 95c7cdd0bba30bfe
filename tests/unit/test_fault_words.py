"""The operator's fault words (services/base/faultcmd.py) -> topics.FAULT fields,
checked whole by the simulator's own parser before anything is sent, with the
typed words (not the table's keys) in the messages."""
from __future__ import annotations

import math
import re

import pytest

from protocols import topics
from services.base.faultcmd import outcome, parse_fault_words
from services.runtime import codec
from services.simulator.faults import FaultError


def test_good_words_become_fault_fields_the_topic_accepts():
    f = parse_fault_words("fault imu bias field=gz value=0.01 duration=10 at=5".split())
    assert f == {"target": "imu", "kind": "bias", "field": "gz", "value": 0.01, "duration_s": 10.0, "t_s": 5.0}
    j = parse_fault_words("fault rudder jam angle=5".split())
    assert j == {"target": "rudder", "kind": "jam", "value": pytest.approx(math.radians(5.0))}
    assert parse_fault_words(["clear", "all"]) == {"target": "all", "kind": "clear"}
    for fields in (f, j, {"target": "all", "kind": "clear"}):
        codec.encode(topics.FAULT, {**fields, "t": 0.0, "seq": 0})   # raises on a mismatch


@pytest.mark.parametrize("line, message", [
    ("fault imu", "expected: fault TARGET KIND"),
    ("fault sonar dropout", "target = 'sonar': expected one of ['imu'"),
    ("fault gps jam", "kind = 'jam': expected one of ['stick', 'dropout', 'bias', 'noisy'] for target 'gps'"),
    ("fault imu bias", "a bias fault needs 'value'"),
    ("fault imu bias value=abc", "value='abc': expected a number"),
    ("fault imu dropout speed=3 loud", "'speed': unknown key; expected one of ['angle', 'at', 'duration', 'field', "
                                       "'value']; 'loud': expected key=value"),
    ("fault rudder jam angle=5 duration=0", "duration = 0: expected a duration > 0"),
    ("fault imu stick at=-2", "at = -2.0: expected a number >= 0"),
    ("fault imu dropout angle=3", "angle: only a jam takes an angle"),
    ("clear", "clear takes one target or 'all', got 'nothing'"),
    ("clear gyro", "clear = 'gyro': expected 'all' or a target, one of ['imu'"),
    ("clear imu gps", "clear takes one target or 'all', got 'imu gps'"),
])
def test_bad_words_are_refused_whole_naming_what_was_typed(line, message):
    with pytest.raises(FaultError) as e:
        parse_fault_words(line.split())
    assert message in str(e.value)


def test_the_outcome_is_the_simulators_entry_for_that_command_after_the_count():
    cmd = {"target": "gps", "kind": "dropout"}
    cfg = {"fault_commands": 3, "fault_log": [
        {"n": 2, "seq": 0, "command": cmd, "result": "refused", "why": "old"},
        {"n": 3, "seq": 0, "command": cmd, "result": "applied", "fault": "dropout on gps from t=1 s"}]}
    assert outcome(cfg, 2, 0, cmd)["fault"] == "dropout on gps from t=1 s"   # not the older one
    assert outcome(cfg, 3, 0, cmd) is None                                    # not handled yet
    assert outcome(cfg, 2, 1, cmd) is None                                    # another seq
    assert outcome(cfg, 2, 0, {"target": "gps", "kind": "stick"}) is None     # other fields
    assert outcome(None, 0, 0, cmd) is None


def test_the_outcome_is_of_the_key_the_command_was_put_on():
    """The base (base/fault) and hil fault (tools/fault) count seq each on its own key: the same
    command with the same seq on the other key is not this one's word."""
    cmd = {"target": "gps", "kind": "dropout"}
    cfg = {"fault_commands": 2, "fault_log": [
        {"n": 1, "seq": 0, "topic": "base/fault", "command": cmd, "result": "refused", "why": "the base's"},
        {"n": 2, "seq": 0, "topic": "tools/fault", "command": cmd, "result": "applied", "fault": "hil fault's"}]}
    assert outcome(cfg, 0, 0, cmd, "tools/fault")["fault"] == "hil fault's"
    assert outcome(cfg, 0, 0, cmd, "base/fault")["why"] == "the base's"
    assert outcome(cfg, 1, 0, cmd, "base/fault") is None
    assert outcome(cfg, 0, 0, cmd)["why"] == "the base's"          # no key given: the first after the count
    old = {"fault_log": [{"n": 1, "seq": 0, "command": cmd, "result": "applied", "fault": "f"}]}
    assert outcome(old, 0, 0, cmd, "tools/fault")["fault"] == "f"  # an entry naming no key (an older simulator)


def test_hil_faults_key_is_its_own_with_the_operators_fields():
    from protocols.schema import encode

    assert topics.TOOL_FAULT.key("pirajuba") == "hil/pirajuba/tools/fault" != topics.FAULT.key("pirajuba")
    assert topics.TOOL_FAULT.fields == topics.FAULT.fields
    assert topics.REGISTRY.for_key("hil/pirajuba/tools/fault") is topics.TOOL_FAULT
    fields = parse_fault_words("fault rudder jam angle=5".split())
    assert encode(topics.TOOL_FAULT, {**fields, "t": 0.0, "seq": 0}) == encode(topics.FAULT, {**fields, "t": 0.0,
                                                                                             "seq": 0})


def test_a_key_typed_twice_is_refused():
    with pytest.raises(FaultError, match=r"'duration' given 2 times"):
        parse_fault_words("fault gps dropout duration=1 duration=2".split())


def test_the_vehicle_bounds_what_a_jam_holds_and_a_past_fault_is_refused():
    """Before: a rudder 'jammed at 90 deg' was reported applied (the fins sat at their
    30 deg stop), and a propeller jam given an angle held 0.17 rev/s."""
    from services.simulator.faults import FaultInjector

    fi = FaultInjector(limits={"fin": math.radians(30.0), "prop": 25.0})
    for cmd, msg in (({"target": "rudder", "kind": "jam", "angle_deg": 90.0},
                      "a jam of rudder at 90 deg: beyond the fins' stop at 30 deg"),
                     ({"target": "prop", "kind": "jam", "value": 30.0},
                      "a jam of prop at 30 rev/s: beyond the motor's 25 rev/s"),
                     ({"target": "prop", "kind": "jam", "angle_deg": 10.0},
                      "a propeller jam holds a speed: give value (rev/s)"),
                     ({"target": "gps", "kind": "dropout", "t_s": 20.0, "duration_s": 1.0},
                      "it would end at t = 21 s, before now (t = 88 s)")):
        with pytest.raises(FaultError, match=re.escape(msg)):
            fi.apply(cmd, 88.0)
    assert fi.faults == []                                            # nothing applied
    f = fi.apply({"target": "rudder", "kind": "jam", "angle_deg": 30.0}, 88.0)   # the stop itself is fine
    assert f.value == pytest.approx(math.radians(30.0))
    b = fi.apply({"target": "imu", "kind": "bias", "value": 0.1}, 88.0)
    assert "bias on imu (every float field) value=0.1" in b.describe()


def test_the_simulator_suite_holds_scenario_jams_to_the_vehicle():
    from services.simulator.sensors import SensorSuite
    from services.simulator.vehicle import load_vehicle

    with pytest.raises(FaultError, match=r"faults\[0\]: a jam of rudder at 171\.887 deg: beyond the fins' stop"):
        SensorSuite(load_vehicle(None), {"faults": [{"t_s": 1.0, "target": "rudder", "kind": "jam", "value": 3.0}]})
