"""Declaration of the samples that cross a process boundary.

Every topic's fields are declared once, here in ``protocols/``; every publisher
and subscriber encodes and decodes through :func:`encode` / :func:`decode`, which
validate against the declaration.  A sample that does not match is rejected
with a :class:`SampleError` that names the topic, the field and what was wrong;
it is never half-used.

A sample is one msgpack map with flat, named fields in SI units, plus ``t``
(simulation time, s) and ``seq`` (per-publisher counter), see DESIGN.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import msgpack

# Field kinds and the Python types accepted for them.
_KINDS = {
    "float": (float, int),
    "int": (int,),
    "bool": (bool,),
    "str": (str,),
}


class SampleError(ValueError):
    """A sample does not match its topic's declaration."""


# An int field holds a signed 64-bit integer (``seq``, a step index ``k``: from 0, declared
# with ``ge``): a larger one (msgpack carries up to 2**64 - 1) would overflow a counter
# built on it.  A float field holds a
# finite double; NaN only where the field is optional ("no value").
INT_MIN, INT_MAX = -2**63, 2**63 - 1
# ``t``, simulation time, s: within T_MAX of 0 (three centuries; also an epoch time in s)
T_MAX = 1e10
# a seq jump beyond this between two samples of a key is another publisher (or a forged
# sample), not that many lost samples (the runtime's subscribers and the recorder alike)
MAX_GAP = 10**6


def short_repr(v) -> str:
    """repr(v), cut to its start for a long one: a bad value in a message, not a flood."""
    r = repr(v)
    if len(r) <= 40:
        return r
    what = "digits" if isinstance(v, int) else "characters"
    return f"{r[:20]}...({len(r)} {what})"


# what an exception that says nothing (msgpack's StackError) was about
_SILENT = {"StackError": "nested too deeply"}


def error_text(e: BaseException) -> str:
    """An exception's text, or its type name (and what it means) when it has none:
    msgpack's StackError, raised for a payload nested too deeply, says nothing."""
    text = str(e)
    if text:
        return text
    name = type(e).__name__
    return f"{name}: {_SILENT[name]}" if name in _SILENT else name


@dataclass(frozen=True)
class Field:
    name: str
    kind: str  # "float" | "int" | "bool" | "str"
    unit: str = ""
    doc: str = ""
    optional: bool = False
    # an int field's least value (None: INT_MIN); what it counts, said in a refusal below it
    ge: int | None = None
    counts: str = ""

    def __post_init__(self):
        if self.kind not in _KINDS:
            raise ValueError(f"field {self.name!r}: unknown kind {self.kind!r}")
        if self.ge is not None and (self.kind != "int" or not INT_MIN <= self.ge <= INT_MAX):
            raise ValueError(f"field {self.name!r}: a least value (ge) is for an int field, within 64 bits")

    @property
    def lo(self) -> int:
        """The least value of an int field."""
        return INT_MIN if self.ge is None else self.ge


def F(name: str, unit: str = "", doc: str = "", optional: bool = False) -> Field:
    return Field(name, "float", unit, doc, optional)


def I(name: str, unit: str = "", doc: str = "", optional: bool = False,
      ge: int | None = None, counts: str = "") -> Field:
    """An int field; ``ge``: its least value (a count or an index from 0: ge=0), ``counts``:
    what it counts, for the refusal of a value below it ("a sequence number")."""
    return Field(name, "int", unit, doc, optional, ge, counts)


def B(name: str, doc: str = "", optional: bool = False) -> Field:
    return Field(name, "bool", "", doc, optional)


def S(name: str, doc: str = "", optional: bool = False) -> Field:
    return Field(name, "str", "", doc, optional)


HEADER = (F("t", "s", "simulation time"),
          I("seq", "", "per-publisher counter", ge=0, counts="a sequence number"))


@dataclass(frozen=True)
class Topic:
    """One topic: its key suffix below ``hil/{vehicle}/`` and its fields."""

    role: str
    name: str  # e.g. "state", "sensors/imu"
    fields: tuple[Field, ...]
    doc: str = ""
    by_name: dict = field(default=None, compare=False, repr=False)

    def __post_init__(self):
        allf = HEADER + tuple(self.fields)
        names = [f.name for f in allf]
        if len(set(names)) != len(names):
            raise ValueError(f"topic {self.suffix}: duplicate field names")
        object.__setattr__(self, "fields", allf)
        object.__setattr__(self, "by_name", {f.name: f for f in allf})

    @property
    def suffix(self) -> str:
        return f"{self.role}/{self.name}"

    def key(self, vehicle: str) -> str:
        return f"hil/{vehicle}/{self.role}/{self.name}"

    def json_schema(self) -> dict:
        """JSON Schema of the decoded sample (for MCAP channel schemas)."""
        jt = {"float": "number", "int": "integer", "bool": "boolean", "str": "string"}
        props = {}
        for f in self.fields:
            p = {"type": jt[f.kind]}
            if f.ge is not None:
                p["minimum"] = f.ge
            desc = " ".join(x for x in (f.doc, f"[{f.unit}]" if f.unit else "") if x)
            if desc:
                p["description"] = desc
            props[f.name] = p
        return {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": self.suffix,
            "description": self.doc,
            "type": "object",
            "properties": props,
            "required": [f.name for f in self.fields if not f.optional],
            "additionalProperties": False,
        }

    # -- validation ---------------------------------------------------------
    def validate(self, sample: Mapping[str, Any]) -> dict:
        """Return a clean dict, or raise SampleError naming the problem."""
        if not isinstance(sample, Mapping):
            raise SampleError(f"{self.suffix}: sample is a {type(sample).__name__}, expected a map")
        out = {}
        for k in sample:
            if k not in self.by_name:
                raise SampleError(f"{self.suffix}: unknown field {short_repr(k)}")
        for f in self.fields:
            if f.name not in sample:
                if f.optional:
                    continue
                raise SampleError(f"{self.suffix}: missing field {f.name!r} ({f.kind})")
            v = sample[f.name]
            ok = _KINDS[f.kind]
            # bool is an int subclass: keep the kinds apart.
            if isinstance(v, bool) and f.kind != "bool":
                raise SampleError(f"{self.suffix}: field {f.name!r} = {v!r} is a bool, expected {f.kind}")
            if not isinstance(v, ok):
                # numpy scalars are fine
                try:
                    import numpy as np  # local: only on the slow path

                    if f.kind == "float" and isinstance(v, (np.floating, np.integer)):
                        v = float(v)
                    elif f.kind == "int" and isinstance(v, np.integer):
                        v = int(v)
                    elif f.kind == "bool" and isinstance(v, np.bool_):
                        v = bool(v)
                    else:
                        raise TypeError
                except TypeError:
                    raise SampleError(
                        f"{self.suffix}: field {f.name!r} = {short_repr(v)} is a {type(v).__name__}, expected {f.kind}"
                    ) from None
            if f.kind == "float":
                try:
                    v = float(v)
                except OverflowError:        # an int beyond any double
                    raise SampleError(f"{self.suffix}: field {f.name!r} = {short_repr(v)} is out of a double's range") from None
                if math.isnan(v):
                    if not f.optional:
                        # NaN is allowed (it means "no value") only where declared optional
                        raise SampleError(f"{self.suffix}: field {f.name!r} is NaN")
                elif math.isinf(v):
                    raise SampleError(f"{self.suffix}: field {f.name!r} = {v!r} is not finite")
                elif f.name == "t" and not -T_MAX <= v <= T_MAX:
                    raise SampleError(f"{self.suffix}: field 't' = {v!r} is beyond any run's time "
                                      f"(|t| <= {T_MAX:g} s)")
            elif f.kind == "int":
                lo = f.lo
                if not lo <= v <= INT_MAX:
                    raise SampleError(f"{self.suffix}: field {f.name!r} = {short_repr(v)} is out of range "
                                      f"[{lo}, {INT_MAX}]" + (f" ({f.counts} counts from {lo})"
                                                               if f.counts and v < lo else ""))
            out[f.name] = v
        return out


class Registry:
    def __init__(self, topics):
        self.topics = {t.suffix: t for t in topics}

    def __getitem__(self, suffix: str) -> Topic:
        try:
            return self.topics[suffix]
        except KeyError:
            raise KeyError(f"no topic declared as {suffix!r}; known: {sorted(self.topics)}") from None

    def __contains__(self, suffix):
        return suffix in self.topics

    def __iter__(self):
        return iter(self.topics.values())

    def for_key(self, key: str) -> Topic | None:
        """The topic of a full key ``hil/{vehicle}/{role}/{name}``, or None."""
        parts = key.split("/", 2)
        if len(parts) < 3 or parts[0] != "hil":
            return None
        return self.topics.get(parts[2])


def encode(topic: Topic, sample: Mapping[str, Any]) -> bytes:
    """Validate and pack a sample."""
    return msgpack.packb(topic.validate(sample), use_bin_type=True)


def decode(topic: Topic, payload: bytes | bytearray | memoryview) -> dict:
    """Unpack and validate a payload; raise SampleError on any mismatch."""
    try:
        obj = msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True)
    except Exception as e:  # msgpack raises several types
        raise SampleError(f"{topic.suffix}: payload is not valid msgpack ({error_text(e)})") from None
    return topic.validate(obj)
