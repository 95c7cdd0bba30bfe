"""Zenoh session options: validation, wiring helpers, example configs."""
import argparse
import json
from pathlib import Path

import pytest

from services.runtime import session as S
from services.runtime.session import Mesh, ZenohConfigError, ZenohOptions

ROOT = Path(__file__).resolve().parents[2]


def test_defaults_are_peer_loopback_without_multicast():
    cfg = S.build_config(ZenohOptions(listen=["tcp/127.0.0.1:17447"]))
    assert json.loads(cfg.get_json("mode")) == "peer"
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:17447"]
    assert json.loads(cfg.get_json("scouting/delay")) == 0
    # a realtime publisher's burst fits in the link's data queue (Zenoh's default is 2)
    assert json.loads(cfg.get_json("transport/link/tx/queue/size/data")) == S.TX_QUEUE_DATA >= 16


def test_well_known_ports():
    o = S.default_options("controller_proxy")
    assert o.listen == ["tcp/127.0.0.1:7448"]
    assert "tcp/127.0.0.1:7447" in o.connect and "tcp/127.0.0.1:7448" not in o.connect
    tool = S.default_options("echo-123")
    assert tool.listen == [S.TOOL_LISTEN_LOCAL] and len(tool.connect) == 6   # the other tools link to it


@pytest.mark.parametrize("d, words", [
    ({"listen": ["127.0.0.1:7447"]}, ["listen", "127.0.0.1:7447"]),
    ({"connect": ["foo/1.2.3.4:1"]}, ["unknown protocol", "foo"]),
    ({"mode": "master"}, ["mode", "master"]),
    ({"lease_ms": -1}, ["lease_ms"]),
    ({"lisen": []}, ["unknown option", "lisen"]),
    ({"listen": "tcp/127.0.0.1:1"}, ["lists"]),
    ({"connect": ["tcp/127.0.0.1"]}, ["'tcp/127.0.0.1'", "no port"]),
    ({"connect": ["tcp/127.0.0.1:99999"]}, ["port '99999' is not a number in 0..65535"]),
    ({"connect": ["tcp/localhost:27447x"]}, ["port '27447x'"]),
    ({"listen": ["udp/127.0.0.1"]}, ["no port"]),
])
def test_bad_options_name_what_is_wrong(d, words):
    with pytest.raises(ZenohConfigError) as ei:
        ZenohOptions.from_dict(d)
    for w in words:
        assert w in str(ei.value)


def test_good_endpoints_pass():
    o = ZenohOptions.from_dict({"listen": ["tcp/0.0.0.0:0", "tcp/[::1]:7447"],
                                "connect": ["tcp/lab-sim.local:7447", "udp/10.0.0.2:7447#iface=eth0",
                                            "tcp/localhost:7447?prio=6-7;rel=0", "udp/:7447"]})
    assert o.connect[1] == "udp/10.0.0.2:7447#iface=eth0"


def test_options_json_round_trip_and_bad_json():
    o = ZenohOptions(listen=["tcp/127.0.0.1:1234"], connect=["tcp/127.0.0.1:1235"], extra={"a": 1})
    assert ZenohOptions.from_json(o.to_json()) == o
    with pytest.raises(ZenohConfigError, match="not valid JSON"):
        ZenohOptions.from_json("{listen: ", where="--zenoh")


def test_env_var_override(monkeypatch):
    o = ZenohOptions(listen=["tcp/127.0.0.1:2345"])
    monkeypatch.setenv(S.ENV_OPTIONS, o.to_json())
    assert S.resolve_options(None, "simulator") == o
    monkeypatch.delenv(S.ENV_OPTIONS)
    monkeypatch.setenv(S.ENV_CONFIG, str(ROOT / "deploy/zenoh/local-peer.json5"))
    r = S.resolve_options(None, "simulator")
    assert r.config_file.endswith("local-peer.json5")
    monkeypatch.setenv(S.ENV_OPTIONS, "[1, 2]")
    with pytest.raises(ZenohConfigError, match=S.ENV_OPTIONS):
        S.resolve_options(None, "simulator")


def test_missing_config_file_is_named():
    with pytest.raises(ZenohConfigError, match="nowhere.json5"):
        S.options_from_spec("/nowhere.json5")


def test_bad_zenoh_key_in_extra_is_named():
    with pytest.raises(ZenohConfigError, match="no/such/key"):
        S.build_config(ZenohOptions(extra={"no/such/key": 1}))


@pytest.mark.parametrize("name", ["local-peer", "lab-peer", "tool-client"])
def test_example_configs_load(name):
    path = ROOT / "deploy/zenoh" / f"{name}.json5"
    cfg = S.build_config(ZenohOptions(config_file=str(path)))
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    # explicit endpoints override the file, the rest of the file stays
    cfg2 = S.build_config(ZenohOptions(config_file=str(path), listen=["tcp/127.0.0.1:1"]))
    assert json.loads(cfg2.get_json("listen/endpoints")) == ["tcp/127.0.0.1:1"]
    assert cfg2.get_json("mode") == cfg.get_json("mode")


def test_mesh_wires_each_member_to_the_earlier_ones():
    m = Mesh.local(["a", "b", "c"], ports=[1001, 1002, 1003])
    assert m.options("a").connect == []
    assert m.options("c").listen == ["tcp/127.0.0.1:1003"]
    assert m.options("c").connect == ["tcp/127.0.0.1:1001", "tcp/127.0.0.1:1002"]
    late = m.add("d")
    assert late.connect == [m.endpoint(x) for x in "abc"]
    assert json.loads(m.env("b")[S.ENV_OPTIONS])["listen"] == ["tcp/127.0.0.1:1002"]
    assert m.args("b")[0] == "--zenoh"
    with pytest.raises(ValueError):
        Mesh.local(["a", "a"])


def test_host_manifest_wiring():
    hosts = {"base": {"address": "10.0.0.1", "port": 7447, "roles": ["simulator", "controller_proxy"]},
             "plat": {"address": "10.0.0.2", "port": 7447, "roles": ["platform"]}}
    o = S.host_options(hosts, "controller_proxy")
    assert o.listen == ["tcp/0.0.0.0:7448"]
    assert sorted(o.connect) == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
    with pytest.raises(ZenohConfigError, match="interface"):
        S.host_options(hosts, "interface")
    with pytest.raises(ZenohConfigError, match=r"hosts.plat.port"):
        S.host_options({"plat": {"address": "x", "port": "7447", "roles": []}}, "x")


def test_cli_args():
    ap = argparse.ArgumentParser()
    S.add_zenoh_args(ap)
    o = S.options_from_args(ap.parse_args(["--listen", "tcp/127.0.0.1:5", "--connect", "tcp/127.0.0.1:6"]), "base")
    assert o.listen == ["tcp/127.0.0.1:5"] and o.connect == ["tcp/127.0.0.1:6"]
    with pytest.raises(ZenohConfigError, match="--connect"):
        S.options_from_args(ap.parse_args(["--connect", "localhost"]), "base")


def test_session_opens_without_waiting_for_absent_peers():
    import time
    port = S.free_port()
    t0 = time.perf_counter()
    s = S.open_session(ZenohOptions(listen=[f"tcp/127.0.0.1:{port}"], connect=[f"tcp/127.0.0.1:{S.free_port()}"]))
    try:
        assert time.perf_counter() - t0 < 2.0  # "did not hang" margin; typical: a few ms
    finally:
        s.close()


def test_port_in_use_is_a_clear_error():
    import socket
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        port = sock.getsockname()[1]
        with pytest.raises(ZenohConfigError, match=str(port)):
            S.open_session(ZenohOptions(listen=[f"tcp/127.0.0.1:{port}"]))


def test_a_visiting_tool_listens_on_its_address_towards_the_lab():
    """Not on every interface: on the address this machine reaches the lab's host from."""
    assert S.tool_listen_towards("127.0.0.1") == "tcp/127.0.0.1:0"
    assert S.tool_listen_towards(None) == S.TOOL_LISTEN_ANY
    o = S.host_options({"a": {"address": "127.0.0.1", "roles": ["simulator"]}}, "hil-record", visitor=True)
    assert o.listen == ["tcp/127.0.0.1:0"] and o.connect == ["tcp/127.0.0.1:7447"]


def test_lab_with_listen_or_connect_keeps_the_labs_roles(tmp_path):
    """--lab with --listen was silently the --listen alone: a hil fault connected to nothing."""
    import argparse

    lab = tmp_path / "lab.toml"
    lab.write_text('[hosts.a]\naddress = "127.0.0.2"\nport = 17700\nroles = ["simulator", "controller_proxy"]\n')
    a = argparse.Namespace(zenoh=None, listen=["tcp/127.0.0.8:0"], connect=None, lab=str(lab))
    o = S.options_from_args(a, "fault-1")
    assert o.listen == ["tcp/127.0.0.8:0"] and o.connect == ["tcp/127.0.0.2:17700", "tcp/127.0.0.2:17701"]
    a = argparse.Namespace(zenoh=None, listen=None, connect=["tcp/127.0.0.9:17800"], lab=str(lab))
    assert S.options_from_args(a, "fault-1").connect[-1] == "tcp/127.0.0.9:17800"
    a = argparse.Namespace(zenoh='{"connect": ["tcp/127.0.0.1:1"]}', listen=None, connect=None, lab=str(lab))
    with pytest.raises(S.ZenohConfigError, match="--lab and --zenoh"):
        S.options_from_args(a, "fault-1")
