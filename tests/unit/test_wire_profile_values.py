"""A profile's bad values are refused when it is loaded (before any role starts),
in one line naming the file, the message, the field, the value and what was
expected; and the datagrams a controller gets wrong are counted and logged
under a reason that says what is wrong with them (real UDP sockets)."""
from __future__ import annotations

import logging
import shutil
import socket
import time
from pathlib import Path

import pytest

from protocols.wire import ProfileError, WireError, load_profile, xor8
from protocols.wire.profile import PROFILES_DIR
from services.controller_proxy.wire_io import Counters, Inbox, UdpEndpoint

ROOT = Path(__file__).resolve().parents[2]
PWM1 = 'sample = "delta_1", scale = 572.9577951308232, offset = 1500, min = 1000, max = 2000'


def _copy(tmp_path) -> Path:
    d = tmp_path / "lab"
    shutil.copytree(PROFILES_DIR / "pirajuba", d)
    return d


def _edit(d: Path, file: str, old: str, new: str) -> None:
    p = d / file
    text = p.read_text()
    assert text.count(old) >= 1, (file, old)
    p.write_text(text.replace(old, new, 1))


# (file, old text, new text, what the one line must say besides the file)
BAD = {
    # 1. sizes and counts
    "max_length -1": ("actuator_node.toml", "max_length = 64", "max_length = -1",
                      ["message 'act_cmd'", "max_length = -1", "expected a positive integer"]),
    "max_length 0": ("actuator_node.toml", "max_length = 64", "max_length = 0",
                     ["message 'act_cmd'", "max_length = 0", "expected a positive integer"]),
    "max_length float": ("actuator_node.toml", "max_length = 64", "max_length = 64.5",
                         ["message 'act_cmd'", "max_length = 64.5", "expected a positive integer"]),
    "max_length text": ("actuator_node.toml", "max_length = 64", 'max_length = "64"',
                        ["message 'act_cmd'", "max_length = '64'", "expected a positive integer"]),
    "max_length bool": ("actuator_node.toml", "max_length = 64", "max_length = true",
                        ["message 'act_cmd'", "max_length = True", "expected a positive integer"]),
    "max_length below the shortest": ("actuator_node.toml", "max_length = 64", "max_length = 12",
                                      ["message 'act_cmd'", "max_length = 12", "22 bytes",
                                       "expected an integer >= 22"]),
    "a width beyond max_length": ("actuator_node.toml", '{ name = "pwm1", format = "%d"',
                                  '{ name = "pwm1", format = "%999999999999d"',
                                  ["message 'act_cmd'", "max_length = 64", "expected an integer >="]),
    "binary max_length": ("imu.toml", 'kind = "binary"', 'kind = "binary"\nmax_length = -1',
                          ["message 'imu'", "max_length = -1", "22 bytes", "expected max_length = 22 or none"]),
    "sequence max inf": ("actuator_node.toml", "sequence = true, min = 0, max = 65535",
                         "sequence = true, min = 0, max = inf",
                         ["message 'act_cmd', field 'seq'", "max = inf", "expected a whole number >= 1"]),
    "sequence max 0": ("actuator_node.toml", "sequence = true, min = 0, max = 65535",
                       "sequence = true, min = 0, max = 0",
                       ["message 'act_cmd', field 'seq'", "max = 0", "expected a whole number >= 1"]),
    "sequence on a float": ("actuator_node.toml", '{ name = "seq",  format = "%u"', '{ name = "seq",  format = "%.1f"',
                            ["message 'act_cmd', field 'seq'", "sequence = true", "expected an integer format"]),
    "endpoint max_size below its messages": ("profile.toml", "max_size = 128", "max_size = 12",
                                             ["endpoint 'actuator_node'", "max_size = 12", "expected an integer 40..65535"]),
    "endpoint max_size beyond a datagram": ("profile.toml", "max_size = 128", "max_size = 1000000000000",
                                            ["endpoint 'actuator_node'", "max_size = 1000000000000",
                                             "positive integer up to 65535"]),
    # 2. numbers that are not finite, a zero scale
    "scale nan": ("actuator_node.toml", PWM1, PWM1.replace("scale = 572.9577951308232", "scale = nan"),
                  ["message 'act_cmd', field 'pwm1'", "scale = nan", "not a finite number"]),
    "scale inf": ("actuator_node.toml", PWM1, PWM1.replace("scale = 572.9577951308232", "scale = inf"),
                  ["message 'act_cmd', field 'pwm1'", "scale = inf", "not a finite number"]),
    "scale zero": ("actuator_node.toml", PWM1, PWM1.replace("scale = 572.9577951308232", "scale = 0"),
                   ["message 'act_cmd', field 'pwm1'", "scale = 0", "expected a non-zero finite number"]),
    "scale subnormal": ("actuator_node.toml", PWM1, PWM1.replace("scale = 572.9577951308232", "scale = 1e-320"),
                        ["message 'act_cmd', field 'pwm1'", "scale = 1e-320", "expected a non-zero finite number"]),
    "offset nan": ("actuator_node.toml", PWM1, PWM1.replace("offset = 1500", "offset = nan"),
                   ["message 'act_cmd', field 'pwm1'", "offset = nan", "not a finite number"]),
    "offset -inf": ("actuator_node.toml", PWM1, PWM1.replace("offset = 1500", "offset = -inf"),
                    ["message 'act_cmd', field 'pwm1'", "offset = -inf", "not a finite number"]),
    "min nan": ("actuator_node.toml", PWM1, PWM1.replace("min = 1000", "min = nan"),
                ["message 'act_cmd', field 'pwm1'", "min = nan", "not a finite number (or -inf: no limit)"]),
    "min +inf": ("actuator_node.toml", PWM1, PWM1.replace("min = 1000", "min = inf"),
                 ["message 'act_cmd', field 'pwm1'", "min = inf", "not a finite number (or -inf: no limit)"]),
    "max nan": ("actuator_node.toml", PWM1, PWM1.replace("max = 2000", "max = nan"),
                ["message 'act_cmd', field 'pwm1'", "max = nan", "not a finite number (or inf: no limit)"]),
    "max -inf": ("actuator_node.toml", PWM1, PWM1.replace("max = 2000", "max = -inf"),
                 ["message 'act_cmd', field 'pwm1'", "max = -inf", "not a finite number (or inf: no limit)"]),
    "wrap zero": ("compass.toml", "wrap = 360", "wrap = 0",
                  ["message 'tcm2', field 'heading'", "wrap = 0", "expected a positive number"]),
    "wrap nan": ("compass.toml", "wrap = 360", "wrap = nan",
                 ["message 'tcm2', field 'heading'", "wrap = nan", "not a finite number"]),
    "mix coefficient nan": ("actuator_node.toml", "delta_1 = [1.0, 0.0, 1.0]", "delta_1 = [nan, 0.0, 1.0]",
                            ["message 'act_cmd'", "mix row 'delta_1' = nan", "not a finite number"]),
    "const nan": ("gps.toml", '{ name = "geoid", const = "0.0" }', '{ name = "geoid", const = nan }',
                  ["message 'gpgga', field 'geoid'", "const = nan", "not a finite number"]),
    "const beyond its type": ("imu.toml", '{ name = "id",    type = "u8", const = 1 }',
                              '{ name = "id",    type = "u8", const = 300 }',
                              ["message 'imu', field 'id'", "const = 300", "expected an integer 0..255 (u8)"]),
    "const a fraction of an integer type": ("imu.toml", '{ name = "id",    type = "u8", const = 1 }',
                                            '{ name = "id",    type = "u8", const = 1.5 }',
                                            ["message 'imu', field 'id'", "const = 1.5",
                                             "expected an integer 0..255 (u8)"]),
    "enum value inf": ("gps.toml", "values = { A = 1, V = 0 }", "values = { A = inf, V = 0 }",
                       ["message 'gprmc', field 'status'", "enum value 'A' = inf", "not a finite number"]),
    "context nan": ("profile.toml", "temperature = 20.0", "temperature = nan",
                    ["context.temperature = nan", "expected a finite number"]),
    "context text": ("profile.toml", "temperature = 20.0", 'temperature = "warm"',
                     ["context.temperature = 'warm'", "expected a number"]),
    "rate_hz inf": ("profile.toml", "rate_hz = 50.0", "rate_hz = inf",
                    ["endpoint 'analog_node'", "rate_hz = inf", "not a non-negative finite number"]),
    "max_rate nan": ("profile.toml", "max_rate = 5000.0", "max_rate = nan",
                     ["endpoint 'actuator_node'", "max_rate = nan", "not a non-negative finite number"]),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_value_is_refused_at_load_in_one_line(tmp_path, case):
    file, old, new, want = BAD[case]
    d = _copy(tmp_path)
    _edit(d, file, old, new)
    with pytest.raises(ProfileError) as ei:
        load_profile(str(d))
    text = str(ei.value)
    assert "\n" not in text, text
    assert text.startswith(f"{d / file}: "), text            # the file, in full
    for w in want:
        assert w in text, (w, text)


def test_an_open_limit_and_a_huge_f32_limit_still_load(tmp_path):
    """-inf / inf stand for no limit (documented); a limit beyond the largest single loads
    (before: OverflowError out of struct.pack, a traceback)."""
    d = _copy(tmp_path)
    _edit(d, "actuator_node.toml", PWM1, PWM1.replace("min = 1000", "min = -inf").replace("max = 2000", "max = inf"))
    _edit(d, "platform.toml", 'min = -0.5, max = 0.5', 'min = -1e39, max = 1e39')
    _edit(d, "imu.toml", '{ name = "ax"', '{ min = -1e39, max = 1e39, name = "ax"')
    p = load_profile(str(d))
    f = p.messages["act_cmd"].by_name["pwm1"]
    assert f.min == float("-inf") and f.max == float("inf")
    assert p.messages["imu"].by_name["ax"].max == 32767          # i16's own limit
    sp = load_profile(str(d), file="platform.toml").messages["setpoint"]
    assert sp.by_name["heave"].max == 1e39
    data = sp.encode({"seq": 1, "roll": 0.0, "pitch": 0.0, "yaw": 0.0, "heave": 3.0e38, "t": 0.5})
    assert sp.decode(data)["heave"] == pytest.approx(3.0e38, rel=1e-6)


def test_max_length_minus_one_no_longer_refuses_every_act_cmd_at_run_time(tmp_path):
    """Before, it loaded and every act_cmd the controller sent was 'oversized'."""
    d = _copy(tmp_path)
    _edit(d, "actuator_node.toml", "max_length = 64", "max_length = -1")
    with pytest.raises(ProfileError, match=r"max_length = -1: expected a positive integer"):
        load_profile(str(d))
    p = load_profile("pirajuba")            # the shipped one: the shortest act_cmd fits its max_length
    m = p.messages["act_cmd"]
    data = m.encode({"seq": 0, "pwm1": 1000, "pwm2": 1000, "pwm3": 1000, "pwm4": 1000, "rpm": 0})
    assert len(data) <= m.max_length and p.decode("actuator_node", data)[0] is m


@pytest.mark.parametrize("file", ["actuator_node.toml", "profile.toml"])
def test_a_binary_file_is_named_and_said_not_to_be_utf8_toml(tmp_path, file):
    d = _copy(tmp_path)
    (d / file).write_bytes(b"\xd1\x8f\x00\xff\xfe" * 20)
    with pytest.raises(ProfileError) as ei:
        load_profile(str(d))
    assert str(ei.value).startswith(f"{d / file}: not a UTF-8 TOML text ("), ei.value


def test_hil_up_s_check_refuses_the_profile_before_any_role_starts_in_one_line(tmp_path):
    """What `hil up` prints for a deploy file whose profile has a bad value: one line naming
    the deploy file, the profile file, the message, the field and the value (before: the
    profile loaded; for a binary file, "'utf-8' codec can't decode byte 0xd1" and no file)."""
    from services.base.cli import check_controller_proxy
    from services.base.deploy import load_deploy

    d = _copy(tmp_path)
    cfg = (ROOT / "deploy/local.toml").read_text()
    assert cfg.count('profile = "pirajuba"') == 1
    (tmp_path / "c.toml").write_text(cfg.replace('profile = "pirajuba"', f'profile = "{d}"'))
    assert check_controller_proxy(load_deploy(tmp_path / "c.toml")) is None     # the copy as shipped is fine
    _edit(d, "actuator_node.toml", PWM1, PWM1.replace("scale = 572.9577951308232", "scale = nan"))
    line = check_controller_proxy(load_deploy(tmp_path / "c.toml"))
    assert line == (f"{tmp_path / 'c.toml'}: controller_proxy.wire: {d / 'actuator_node.toml'}: message 'act_cmd', "
                    "field 'pwm1': scale = nan is not a finite number"), line
    (d / "actuator_node.toml").write_bytes(b"\xd1\x00\xff")
    line = check_controller_proxy(load_deploy(tmp_path / "c.toml"))
    assert line == (f"{tmp_path / 'c.toml'}: controller_proxy.wire: {d / 'actuator_node.toml'}: not a UTF-8 "
                    "TOML text (invalid continuation byte at byte 0)"), line


# -- 4. the words of a refusal ---------------------------------------------------
PROF = load_profile("pirajuba")


def _act(body: bytes) -> bytes:
    return b"#" + body + b"*" + f"{xor8(body):02X}".encode() + b"\r\n"


GOOD = _act(b"ACT,7,1557,1529,1557,1529,+720")


@pytest.mark.parametrize("data,kind,words", [
    (_act(b"ACT,5,1557,1529,1557,1529,+720,9"), "field_count", "7 fields, expected 6 (1 too many)"),
    (_act(b"ACT,5,1557,1529,1557,1529"), "field_count", "5 fields, expected 6 (1 too few)"),
    (b"", "empty", "a datagram of 0 bytes"),
    (b"#AC", "truncated", "3 bytes: only the start of message 'act_cmd'"),
    (_act(b"ACT,5," + b"1" * 70), "oversized", "bytes, at most 64"),
])
def test_a_refused_datagram_is_counted_and_logged_under_its_reason(caplog, data, kind, words):
    """Over real UDP sockets, through the proxy's inbox. Before: a field too many was
    'oversized', a field too few 'truncated' (in a whole message, end marker and checksum
    in place), an empty datagram 'truncated: 0 bytes: only the start of message 'act_cmd''."""
    c = Counters()
    ep = UdpEndpoint(("127.0.0.1", 0), allow=["127.0.0.1"], max_size=128, max_rate=0, name="actuator_node",
                     counters=c)
    inbox = Inbox(PROF, "actuator_node", ep)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with caplog.at_level(logging.WARNING, logger="hil.wire"):
            tx.sendto(data, ep.address)
            tx.sendto(GOOD, ep.address)
            got = []
            t0 = time.monotonic()
            while not got and time.monotonic() - t0 < 2.0:
                got += inbox.poll()
                time.sleep(0.002)
        assert len(got) == 1 and got[0].values["seq"] == 7          # the good one after it is served
        assert dict(c) == {kind: 1, "accepted": 1}, dict(c)
        assert c.rejected == 1
        assert f"actuator_node: rejected ({kind}): {kind}: " in caplog.text and words in caplog.text, caplog.text
        if kind == "empty":
            assert "only the start" not in caplog.text
    finally:
        ep.close()
        tx.close()


def test_field_count_names_the_field_a_prefixed_message_lacks():
    m = PROF.messages["tcm2"]
    body = b"C100.0P1.0R2.0"
    with pytest.raises(WireError) as ei:
        m.decode(b"$" + body + b"*" + f"{xor8(body):02X}".encode() + b"\r\n")
    assert ei.value.kind == "field_count" and ei.value.field == "temp"
    assert "no field 'temp' (prefix 'T') after field 'roll'" in str(ei.value)


def test_every_family_says_an_empty_datagram_is_empty():
    for name in ("act_cmd", "imu"):
        with pytest.raises(WireError) as ei:
            PROF.messages[name].decode(b"")
        assert ei.value.kind == "empty" and "0 bytes" in str(ei.value)



def test_a_whole_number_const_written_as_a_float_loads_as_the_integer(tmp_path):
    """const = 1.0 on a u8 (the leading constant that identifies the message) is the
    integer 1: before, struct refused it at load in its own words."""
    d = _copy(tmp_path)
    _edit(d, "imu.toml", '{ name = "id",    type = "u8", const = 1 }', '{ name = "id",    type = "u8", const = 1.0 }')
    f = load_profile(str(d)).messages["imu"].by_name["id"]
    assert f.const == 1 and type(f.const) is int
