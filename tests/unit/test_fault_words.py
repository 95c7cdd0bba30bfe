"""The operator's fault words (services/base/faultcmd.py) -> topics.FAULT fields,
checked whole by the simulator's own parser before anything is sent, with the
typed words (not the table's keys) in the messages."""
from __future__ import annotations

import math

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
