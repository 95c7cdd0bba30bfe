"""The runtime codec: same accept/reject as protocols.schema, fast path for clean samples."""
import math

import msgpack
import pytest
from hypothesis import given, settings, strategies as st

from protocols import schema, topics
from protocols.schema import SampleError
from services.runtime import codec
from services.runtime.probe import blank


def cmd(**kw):
    s = dict(t=0.5, seq=3, k=7, delta_r=0.1, delta_e=-0.05, delta_a=0.0, prop_rps=12.0, source="reference")
    s.update(kw)
    return s


def test_clean_sample_round_trips():
    b = codec.encode(topics.ACTUATOR_CMD, cmd())
    assert codec.decode(topics.ACTUATOR_CMD, b) == cmd()
    # and the declared path reads our bytes the same way
    assert schema.decode(topics.ACTUATOR_CMD, b) == cmd()


def test_int_for_float_is_normalised():
    out = codec.decode(topics.ACTUATOR_CMD, msgpack.packb(cmd(prop_rps=12)))
    assert out["prop_rps"] == 12.0 and type(out["prop_rps"]) is float


@pytest.mark.parametrize("bad, words", [
    (cmd(delta_r="x"), ["delta_r", "str", "float"]),
    (cmd(k=True), ["'k'", "bool"]),
    (cmd(k=1.5), ["'k'", "float", "int"]),
    (cmd(delta_e=float("nan")), ["delta_e", "NaN"]),
    ({**cmd(), "extra": 1.0}, ["unknown field", "extra"]),
    ({k: v for k, v in cmd().items() if k != "source"}, ["missing field", "source"]),
    ({k: v for k, v in cmd().items() if k != "seq"}, ["missing field", "seq"]),
])
def test_mismatch_is_rejected_naming_topic_and_field(bad, words):
    for fn in (lambda: codec.encode(topics.ACTUATOR_CMD, bad),
               lambda: codec.decode(topics.ACTUATOR_CMD, msgpack.packb(bad))):
        with pytest.raises(SampleError) as ei:
            fn()
        msg = str(ei.value)
        assert msg.startswith("controller_proxy/actuators:"), msg
        for w in words:
            assert w in msg, (w, msg)


@pytest.mark.parametrize("payload", [b"", b"\xc1", b"\x93\x01\x02\x03", msgpack.packb(3.0), b"\x81\x01\x02"])
def test_garbage_payload_is_rejected(payload):
    with pytest.raises(SampleError) as ei:
        codec.decode(topics.ACTUATOR_CMD, payload)
    assert "controller_proxy/actuators" in str(ei.value)


def test_infinity_huge_ints_and_a_negative_seq_are_refused_naming_the_field():
    """A float field holds a finite double, an int field 64 bits, seq counts from 0: a
    seq of 2**64 - 1 (msgpack carries it) once overflowed a subscriber's gap count
    and killed the role when its health could not be packed."""
    import msgpack
    for bad, msg in ((dict(delta_r=math.inf), "field 'delta_r' = inf is not finite"),
                     (dict(delta_e=-math.inf), "field 'delta_e' = -inf is not finite"),
                     (dict(delta_r=10**400), "field 'delta_r' = 10000000000000000000...(401 digits) is out of a double's range"),
                     (dict(k=2**63), "field 'k' = 9223372036854775808 is out of range [0, "),
                     (dict(k=-2**63), "field 'k' = -9223372036854775808 is out of range [0, 9223372036854775807] "
                                      "(a step index counts from 0)"),
                     (dict(seq=2**64 - 1), "field 'seq' = 18446744073709551615 is out of range [0, "),
                     (dict(seq=-1), "(a sequence number counts from 0)"),
                     (dict(t=1e300), "field 't' = 1e+300 is beyond any run's time (|t| <= 1e+10 s)")):
        s = {**cmd(), **bad}
        with pytest.raises(SampleError) as e:
            codec.encode(topics.ACTUATOR_CMD, s)
        assert msg in str(e.value) and "controller_proxy/actuators" in str(e.value)
        with pytest.raises(SampleError):
            codec.Encoder(topics.ACTUATOR_CMD)(s)
        if bad.get("delta_r") != 10**400:                  # (msgpack cannot carry that one)
            payload = msgpack.packb(s)
            for dec in (codec.decode, lambda t, b: codec.Decoder(t)(b)):
                with pytest.raises(SampleError) as e:
                    dec(topics.ACTUATOR_CMD, payload)
                assert msg in str(e.value)
    ok = {**cmd(), "k": 0, "seq": 2**63 - 1}                # the bounds themselves are fine
    assert codec.decode(topics.ACTUATOR_CMD, codec.encode(topics.ACTUATOR_CMD, ok)) == ok


values = st.one_of(st.floats(allow_nan=True), st.integers(-2**40, 2**40), st.booleans(),
                   st.text(max_size=5), st.none())
# a step index k of any 64 bits, negative half the time (from 0 is declared: k = -2**63 once
# went through and the report counted 9223372036854784922 clock steps never ticked)
step_index = st.one_of(st.integers(-2**63, -1), st.integers(0, 2**63 - 1), st.sampled_from([-1, 0, -2**63]))
STEP_TOPICS = [t for t in topics.REGISTRY if "k" in t.by_name]


def test_every_step_index_is_declared_from_0():
    assert {t.suffix for t in STEP_TOPICS} >= {"simulator/clock", "simulator/state", "simulator/actuators",
                                                 "controller_proxy/actuators"}
    for t in STEP_TOPICS:
        assert t.by_name["k"].ge == 0 and t.by_name["k"].kind == "int", t.suffix
        assert t.json_schema()["properties"]["k"]["minimum"] == 0


@pytest.mark.parametrize("topic", STEP_TOPICS, ids=lambda t: t.suffix)
@pytest.mark.parametrize("k", [-1, -2**63])
def test_a_negative_step_index_is_refused_by_every_path_alike(topic, k):
    """The declared path and the C paths (Struct, TypedDict, the encoder's body Struct)
    refuse a negative k with one SampleError naming topic and field; 0 is fine."""
    good = {"t": 1.0, "seq": 1, **blank(topic)}
    bad = {**good, "k": k}
    want = (f"{topic.suffix}: field 'k' = {k} is out of range [0, 9223372036854775807] "
            f"(a step index counts from 0)")
    payload = msgpack.packb(bad)
    dec = codec.Decoder(topic)
    enc = codec.Encoder(topic)
    for fn in (lambda: topic.validate(bad), lambda: schema.encode(topic, bad), lambda: schema.decode(topic, payload),
               lambda: codec.validate(topic, dict(bad)), lambda: codec.encode(topic, bad),
               lambda: codec.decode(topic, payload), lambda: dec(payload), lambda: enc(dict(bad))):
        with pytest.raises(SampleError) as e:
            fn()
        assert str(e.value) == want
    # the C paths themselves refuse it (they used to take any int64 and hand it on)
    import msgspec
    with pytest.raises(msgspec.ValidationError, match=r"k"):
        dec.fast_dict[1](payload)
    with pytest.raises(msgspec.ValidationError, match=r"k"):
        dec.fast(payload)
    body_type, _ = enc.fast
    with pytest.raises(msgspec.ValidationError, match=r"k"):
        msgspec.convert({kk: v for kk, v in bad.items() if kk not in ("t", "seq")}, body_type)
    ok = {**good, "k": 0}
    assert dec(enc(ok)) == ok == schema.decode(topic, schema.encode(topic, ok))


def _deep(n=100_000):
    return b"\x91" * n + b"\x01"        # [[[...[1]...]]]: beyond msgpack's (and msgspec's) nesting limit


def test_a_payload_nested_too_deeply_is_named_not_an_empty_message():
    """msgpack's StackError has no text: the refusal says what it is, on every path."""
    topic = topics.ACTUATOR_CMD
    good = list(cmd().items())
    # the declared size, a deep value under an unknown key: the C dict path walks into it
    # (msgspec's RecursionError, once out of Decoder.__call__ and the subscriber's hot path)
    same_size = (bytes([0x80 | len(good)]) + b"".join(msgpack.packb(k) + msgpack.packb(v) for k, v in good[:-1])
                 + msgpack.packb("bogus") + _deep())
    want = "controller_proxy/actuators: payload is not valid msgpack (StackError: nested too deeply)"
    for payload in (_deep(), b"\x81\xa1k" + _deep(), same_size):
        for fn in (lambda p: schema.decode(topic, p), lambda p: codec.decode(topic, p),
                   lambda p: codec.Decoder(topic)(p)):
            with pytest.raises(SampleError) as e:
                fn(payload)
            assert str(e.value) == want
    assert schema.error_text(ValueError("")) == "ValueError" and schema.error_text(ValueError("x")) == "x"


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_fast_path_agrees_with_the_declaration(data):
    """For any sample (field removed, added, retyped): codec and schema agree on accept/reject and result."""
    topic = data.draw(st.sampled_from([topics.ACTUATOR_CMD, topics.STATE, topics.GPS, topics.HEALTH["simulator"],
                                       topics.CLOCK, topics.ACTUATOR_STATE]))
    s = {"t": 1.0, "seq": 1, **blank(topic)}
    names = list(s)
    for _ in range(data.draw(st.integers(0, 3))):
        op = data.draw(st.sampled_from(["retype", "drop", "add", "step"]))
        if op == "step" and "k" in s:
            s["k"] = data.draw(step_index)
        elif op == "retype":
            s[data.draw(st.sampled_from(names))] = data.draw(values)
        elif op == "drop" and s:
            s.pop(data.draw(st.sampled_from(sorted(s))), None)
        else:
            s[data.draw(st.text(min_size=1, max_size=4))] = data.draw(values)
    try:
        want = topic.validate(s)
    except SampleError as e:
        want = e
    for got_fn in (lambda: codec.validate(topic, dict(s)),
                   lambda: codec.decode(topic, msgpack.packb(s, use_bin_type=True))):
        try:
            got = got_fn()
        except SampleError as e:
            got = e
        except (TypeError, ValueError):  # msgpack cannot pack it: nothing to compare
            continue
        if isinstance(want, SampleError):
            assert isinstance(got, SampleError) and str(got) == str(want)
        else:
            assert not isinstance(got, SampleError), got
            assert got == want or all(
                (a == b) or (a != a and b != b) for a, b in zip(got.values(), want.values()))
            assert {k: type(v) for k, v in got.items()} == {k: type(v) for k, v in want.items()}


@settings(max_examples=300, deadline=None)
@given(payload=st.one_of(st.binary(max_size=200),
                         st.builds(lambda d: msgpack.packb(d, use_bin_type=True),
                                   st.dictionaries(st.text(max_size=8), values, max_size=10))))
def test_any_payload_is_a_sample_or_a_sample_error(payload):
    """Whatever arrives, decode returns a valid sample or raises SampleError, nothing else."""
    try:
        out = codec.decode(topics.ACTUATOR_CMD, payload)
    except SampleError as e:
        assert str(e).startswith("controller_proxy/actuators:")
    else:
        assert topics.ACTUATOR_CMD.validate(out) == out


def _map(pairs, head=None):
    """A msgpack map of these (key, value) pairs, duplicates kept, with its own header."""
    n = len(pairs)
    head = head if head is not None else (bytes([0x80 | n]) if n < 16 else b"\xde" + n.to_bytes(2, "big"))
    return head + b"".join(msgpack.packb(k) + msgpack.packb(v) for k, v in pairs)


@pytest.mark.parametrize("topic,sample", [(topics.ACTUATOR_CMD, cmd()), (topics.STATE, None)])
def test_the_dict_path_takes_exactly_the_declared_set(topic, sample):
    # the C path to a dict ignores unknown keys by itself; the map's size is what keeps them out
    sample = sample or {**blank(topic), "t": 1.0, "seq": 2}
    dec = codec.Decoder(topic)
    assert dec.fast_dict is not None
    pairs = list(sample.items())
    assert dec(_map(pairs)) == sample
    # every declared field and one more: refused by name (the TypedDict alone would drop it)
    for extra in (pairs + [("bogus", 1.0)], pairs[:-1] + [("bogus", 1.0)]):
        with pytest.raises(SampleError, match="unknown field 'bogus'"):
            dec(_map(extra))
    # a declared key twice and another missing (same count): refused, as the declaration does
    dup = pairs[:-1] + [pairs[0]]
    with pytest.raises(SampleError, match=f"missing field {pairs[-1][0]!r}"):
        dec(_map(dup))
    # the same map in a longer header form than msgpack writes: the path behind decides (accepted)
    n = len(pairs)
    assert dec(_map(pairs, head=b"\xdf" + n.to_bytes(4, "big"))) == sample
