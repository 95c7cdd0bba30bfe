"""The ASCII fast path (one regular expression, one printf format per message)
gives the generic codec's results and nothing else: whatever it accepts, the
generic code accepts with the same values or bytes; whatever it refuses goes
to the generic code, which raises the WireError that names the field."""
from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocols.wire import ProfileError, WireError, codec, load_profile

PROF = load_profile("pirajuba")
FASTMSGS = sorted(n for n, m in PROF.messages.items() if getattr(m, "_fast", None) is not None)
CFG = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _generic(m, fn, arg):
    fast, m._fast = m._fast, None
    try:
        return _outcome(fn, arg)
    finally:
        m._fast = fast


def _outcome(fn, arg):
    try:
        return ("ok", fn(arg))
    except WireError as e:
        return ("err", e.kind, str(e))


def test_the_hot_messages_take_the_fast_path():
    # the actuator node's and the analog node's messages are on every step of the HIL loop
    assert {"act_cmd", "act_status", "ana"} <= set(FASTMSGS)
    # NMEA positions, the compass's prefixed fields and enumerations keep the generic code
    assert not {"gpgga", "tcm2", "cmd"} & set(FASTMSGS)


def _ctx():
    return dict(PROF.time_context(12.5), seq=7, temperature=20.0, k=3, status=0)


_NUM = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10 ** 6, 10 ** 6),
                 st.booleans(), st.text(max_size=3), st.none())


def _draw_values(data, m) -> dict:
    """Wire values for ``m``: inside, at and beyond each field's limits, of any
    kind, sometimes with a field missing."""
    values = {}
    for f in m.fields:
        if f.const is not None:
            continue
        lo = -1e5 if f.min is None else f.min
        hi = 1e5 if f.max is None else f.max
        span = (hi - lo) or 1.0
        values[f.name] = data.draw(st.one_of(
            st.floats(lo - 0.1 * span, hi + 0.1 * span, allow_nan=False),
            st.integers(math.floor(lo) - 2, math.ceil(hi) + 2), _NUM), label=f.name)
    if data.draw(st.booleans()) and values:
        values.pop(data.draw(st.sampled_from(sorted(values))))
    return values


@pytest.mark.parametrize("name", FASTMSGS)
def test_fast_encode_is_the_generic_encode(name):
    m = PROF.messages[name]

    @CFG
    @given(st.data())
    def check(data):
        values = _draw_values(data, m)
        assert _outcome(m.encode, dict(values)) == _generic(m, m.encode, dict(values))
    check()


@pytest.mark.parametrize("name", FASTMSGS)
def test_fast_decode_is_the_generic_decode(name):
    m = PROF.messages[name]
    samples = {"act_cmd": dict(delta_r=0.1, delta_e=-0.05, delta_a=0.01, prop_rps=14.0),
               "act_status": dict(delta_1=0.1, delta_2=-0.2, delta_3=0.3, delta_4=-0.4, prop_rps=-10.0,
                                  failsafe=False),
               "ana": dict(depth=2.5, i_fin_1=0.2, i_fin_2=0.2, i_fin_3=0.2, i_fin_4=0.2, i_motor=2.0, leak=False),
               "cmd": dict(mode="auto", heading=1.0, depth=5.0, speed=1.0, delta_r=0.0, delta_e=0.0, prop_rps=0.0)}
    good = m.encode(m.from_sample(samples[name], _ctx()))

    @CFG
    @given(st.data())
    def check(data):
        b = bytearray(good)
        for _ in range(data.draw(st.integers(0, 3))):
            op = data.draw(st.sampled_from(["flip", "insert", "delete"]))
            i = data.draw(st.integers(0, max(0, len(b) - 1)))
            c = data.draw(st.sampled_from(list(b"0123456789+-., *#\r\nAEe") + [0xFF]))
            if op == "flip" and b:
                b[i] = c
            elif op == "insert":
                b.insert(i, c)
            elif b:
                del b[i]
        payload = bytes(b)
        assert _outcome(m.decode, payload) == _generic(m, m.decode, payload)
        # the same mutation with its checksum made right again: the fields' syntax and
        # limits are what decide then
        resealed = _reseal(m, payload)
        if resealed is not None:
            assert _outcome(m.decode, resealed) == _generic(m, m.decode, resealed)
    check()
    assert m.decode(good) == _generic(m, m.decode, good)[1]


def _reseal(m, payload: bytes):
    """``payload`` with the checksum of what lies between its start and its last '*'."""
    text = payload.decode("latin-1")
    j = text.rfind(m.cs_prefix)
    if m.checksum == "none" or j < len(m.start) or not text.startswith(m.start):
        return None
    body = payload[len(m.start):j]
    fn = codec.checksums.ALGORITHMS[m.checksum][0]
    return payload[:j + 1] + f"{fn(body):02X}".encode() + m.end.encode()


@pytest.mark.parametrize("name", FASTMSGS)
def test_fast_decode_of_any_encoded_message(name):
    m = PROF.messages[name]

    @CFG
    @given(st.data())
    def check(data):
        def lim(f):
            return (-1e5 if f.min is None else f.min), (1e5 if f.max is None else f.max)
        values = {f.name: data.draw(st.integers(math.ceil(lim(f)[0]), math.floor(lim(f)[1])) if f.integer
                                    else st.floats(*lim(f)), label=f.name)
                  for f in m.fields if f.const is None}
        enc = _generic(m, m.encode, values)
        assert enc[0] == "ok", enc
        assert _outcome(m.decode, enc[1]) == _generic(m, m.decode, enc[1])
        assert _outcome(m.encode, values) == enc
    check()


BINARY = sorted(n for n, m in PROF.messages.items() if isinstance(m, codec.BinaryMessage))


def _binary_reference(m, values):
    """The binary encoder with every value through the field by field checks."""
    return m._frame(m._encode_checked(values))


@pytest.mark.parametrize("name", BINARY)
def test_binary_fast_encode_is_the_checked_encode(name):
    m = PROF.messages[name]

    @CFG
    @given(st.data())
    def check(data):
        values = _draw_values(data, m)
        got = _outcome(m.encode, dict(values))
        want = _outcome(lambda v: _binary_reference(m, v), dict(values))
        assert got == want
        if got[0] == "ok":
            # what was encoded decodes back: the constants, and each value (to float32 where the field is)
            back = m.decode(got[1])
            for f in m.fields:
                if f.const is not None:
                    assert back[f.name] == f.const
                else:
                    assert back[f.name] == pytest.approx(values[f.name], rel=1e-6, abs=1e-30), f.name
    check()


def test_a_constant_with_a_delimiter_keeps_the_generic_code():
    for const, fmt in (("A,B", None), ("A*B", None), ("A,B", "%s")):
        ft = {"name": "u", "const": const}
        if fmt:
            ft["format"] = fmt
        m = codec.build_message("x", {"kind": "ascii", "start": "$", "tag": "XX", "checksum": "nmea",
                                      "fields": [{"name": "a", "format": "%d"}, ft]}, "test")
        assert m._fast is None           # the generic code splits it, and refuses it
        with pytest.raises(WireError):
            m.decode(b"$XX,5," + const.encode() + b"*00\r\n")
        if fmt:
            with pytest.raises(WireError, match="delimiter"):
                m.encode({"a": 5})


def test_a_float_constant_of_an_integer_binary_field_is_packed_as_the_checks_pack_it():
    b = codec.build_message("b", {"kind": "binary", "sync": "A5 5A",
                                  "fields": [{"name": "v", "type": "i16"}, {"name": "tail", "type": "u8", "const": 3.0}]},
                            "test")
    assert b.encode({"v": 7}) == b"\xa5\x5a\x07\x00\x03"
    with pytest.raises(ProfileError, match=r"field 'tail': const = 1\.5: expected an integer 0\.\.255 \(u8\)"):
        codec.build_message("b", {"kind": "binary", "sync": "A5 5A",        # (refused when built, not when sent)
                                  "fields": [{"name": "v", "type": "i16"}, {"name": "tail", "type": "u8", "const": 1.5}]},
                            "test")


def test_an_overflowing_mix_is_a_wire_error():
    m = PROF.messages["act_cmd"]
    for dr, da in ((1e308, 1e308), (math.inf, -math.inf)):
        with pytest.raises(WireError) as e:
            m.from_sample(dict(delta_r=dr, delta_e=0.0, delta_a=da, prop_rps=1.0), {"seq": 1})
        assert e.value.kind == "non_numeric"


@pytest.mark.parametrize("name", FASTMSGS)
def test_both_paths_refuse_every_spelling_the_format_does_not_write(name):
    """Spaces around a field, a leading zero, a '+' the format does not write or
    a missing one, a lower-case checksum: the fast path does not take them and
    the generic code refuses them naming the field - the same outcome either way."""
    m = PROF.messages[name]
    if not isinstance(m, codec.AsciiMessage):
        pytest.skip("binary frame")
    samples = {"act_cmd": dict(delta_r=0.1, delta_e=-0.05, delta_a=0.01, prop_rps=14.0),
               "act_status": dict(delta_1=0.1, delta_2=-0.2, delta_3=0.3, delta_4=-0.4, prop_rps=-10.0,
                                  failsafe=False),
               "ana": dict(depth=2.5, i_fin_1=0.2, i_fin_2=0.2, i_fin_3=0.2, i_fin_4=0.2, i_motor=2.0, leak=False)}
    good = m.encode(m.from_sample(samples[name], _ctx()))
    text = good.decode()
    head, rest = text.split(m.sep, 1)
    toks = rest.split(m.cs_prefix)[0].split(m.sep)
    refused = 0
    for i, f in enumerate(m.fields):
        tk = toks[i]
        signed = tk[0] in "+-"
        variants = [" " + tk, tk + " ", " " + tk + " ", (tk[0] + "0" + tk[1:]) if signed else "0" + tk]
        if tk[0] != "-":          # '+' dropped where the format writes it, added where it does not
            variants.append(tk[1:] if tk[0] == "+" else "+" + tk)
        for v in variants:
            bad = (head + m.sep + m.sep.join(toks[:i] + [v] + toks[i + 1:])).encode()
            payload = _reseal(m, bad + b"*00" + m.end.encode())
            assert m._fast.decode(payload) is None, payload
            fast, gen = _outcome(m.decode, payload), _generic(m, m.decode, payload)
            assert fast == gen and fast[0] == "err", (payload, fast, gen)
            assert f"field {f.name!r}" in fast[2] and repr(v) in fast[2], fast
            refused += 1
    assert refused >= 4 * len(m.fields)
    # the checksum in lower case, where it has letters
    cs = good[-4:-2].decode()
    if cs.lower() != cs:
        payload = good[:-4] + cs.lower().encode() + m.end.encode()
        assert m._fast.decode(payload) is None
        assert _outcome(m.decode, payload)[:2] == _generic(m, m.decode, payload)[:2] == ("err", "checksum")
