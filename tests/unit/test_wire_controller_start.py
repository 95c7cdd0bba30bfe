"""The stand-in controller does not run its law on inputs it has not received yet.

Before the first compass sample its heading estimate is 0 (north): a run that starts
heading south with a set-point of 180 deg would begin with a hard-over the wrong way.
Real UDP sockets on 127.0.0.1 play the testbench's side of the pirajuba profile."""
import math
import socket
import time

import pytest

from protocols.topics import REGISTRY
from protocols.wire import load_profile
from services.controller_proxy.wire_controller import NEUTRAL, WireController
from services.runtime.probe import blank

PROFILE = load_profile("pirajuba")
_SEQ: dict = {}


@pytest.fixture
def bench():
    socks = {}
    for name in PROFILE.endpoints:
        s = socks[name] = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.settimeout(5.0)
    wc = WireController(PROFILE, {n: {"udp": list(s.getsockname())} for n, s in socks.items()})
    _SEQ.clear()
    yield wc, socks
    wc.close()
    for s in socks.values():
        s.close()


def _send(wc, socks, endpoint, message, **fields):
    m = PROFILE.messages[message]
    sample = {}
    for tp in m.topics:
        sample.update(blank(REGISTRY[tp]))
    sample.update(fields)
    seq = _SEQ[endpoint] = _SEQ.get(endpoint, -1) + 1     # each endpoint counts its datagrams
    ctx = {"seq": seq, "temperature": 20.0, "k": seq}
    socks[endpoint].sendto(m.encode(m.from_sample(sample, ctx)), tuple(wc.addresses()[endpoint]["udp"]))


def _cycle(wc, socks) -> dict:
    """One control cycle (the actuator node's status is the tick): the command sent back."""
    _send(wc, socks, "actuator_node", "act_status")
    end = time.monotonic() + 5.0
    while not wc.service():
        assert time.monotonic() < end, "the controller did not answer the tick"
        time.sleep(0.001)
    data, _ = socks["actuator_node"].recvfrom(4096)
    m = PROFILE.messages["act_cmd"]
    return {k: v for k, v in m.to_sample(m.decode(data)).items() if k in NEUTRAL}


def test_the_law_waits_for_every_sensor_it_reads(bench):
    wc, socks = bench
    assert wc.needed == {"simulator/sensors/compass", "simulator/sensors/imu", "simulator/sensors/depth"}
    # the operator asks for 180 deg at 2 m; the vehicle heads 170 deg (true), which the
    # controller does not know yet
    _send(wc, socks, "base_link", "cmd", mode="auto", heading=math.pi, depth=2.0, speed=1.0)
    assert _cycle(wc, socks) == NEUTRAL
    magnetic = math.radians(170.0) - wc.est.declination
    _send(wc, socks, "compass", "tcm2", heading=magnetic)
    _send(wc, socks, "imu", "imu")
    assert _cycle(wc, socks) == NEUTRAL          # no depth yet
    _send(wc, socks, "analog_node", "ana", depth=2.0)
    running = _cycle(wc, socks)
    assert running["prop_rps"] > 0               # the law runs
    assert running["delta_r"] != 0.0
    assert abs(math.degrees(wc.est.s["psi"]) - 170.0) < 0.5
