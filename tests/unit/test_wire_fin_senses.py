"""The actuator node's fin angles on the wire read back what was commanded: the
command's mix (act_cmd) and the feedback (act_status) use one sense per fin, and
both agree with the simulator's fins, each turned about its own shaft (the vehicle's
fin geometry). Before, fins 2 and 4 had the roll the other way in the mix and the
feedback sent the simulator's own-shaft angles raw: 10 deg of rudder read back
fin 3 at -10 deg, a roll read back as all four fins alike."""
import math

import numpy as np
import pytest

from protocols.wire import load_profile
from services.simulator.model import VehicleModel
from services.simulator.vehicle import load_vehicle

PROF = load_profile("pirajuba")
MODEL = VehicleModel(load_vehicle())
ACT, STA = PROF.messages["act_cmd"], PROF.messages["act_status"]


def _cmd_fins_deg(dr, de, da) -> np.ndarray:
    """The four fin angles (deg) a controller commands for (dr, de, da), as act_cmd carries them."""
    w = ACT.decode(ACT.encode(ACT.from_sample(dict(delta_r=dr, delta_e=de, delta_a=da, prop_rps=10.0),
                                                   {"seq": 1})))
    return np.array([(w[f"pwm{i}"] - 1500) / 10.0 for i in range(1, 5)])


def _status_fins_deg(fins_rad) -> np.ndarray:
    """The four fin angles (deg) the actuator node reports for the simulator's fins (own shafts)."""
    s = dict(delta_1=fins_rad[0], delta_2=fins_rad[1], delta_3=fins_rad[2], delta_4=fins_rad[3],
             prop_rps=10.0, failsafe=False)
    w = STA.decode(STA.encode(STA.from_sample(s, {"seq": 1})))
    return np.array([w[f"fin{i}"] for i in range(1, 5)])


@pytest.mark.parametrize("dr,de,da", [(10, 0, 0), (0, 10, 0), (0, 0, 5), (-7, 4, 3), (12.3, -8.8, -2.1)])
def test_the_feedback_reads_back_the_command(dr, de, da):
    cmd = _cmd_fins_deg(math.radians(dr), math.radians(de), math.radians(da))
    fins = MODEL.mix(math.radians(dr), math.radians(de), math.radians(da))     # the simulator's servos, settled
    assert np.allclose(_status_fins_deg(fins), cmd, atol=0.11), (cmd, _status_fins_deg(fins))


def test_the_docs_examples_in_both_directions():
    """10 deg of rudder is 1600,1500,1600,1500 (docs/wire-protocol.md) and reads back +10 on fins 1 and 3."""
    assert list(_cmd_fins_deg(math.radians(10), 0.0, 0.0)) == [10.0, 0.0, 10.0, 0.0]
    assert np.allclose(_status_fins_deg(MODEL.mix(math.radians(10), 0.0, 0.0)), [10, 0, 10, 0], atol=0.01)
    # a roll: fins 1 and 4 one way, 2 and 3 the other (on the simulator's shafts, all four alike)
    assert list(_cmd_fins_deg(0.0, 0.0, math.radians(5))) == [5.0, -5.0, -5.0, 5.0]
    assert np.allclose(MODEL.mix(0.0, 0.0, 1.0), [1.0, 1.0, 1.0, 1.0])


def test_a_command_decodes_to_what_the_simulator_turns_its_fins_to():
    """The proxy's least-squares decode of a command gives the (dr, de, da) whose own-shaft
    mix is the commanded fins, sign for sign."""
    x = (0.1, -0.05, 0.02)
    w = ACT.encode(ACT.from_sample(dict(delta_r=x[0], delta_e=x[1], delta_a=x[2], prop_rps=10.0), {"seq": 1}))
    got = ACT.to_sample(ACT.decode(w))
    assert np.allclose([got["delta_r"], got["delta_e"], got["delta_a"]], x, atol=2e-3)
