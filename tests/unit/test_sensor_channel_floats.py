"""The sensor Channel's Python-float form (what every simulator step runs) gives bit for
bit what its numpy form (Channel.reference) gives: the same draws, the same bias states,
the same saturation and quantisation, for any configuration and input, NaN included."""
from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from services.simulator.sensors import Channel

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
value = st.one_of(finite, st.just(math.nan), st.just(math.inf), st.just(-math.inf))


@st.composite
def setups(draw):
    m = draw(st.integers(1, 3))
    kw = dict(white=draw(st.sampled_from([0.0, 1e-3, 0.5])),
              bias=draw(st.lists(st.floats(-1, 1), min_size=m, max_size=m)),
              gm_sigma=draw(st.sampled_from([0.0, 1e-3, 0.2])),
              gm_tau=draw(st.sampled_from([math.inf, 1.0, 300.0])),
              rw=draw(st.sampled_from([0.0, 1e-4, 0.1])),
              scale=draw(st.lists(st.floats(-1e-3, 1e-3), min_size=m, max_size=m)),
              res=draw(st.sampled_from([0.0, 1e-3, 0.1, 7.0])),
              hi=draw(st.sampled_from([math.inf, 1.0, 1e3])))
    kw["lo"] = draw(st.sampled_from([-kw["hi"], 0.0]))
    steps = draw(st.lists(st.tuples(st.lists(value, min_size=m, max_size=m), st.sampled_from([0.0, 0.001, 0.01, 1.0])),
                          min_size=1, max_size=8))
    return m, kw, draw(st.integers(0, 2**32)), steps


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.tobytes() == b.tobytes()    # bit for bit, NaN and -0.0 included


@settings(max_examples=300, deadline=None)
@given(setups())
def test_python_float_channel_is_the_numpy_channel_bit_for_bit(setup):
    m, kw, seed, steps = setup
    fast = Channel(np.random.default_rng(seed), m, **kw)
    ref = Channel(np.random.default_rng(seed), m, **kw)
    for x, dt in steps:
        y1, s1 = fast(np.array(x), dt)
        y2, s2 = ref.reference(np.array(x), dt)
        assert s1 == s2, (x, dt, y1, y2)
        assert _same(y1, y2), (x, dt, y1, y2)
        assert _same(fast.b_gm, ref.b_gm) and _same(fast.b_rw, ref.b_rw)


def test_a_list_input_is_taken_as_the_array_is():
    a = Channel(np.random.default_rng(3), 2, white=0.1, res=0.01, lo=-1.0, hi=1.0)
    b = Channel(np.random.default_rng(3), 2, white=0.1, res=0.01, lo=-1.0, hi=1.0)
    ya, sa = a([0.5, 3.0], 0.01)
    yb, sb = b.reference(np.array([0.5, 3.0]), 0.01)
    assert sa and sb and _same(ya, yb) and ya[1] == 1.0
