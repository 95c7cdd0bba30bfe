"""The compiled (msgspec) hot path of the runtime's Decoder accepts exactly what
the declaration accepts, with the same result; everything else gets the
declared path's SampleError."""
import math

import msgpack
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols import schema
from protocols.topics import ACTUATOR_CMD, ACTUATOR_STATE, CLOCK, STATE
from services.runtime.codec import Decoder

VALUE = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-2**63, 2**63 - 1),
                  st.booleans(), st.text(max_size=4), st.none())
# the step index k is declared from 0: a negative one (drawn often) is refused by every path alike
STEP = st.one_of(st.integers(-2**63, -1), st.integers(0, 2**63 - 1), st.sampled_from([-2**63, -1, 0]))
TOPICS = [STATE, ACTUATOR_CMD, CLOCK, ACTUATOR_STATE]


def _good(topic):
    out = {}
    for f in topic.fields:
        out[f.name] = {"float": 0.5, "int": 3, "bool": True, "str": "reference"}[f.kind]
    return out


@st.composite
def near_samples(draw, topic):
    s = _good(topic)
    if draw(st.integers(0, 2)) == 0:
        s["k"] = draw(STEP)
    for name in draw(st.lists(st.sampled_from([f.name for f in topic.fields]), max_size=3, unique=True)):
        s[name] = draw(VALUE)
    if draw(st.booleans()):
        s.pop(draw(st.sampled_from(sorted(s))))
    if draw(st.integers(0, 4)) == 0:
        s[draw(st.text(min_size=1, max_size=5))] = draw(VALUE)
    return s


def _outcome(fn, payload):
    try:
        return ("ok", fn(payload))
    except schema.SampleError as e:
        return ("err", str(e))


def _same(a, b):
    if a[0] != b[0]:
        return False
    if a[0] == "err":
        return a[1] == b[1]
    return a[1].keys() == b[1].keys() and all(
        type(a[1][k]) is type(b[1][k]) and (a[1][k] == b[1][k] or (math.isnan(a[1][k]) and math.isnan(b[1][k])))
        for k in a[1])


@settings(max_examples=400, deadline=None)
@given(st.data())
def test_decoder_agrees_with_the_declaration(data):
    topic = data.draw(st.sampled_from(TOPICS))
    payload = msgpack.packb(data.draw(near_samples(topic)))
    got = _outcome(Decoder(topic), payload)
    want = _outcome(lambda p: schema.decode(topic, p), payload)
    assert _same(got, want), (got, want)


def test_decoder_rejects_nan_and_unknown_keys_like_the_declaration():
    dec = Decoder(ACTUATOR_CMD)
    s = _good(ACTUATOR_CMD)
    assert dec(msgpack.packb(s)) == s
    for bad in ({**s, "delta_r": float("nan")}, {**s, "extra": 1.0}, {**s, "k": True}, {**s, "delta_r": "x"}):
        try:
            dec(msgpack.packb(bad))
        except schema.SampleError as e:
            try:
                schema.decode(ACTUATOR_CMD, msgpack.packb(bad))
            except schema.SampleError as e2:
                assert str(e) == str(e2)
        else:
            raise AssertionError(f"accepted {bad}")
    # an int in a float field is accepted (as a float), as the declaration does
    assert dec(msgpack.packb({**s, "delta_r": 1}))["delta_r"] == 1.0


def _enc_outcome(fn, sample):
    try:
        return ("ok", fn(sample))
    except schema.SampleError as e:
        return ("err", str(e))
    except (OverflowError, TypeError, ValueError) as e:   # msgpack refuses a value the declaration let through
        return ("unpackable", type(e).__name__)


@settings(max_examples=400, deadline=None)
@given(st.data())
def test_encoder_agrees_with_the_declaration(data):
    """The compiled Encoder refuses what the declaration refuses, with its message,
    and otherwise packs the very bytes of schema.encode."""
    from services.runtime.codec import Encoder

    topic = data.draw(st.sampled_from(TOPICS))
    sample = data.draw(near_samples(topic))
    got = _enc_outcome(Encoder(topic), dict(sample))
    want = _enc_outcome(lambda s: schema.encode(topic, s), dict(sample))
    if want[0] == "unpackable":
        assert got[0] == "err" and "cannot be packed" in got[1], got
    else:
        assert got == want, (got, want)


def test_encoder_takes_numpy_scalars_by_the_declared_path():
    import numpy as np

    from services.runtime.codec import Encoder

    s = _good(ACTUATOR_CMD)
    for v in (np.float64(0.25), np.float32(0.5), np.int64(2)):
        x = {**s, "delta_r": v}
        assert Encoder(ACTUATOR_CMD)(x) == schema.encode(ACTUATOR_CMD, x)
        assert Decoder(ACTUATOR_CMD)(Encoder(ACTUATOR_CMD)(x))["delta_r"] == float(v)
    # a str subclass converts in C but does not pack there: the declared path packs it
    x = {**s, "source": np.str_("wire")}
    assert Encoder(ACTUATOR_CMD)(x) == schema.encode(ACTUATOR_CMD, x)
    from services.runtime.node import Publisher

    sent = []

    class _Pub(Publisher):
        def __init__(self):
            self.topic, self.seq, self.sent = ACTUATOR_CMD, 0, 0
            self._encode = Encoder(ACTUATOR_CMD)
            self._fast = self._encode.fast
            self._put = sent.append
    fields = {k: v for k, v in x.items() if k not in ("t", "seq")}
    _Pub().put(fields, 1.5)
    assert sent[-1] == schema.encode(ACTUATOR_CMD, {**fields, "t": 1.5, "seq": 0})


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_a_publisher_packs_what_the_declaration_packs(data):
    """Publisher.put's C path (the fields converted alone, the header set on the
    Struct) sends the bytes of schema.encode, or refuses with its message."""
    from services.runtime.node import Publisher

    topic = data.draw(st.sampled_from(TOPICS))
    fields = data.draw(near_samples(topic))
    t = data.draw(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 5)))
    sent = []

    class _Pub(Publisher):          # the put path without a session: capture the payload
        def __init__(self):
            from services.runtime import codec
            self.topic, self.seq, self.sent = topic, 7, 0
            self._encode = codec.Encoder(topic)
            self._fast = self._encode.fast
            self._put = sent.append

    got = _enc_outcome(lambda f: (_Pub().put(f, t), sent[-1])[1], dict(fields))
    want = _enc_outcome(lambda f: schema.encode(topic, {**f, "t": t, "seq": 7}), dict(fields))
    if want[0] == "unpackable":
        assert got[0] == "err" and "cannot be packed" in got[1], got
    else:
        assert got == want, (got, want)
