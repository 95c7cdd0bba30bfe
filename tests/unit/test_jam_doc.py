"""The README says what the code does with a jam beyond the fins' stop: it is refused, naming
the stop (services/simulator/faults.py), not held to it."""
from __future__ import annotations

from pathlib import Path

import pytest

from services.simulator.faults import FaultError, parse_fault

README = (Path(__file__).resolve().parents[2] / "README.md").read_text()


def test_a_jam_beyond_the_stop_is_refused_and_the_readme_says_so():
    import math
    limits = {"fin": math.radians(30.0), "prop": 25.0}
    with pytest.raises(FaultError, match=r"beyond the fins' stop at 30 deg") as e:
        parse_fault({"target": "rudder", "kind": "jam", "angle_deg": 50.0}, "fault", t_now=0.0, limits=limits)
    assert "held to the fins' stop" not in README
    flat = " ".join(README.split())
    assert "a jam beyond the fins' stop or the motor's top speed is refused" in flat
    assert str(e.value).split(": ", 1)[1] in flat          # the refusal quoted as the code gives it
