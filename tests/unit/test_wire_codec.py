"""The wire codec engine and the default Pirajuba profile: round trips
(hypothesis) for every message spec, independent NMEA parsing (pynmea2),
checksums against published check values, and every rejection kind."""
from __future__ import annotations

import math
import struct
import textwrap

import pynmea2
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocols.wire import WireError, ProfileError, load_profile, crc16_ccitt, xor8
from protocols.wire import checksums, codec, textfmt

PROF = load_profile("pirajuba")
PLAT = load_profile("pirajuba", file="platform.toml")
MESSAGES = sorted(PROF.messages)
ALL = [(PROF, n) for n in MESSAGES] + [(PLAT, n) for n in sorted(PLAT.messages)]
FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# -- strategies: wire values for a message, within each field's limits -------
def _field_strategy(f: codec.WireField):
    fmt = f.fmt
    lo = -1e6 if f.min is None else f.min
    hi = 1e6 if f.max is None else f.max
    if isinstance(fmt, textfmt.Enum):
        return st.sampled_from(sorted(fmt.to_tok, key=str))
    if isinstance(fmt, textfmt.NmeaTime):
        return st.floats(0, 86399.0)
    if isinstance(fmt, textfmt.NmeaDate):
        return st.integers(3653, 39000)   # 1980 .. 2076
    if isinstance(fmt, textfmt.NmeaAngle):
        return st.floats(-fmt.limit + 1e-3, fmt.limit - 1e-3)
    if f.integer:
        return st.integers(math.ceil(lo), math.floor(hi))
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def wire_values(msg):
    return st.fixed_dictionaries({f.name: _field_strategy(f) for f in msg.fields if f.const is None})


def _resolution(f: codec.WireField) -> float:
    """Largest round-trip error the field's text/binary format allows, wire units."""
    fmt = f.fmt
    if f.integer or isinstance(fmt, textfmt.Enum):
        return 0.0
    if isinstance(fmt, textfmt.NmeaAngle):
        return 0.5 * 10 ** -fmt.prec / 60.0 * 1.0001 + 1e-12
    if isinstance(fmt, textfmt.NmeaTime):
        return 0.5 * 10 ** -fmt.prec * 1.0001
    if isinstance(fmt, textfmt.Printf):
        m = textfmt._PRINTF.match(fmt.spec)
        prec = int(m.group(3)) if m.group(3) else 6
        return 0.5 * 10 ** -prec * 1.0001 + 1e-9
    if f.btype == "f32":
        return 1e-6
    return 0.0


@pytest.mark.parametrize("prof,name", ALL, ids=[f"{p.name}:{n}" for p, n in ALL])
def test_every_message_round_trips(prof, name):
    msg = prof.messages[name]

    @FAST
    @given(wire_values(msg))
    def run(values):
        data = msg.encode(values)
        back = msg.decode(data)
        assert set(back) == {f.name for f in msg.fields}
        for f in msg.fields:
            if f.const is not None:
                assert back[f.name] == f.const
                continue
            v, b = values[f.name], back[f.name]
            if isinstance(v, str):
                assert b == v
            else:
                assert abs(b - v) <= _resolution(f), (f.name, v, b)
        # the decoded values encode to the very same bytes
        assert msg.encode(back) == data
        # and the endpoint finds the message by its head
        ep = next(e for e in prof.endpoints.values() if name in e.send + e.receive)
        direction = "send" if name in ep.send else "receive"
        m2, back2 = prof.decode(ep.name, data, direction)
        assert m2 is msg and back2 == back

    run()


def test_actuator_command_mix_recovers_the_commands():
    msg = PROF.messages["act_cmd"]

    @FAST
    @given(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-0.3, 0.3), st.floats(-40, 40))
    def run(dr, de, da, n):
        s = dict(delta_r=dr, delta_e=de, delta_a=da, prop_rps=n)
        w = msg.from_sample(s, {"seq": 1})
        out = msg.to_sample(msg.decode(msg.encode(w)))
        us = 1.0 / 572.9577951308232     # one microsecond of pulse, rad
        # |fin| saturates at 500 us = 0.8727 rad; inside that the commands come back to 1 us
        if max(abs(dr) + abs(da), abs(de) + abs(da)) < 0.87:
            for k in ("delta_r", "delta_e", "delta_a"):
                assert abs(out[k] - s[k]) <= us, k
        assert abs(out["prop_rps"] - n) <= 0.5 / 60 + 1e-12
        assert set(out) == {"delta_r", "delta_e", "delta_a", "prop_rps"}

    run()


def test_pwm_scaling_matches_the_documented_servo_law():
    msg = PROF.messages["act_cmd"]
    w = msg.from_sample(dict(delta_r=math.radians(10), delta_e=0.0, delta_a=0.0, prop_rps=10.0), {"seq": 3})
    assert w["pwm1"] == 1600 and w["pwm3"] == 1600          # 10 deg * 10 us/deg
    assert w["pwm2"] == 1500 and w["pwm4"] == 1500
    assert w["rpm"] == 600
    assert msg.encode(w) == b"#ACT,3,1600,1500,1600,1500,+600*" + f"{xor8(b'ACT,3,1600,1500,1600,1500,+600'):02X}".encode() + b"\r\n"
    # beyond the servo's travel the pulse saturates, as the node would
    w = msg.from_sample(dict(delta_r=2.0, delta_e=-2.0, delta_a=0.0, prop_rps=99.0), {"seq": 3})
    assert (w["pwm1"], w["pwm2"], w["rpm"]) == (2000, 1000, 3000)


def test_an_operator_command_beyond_a_limit_is_refused_not_saturated():
    """saturate=False (the base link: an operator's command goes out as given or not
    at all): a value beyond a field's limits raises, naming the field, the sample
    field, the value on the wire and the limits; one on the limit, or that rounds
    into an integer field's range, goes out."""
    msg = PROF.messages["cmd"]
    ctx = dict(PROF.time_context(1.0), seq=0, temperature=20.0, k=0)
    base = dict(mode="manual", heading=0.0, depth=0.0, speed=0.0, delta_r=0.0, delta_e=0.0, prop_rps=0.0)
    assert msg.from_sample(dict(base, prop_rps=50.0), ctx, saturate=False)["rpm"] == 3000
    assert msg.from_sample(dict(base, prop_rps=50.008), ctx, saturate=False)["rpm"] == 3000   # 3000.48 rounds in
    assert msg.from_sample(dict(base, prop_rps=-60.0), ctx)["rpm"] == -3000                  # the default saturates
    with pytest.raises(WireError) as e:
        msg.from_sample(dict(base, prop_rps=-60.0), ctx, saturate=False)
    assert e.value.kind == "out_of_range"
    assert str(e.value) == ("out_of_range: message 'cmd', field 'rpm': sample field 'prop_rps' = -60.0 is -3600 "
                            "1/min on the wire, outside [-3000, 3000] 1/min")
    assert msg.from_sample(dict(base, delta_r=math.radians(60)), ctx, saturate=False)["rudder"] == pytest.approx(60)
    with pytest.raises(WireError, match=r"field 'rudder': sample field 'delta_r' = .* is 60.5 deg on the wire"):
        msg.from_sample(dict(base, delta_r=math.radians(60.5)), ctx, saturate=False)


@FAST
@given(lat=st.floats(-89.99, 89.99), lon=st.floats(-179.99, 179.99), t=st.floats(0, 3e5),
       sog=st.floats(0, 10), cog=st.floats(-7, 7), fix=st.booleans(), sats=st.integers(0, 24),
       hdop=st.floats(0.5, 20), alt=st.floats(-50, 500))
def test_gps_sentences_parse_with_pynmea2(lat, lon, t, sog, cog, fix, sats, hdop, alt):
    s = dict(fix=fix, lat=math.radians(lat), lon=math.radians(lon), alt=alt, north=0.0, east=0.0,
             sog=sog, cog=cog, sats=sats, hdop=hdop)
    ctx = dict(PROF.time_context(t), seq=0)
    tod = ctx["utc_tod"]
    for name in ("gpgga", "gprmc", "gpvtg"):
        m = PROF.messages[name]
        text = m.encode(m.from_sample(s, ctx)).decode()
        assert text.endswith("\r\n") and len(text) <= 82
        p = pynmea2.parse(text.strip(), check=True)      # raises on a bad checksum
        if name in ("gpgga", "gprmc"):
            assert abs(p.latitude - lat) < 1e-4 and abs(p.longitude - lon) < 1e-4
            got = p.timestamp.hour * 3600 + p.timestamp.minute * 60 + p.timestamp.second + p.timestamp.microsecond / 1e6
            assert abs(got - tod) < 0.006 or abs(abs(got - tod) - 86400) < 0.006
        if name == "gpgga":
            assert p.gps_qual == int(fix) and int(p.num_sats) == sats
            assert abs(float(p.horizontal_dil) - hdop) <= 0.051
        if name == "gprmc":
            assert p.status == ("A" if fix else "V")
            assert abs(p.spd_over_grnd - sog * 3600 / 1852) <= 0.006
            d = (math.degrees(cog) % 360 - p.true_course + 180) % 360 - 180
            assert abs(d) <= 0.051
        if name == "gpvtg":
            assert abs(float(p.spd_over_grnd_kmph) - 3.6 * sog) <= 0.006


def test_tcm2_sentence_is_the_pni_format():
    m = PROF.messages["tcm2"]
    w = m.from_sample(dict(heading=math.radians(-30), pitch=math.radians(2.5), roll=math.radians(-12.3)),
                      {"temperature": 21.5})
    data = m.encode(w)
    body = b"C330.0P2.5R-12.3T21.5"
    assert data == b"$" + body + b"*" + f"{xor8(body):02X}".encode() + b"\r\n"
    s = m.to_sample(m.decode(data))
    assert abs(s["heading"] - math.radians(330)) < 1e-9 and abs(s["roll"] - math.radians(-12.3)) < 1e-9


def test_imu_frame_layout_and_crc():
    m = PROF.messages["imu"]
    w = m.from_sample(dict(ax=0.0, ay=0.0, az=-9.80665, gx=0.0, gy=0.0, gz=math.radians(1.0), valid=True),
                      {"seq": 258, "temperature": 20.0})
    data = m.encode(w)
    assert len(data) == 22 and data[:3] == b"\xa5\x5a\x01"
    assert data[3:5] == (258).to_bytes(2, "little")
    assert int.from_bytes(data[9:11], "little", signed=True) == -1000     # -1 g in mg
    assert int.from_bytes(data[15:17], "little", signed=True) == 100      # 1 deg/s in 0.01 deg/s
    assert int.from_bytes(data[20:22], "little") == crc16_ccitt(data[2:20])


def test_published_check_values():
    assert checksums.crc16_ccitt(b"123456789") == 0x29B1
    assert checksums.crc16_xmodem(b"123456789") == 0x31C3
    # a sentence from the NMEA 0183 literature, checksum 47
    assert xor8(b"GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,") == 0x47


# -- rejections -----------------------------------------------------------------
def _good(name):
    m = PROF.messages[name]
    ctx = dict(PROF.time_context(10.0), seq=5, temperature=20.0)
    samples = {
        "act_cmd": dict(delta_r=0.1, delta_e=0.05, delta_a=0.0, prop_rps=12.0),
        "tcm2": dict(heading=1.0, pitch=0.1, roll=0.0),
        "imu": dict(ax=0.1, ay=0.2, az=-9.8, gx=0.0, gy=0.1, gz=0.2, valid=True),
    }
    return m, m.encode(m.from_sample(samples[name], ctx))


def _resum(body: bytes) -> bytes:
    return b"#" + body + b"*" + f"{xor8(body):02X}".encode() + b"\r\n"


@pytest.mark.parametrize("data,kind,field", [
    (b"#ACT,5,1557,1529,1557,1529", "truncated", None),                          # cut before the end
    (_resum(b"ACT,5,1557,1529,1557"), "field_count", None),                     # fields missing
    (_resum(b"ACT,5,1557,1529,1557,1529,+720,9"), "field_count", None),         # a field too many
    (b"#ACT,5,1557,1529,1557,1529,+720*00\r\n", "checksum", None),
    (b"#ACT,5,1557,1529,1557,1529,+720\r\n", "checksum", None),                 # checksum missing
    (_resum(b"ACX,5,1557,1529,1557,1529,+720"), "unknown_message", None),
    (_resum(b"ACT,5,15x7,1529,1557,1529,+720"), "non_numeric", "pwm1"),
    (_resum(b"ACT,5,nan,1529,1557,1529,+720"), "non_numeric", "pwm1"),
    (_resum(b"ACT,5,1557,2500,1557,1529,+720"), "out_of_range", "pwm2"),
    (_resum(b"ACT,70000,1557,1529,1557,1529,+720"), "out_of_range", "seq"),
    (_resum(b"ACT,5,1557,1529,1557,1529,+720") + b"#ACT", "oversized", None),
    (b"#ACT,5,1557,\xff529,1557,1529,+720*00\r\n", "encoding", None),
    (b"#ACT," + b"1" * 200 + b"\r\n", "oversized", None),
])
def test_actuator_command_rejections(data, kind, field):
    with pytest.raises(WireError) as ei:
        PROF.decode("actuator_node", data)
    assert ei.value.kind == kind, ei.value
    if field:
        assert ei.value.field == field and field in str(ei.value)


def test_binary_rejections_name_the_problem():
    m, data = _good("imu")
    cases = [
        (data[:-1], "truncated"), (data + b"\0", "oversized"),
        (data[:-1] + bytes([data[-1] ^ 1]), "checksum"),
        (b"\xa5\x5b" + data[2:], "unknown_message"),
    ]
    for bad, kind in cases:
        with pytest.raises(WireError) as ei:
            m.decode(bad)
        assert ei.value.kind == kind and "imu" in str(ei.value)


def test_tcm2_rejections():
    m, data = _good("tcm2")
    with pytest.raises(WireError) as ei:
        m.decode(data.replace(b"P", b"Q"))
    assert ei.value.kind in ("checksum",)
    body = b"C400.0P1.0R2.0T20.0"
    with pytest.raises(WireError) as ei:
        m.decode(b"$" + body + b"*" + f"{xor8(body):02X}".encode() + b"\r\n")
    assert ei.value.kind == "out_of_range" and ei.value.field == "heading"
    body = b"C100.0P1.0R2.0"
    with pytest.raises(WireError) as ei:
        m.decode(b"$" + body + b"*" + f"{xor8(body):02X}".encode() + b"\r\n")
    assert ei.value.kind == "field_count" and ei.value.field == "temp", ei.value


# -- fuzz: the decoders only ever raise WireError ---------------------------------
ALL_DIRECTIONS = [(e.name, d) for e in PROF.endpoints.values() for d in ("send", "receive")
                  if (e.send if d == "send" else e.receive)]


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(ALL_DIRECTIONS), st.binary(max_size=120))
def test_fuzz_random_bytes(where, data):
    ep, d = where
    try:
        PROF.decode(ep, data, d)
    except WireError:
        pass


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(["act_cmd", "tcm2", "imu"]), st.data())
def test_fuzz_single_byte_mutations_are_caught_or_harmless(name, data):
    m, good = _good(name)
    ref = m.decode(good)
    i = data.draw(st.integers(0, len(good) - 1))
    b = data.draw(st.integers(0, 255))
    bad = bytearray(good)
    bad[i] = b
    try:
        out = m.decode(bytes(bad))
    except WireError:
        return
    # accepted: only the message itself - decoding takes one spelling of each value
    # (no lower-case checksum digit, no padding, no leading zero)
    assert bytes(bad) == good and out == ref, (bytes(bad), out, ref)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(MESSAGES), st.text(alphabet="$#*,.-+0123456789ACDEGKMNPRSTVWX\r\n", max_size=90))
def test_fuzz_text_near_the_grammar(name, text):
    try:
        PROF.messages[name].decode(text.encode())
    except WireError:
        pass


# -- profiles as data ----------------------------------------------------------
def _write(tmp_path, text):
    (tmp_path / "profile.toml").write_text(textwrap.dedent(text))
    return tmp_path


def test_doubles_and_big_endian_binary_from_a_lab_profile(tmp_path):
    p = load_profile(_write(tmp_path, """
        name = "lab"
        [endpoints.sim]
        receive = ["raw", "frame"]
        [messages.raw]
        kind = "doubles"
        endian = "big"
        topic = "simulator/sensors/depth"
        fields = [{ name = "d", sample = "depth" }, { name = "p", sample = "pressure", scale = "pa2bar" }]
        [messages.frame]
        kind = "binary"
        endian = "big"
        sync = "7E"
        checksum = "sum16"
        fields = [{ name = "x", type = "f32" }, { name = "n", type = "u32" }, { name = "y", type = "f64", min = -1, max = 1 }]
    """))
    raw = p.messages["raw"]
    data = raw.encode(raw.from_sample({"depth": 12.5, "pressure": 2.2e5}))
    assert data == struct.pack(">dd", 12.5, 2.2)
    m, v = p.decode("sim", data)
    assert m is raw and raw.to_sample(v) == pytest.approx({"depth": 12.5, "pressure": 2.2e5})
    fr = p.messages["frame"]
    d2 = fr.encode({"x": 1.5, "n": 7, "y": -0.25})
    assert d2[0] == 0x7E and len(d2) == 1 + 16 + 2
    assert p.decode("sim", d2)[1] == {"x": 1.5, "n": 7, "y": -0.25}
    with pytest.raises(WireError) as ei:
        fr.encode({"x": 1.5, "n": 7, "y": 3.0})
    assert ei.value.kind == "out_of_range" and ei.value.field == "y"
    nan = b"\x7e" + struct.pack(">fId", float("nan"), 1, 0.0)
    nan += struct.pack(">H", sum(nan[1:]) & 0xFFFF)
    with pytest.raises(WireError) as ei:
        fr.decode(nan)
    assert ei.value.kind == "non_numeric" and ei.value.field == "x"


@pytest.mark.parametrize("snippet,needle", [
    ('[messages.a]\nkind = "morse"\nfields = [{name="x"}]', "kind"),
    ('[messages.a]\nkind = "ascii"\ntag = "A"\nfields = [{name="x", format="%q"}]', "'x'"),
    ('[messages.a]\nkind = "ascii"\ntag = "A"\nfields = [{name="x", sample="nope"}]\ntopic = "simulator/sensors/gps"', "nope"),
    ('[messages.a]\nkind = "ascii"\ntag = "A"\nfields = [{name="x", scale="furlongs"}]', "furlongs"),
    ('[messages.a]\nkind = "binary"\nsync = "ZZ"\nfields = [{name="x"}]', "sync"),
    ('[messages.a]\nkind = "ascii"\ntag = "A"\nfields = [{name="x", min=3, max=1}]', "min"),
    ('[endpoints.e]\nsend = ["ghost"]', "ghost"),
    ('[endpoints.e]\nlocal = "localhost"', "host:port"),
    ('name = [', "TOML"),
    ('[messages.a]\nkind = "ascii"\ntag = "A"\nfields = [{name="x", format="%.1f", max=0.05}]',
     "field 'x': max = 0.05 is not a value format '%.1f' writes; write it on the format's grid, e.g. max = 0.0"),
    ('[messages.a]\nkind = "ascii"\ntag = "A"\nfields = [{name="x", format="%+.2f", min=-359.999, max=inf}]',
     "min = -359.999 is not a value format '%+.2f' writes; write it on the format's grid, e.g. min = -359.99"),
])
def test_bad_profiles_are_refused_with_a_clear_message(tmp_path, snippet, needle):
    with pytest.raises(ProfileError) as ei:
        load_profile(_write(tmp_path, snippet))
    assert needle in str(ei.value)


def test_endpoint_overrides_point_at_a_real_controller():
    p = load_profile("pirajuba", overrides={"actuator_node": {"remote": "192.168.0.10:5000", "local": "0.0.0.0:5001",
                                                              "allow": ["192.168.0.10"]}})
    e = p.endpoints["actuator_node"]
    assert e.remote == ("192.168.0.10", 5000) and e.local == ("0.0.0.0", 5001) and e.allow == ["192.168.0.10"]
    assert e.receive == ["act_cmd"]      # the rest is kept
    with pytest.raises(ProfileError):
        load_profile("pirajuba", overrides={"nosuch": {}})


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(ALL), st.data())
def test_encoding_any_sample_only_raises_wire_error(where, data):
    """What the proxy sends is built from bus samples: whatever their values,
    building a message either works or raises WireError (never crashes)."""
    prof, name = where
    m = prof.messages[name]
    names = {f.sample for f in m.fields if f.sample and not f.sample.startswith("$")} | set(m.mix_in)
    names -= set(m.mix_out)
    val = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10 ** 30, 10 ** 30), st.booleans())
    sample = {n: data.draw(val) for n in sorted(names)}
    if name == "cmd":
        sample["mode"] = data.draw(st.sampled_from(["idle", "auto", "manual", "warp"]))
    ctx = {"seq": data.draw(st.integers(0, 10 ** 6)), "t": data.draw(st.floats(-1e12, 1e12)), "status": 0,
           "temperature": data.draw(st.floats(-1e3, 1e3)), "utc_tod": data.draw(st.floats(0, 86400)),
           "utc_days": data.draw(st.integers(-10 ** 7, 10 ** 7))}
    try:
        out = m.encode(m.from_sample(sample, ctx))
    except WireError:
        return
    m.decode(out)      # what it built is a valid message of its own kind


@pytest.mark.parametrize("spec", ["%x", "%#x", "%#X", "%+x", "%#08x", "%u", "%+u", "% u", "%d", "%+d", "%+05d",
                                  "%5d", "%-4d"])
@pytest.mark.parametrize("value", [0, 5, 31, 255, 65535])
def test_integer_formats_write_what_c_printf_writes(spec, value):
    """The other end runs C: the system's printf(1) (C's printf) is the reference for
    every integer format, '#' on zero and '+' on unsigned conversions included; and
    what it writes decodes."""
    import shutil
    import subprocess

    exe = shutil.which("printf")
    if exe is None:
        pytest.skip("no printf(1) on this machine")
    c = subprocess.run([exe, spec, str(value)], capture_output=True, text=True, check=True).stdout
    f = textfmt.make(spec)
    assert f.encode(value) == [c], (spec, value, c)
    assert f.decode([c], "m", "f") == value


@pytest.mark.parametrize("spec", ["%x", "%#x", "%#X", "%+x", "%d", "%+05d", "%.2e", "%+.3E", "%.3g", "%#.4g",
                                  "%+.1f", "%#.0f", "%08.3f"])
@settings(max_examples=150, deadline=None)
@given(x=st.one_of(st.floats(allow_nan=False, allow_infinity=False), st.sampled_from([1.7976931348623157e308,
                                                                                   -1.79e308, 0.0, -0.0])))
def test_what_a_format_writes_it_reads_back_as_written(spec, x):
    """Every printf format of a profile: what the encoder writes decodes (strictly) to
    a value the encoder writes the same way, or the encoder refuses the value (a
    float that would be written as beyond the largest number)."""
    f = textfmt.make(spec)
    if f.integer:
        x = min(max(x, 0.0 if f.unsigned else -2.0 ** 53), 2.0 ** 53)
    try:
        tokens = f.encode(x)
    except WireError as e:
        assert e.kind == "out_of_range" and abs(x) > 1e307, (spec, x, e)
        return
    v = f.decode(tokens, "m", "f")
    assert f.encode(v) == tokens, (spec, x, tokens, v)


@given(st.binary(max_size=300), st.sampled_from([0x0000, 0xFFFF, 0x1D0F]))
def test_the_c_crc_is_the_table_driven_crc(data, init):
    """binascii.crc_hqx stands for the table-driven CRC-16/CCITT; xor8 for the byte loop."""
    assert checksums.crc16_ccitt(data, init) == checksums._crc16_ccitt_table(data, init)
    x = 0
    for b in data:
        x ^= b
    assert xor8(data) == x


# -- strict decoding: what the format writes, and nothing else ---------------------
def _sealed(start: bytes, body: bytes, cs=None) -> bytes:
    return start + body + b"*" + (cs if cs is not None else f"{xor8(body):02X}".encode()) + b"\r\n"


GOOD_ACT = b"ACT,3,1600,1500,1600,1500,+600"


@pytest.mark.parametrize("body,field,token", [
    (b"ACT, 3 ,1600,1500,1600,1500,+600", "seq", "' 3 '"),          # spaces around a field
    (b"ACT,3 ,1600,1500,1600,1500,+600", "seq", "'3 '"),
    (b"ACT,3, 1600,1500,1600,1500,+600", "pwm1", "' 1600'"),
    (b"ACT,03,1600,1500,1600,1500,+600", "seq", "'03'"),            # leading zeros
    (b"ACT,3,01500,1500,1600,1500,+600", "pwm1", "'01500'"),
    (b"ACT,3,1600,1500,1600,1500,+0600", "rpm", "'+0600'"),
    (b"ACT,3,1600,1500,1600,1500,600", "rpm", "'600'"),             # %+d without its sign
    (b"ACT,3,1600,1500,1600,1500,-0", "rpm", "'-0'"),               # %+d writes +0
    (b"ACT,3,+1600,1500,1600,1500,+600", "pwm1", "'+1600'"),        # %d writes no '+'
    (b"ACT,+3,1600,1500,1600,1500,+600", "seq", "'+3'"),            # nor does %u
])
def test_a_field_not_written_as_its_format_writes_it_is_malformed(body, field, token):
    data = _sealed(b"#", body)
    with pytest.raises(WireError) as ei:
        PROF.decode("actuator_node", data, "receive")
    e = ei.value
    assert (e.kind, e.message, e.field) == ("malformed", "act_cmd", field), e
    # the error names the message, the field and the offending text
    assert "'act_cmd'" in str(e) and f"field {field!r}" in str(e) and token in str(e), str(e)
    # the fast path refuses it too (the generic code decides, with the same outcome)
    m = PROF.messages["act_cmd"]
    assert m._fast is not None and m._fast.decode(data) is None
    # and the encoder's own spelling of the same values is taken
    assert PROF.decode("actuator_node", _sealed(b"#", GOOD_ACT), "receive")[1]["rpm"] == 600


def test_the_checksum_is_two_upper_case_hex_digits():
    body = b"ACT,3,1600,1500,1600,1500,+598"
    cs = f"{xor8(body):02X}"
    assert cs != cs.lower()                      # the test needs hex letters in it
    m = PROF.messages["act_cmd"]
    assert PROF.decode("actuator_node", _sealed(b"#", body))[1]["rpm"] == 598
    for bad in (cs.lower(), cs[0] + cs[1].lower(), cs[0].lower() + cs[1]):
        if bad == cs:
            continue
        data = _sealed(b"#", body, bad.encode())
        with pytest.raises(WireError) as ei:
            PROF.decode("actuator_node", data)
        assert ei.value.kind == "checksum" and "act_cmd" in str(ei.value) and repr(bad) in str(ei.value)
        assert m._fast.decode(data) is None
    # the generic code (a message without the fast path) is as strict
    tcm = PROF.messages["tcm2"]
    assert tcm._fast is None
    body = b"C330.0P2.5R-12.3T21.5"
    cs = f"{xor8(body):02X}"
    assert tcm.decode(_sealed(b"$", body))["heading"] == 330.0
    if cs != cs.lower():
        with pytest.raises(WireError, match="upper-case"):
            tcm.decode(_sealed(b"$", body, cs.lower().encode()))


@pytest.mark.parametrize("name,good,bad,field", [
    ("act_status", b"STA,1,+1.50,-2.00,+0.00,-0.00,+600,0", b"STA,1,1.50,-2.00,+0.00,-0.00,+600,0", "fin1"),
    ("act_status", b"STA,1,+1.50,-2.00,+0.00,-0.00,+600,0", b"STA,1,+1.5,-2.00,+0.00,-0.00,+600,0", "fin1"),
    ("act_status", b"STA,1,+1.50,-2.00,+0.00,-0.00,+600,0", b"STA,1,+1.50,-2.000,+0.00,-0.00,+600,0", "fin2"),
    ("act_status", b"STA,1,+1.50,-2.00,+0.00,-0.00,+600,0", b"STA,1,+1.50,-2.00,+00.00,-0.00,+600,0", "fin3"),
    ("act_status", b"STA,1,+1.50,-2.00,+0.00,-0.00,+600,0", b"STA,1,+1.50,-2.00,+0.00,-2e0,+600,0", "fin4"),
    ("ana", b"ANA,7,475,164,164,164,164,410,0", b"ANA,7,475,164,164,164,164,410, 0", "leak"),
    ("cmd", b"CMD,2,1,45.00,3.00,1.20,+0.00,+0.00,+0", b"CMD,2,1,45.0,3.00,1.20,+0.00,+0.00,+0", "heading"),
    ("cmd", b"CMD,2,1,45.00,3.00,1.20,+0.00,+0.00,+0", b"CMD,2,01,45.00,3.00,1.20,+0.00,+0.00,+0", "mode"),
])
def test_every_ascii_field_is_strict(name, good, bad, field):
    m = PROF.messages[name]
    assert m.decode(_sealed(b"#", good))
    with pytest.raises(WireError) as ei:
        m.decode(_sealed(b"#", bad))
    assert ei.value.field == field and ei.value.kind in ("malformed", "out_of_range"), ei.value
    assert name in str(ei.value)


@pytest.mark.parametrize("name,good,bad,field", [
    ("tcm2", b"C330.0P2.5R-12.3T21.5", b"C330.00P2.5R-12.3T21.5", "heading"),
    ("tcm2", b"C330.0P2.5R-12.3T21.5", b"C330.0P 2.5R-12.3T21.5", "pitch"),
    ("gprmc", b"GPRMC,120000.00,A,2330.0000,S,04630.0000,W,1.94,0.0,010126,,,A",
     b"GPRMC,120000.0,A,2330.0000,S,04630.0000,W,1.94,0.0,010126,,,A", "time"),
    ("gprmc", b"GPRMC,120000.00,A,2330.0000,S,04630.0000,W,1.94,0.0,010126,,,A",
     b"GPRMC,120000.00,A,2330.000,S,04630.0000,W,1.94,0.0,010126,,,A", "lat"),
    ("gprmc", b"GPRMC,120000.00,A,2330.0000,S,04630.0000,W,1.94,0.0,010126,,,A",
     b"GPRMC,120000.00,A,2330.0000,S,4630.0000,W,1.94,0.0,010126,,,A", "lon"),
    ("gprmc", b"GPRMC,120000.00,A,2330.0000,S,04630.0000,W,1.94,0.0,010126,,,A",
     b"GPRMC,120000.00,A,0000.0000,S,04630.0000,W,1.94,0.0,010126,,,A", "lat"),
    ("gprmc", b"GPRMC,120000.00,A,2330.0000,S,04630.0000,W,1.94,0.0,010126,,,A",
     b"GPRMC,120000.00,A,2330.0000,S,04630.0000,W,1.94,0.0, 10126,,,A", "date"),
])
def test_the_nmea_and_compass_formats_are_strict(name, good, bad, field):
    m = PROF.messages[name]
    assert m.decode(_sealed(b"$", good))
    with pytest.raises(WireError) as ei:
        m.decode(_sealed(b"$", bad))
    assert ei.value.field == field and ei.value.kind in ("malformed", "non_numeric"), ei.value


def test_strict_rejections_are_counted_by_kind_at_the_inbox():
    from services.controller_proxy.wire_io import Counters, Inbox, RateLimitedLog

    class _Quiet:
        def warning(self, *a):
            pass
    c = Counters()
    ib = Inbox(PROF, "actuator_node", transport=None, direction="receive", counters=c,
               logger=RateLimitedLog(_Quiet()))
    body = b"ACT,3,1600,1500,1600,1500,+598"
    cs = f"{xor8(body):02X}".lower().encode()
    for data in (_sealed(b"#", b"ACT, 3 ,1600,1500,1600,1500,+600"), _sealed(b"#", b"ACT,4,01500,1500,1600,1500,+600"),
                 _sealed(b"#", b"ACT,5,1600,1500,1600,1500,600"), _sealed(b"#", body, cs)):
        assert ib.accept(data) is None
    assert (c.get("malformed"), c.get("checksum"), c.rejected) == (3, 1, 4), dict(c)
    assert "'rpm'" in ib.last_error or "checksum" in ib.last_error
    assert ib.accept(_sealed(b"#", b"ACT,6,1600,1500,1600,1500,+600")) is not None


@pytest.mark.parametrize("name", [n for n in MESSAGES if isinstance(PROF.messages[n], codec.AsciiMessage)])
def test_whatever_decodes_is_what_the_encoder_writes(name):
    """Strictness as a property: a mutated message with its checksum made right
    either is refused or is, byte for byte, the encoding of the values it decodes to."""
    msg = PROF.messages[name]

    @settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(wire_values(msg), st.data())
    def run(values, data):
        b = bytearray(msg.encode(values))
        for _ in range(data.draw(st.integers(1, 3))):
            i = data.draw(st.integers(len(msg.start), max(len(msg.start), len(b) - 6)))
            c = data.draw(st.sampled_from(list(b"0123456789+-. ,NSEWAV")))
            if data.draw(st.booleans()):
                b[i] = c
            else:
                b.insert(i, c)
        text = bytes(b)
        j = text.rfind(b"*")
        if j < len(msg.start):
            return
        body = text[len(msg.start):j]
        sealed = text[:len(msg.start)] + body + b"*" + f"{xor8(body):02X}".encode() + msg.end.encode()
        try:
            back = msg.decode(sealed)
        except WireError:
            return
        assert msg.encode(back) == sealed, (sealed, back)
    run()


def test_an_open_limit_of_a_float_field_loads(tmp_path):
    """max = inf (no upper limit) is not a value off the format's grid."""
    p = load_profile(_write(tmp_path, '[messages.a]\nkind = "ascii"\ntag = "A"\n'
                                      'fields = [{name="x", format="%.2f", min=-1.5, max=inf}]'))
    assert p.messages["a"].fields[0].max == math.inf
