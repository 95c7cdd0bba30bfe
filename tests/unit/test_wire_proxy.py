"""WireProxy on real loopback sockets, the controller's side played by this test."""
from __future__ import annotations

import math
import time

import pytest

from protocols.wire import load_profile
from services.controller_proxy.wire_io import Inbox, UdpEndpoint
from services.controller_proxy.wire_proxy import WireProxy, wire_config

ACT = dict(delta_1=0.01, delta_2=0.02, delta_3=0.03, delta_4=0.04, delta_r=0.0, delta_e=0.0, delta_a=0.0,
           prop_rps=10.0, cmd_delta_r=0.0, cmd_delta_e=0.0, cmd_delta_a=0.0, cmd_prop_rps=0.0,
           motor_power=0.0, failsafe=False)


@pytest.fixture
def rig():
    prof = load_profile("pirajuba")
    for e in prof.endpoints.values():
        e.local = ("127.0.0.1", 0)
    px = WireProxy(prof)
    main_unit = {}
    try:
        for name, tr in px.transports.items():
            ep = UdpEndpoint(("127.0.0.1", 0), tr.address, name=name + "-mu")
            px.set_remote(name, ep.address)
            main_unit[name] = (ep, Inbox(prof, name, ep, "send"))
        yield px, main_unit, prof
    finally:
        px.close()
        for ep, _ in main_unit.values():
            ep.close()


def _got(main_unit, name, settle=0.02):
    time.sleep(settle)
    return main_unit[name][1].poll()


def test_sensor_rates_follow_simulation_time(rig):
    px, mu, prof = rig
    gps = dict(fix=True, lat=-0.41, lon=-0.81, alt=0.0, north=0.0, east=0.0, sog=1.0, cog=0.0, sats=7, hdop=1.0)
    for k in range(300):                 # 3 s of simulation at 100 Hz, sent as fast as we can
        px.on_sample("simulator/sensors/gps", dict(gps, t=k * 0.01, seq=k))
        px.on_sample("simulator/sensors/compass", dict(heading=0.1, pitch=0.0, roll=0.0, valid=True,
                                                       t=k * 0.01, seq=k))
    g = _got(mu, "gps")
    c = _got(mu, "compass")
    assert [a.message.name for a in g] == ["gpgga", "gprmc", "gpvtg"] * 3     # 1 Hz
    assert len(c) == 30                                                        # 10 Hz
    # NMEA time follows the simulation time from the profile's epoch (12:00:00Z)
    assert [round(a.values["time"] - 43200.0, 2) for a in g[::3]] == [0.0, 1.0, 2.0]
    assert all(a.sample["heading"] == pytest.approx(0.1, abs=1e-3) for a in c)


def test_analog_node_waits_for_both_of_its_topics(rig):
    px, mu, _ = rig
    an = dict(i_fin_1=0.5, i_fin_2=0.5, i_fin_3=0.5, i_fin_4=0.5, i_motor=3.0, leak=True, t=0.0, seq=0)
    assert px.on_sample("simulator/sensors/analog", an) == 0      # no depth yet
    px.on_sample("simulator/sensors/depth", dict(depth=3.0, pressure=131000.0, valid=True, t=0.0, seq=0))
    assert px.on_sample("simulator/sensors/analog", dict(an, t=0.1)) == 1
    (a,) = _got(mu, "analog_node")
    assert a.sample["leak"] is True and a.sample["depth"] == pytest.approx(3.0, abs=0.031)
    assert a.sample["i_motor"] == pytest.approx(3.0, abs=1 / 204.75)


def test_operator_commands_go_out_at_their_simulation_time(rig):
    px, mu, _ = rig
    base = dict(seq=0, heading=0.0, depth=0.0, speed=0.0, delta_r=0.0, delta_e=0.0, prop_rps=0.0)
    px.on_command(dict(base, t=0.5, mode="auto", heading=math.radians(45), depth=3.0, speed=1.2))
    px.on_command(dict(base, t=0.0, mode="idle"))
    px.on_sample("simulator/actuators", dict(ACT, t=0.0, seq=0, k=0))
    sent = []
    for k in range(100):
        px.step(k, k * 0.01)
        for a in _got(mu, "base_link", 0.0005):
            sent.append((k, a.sample["mode"]))
    time.sleep(0.02)
    sent += [(None, a.sample["mode"]) for a in mu["base_link"][1].poll()]
    assert [m for _, m in sent] == ["idle", "auto"]
    assert sent[1][0] in (50, 51, None)
    ticks = _got(mu, "actuator_node")
    assert len(ticks) == 100 and ticks[0].message.name == "act_status"
    assert ticks[0].sample["prop_rps"] == pytest.approx(10.0)


def test_actuator_answers_are_stamped_with_the_latest_step(rig):
    px, mu, prof = rig
    ep, _ = mu["actuator_node"]
    m = prof.messages["act_cmd"]
    px.on_sample("simulator/actuators", dict(ACT, t=0.0, seq=0, k=0))
    px.step(41, 0.41)
    ep.send(m.encode(m.from_sample(dict(delta_r=0.1, delta_e=0.0, delta_a=0.0, prop_rps=5.0), {"seq": 0})))
    (c,) = px.wait(1.0)
    assert c["k"] == 41 and c["source"] == "wire" and c["delta_r"] == pytest.approx(0.1, abs=2e-3)
    assert set(c) == {"k", "source", "delta_r", "delta_e", "delta_a", "prop_rps"}


def test_wire_config_is_checked():
    assert wire_config({"wire": {"controller": "external"}}, "x.toml")["controller"] == "external"
    with pytest.raises(ValueError, match="controller"):
        wire_config({"wire": {"controller": "robot"}}, "x.toml")
    with pytest.raises(ValueError, match="profil"):
        wire_config({"wire": {"profil": "x"}}, "x.toml")
    # sources: a sensor the platform does not carry (the simulated one was dropped, none came
    # instead) and a misspelt one (ignored) are named
    assert wire_config({"wire": {"sources": {"imu": "platform", "gps": "simulator"}}}, "x.toml")
    with pytest.raises(ValueError, match=r"sources\.gps = 'platform': the platform has no gps; "
                                         r"its real sensors are compass, imu"):
        wire_config({"wire": {"sources": {"gps": "platform"}}}, "x.toml")
    with pytest.raises(ValueError, match=r"sources\.imuu: unknown sensor; expected one of analog, compass"):
        wire_config({"wire": {"sources": {"imuu": "simulator"}}}, "x.toml")
    # the types of the other keys (a list for a message name left the commands unsent, unsaid)
    for bad, key in (({"command_message": ["cmd"]}, "command_message"), ({"tick_message": 5}, "tick_message"),
                     ({"pty_links": "yes"}, "pty_links"), ({"profile": 3}, "profile"), ({"endpoints": "lab"}, "endpoints"),
                     ({"endpoints": {"gps": "127.0.0.1:1"}}, "endpoints")):
        with pytest.raises(ValueError, match=rf"controller_proxy\.wire\.{key} = "):
            wire_config({"wire": bad}, "x.toml")
    from protocols.wire import load_profile
    from services.controller_proxy.wire_proxy import check_messages
    check_messages(load_profile("pirajuba"), {}, "x.toml")
    with pytest.raises(ValueError, match=r"command_message = 'nosuch': no endpoint of profile 'pirajuba' sends it"):
        check_messages(load_profile("pirajuba"), {"command_message": "nosuch"}, "x.toml")


# -- operator commands the base link cannot carry --------------------------------
CMD = dict(seq=0, mode="auto", heading=math.radians(45), depth=3.0, speed=1.2, delta_r=0.0, delta_e=0.0,
           prop_rps=0.0)


def _sent_cmds(px, mu, steps, t0=0.0):
    """Step the proxy ``steps`` times (10 ms of simulation each) and collect the
    base link messages the main unit received, as decoded samples."""
    out = []
    for i in range(steps):
        px.step(i, t0 + i * 0.01)
        out += [a.sample for a in _got(mu, "base_link", 0.0005)]
    out += [a.sample for a in _got(mu, "base_link")]
    return out


@pytest.mark.parametrize("bad,field,text", [
    (dict(mode="warp"), "mode", "'warp' is none of ['auto', 'idle', 'manual']"),
    (dict(depth=math.nan), "depth", "not finite"),
    (dict(heading=math.inf), "heading", "not finite"),
    (dict(speed="fast"), "speed", "'fast' is text"),
])
def test_a_command_the_base_link_cannot_carry_is_refused_and_the_active_one_stays(rig, caplog, bad, field, text):
    px, mu, _ = rig
    assert px.on_command(dict(CMD, t=0.0)) is True
    px.on_sample("simulator/actuators", dict(ACT, t=0.0, seq=0, k=0))
    first = _sent_cmds(px, mu, 5)
    assert [c["mode"] for c in first] == ["auto"]
    with caplog.at_level("WARNING", logger="hil.wire"):
        ok = px.on_command(dict(CMD, t=0.1, **bad), key="hil/pirajuba/base/command")
    assert ok is False
    assert px.counters["command"] == 1 and px.counters.rejected == 1
    msg = " ".join(r.getMessage() for r in caplog.records)
    # the line names the key, the message, the field, the value and what is allowed
    assert "hil/pirajuba/base/command" in msg and f"field {field!r}" in msg and text in msg, msg
    assert px.pending_cmds == []                    # never queued, never made active
    # 2.5 s of simulation later: the valid command was repeated every second, nothing failed
    later = _sent_cmds(px, mu, 250, t0=0.05)
    assert [c["mode"] for c in later] == ["auto", "auto"], later
    assert all(c["heading"] == pytest.approx(math.radians(45), abs=1e-3) and c["depth"] == pytest.approx(3.0)
               for c in later)
    assert "encode_error" not in px.counters, dict(px.counters)
    # a valid command still replaces it
    assert px.on_command(dict(CMD, t=2.7, mode="idle")) is True
    assert [c["mode"] for c in _sent_cmds(px, mu, 10, t0=2.7)] == ["idle"]


def test_the_wire_proxy_refuses_the_modes_the_bus_controller_refuses(rig):
    """Both transports take the same operator commands: the bus role's
    Setpoints.from_command and the wire proxy's check agree on modes and values."""
    from services.controller_proxy.reference import Setpoints

    px, _, _ = rig
    for over in (dict(mode=m) for m in ("idle", "auto", "manual", "warp", "AUTO", "", "hold")):
        c = dict(CMD, t=0.0, **over)
        try:
            Setpoints.from_command(c)
            bus_ok = True
        except ValueError:
            bus_ok = False
        assert (px.check_command(c) is None) is bus_ok, over
    for name in ("heading", "depth", "speed", "delta_r", "delta_e", "prop_rps"):
        for v in (math.nan, math.inf, -math.inf):
            c = dict(CMD, t=0.0, **{name: v})
            with pytest.raises(ValueError):
                Setpoints.from_command(c)
            assert px.check_command(c) is not None and repr(name) in px.check_command(c), (name, v)


def test_an_endpoint_that_cannot_bind_is_named_and_nothing_stays_open():
    """A local address in use (a second proxy on the same ports): OSError naming the
    endpoint and the address (it was an AttributeError from the clean-up)."""
    import socket

    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    try:
        prof = load_profile("pirajuba")
        names = list(prof.endpoints)
        for e in prof.endpoints.values():
            e.local = ("127.0.0.1", 0)
        last = names[-1]
        prof.endpoints[last].local = taken.getsockname()
        with pytest.raises(OSError) as ei:
            WireProxy(prof)
        assert f"endpoint {last!r}: cannot bind local 127.0.0.1:{taken.getsockname()[1]}" in str(ei.value)
        assert "Address already in use" in str(ei.value)
    finally:
        taken.close()


def test_a_new_run_is_paced_from_its_own_start(rig):
    """Simulation time going back (a simulator restarted against a proxy that stayed
    up, or a stale sample of the last run): the sensors go out from the new run's
    start, not once it has passed the last run's end."""
    px, mu, prof = rig
    compass = dict(heading=0.1, pitch=0.0, roll=0.0, valid=True)
    for k in range(5200, 5300):          # the last run: t = 52.00 .. 52.99 s
        px.on_sample("simulator/sensors/compass", dict(compass, t=k * 0.01, seq=k))
    px.step(5299, 52.99)
    assert len(_got(mu, "compass")) == 10
    px.step(0, 0.0)                      # the new run
    for k in range(100):
        px.on_sample("simulator/sensors/compass", dict(compass, t=k * 0.01, seq=k))
    assert len(_got(mu, "compass")) == 10                                      # 10 Hz again, from t = 0


def test_a_new_runs_first_step_is_ticked_with_its_own_samples(rig):
    """In the role's order (the clock's time checked, the step's samples routed, then
    the tick): the new run's step 0 goes out, built from its own actuator state."""
    px, mu, prof = rig
    px.on_samples([("simulator/actuators", dict(ACT, t=52.99, seq=5299, k=5299))])
    assert px.step(5299, 52.99)
    _got(mu, "actuator_node")
    assert px.new_run_at(0.0) and not px.new_run_at(0.0)
    px.on_samples([("simulator/actuators", dict(ACT, t=0.0, seq=0, k=0, prop_rps=3.0))])
    assert px.step(0, 0.0)                                      # the tick went out
    (a,) = [a for a in _got(mu, "actuator_node") if a.message.name == "act_status"]
    assert a.sample["prop_rps"] == pytest.approx(3.0, abs=0.02)   # this run's, not the last one's


def test_a_new_operator_session_drops_the_last_ones_commands(rig):
    px, mu, prof = rig
    base = dict(heading=0.0, depth=0.0, speed=0.0, delta_r=0.0, delta_e=0.0, prop_rps=0.0)
    assert px.on_command(dict(base, t=0.0, mode="manual", prop_rps=5.0))
    assert px.on_command(dict(base, t=30.0, mode="auto", depth=3.0, speed=1.0))
    px.step(0, 0.0)
    assert px.active_cmd["mode"] == "manual" and len(px.pending_cmds) == 1
    px.new_operator_session()
    assert px.active_cmd is None and px.pending_cmds == []


def test_datagrams_to_an_endpoint_that_only_sends_are_counted_not_ignored(rig):
    px, mu, prof = rig
    send_only = [n for n in px.transports if n not in px.inboxes]
    assert send_only, "the profile has endpoints that only send"
    for name in send_only:
        for _ in range(3):
            mu[name][0].sock.sendto(b"garbage", px.transports[name].address)
    time.sleep(0.05)
    px.poll()
    assert px.counters["send_only"] == 3 * len(send_only)


def test_a_controller_answering_a_cycle_many_times_is_said(caplog, monkeypatch):
    import logging

    from services.controller_proxy.wire_proxy import Chatter

    log_ = logging.getLogger("hil.test.chatter")
    c = Chatter(log_)
    with caplog.at_level(logging.WARNING, logger="hil.test.chatter"):
        for i in range(200):                # one answer a cycle, some of them a cycle late
            c.tick()
            if i % 7 != 3:
                c.answer()
            if i % 7 == 4:
                c.answer()                  # the late one, in the next cycle
        c.t0 -= Chatter.EVERY               # the window closes
        c.tick()
        assert caplog.records == []
        for _ in range(10):                 # 20 answers a cycle
            for _ in range(20):
                c.answer()
            c.tick()
        (r,) = caplog.records               # once, early (not a window later)
        assert "actuator commands for" in r.getMessage() and "control cycles" in r.getMessage()
