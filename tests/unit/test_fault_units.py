"""What the simulator says of a fault gives its value with its unit: a surface jam in
degrees, as the operator typed it (``angle=10``), not the bus's radians; a propeller jam
in 1/s; a bias or noise in the unit of its field's declaration (protocols/topics.py),
bare when it has none.  The timing notes (already past, cut short) read as before."""
from __future__ import annotations

import math

import pytest

from services.base.faultcmd import parse_fault_words
from services.simulator.faults import FaultInjector
from services.simulator.role import fault_reply

LIMITS = {"fin": math.radians(30.0), "prop": 25.0}


def applied(words: str, t_now: float = 10.0):
    """A typed fault as it reaches the simulator (the bus carries angle= as value, rad)."""
    fi = FaultInjector(limits=LIMITS)
    return fi.apply(parse_fault_words(words.split()), t_now)


def test_a_surface_jam_is_said_in_degrees_as_typed():
    """Before: 'jam on rudder value=0.174533 from t=10 s' for angle=10."""
    assert applied("fault rudder jam angle=10").describe() == "jam on rudder at 10 deg from t=10 s"
    assert applied("fault elevator jam angle=-2.5 duration=3").describe() == "jam on elevator at -2.5 deg from t=10 s for 3 s"
    assert applied("fault fin_3 jam angle=7").describe() == "jam on fin_3 at 7 deg from t=10 s"
    # a scenario's [[faults]] table in radians (value) or degrees (angle_deg): the same words
    sc = FaultInjector.from_config([{"t_s": 2.0, "target": "rudder", "kind": "jam", "value": math.radians(5)},
                                    {"t_s": 2.0, "target": "aileron", "kind": "jam", "angle_deg": 4.0}])
    assert [f.describe() for f in sc.faults] == ["jam on rudder at 5 deg from t=2 s", "jam on aileron at 4 deg from t=2 s"]


def test_a_propeller_jam_is_said_in_revolutions_per_second():
    """Before: 'jam on prop value=5 from t=10 s'."""
    assert applied("fault prop jam value=5").describe() == "jam on prop value=5 1/s from t=10 s"


@pytest.mark.parametrize("words, said", [
    ("fault imu bias field=gz value=0.01", "bias on imu.gz value=0.01 rad/s from t=10 s"),
    ("fault imu noisy field=ax value=0.5", "noisy on imu.ax value=0.5 m/s^2 from t=10 s"),
    ("fault depth bias field=depth value=0.3", "bias on depth.depth value=0.3 m from t=10 s"),
    ("fault depth bias field=pressure value=100", "bias on depth.pressure value=100 Pa from t=10 s"),
    ("fault gps bias field=hdop value=2", "bias on gps.hdop value=2 from t=10 s"),           # declared with no unit
    ("fault imu bias value=0.1", "bias on imu (every float field) value=0.1 from t=10 s"),  # fields of many units
])
def test_a_sensor_fault_is_said_in_its_fields_unit(words, said):
    assert applied(words).describe() == said


def test_faults_without_a_value_read_as_before():
    assert applied("fault rudder jam").describe() == "jam on rudder from t=10 s"
    assert applied("fault gps dropout").describe() == "dropout on gps from t=10 s"
    assert applied("fault prop power_loss").describe() == "power_loss on prop from t=10 s"


def test_the_unit_sits_before_the_timing_notes():
    cfg = {"dt": 0.01, "k_end": 3000, "duration": 30.0}      # a run ending at t = 30 s
    f = applied("fault rudder jam angle=10 duration=25 at=2", t_now=10.0)
    assert fault_reply(f, {}, cfg) == ("jam on rudder at 10 deg from t=10 s (asked for t=2, already past) for 17 s, "
                                       "ends at t=27 s")
    g = applied("fault prop jam value=5 duration=25")
    assert fault_reply(g, {}, cfg) == ("jam on prop value=5 1/s from t=10 s for 25 s, ends at t=35 s, "
                                       "cut short by the run's end at t=30 s")
    fi = FaultInjector(limits=LIMITS)
    h = fi.apply(parse_fault_words("fault imu bias field=gz value=0.01 duration=1".split()), 10.0)
    list(fi._active(10.0, "imu"))                                          # the injector's own log too
    assert fi.log == [(10.0, "on: bias on imu.gz value=0.01 rad/s from t=10 s for 1 s")]
    assert h.value == 0.01
