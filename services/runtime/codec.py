"""The sample codec on the runtime's hot path.

Same accept/reject rules as ``protocols.schema.encode`` / ``decode`` (the one
declaration of every topic); this adds a fast path for the common case — the
sample has exactly the declared fields, each of its kind, no NaN or infinity
in a float — checked in C by msgspec against a Struct made from the
declaration.  Anything else goes through ``schema.validate``, which normalises
(int -> float, numpy scalars) or raises ``SampleError`` naming the topic and
field.  The declared path is the arbiter: the fast path only ever accepts a
subset of what it accepts, with the same result
(tests/unit/test_runtime_decoder_equivalence.py).
"""
from __future__ import annotations

import sys
from itertools import compress
from operator import itemgetter
from typing import Annotated, Any, Mapping, TypedDict

import msgpack
import msgspec

from protocols import schema
from protocols.schema import INT_MAX, INT_MIN, T_MAX, SampleError, Topic, error_text

_TYPE = {"float": float, "int": int, "bool": bool, "str": str}


class _Plan:
    __slots__ = ("n", "get", "types", "fmask", "imask", "ilo")

    def __init__(self, topic: Topic):
        req = [f for f in topic.fields if not f.optional]
        self.n = len(req)
        self.get = itemgetter(*[f.name for f in req]) if len(req) > 1 else (lambda d, n=req[0].name: (d[n],))
        self.types = tuple(_TYPE[f.kind] for f in req)
        fmask = tuple(f.kind == "float" for f in req)
        self.fmask = fmask if any(fmask) else None
        self.imask = tuple(f.kind == "int" for f in req)   # seq is one: never None
        # an int below this goes to the declared path (below 0, or below a declared least value)
        self.ilo = max([0] + [f.lo for f in req if f.kind == "int"])


_PLANS: dict[int, tuple[Topic, _Plan | None]] = {}


def _plan(topic: Topic) -> _Plan | None:
    hit = _PLANS.get(id(topic))
    if hit is not None and hit[0] is topic:
        return hit[1]
    # topics with optional fields always take the declared path
    p = None if any(f.optional for f in topic.fields) else _Plan(topic)
    _PLANS[id(topic)] = (topic, p)
    return p


def _fast_ok(p: _Plan, sample: Mapping[str, Any]) -> bool:
    # as many keys as declared fields and every declared one present = exactly the declared set
    if len(sample) != p.n:
        return False
    try:
        vals = p.get(sample)
    except KeyError:
        return False
    if tuple(map(type, vals)) != p.types:
        return False
    if p.fmask is not None:
        s = sum(compress(vals, p.fmask))
        if s - s != 0.0:  # a NaN or an infinity somewhere: let the declared path decide
            return False
    if not -T_MAX <= vals[0] <= T_MAX:          # t (the header's first field)
        return False
    ints = tuple(compress(vals, p.imask))
    if min(ints) < p.ilo or max(ints) > INT_MAX:   # (a negative int field, or seq, k: the declared path decides)
        return False
    return True


def validate(topic: Topic, sample: Mapping[str, Any]) -> dict:
    """Like ``topic.validate`` (same result, same errors), faster for clean samples."""
    p = _plan(topic)
    if p is not None and type(sample) is dict and _fast_ok(p, sample):
        return sample
    return topic.validate(sample)


def encode(topic: Topic, sample: Mapping[str, Any]) -> bytes:
    """Validate and pack; raises SampleError (nothing packed) on a mismatch."""
    return msgpack.packb(validate(topic, sample), use_bin_type=True)


_KIND_TYPES = {"float": float, "int": int, "bool": bool, "str": str}
# A finite float, checked in C: a NaN or an infinity fails the bounds and goes to the
# declared path, which accepts NaN in an optional field and rejects it elsewhere, and
# rejects the infinities.
_FINITE = Annotated[float, msgspec.Meta(ge=-sys.float_info.max, le=sys.float_info.max)]
# An int of 64 bits (schema.INT_MIN/INT_MAX), from its declared least value (Field.ge: seq,
# a step index k, from 0): outside, the declared path decides
_INT = Annotated[int, msgspec.Meta(ge=INT_MIN, le=INT_MAX)]
_SEQ = Annotated[int, msgspec.Meta(ge=0, le=INT_MAX)]
_INTS: dict[int, Any] = {INT_MIN: _INT, 0: _SEQ}
_TIME = Annotated[float, msgspec.Meta(ge=-T_MAX, le=T_MAX)]


def _int_from(lo: int):
    """An int of 64 bits from lo (a field's declared least value), checked in C."""
    t = _INTS.get(lo)
    if t is None:
        t = _INTS[lo] = Annotated[int, msgspec.Meta(ge=lo, le=INT_MAX)]
    return t


# (RecursionError: msgspec's, for a payload nested too deeply, which it may walk before
# it refuses it; msgpack, on the path behind, names it)
_MS_ERRORS = MS_ERRORS = (msgspec.ValidationError, msgspec.DecodeError, RecursionError)


_STRUCTS: dict[tuple[int, bool], tuple[Topic, Any]] = {}
_HEADER_DEFAULTS = {"t": 0.0, "seq": 0}


def _struct_type(topic: Topic, header_defaults: bool = False):
    """The topic's declaration as a msgspec Struct (declared field order, header first;
    no unknown field; finite floats), or None for a topic with optional fields,
    which always takes the declared path.  ``header_defaults``: t and seq have
    defaults, so that a publisher converts the caller's fields alone (no copy of
    them into a new dict) and sets the header on the Struct."""
    hit = _STRUCTS.get((id(topic), header_defaults))
    if hit is not None and hit[0] is topic:
        return hit[1]
    st = None
    if not any(f.optional for f in topic.fields):
        kinds = dict(_KIND_TYPES, float=_FINITE)

        def kind(f):
            return (_TIME if f.name == "t" else _int_from(f.lo) if f.kind == "int" else kinds[f.kind])
        defaults = _HEADER_DEFAULTS if header_defaults else {}
        st = msgspec.defstruct(f"{'Body' if header_defaults else 'Sample'}_{topic.role}_{topic.name}".replace("/", "_"),
                               [(f.name, kind(f), defaults[f.name]) if f.name in defaults
                                else (f.name, kind(f)) for f in topic.fields],
                               kw_only=header_defaults, forbid_unknown_fields=True, gc=False)
    _STRUCTS[(id(topic), header_defaults)] = (topic, st)
    return st


_DICTS: dict[int, tuple[Topic, Any]] = {}


def _map_head(n: int) -> bytes:
    """The msgpack header of a map of n entries, as msgpack writes it (the shortest form)."""
    return bytes([0x80 | n]) if n < 16 else b"\xde" + n.to_bytes(2, "big") if n < 1 << 16 else b"\xdf" + n.to_bytes(4, "big")


def _dict_path(topic: Topic):
    """(map header, decode) of the topic's declaration decoded straight into a dict, or None
    for a topic with optional fields: a TypedDict of the Struct's fields and kinds (every
    field required, floats finite), decoded in C in one pass (no Struct, no asdict).  A
    TypedDict ignores unknown keys, so the payload must also begin with the header of a map
    of exactly as many entries as declared fields: with all of them required, that is
    exactly the declared set.  (A map of the right size written in a longer header form
    fails the check, and goes to the paths behind it, which decide.)"""
    hit = _DICTS.get(id(topic))
    if hit is not None and hit[0] is topic:
        return hit[1]
    st = _struct_type(topic)
    out = None
    if st is not None:
        td = TypedDict(f"Dict_{topic.role}_{topic.name}".replace("/", "_"),
                       {f.name: f.type for f in msgspec.structs.fields(st)})
        out = (_map_head(len(topic.fields)), msgspec.msgpack.Decoder(td).decode)
    _DICTS[id(topic)] = (topic, out)
    return out


def _pack_error(topic: Topic, e: Exception) -> SampleError:
    return SampleError(f"{topic.suffix}: cannot be packed as msgpack ({e})")


class Encoder:
    """``encode`` for one topic, for one thread (a publisher).

    The hot path checks the sample against the declaration in C (``msgspec.convert``
    to the topic's Struct: exactly the declared fields, each of its kind, floats
    finite) and packs it in C, in the declared field order.  Anything the check
    refuses (or cannot pack) goes through ``topic.validate``, which normalises
    (numpy scalars, an int for a float) or raises the ``SampleError`` that names topic
    and field, and msgpack then packs it as ``schema.encode`` does; a value
    msgpack cannot pack either is a ``SampleError`` too, never a bare
    OverflowError.  The bytes are those of ``schema.encode`` (msgpack, floats as
    doubles), header first."""

    __slots__ = ("topic", "_st", "_enc", "fast")

    def __init__(self, topic: Topic):
        self.topic = topic
        self._st = _struct_type(topic)
        self._enc = msgspec.msgpack.Encoder().encode
        #: (body Struct type, packer) of the C path, or None: a publisher may convert
        #: the fields alone to the body Struct, set ``t`` (a finite float) and ``seq``
        #: on it and pack it, sending everything the conversion refuses
        #: (msgspec.ValidationError) or cannot pack (TypeError, OverflowError) through __call__
        self.fast = (_struct_type(topic, header_defaults=True), self._enc) if self._st is not None else None

    def __call__(self, sample) -> bytes:
        st = self._st
        if st is not None:
            try:
                return self._enc(_convert(sample, st))
            except (msgspec.ValidationError, OverflowError, TypeError):
                pass     # (a str subclass converts but does not pack): the declared path decides
        clean = self.topic.validate(sample)
        try:
            return msgpack.packb(clean, use_bin_type=True)   # the bytes of schema.encode
        except (OverflowError, TypeError, ValueError) as e:
            raise _pack_error(self.topic, e) from None


class Decoder:
    """``decode`` for one topic (any thread).

    The hot path decodes into a dict with msgspec, which checks in C what the
    declaration asks (every field present, no unknown one, each of its kind,
    floats finite): see ``_dict_path``.  A payload it refuses goes to the
    declared path, which accepts it (an int for a float) or raises the
    SampleError that names topic and field."""

    __slots__ = ("topic", "_plan", "fast", "fast_dict")

    def __init__(self, topic: Topic):
        self.topic = topic
        self._plan = _plan(topic)
        st = _struct_type(topic)
        #: payload -> the topic's Struct, checked in C, or None (for a reader that needs
        #: a few fields, not the dict: the recorder reads the header off it); everything
        #: it refuses (MS_ERRORS) goes through __call__
        self.fast = msgspec.msgpack.Decoder(st).decode if st is not None else None
        #: (map header, payload -> dict) of the C path to a dict, or None: a receive loop
        #: may inline it (a payload that begins with the header), sending everything it
        #: refuses (MS_ERRORS) or that begins otherwise through __call__
        self.fast_dict = _dict_path(topic)

    def __call__(self, payload) -> dict:
        fd = self.fast_dict
        if fd is not None:
            head, dec = fd
            try:
                if payload[:len(head)] == head:
                    return dec(payload)
            except (TypeError, *_MS_ERRORS):   # (TypeError: not bytes; the paths behind decide)
                pass
        try:
            obj = _unpackb(payload, **_UNPACK_KW)
        except Exception as e:
            raise SampleError(f"{self.topic.suffix}: payload is not valid msgpack ({error_text(e)})") from None
        p = self._plan
        if p is not None and type(obj) is dict and _fast_ok(p, obj):
            return obj
        return self.topic.validate(obj)


_convert = msgspec.convert
_unpackb = msgpack.unpackb
# raw=False and strict_map_key=True are msgpack >= 1.0's defaults: passing no keywords is cheaper
_UNPACK_KW = {} if msgpack.version >= (1, 0) else {"raw": False, "strict_map_key": True}


def decode(topic: Topic, payload) -> dict:
    """Unpack and validate; raises SampleError naming topic and field on a mismatch."""
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as e:
        raise SampleError(f"{topic.suffix}: payload is not valid msgpack ({error_text(e)})") from None
    p = _plan(topic)
    if p is not None and type(obj) is dict and _fast_ok(p, obj):
        return obj
    return topic.validate(obj)


__all__ = ["encode", "decode", "validate", "Encoder", "Decoder", "SampleError", "schema"]
