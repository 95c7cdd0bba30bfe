"""The codec engine: one class per message family, built from a profile's tables.

Every message has ordered *fields*.  ``encode(values)`` turns a dict of wire
values (in the wire's units: microseconds, degrees, counts...) into bytes;
``decode(data)`` returns the complete dict of wire values or raises
:class:`WireError` - never a partial result.  ``from_sample`` / ``to_sample``
map between wire values and the Zenoh samples' fields (SI units, radians)
with each field's ``scale``/``offset`` (``wire = sample * scale + offset``)
and, where a message carries per-servo values but the sample carries mixed
commands, a linear ``mix``.
"""
from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass
from functools import cached_property

from protocols.schema import short_repr

from . import checksums, textfmt
from .errors import ProfileError, WireError

# Named scale factors a profile may write instead of a number.
SCALES = {
    "rad2deg": 180.0 / math.pi,
    "deg2rad": math.pi / 180.0,
    "ms2knots": 3600.0 / 1852.0,   # 1 knot = 1852 m/h (international nautical mile)
    "ms2kmh": 3.6,
    "rps2rpm": 60.0,
    "m2cm": 100.0,
    "m2mm": 1000.0,
    "pa2mbar": 0.01,
    "pa2bar": 1e-5,
}

_BIN_TYPES = {
    "u8": "B", "i8": "b", "u16": "H", "i16": "h", "u32": "I", "i32": "i",
    "u64": "Q", "i64": "q", "f32": "f", "f64": "d",
}
_INT_LIMITS = {t: (0, 2 ** (8 * struct.calcsize(c)) - 1) if t[0] == "u"
               else (-(2 ** (8 * struct.calcsize(c) - 1)), 2 ** (8 * struct.calcsize(c) - 1) - 1)
               for t, c in _BIN_TYPES.items() if t[0] in "ui"}


def _num(v, what, open_side: str = ""):
    """A number a profile gives: an int or a float, and finite - but for an open limit
    (``open_side`` "min": -inf, "max": inf, which stand for no limit)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ProfileError(f"{what} = {short_repr(v)} is not a number")
    try:
        x = float(v)
    except OverflowError:
        x = math.inf if v > 0 else -math.inf
    if math.isfinite(x):
        return v
    if open_side == "min" and x == -math.inf or open_side == "max" and x == math.inf:
        return x
    if open_side:
        none = "-inf" if open_side == "min" else "inf"
        raise ProfileError(f"{what} = {short_repr(v)} is not a finite number (or {none}: no limit)")
    raise ProfileError(f"{what} = {short_repr(v)} is not a finite number")


def _size(v, what, expected: str, lo: int = 1):
    """A size or a count a profile gives: an integer >= lo."""
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ProfileError(f"{what} = {short_repr(v)}: expected {expected}")
    return v


@dataclass
class WireField:
    name: str
    sample: str | None = None      # sample field (or $context name) this wire field carries
    scale: float = 1.0
    offset: float = 0.0
    wrap: float | None = None      # encode: wire value modulo wrap (e.g. 360 for a heading)
    min: float | None = None       # limits in wire units
    max: float | None = None
    const: object = None           # a literal written on encode and checked on decode
    unit: str = ""
    doc: str = ""
    sequence: bool = False         # the message's sequence number
    # ASCII
    fmt: textfmt.TextFormat | None = None
    prefix: str = ""
    # binary
    btype: str | None = None

    @cached_property
    def integer(self) -> bool:   # computed once the field is built (btype / fmt set)
        if self.btype is not None:
            return self.btype[0] in "ui"
        return bool(self.fmt and self.fmt.integer)

    def check_range(self, v, message, encoding=False):
        if self.min is not None and v < self.min or self.max is not None and v > self.max:
            raise WireError("out_of_range", f"{v!r} outside [{self.min}, {self.max}] {self.unit}".rstrip(),
                            message, self.name)


def _check_limits(message: str, name: str, key: str, in_ctx: bool, x, v: float, lo, hi, integer: bool,
                  fields) -> None:
    """Raise out_of_range when wire value v (from x) lies beyond [lo, hi] (an integer
    field: once rounded)."""
    # an integer field takes what rounds into its range; a float one, its range give or take
    # a rounding of the scale (a limit given in degrees comes back from radians)
    tol = 0.5 if integer else 1e-9 * max(1.0, abs(lo or 0.0), abs(hi or 0.0))
    if (lo is None or v >= lo - tol) and (hi is None or v <= hi + tol):
        return
    unit = next((f.unit for f in fields if f.name == name), "")
    u = f" {unit}" if unit else ""
    raise WireError("out_of_range", f"{_source(key, in_ctx)} = {x!r} is {v:g}{u} on the wire, outside "
                    f"[{'-inf' if lo is None else f'{lo:g}'}, {'inf' if hi is None else f'{hi:g}'}]{u}",
                    message, name)


def _field_from_table(t: dict, where: str, binary: bool) -> WireField:
    if not isinstance(t, dict) or "name" not in t:
        raise ProfileError(f"{where}: each field is a table with at least 'name'")
    known = {"name", "sample", "scale", "offset", "wrap", "min", "max", "const", "unit", "doc",
             "sequence", "format", "values", "prefix", "type"}
    extra = set(t) - known
    if extra:
        raise ProfileError(f"{where}, field {t['name']!r}: unknown keys {sorted(extra)}")
    if not isinstance(t["name"], str) or not t["name"]:
        raise ProfileError(f"{where}: field name = {short_repr(t['name'])}: expected a non-empty string")
    w = f"{where}, field {t['name']!r}"
    scale = t.get("scale", 1.0)
    if isinstance(scale, str):
        if scale not in SCALES:
            raise ProfileError(f"{w}: scale {scale!r} is none of {sorted(SCALES)}")
        scale = SCALES[scale]
    _num(scale, f"{w}: scale")
    if scale == 0 or not math.isfinite(1.0 / float(scale)):
        # to_sample divides by it: sample = (wire - offset) / scale
        raise ProfileError(f"{w}: scale = {scale!r}: expected a non-zero finite number (a sample is "
                           "(wire - offset) / scale)")
    wrap = t.get("wrap")
    if wrap is not None:
        _num(wrap, f"{w}: wrap")
        if wrap <= 0:
            raise ProfileError(f"{w}: wrap = {wrap!r}: expected a positive number (the period, e.g. 360 for a heading)")
    const = t.get("const")
    if const is not None and not isinstance(const, (str, bool)):
        _num(const, f"{w}: const")
    for k in ("sample", "unit", "doc", "prefix"):
        if k in t and not isinstance(t[k], str):
            raise ProfileError(f"{w}: {k} = {short_repr(t[k])}: expected a string")
    if not str(t.get("prefix", "")).isascii():
        raise ProfileError(f"{w}: prefix = {t['prefix']!r}: expected ASCII text")
    seq = t.get("sequence", False)
    if not isinstance(seq, bool):
        raise ProfileError(f"{w}: sequence = {short_repr(seq)}: expected true or false")
    f = WireField(
        name=str(t["name"]), sample=t.get("sample"), scale=float(scale),
        offset=float(_num(t.get("offset", 0.0), f"{w}: offset")),
        wrap=None if wrap is None else float(wrap),
        min=None if t.get("min") is None else _num(t["min"], f"{w}: min", "min"),
        max=None if t.get("max") is None else _num(t["max"], f"{w}: max", "max"),
        const=const, unit=str(t.get("unit", "")), doc=str(t.get("doc", "")),
        sequence=seq, prefix=str(t.get("prefix", "")),
    )
    if binary:
        bt = t.get("type", "f64")
        if bt not in _BIN_TYPES:
            raise ProfileError(f"{w}: type {bt!r} is none of {sorted(_BIN_TYPES)}")
        f.btype = bt
        if bt in _INT_LIMITS:
            lo, hi = _INT_LIMITS[bt]
            f.min = lo if f.min is None else max(f.min, lo)
            f.max = hi if f.max is None else min(f.max, hi)
        if f.const is not None:
            c = f.const
            ok = not isinstance(c, (str, bool))
            if ok and bt in _INT_LIMITS:
                # a whole number in the type's range, kept as an int (3.0 is 3); a fraction,
                # 1.5 of a u8, is refused here, not at the first message that carries it
                ok = float(c).is_integer() and _INT_LIMITS[bt][0] <= c <= _INT_LIMITS[bt][1]
                if ok:
                    f.const = int(c)
            elif ok:
                try:
                    struct.pack("<" + _BIN_TYPES[bt], c)
                except (struct.error, OverflowError):
                    ok = False
            if not ok:
                lim = _INT_LIMITS.get(bt)
                rng = f"an integer {lim[0]}..{lim[1]}" if lim else f"a number a {bt} holds"
                raise ProfileError(f"{w}: const = {short_repr(c)}: expected {rng} ({bt})")
    else:
        if f.const is None or "format" in t:
            try:
                f.fmt = textfmt.make(str(t.get("format", "%s" if f.const is not None else "%.6g")), t.get("values"))
            except ProfileError as e:
                raise ProfileError(f"{w}: {e}") from None
        if f.fmt is not None and isinstance(f.fmt, textfmt.Printf) and f.fmt.conv == "s" and f.const is None:
            raise ProfileError(f"{w}: free text fields ('%s') are only allowed as constants")
        if f.const is not None:
            # a constant is written on every message: it must be text its format writes
            try:
                toks = f.fmt.encode(f.const) if f.fmt is not None else [str(f.const)]
                if not all(x.isascii() for x in toks):
                    raise ValueError("not ASCII")
            except (WireError, TypeError, ValueError, OverflowError) as e:
                raise ProfileError(f"{w}: const = {short_repr(f.const)} is not a value format "
                                   f"{getattr(f.fmt, 'spec', '%s')!r} writes as ASCII text ({e})") from None
    if f.min is not None and f.max is not None and f.min > f.max:
        raise ProfileError(f"{w}: min {f.min} > max {f.max}")
    if isinstance(f.fmt, textfmt.Printf) and f.fmt.conv in "fF":
        # a value saturated at a limit is written on the format's grid: a limit off the
        # grid would be sent as a value beyond it, which the receiver then refuses
        for side, lim, inside in (("min", f.min, math.ceil), ("max", f.max, math.floor)):
            if lim is None or not math.isfinite(lim):
                continue
            if f.fmt.prec > 300:
                continue         # (its width is judged against the message's max_length)
            q = 10.0 ** f.fmt.prec
            if abs(lim) * q >= 2.0 ** 53:
                continue         # a double that large is a whole number of the grid's steps
            on = round(lim * q) / q
            if abs(on - lim) > 1e-9 * max(1.0, abs(lim)):
                raise ProfileError(f"{w}: {side} = {lim:g} is not a value format {f.fmt.spec!r} writes; "
                                   f"write it on the format's grid, e.g. {side} = {inside(lim * q) / q:.{f.fmt.prec}f}")
    return f


def _source(key: str, in_ctx: bool) -> str:
    """Where a wire field's value comes from, for an error message."""
    return f"${key}" if in_ctx else f"sample field {key!r}"


class Message:
    """What every message family shares: fields, sample mapping, mix."""

    kind = "?"

    def __init__(self, name: str, t: dict, where: str, topics_registry=None):
        self.name = name
        self.where = where
        self.doc = str(t.get("doc", ""))
        topic = t.get("topic", [])
        if not isinstance(topic, (str, list)) or isinstance(topic, list) and not all(isinstance(x, str) for x in topic):
            raise ProfileError(f"{where}: topic = {short_repr(topic)}: expected a topic name or a list of them")
        self.topics = [topic] if isinstance(topic, str) else list(topic)
        raw_fields = t.get("fields")
        if not isinstance(raw_fields, list) or not raw_fields:
            raise ProfileError(f"{where}: 'fields' must be a non-empty array of tables")
        self.fields = [_field_from_table(ft, where, self.kind != "ascii") for ft in raw_fields]
        for f in self.fields:
            if f.sequence:
                # the sequence number wraps at max + 1 (SeqTracker's modulus)
                if not f.integer:
                    raise ProfileError(f"{where}, field {f.name!r}: sequence = true on a field that is not an "
                                       "integer: expected an integer format (%u, %d) or type (u16...)")
                if f.max is not None and (not math.isfinite(f.max) or f.max < 1 or not float(f.max).is_integer()):
                    raise ProfileError(f"{where}, field {f.name!r}: max = {short_repr(f.max)} of a sequence field: "
                                       "expected a whole number >= 1 (the sequence wraps at max + 1)")
        names = [f.name for f in self.fields]
        if len(set(names)) != len(names):
            raise ProfileError(f"{where}: duplicate field names")
        self.by_name = {f.name: f for f in self.fields}
        seqs = [f for f in self.fields if f.sequence]
        if len(seqs) > 1:
            raise ProfileError(f"{where}: more than one sequence field")
        self.seq_field = seqs[0] if seqs else None
        # sample field kinds, from the declared topics
        self.sample_kinds = {}
        if topics_registry is not None:
            for tp in self.topics:
                if tp not in topics_registry:
                    raise ProfileError(f"{where}: topic {tp!r} is not declared in protocols/topics.py")
                for sf in topics_registry[tp].fields:
                    self.sample_kinds.setdefault(sf.name, sf.kind)
        self._load_mix(t.get("mix"), where)
        if topics_registry is not None and self.topics:
            inter = set(self.mix_out)
            for f in self.fields:
                s = f.sample
                if s and not s.startswith("$") and s not in inter and s not in self.sample_kinds:
                    raise ProfileError(f"{where}, field {f.name!r}: sample field {s!r} is in none of {self.topics}")

    def _load_mix(self, mix, where):
        self.mix_in: list[str] = []
        self.mix_out: list[str] = []
        self.mix_m = None
        self.mix_residual = 0.0         # of the last to_sample (see there)
        self.mix_pinv = None
        if mix is None:
            return
        import numpy as np

        if not isinstance(mix, dict) or "inputs" not in mix or "outputs" not in mix:
            raise ProfileError(f"{where}: mix needs 'inputs' (sample fields) and 'outputs' (a table of rows)")
        if set(mix) - {"inputs", "outputs"}:
            raise ProfileError(f"{where}: mix: unknown keys {sorted(set(mix) - {'inputs', 'outputs'})}")
        ins = mix["inputs"]
        if not isinstance(ins, list) or not ins or not all(isinstance(x, str) for x in ins):
            raise ProfileError(f"{where}: mix.inputs = {short_repr(ins)}: expected a non-empty list of sample fields")
        self.mix_in = list(ins)
        outs = mix["outputs"]
        if not isinstance(outs, dict) or not outs:
            raise ProfileError(f"{where}: mix.outputs must be a table name = [coefficients]")
        rows = []
        for k, row in outs.items():
            if not isinstance(row, list) or len(row) != len(self.mix_in):
                raise ProfileError(f"{where}: mix row {k!r} needs {len(self.mix_in)} coefficients")
            rows.append([float(_num(c, f"{where}: mix row {k!r}")) for c in row])
            self.mix_out.append(str(k))
        self.mix_m = np.array(rows)
        if np.linalg.matrix_rank(self.mix_m) < len(self.mix_in):
            raise ProfileError(f"{where}: mix matrix has rank below {len(self.mix_in)}; inputs cannot be recovered")
        self.mix_pinv = np.linalg.pinv(self.mix_m)
        # the same matrices as rows of Python floats: a 4x3 product costs less in
        # plain Python than a NumPy call on every message
        self._mix_rows = tuple(tuple(float(c) for c in r) for r in self.mix_m)
        self._pinv_rows = tuple(tuple(float(c) for c in r) for r in self.mix_pinv)

    # -- sample mapping ----------------------------------------------------
    def from_sample(self, sample: dict, ctx: dict | None = None, saturate: bool = True) -> dict:
        """Wire values from sample fields (SI) and context values ($name).
        Values beyond a field's limits are saturated, as the device would; with
        ``saturate=False`` (an operator's command, which must go out as given or
        not at all) such a value raises WireError ``out_of_range`` instead."""
        ctx = ctx or {}
        src = sample
        if self.mix_m is not None:
            src = dict(sample)
            try:
                vin = [float(src[n]) for n in self.mix_in]
            except KeyError as e:
                raise WireError("malformed", f"sample has no {e.args[0]!r} for the mix", self.name) from None
            for n, row in zip(self.mix_out, self._mix_rows):
                src[n] = sum([c * x for c, x in zip(row, vin)])   # an overflow is inf, judged below
        out = {}
        for name, const, key, in_ctx, text_ok, scale, offset, wrap, lo, hi, integer in self._from_plan:
            if const is not None:
                out[name] = const
                continue
            if key is None:
                raise WireError("malformed", "field has no sample mapping and no constant", self.name, name)
            if in_ctx:
                if key not in ctx:
                    raise WireError("malformed", f"no context value {'$' + key!r}", self.name, name)
                v = ctx[key]
            elif key in src:
                v = src[key]
            else:
                raise WireError("malformed", f"sample has no field {key!r}", self.name, name)
            if isinstance(v, str):
                if not text_ok:
                    raise WireError("non_numeric", f"{_source(key, in_ctx)} = {v!r} is text, the field is numeric",
                                    self.name, name)
                out[name] = v
                continue
            x = v
            v = float(x) * scale + offset
            if v - v != 0.0:                         # NaN or an infinity
                raise WireError("non_numeric", f"{_source(key, in_ctx)} = {x!r}: value {v!r} is not finite",
                                self.name, name)
            if wrap:
                v = v % wrap
            if not saturate:
                _check_limits(self.name, name, key, in_ctx, x, v, lo, hi, integer, self.fields)
            if lo is not None and v < lo:
                v = lo
            if hi is not None and v > hi:
                v = hi
            if integer:
                v = int(round(v))
                if lo is not None and v < lo:
                    v = math.ceil(lo)
                if hi is not None and v > hi:
                    v = math.floor(hi)
            out[name] = v
        return out

    @cached_property
    def _from_plan(self) -> list:
        """Each field's mapping as one tuple (built on first use, after the fields are final)."""
        plan = []
        for f in self.fields:
            key = f.sample
            in_ctx = key is not None and key.startswith("$")
            plan.append((f.name, f.const, key[1:] if in_ctx else key, in_ctx,
                         isinstance(f.fmt, textfmt.Enum) and f.fmt.text, f.scale, f.offset, f.wrap,
                         f.min, f.max, f.integer))
        return plan

    @cached_property
    def _to_plan(self) -> list:
        """(wire name, sample field, offset, scale) of the fields a sample gets (first one wins)."""
        plan, seen = [], set()
        for f in self.fields:
            if f.sample is None or f.sample.startswith("$") or f.sample in seen:
                continue
            seen.add(f.sample)
            plan.append((f.name, f.sample, f.offset, f.scale))
        return plan

    def to_sample(self, wire: dict) -> dict:
        """Sample fields (SI) from decoded wire values; mix inputs recovered by least squares
        (``mix_residual``: how far, at most, an output of the mix is from what came: the part
        of a command the inputs cannot express, e.g. four fins set in no rudder, elevator and
        roll, which the fit leaves out; 0 for a message without a mix)."""
        out = {}
        for name, key, offset, scale in self._to_plan:
            v = wire[name]
            out[key] = v if isinstance(v, str) else (v - offset) / scale
        self.mix_residual = 0.0
        if self.mix_m is not None:
            vout = [float(out.pop(n)) for n in self.mix_out]
            vin = []
            for n, row in zip(self.mix_in, self._pinv_rows):
                out[n] = sum([c * x for c, x in zip(row, vout)])
                vin.append(out[n])
            self.mix_residual = max(abs(sum([c * x for c, x in zip(row, vin)]) - v)
                                    for row, v in zip(self._mix_rows, vout))
        for k, v in out.items():
            kind = self.sample_kinds.get(k, "float")
            if isinstance(v, str):
                continue
            if kind == "bool":
                out[k] = bool(round(v))
            elif kind == "int":
                out[k] = int(round(v))
            else:
                out[k] = float(v)
        return out

    def wire_values_ok(self, values: dict):
        missing = [f.name for f in self.fields if f.const is None and f.name not in values]
        if missing:
            raise WireError("malformed", f"no value for fields {missing}", self.name)

    def _check_value(self, f: WireField, v):
        if f.const is not None:
            return
        tv = type(v)
        if tv is float or tv is int:            # the common case, in a few operations
            if tv is float and v - v != 0.0:
                raise WireError("non_numeric", f"{v!r} is not finite", self.name, f.name)
            if f.min is not None and v < f.min or f.max is not None and v > f.max:
                f.check_range(v, self.name)
            return
        if isinstance(v, str) and isinstance(f.fmt, textfmt.Enum) and f.fmt.text:
            try:
                f.fmt.encode(v)
            except WireError as e:
                raise e.at(self.name, f.name) from None
            return
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise WireError("non_numeric", f"{v!r} is not a number", self.name, f.name)
        if isinstance(v, float) and not math.isfinite(v):
            raise WireError("non_numeric", f"{v!r} is not finite", self.name, f.name)
        f.check_range(v, self.name)


class AsciiMessage(Message):
    """Text message: ``start tag sep f1 sep f2 ... [*hh] end``."""

    kind = "ascii"

    def __init__(self, name, t, where, topics_registry=None):
        super().__init__(name, t, where, topics_registry)
        self.start = str(t.get("start", ""))
        self.tag = str(t.get("tag", ""))
        self.sep = str(t.get("separator", ","))
        self.end = str(t.get("end", "\r\n"))
        self.checksum = str(t.get("checksum", "none"))
        self.cs_prefix = str(t.get("checksum_prefix", "*"))
        for k in ("start", "tag", "separator", "end", "checksum", "checksum_prefix"):
            if k in t and not (isinstance(t[k], str) and t[k].isascii()):
                raise ProfileError(f"{where}: {k} = {short_repr(t[k])}: expected ASCII text")
        self.max_length = _size(t.get("max_length", 256), f"{where}: max_length",
                                "a positive integer (the longest message accepted, in bytes)")
        if self.checksum != "none" and (self.checksum not in checksums.ALGORITHMS
                                        or checksums.ALGORITHMS[self.checksum][1] != 1):
            raise ProfileError(f"{where}: ASCII checksum {self.checksum!r} is none of none, xor8, nmea, sum8")
        if self.checksum != "none" and not self.cs_prefix:
            raise ProfileError(f"{where}: checksum_prefix = '': expected the marker before the checksum, e.g. '*'")
        if not self.start and not self.tag:
            raise ProfileError(f"{where}: an ASCII message needs a 'start' marker or a 'tag'")
        if not self.sep:
            missing = [f.name for f in self.fields if not f.prefix]
            if missing:
                raise ProfileError(f"{where}: without a separator every field needs a 'prefix' (not {missing})")
            if any(f.fmt and f.fmt.ntokens != 1 for f in self.fields):
                raise ProfileError(f"{where}: without a separator every field is a single token")
        self.ntokens = sum(f.fmt.ntokens if f.fmt else 1 for f in self.fields)
        head = self.start + self.tag
        if self.tag and self.sep:
            head += self.sep
        if not self.sep:
            head += self.fields[0].prefix
        self.ident = head.encode("ascii")
        self.min_size = self._shortest()
        if self.max_length < self.min_size:
            raise ProfileError(f"{where}: max_length = {self.max_length}: the shortest {name!r} its fields write is "
                               f"{self.min_size} bytes; expected an integer >= {self.min_size}")
        self._fast = _AsciiFast.build(self)

    def _shortest(self) -> int:
        """The fewest bytes a message of this kind is written with (as encode writes it)."""
        toks = []
        for f in self.fields:
            if f.const is not None:
                tk = f.fmt.encode(f.const) if f.fmt is not None else [str(f.const)]
                widths = [len(x) for x in tk]
            else:
                widths = f.fmt.min_widths()
            widths[0] += len(f.prefix)
            toks += widths
        n = len(self.start) + len(self.tag) + (len(self.sep) if self.tag and self.sep else 0)
        n += sum(toks) + len(self.sep) * (len(toks) - 1)
        if self.checksum != "none":
            n += len(self.cs_prefix) + 2
        return n + len(self.end)

    def _cs(self, body: bytes) -> str:
        fn, _ = checksums.ALGORITHMS[self.checksum]
        return f"{fn(body):02X}"

    def encode(self, values: dict) -> bytes:
        fast = self._fast
        if fast is not None:
            data = fast.encode(values)
            if data is not None:
                return data
        self.wire_values_ok(values)
        toks = []
        for f in self.fields:
            if f.const is not None and f.fmt is None:
                toks.append(f.prefix + str(f.const))
                continue
            v = f.const if f.const is not None else values[f.name]
            if f.const is None:
                self._check_value(f, v)
            try:
                tk = f.fmt.encode(v)
            except WireError as e:
                raise e.at(self.name, f.name) from None
            for x in tk:
                if self.sep and self.sep in x or self.cs_prefix and self.checksum != "none" and self.cs_prefix in x:
                    raise WireError("malformed", f"token {x!r} contains a delimiter", self.name, f.name)
            tk[0] = f.prefix + tk[0]
            toks.extend(tk)
        body = self.tag + (self.sep if self.tag and self.sep else "") + self.sep.join(toks)
        text = body
        if self.checksum != "none":
            text += self.cs_prefix + self._cs(body.encode("ascii"))
        return (self.start + text + self.end).encode("ascii")

    def decode(self, data: bytes) -> dict:
        fast = self._fast
        if fast is not None:
            out = fast.decode(data)
            if out is not None:
                return out
        n = self.name
        if not data:
            raise WireError("empty", "a datagram of 0 bytes", n)
        if len(data) > self.max_length:
            raise WireError("oversized", f"{len(data)} bytes, at most {self.max_length}", n)
        try:
            text = bytes(data).decode("ascii")
        except UnicodeDecodeError as e:
            raise WireError("encoding", f"byte {e.start} is not ASCII", n) from None
        if not text.startswith(self.start):
            raise WireError("unknown_message", f"does not start with {self.start!r}", n)
        text = text[len(self.start):]
        if self.end:
            i = text.find(self.end)
            if i < 0:
                # a prefix of the end marker at the very end is a cut-off message
                raise WireError("truncated", f"no end marker {self.end!r}", n)
            if i + len(self.end) != len(text):
                raise WireError("oversized", f"{len(text) - i - len(self.end)} bytes after the end marker", n)
            text = text[:i]
        if self.checksum != "none":
            j = text.rfind(self.cs_prefix)
            if j < 0:
                raise WireError("checksum", f"no checksum ({self.cs_prefix}hh)", n)
            got = text[j + len(self.cs_prefix):]
            text = text[:j]
            if len(got) != 2 or any(c not in "0123456789ABCDEF" for c in got):
                # the encoder writes two upper-case hex digits (as NMEA 0183): nothing else is taken
                raise WireError("checksum", f"checksum {got!r} is not two upper-case hex digits", n)
            want = self._cs(text.encode("ascii"))
            if got != want:
                raise WireError("checksum", f"checksum {got} != computed {want}", n)
        head = self.tag + (self.sep if self.tag and self.sep else "")
        if not text.startswith(head):
            raise WireError("unknown_message", f"tag is not {self.tag!r}", n)
        body = text[len(head):]
        if self.sep:
            toks = body.split(self.sep) if body or self.ntokens else []
            if len(toks) != self.ntokens:
                # a whole message (end marker and checksum in place) with a field too few or too many
                d = len(toks) - self.ntokens
                more = f"{abs(d)} too {'many' if d > 0 else 'few'}"
                raise WireError("field_count", f"{len(toks)} fields, expected {self.ntokens} ({more})", n)
        else:
            toks = []
            pos = 0
            for i, f in enumerate(self.fields):
                if not body.startswith(f.prefix, pos):
                    if pos >= len(body):
                        raise WireError("field_count", f"the message ends before field {f.name!r} "
                                        f"(prefix {f.prefix!r})", n, f.name)
                    raise WireError("malformed", f"expected {f.prefix!r} at character {pos}", n, f.name)
                pos += len(f.prefix)
                if i + 1 < len(self.fields):
                    g = self.fields[i + 1]
                    nxt = body.find(g.prefix, pos)
                    if nxt < 0:
                        # a whole message (end marker and checksum in place) without that field
                        raise WireError("field_count", f"no field {g.name!r} (prefix {g.prefix!r}) after "
                                        f"field {f.name!r}", n, g.name)
                else:
                    nxt = len(body)
                toks.append(body[pos:nxt])
                pos = nxt
        out = {}
        k = 0
        for f in self.fields:
            nt = f.fmt.ntokens if f.fmt else 1
            tk = toks[k:k + nt]
            k += nt
            if self.sep and f.prefix:
                if not tk[0].startswith(f.prefix):
                    raise WireError("malformed", f"expected prefix {f.prefix!r}", n, f.name)
                tk = [tk[0][len(f.prefix):]] + tk[1:]
            if f.const is not None:
                want = f.fmt.encode(f.const) if f.fmt else [str(f.const)]
                if tk != want:
                    raise WireError("malformed", f"{','.join(tk)!r} is not the constant {','.join(want)!r}", n, f.name)
                out[f.name] = f.const
                continue
            v = f.fmt.decode(tk, n, f.name)
            f.check_range(v, n)
            out[f.name] = v
        return out


# --- the ASCII fast path -------------------------------------------------------
_NUM_CHARS = set("0123456789+-.eE ")
_NAT = rb"(?:0|[1-9][0-9]*)"


def _strict_token_re(fm: textfmt.Printf) -> bytes | None:
    """A regular expression group matching exactly what ``fm`` writes (and so what
    its decoder takes), for the conversions the fast path handles: ``%d %i %u``
    and ``%f %F`` with at most the ``+`` flag and a precision.  None for any other
    (padding, widths, ``%e %g``...): such a message keeps the field-by-field code.
    A float's digits are capped at 15 significant ones, where a decimal is sure to
    come back from a double as the same text; a longer one goes to the generic code."""
    mt = textfmt._PRINTF.match(fm.spec)
    flags, width, prec, conv = mt.groups()
    if width or set(flags) - {"+"}:
        return None
    plus = "+" in flags
    if conv in "di":
        return rb"(\+0|[+-][1-9][0-9]*)" if plus else rb"(0|-?[1-9][0-9]*)"
    if conv == "u":
        return None if plus else rb"(0|[1-9][0-9]*)"
    if conv in "fF":
        p = 6 if prec is None else int(prec)
        if p > 14:
            return None
        frac = rb"\.[0-9]{%d}" % p if p else b""
        sign = rb"[+-]" if plus else rb"-?"
        return rb"(" + sign + rb"(?:0|[1-9][0-9]{0,%d})" % (14 - p) + frac + rb")"
    return None


class _AsciiFast:
    """One message's ASCII codec as a single regular expression (decode) and a
    single printf format (encode), for the common message: a separator, every
    field a constant or a printf conversion ``%d %i %u %f %F`` with at most the
    ``+`` flag and a precision, no field prefixes.  The expression matches
    exactly what each conversion writes (see :func:`_strict_token_re`) and the
    checksum in upper case, as the generic decoder's strict rules take them.

    It only ever *accepts*: anything it does not take at once (a syntax error,
    a value out of its limits, a missing field...) returns None and the message's
    generic code decides, and raises the WireError that names the field.  So
    the results are the generic code's, only faster
    (tests/unit/test_wire_fast_path.py holds the two to the same outcomes)."""

    __slots__ = ("m", "rx", "fmt", "fields", "consts", "cs", "cs_prefix", "end", "start",
                 "max_length", "lo", "hi")

    @classmethod
    def build(cls, m: "AsciiMessage"):
        if not m.sep or (m.checksum != "none" and not m.cs_prefix):
            return None
        for delim in (m.sep, m.start, m.end, m.cs_prefix if m.checksum != "none" else ""):
            if set(delim) & _NUM_CHARS:
                return None          # a delimiter a number could contain: the generic code splits
        if set(m.tag) & _NUM_CHARS and m.tag:
            return None
        head = m.start + m.tag + (m.sep if m.tag else "")
        rx = [re.escape(head.encode("ascii"))]
        fmt = [head.replace("%", "%%")]
        fields, consts = [], {}
        for i, f in enumerate(m.fields):
            if f.prefix:
                return None
            sep_rx = re.escape(m.sep.encode("ascii")) if i else b""
            sep_fmt = m.sep.replace("%", "%%") if i else ""
            if f.const is not None:
                tok = [str(f.const)] if f.fmt is None else f.fmt.encode(f.const)
                if len(tok) != 1 or any(d and d in tok[0] for d in (m.sep, m.start, m.end, m.cs_prefix)):
                    return None      # a constant the generic code splits or refuses: it decides
                rx.append(sep_rx + re.escape(tok[0].encode("ascii")))
                fmt.append(sep_fmt + tok[0].replace("%", "%%"))
                consts[f.name] = f.const
                continue
            fm = f.fmt
            if not isinstance(fm, textfmt.Printf) or fm.conv in "xXs":
                return None
            tok_rx = _strict_token_re(fm)
            if tok_rx is None:
                return None          # a conversion the strict expression does not cover
            kind = "float" if not fm.integer else ("uint" if fm.conv == "u" else "int")
            rx.append(sep_rx + tok_rx)
            fmt.append(sep_fmt + (fm._ispec if fm.integer else fm.spec))
            fields.append((f.name, kind, fm.unsigned))
        self = cls()
        self.m = m
        self.start = m.start
        self.end = m.end
        self.max_length = m.max_length
        self.cs = checksums.ALGORITHMS[m.checksum][0] if m.checksum != "none" else None
        self.cs_prefix = m.cs_prefix
        tail = b""
        if self.cs is not None:
            tail += re.escape(m.cs_prefix.encode("ascii")) + rb"([0-9A-F]{2})"     # upper case, as written
        tail += re.escape(m.end.encode("ascii"))
        self.rx = re.compile(b"".join(rx) + tail, re.DOTALL)
        self.fmt = "".join(fmt)
        self.fields = fields
        self.consts = consts
        by = m.by_name
        self.lo = [by[n].min for n, _, _ in fields]
        self.hi = [by[n].max for n, _, _ in fields]
        return self

    def decode(self, data):
        if type(data) is not bytes or len(data) > self.max_length:
            return None
        mt = self.rx.fullmatch(data)
        if mt is None:
            return None
        g = mt.groups()
        if self.cs is not None:
            body = data[len(self.start):mt.start(len(g)) - len(self.cs_prefix)]
            if int(g[-1], 16) != self.cs(body):
                return None
        out = dict(self.consts) if self.consts else {}
        lo, hi = self.lo, self.hi
        for i, (name, kind, _) in enumerate(self.fields):
            if kind == "float":
                v = float(g[i])
                if v - v != 0.0:
                    return None
            else:
                v = int(g[i])
            a, b = lo[i], hi[i]
            if a is not None and v < a or b is not None and v > b:
                return None
            out[name] = v
        if self.consts:     # in the message's field order, as the generic decoder builds it
            out = {f.name: out[f.name] for f in self.m.fields}
        return out

    def encode(self, values: dict):
        vals = []
        lo, hi = self.lo, self.hi
        try:
            for i, (name, kind, unsigned) in enumerate(self.fields):
                v = values[name]
                tv = type(v)
                if tv is not float and tv is not int:
                    return None
                if tv is float and v - v != 0.0:
                    return None
                a, b = lo[i], hi[i]
                if a is not None and v < a or b is not None and v > b:
                    return None
                if kind != "float":
                    v = int(round(v))
                    if unsigned and v < 0:
                        return None
                else:
                    v = float(v)
                vals.append(v)
        except KeyError:
            return None
        text = self.fmt % tuple(vals)
        if self.cs is not None:
            b = text.encode("ascii")
            text += f"{self.cs_prefix}{self.cs(b[len(self.start):]):02X}"
        return (text + self.end).encode("ascii")


class BinaryMessage(Message):
    """Binary frame: ``sync | fields (struct layout) | checksum``; fixed length."""

    kind = "binary"

    def __init__(self, name, t, where, topics_registry=None):
        super().__init__(name, t, where, topics_registry)
        end = t.get("endian", "little")
        if end not in ("little", "big"):
            raise ProfileError(f"{where}: endian {end!r} is not 'little' or 'big'")
        self.endian = "<" if end == "little" else ">"
        try:
            self.sync = bytes.fromhex(str(t.get("sync", "")))
        except ValueError:
            raise ProfileError(f"{where}: sync {t.get('sync')!r} is not hex bytes like 'A5 5A'") from None
        self.checksum = str(t.get("checksum", "none"))
        if self.checksum != "none" and self.checksum not in checksums.ALGORITHMS:
            raise ProfileError(f"{where}: checksum {self.checksum!r} is none of {sorted(checksums.ALGORITHMS)}")
        covers = t.get("checksum_covers", "after_sync")
        if covers not in ("after_sync", "all"):
            raise ProfileError(f"{where}: checksum_covers = {short_repr(covers)}: expected 'after_sync' or 'all'")
        self.cs_covers_sync = covers == "all"
        for f in self.fields:
            if f.btype == "f32":
                # a limit is checked on the decoded single: widen it by its own f32 rounding,
                # so that a value sent at the limit is not refused once rounded (a limit beyond
                # the largest single is kept: no single lies beyond it)
                def r32(x):
                    try:
                        return struct.unpack("<f", struct.pack("<f", x))[0]
                    except OverflowError:
                        return x
                if f.min is not None:
                    f.min = min(f.min, r32(f.min))
                if f.max is not None:
                    f.max = max(f.max, r32(f.max))
        self.body = struct.Struct(self.endian + "".join(_BIN_TYPES[f.btype] for f in self.fields))
        self.cs_width = checksums.ALGORITHMS[self.checksum][1] if self.checksum != "none" else 0
        self.cs_struct = struct.Struct(self.endian + {1: "B", 2: "H"}.get(self.cs_width, "B"))
        self.size = len(self.sync) + self.body.size + self.cs_width
        self.min_size = self.size
        if "max_length" in t and t["max_length"] != self.size:
            raise ProfileError(f"{where}: max_length = {short_repr(t['max_length'])}: a {self.kind} message is as "
                               f"long as its fields make it, {self.size} bytes; expected max_length = {self.size} "
                               "or none")
        # identification: sync plus the leading constant fields
        ident = bytearray(self.sync)
        off = 0
        for f in self.fields:
            if f.const is None:
                break
            s = struct.Struct(self.endian + _BIN_TYPES[f.btype])
            try:
                ident += s.pack(f.const)
            except struct.error as e:
                raise ProfileError(f"{where}, field {f.name!r}: const {f.const!r} does not fit {f.btype} ({e})") from None
            off += s.size
        self.ident = bytes(ident)
        if not self.ident and self.kind == "binary":
            raise ProfileError(f"{where}: a binary message needs 'sync' bytes or a leading constant field")

    @cached_property
    def _bplan(self) -> list:
        """(field, name, const, integer, min, max) of each field (built on first use,
        after the f32 limits are widened)."""
        return [(f, f.name, f.const, f.integer, f.min, f.max) for f in self.fields]

    def encode(self, values: dict) -> bytes:
        plan = self._bplan
        vals = []
        try:
            for f, name, const, integer, lo, hi in plan:     # the common case, in a few operations
                if const is not None:
                    if integer and type(const) is not int:
                        raise LookupError     # a float constant of an integer field: the checks convert it
                    vals.append(const)
                    continue
                v = values[name]
                tv = type(v)
                if tv is int or (tv is float and v - v == 0.0 and (not integer or v == int(v))):
                    if lo is not None and v < lo or hi is not None and v > hi:
                        raise LookupError
                    vals.append(int(v) if integer else v)
                else:
                    raise LookupError
        except LookupError:       # a missing field or a value to judge: the field by field checks
            vals = None
        if vals is None:
            vals = self._encode_checked(values)
        return self._frame(vals)

    def _frame(self, vals: list) -> bytes:
        """sync | the packed values | checksum."""
        try:
            body = self.body.pack(*vals)
        except (struct.error, OverflowError) as e:
            raise WireError("out_of_range", str(e), self.name) from None
        frame = self.sync + body
        if self.cs_width:
            fn, _ = checksums.ALGORITHMS[self.checksum]
            frame += self.cs_struct.pack(fn(frame if self.cs_covers_sync else body))
        return frame

    def _encode_checked(self, values: dict) -> list:
        self.wire_values_ok(values)
        vals = []
        for f in self.fields:
            v = f.const if f.const is not None else values[f.name]
            self._check_value(f, v)
            if f.integer:
                if isinstance(v, float):
                    if v != int(v):
                        raise WireError("out_of_range", f"{v!r} is not an integer ({f.btype})", self.name, f.name)
                    v = int(v)
            vals.append(v)
        return vals

    def decode(self, data: bytes) -> dict:
        n = self.name
        data = bytes(data)
        if not data:
            raise WireError("empty", "a datagram of 0 bytes", n)
        if len(data) < self.size:
            raise WireError("truncated", f"{len(data)} bytes, expected {self.size}", n)
        if len(data) > self.size:
            raise WireError("oversized", f"{len(data)} bytes, expected {self.size}", n)
        if not data.startswith(self.ident):
            raise WireError("unknown_message", f"does not start with {self.ident.hex(' ')}", n)
        ls = len(self.sync)
        body = data[ls:ls + self.body.size]
        if self.cs_width:
            fn, _ = checksums.ALGORITHMS[self.checksum]
            (got,) = self.cs_struct.unpack(data[ls + self.body.size:])
            want = fn(data[:ls + self.body.size] if self.cs_covers_sync else body)
            if got != want:
                raise WireError("checksum", f"{self.checksum} {got:#06x} != computed {want:#06x}", n)
        vals = self.body.unpack(body)
        out = {}
        plan = self._bplan
        for (f, name, const, integer, lo, hi), v in zip(plan, vals):
            if const is None and (integer or v - v == 0.0) and not (lo is not None and v < lo or hi is not None and v > hi):
                out[name] = v                          # the common case
                continue
            if f.const is not None:
                if v != f.const:
                    raise WireError("malformed", f"{v!r} is not the constant {f.const!r}", n, f.name)
            elif not f.integer and not math.isfinite(v):
                raise WireError("non_numeric", f"{v!r} is not finite", n, f.name)
            else:
                f.check_range(v, n)
            out[f.name] = v
        return out


class DoublesMessage(BinaryMessage):
    """A fixed array of IEEE-754 doubles (the Simulink 'double' packets); no sync, no checksum."""

    kind = "doubles"

    def __init__(self, name, t, where, topics_registry=None):
        t = dict(t)
        fl = []
        if not isinstance(t.get("fields"), list):
            raise ProfileError(f"{where}: 'fields' must be a non-empty array of field names or tables")
        for ft in t["fields"]:
            if not isinstance(ft, (str, dict)):
                raise ProfileError(f"{where}: field {short_repr(ft)}: expected a name or a table")
            ft = {"name": ft} if isinstance(ft, str) else dict(ft)
            if ft.get("type", "f64") != "f64":
                raise ProfileError(f"{where}: a doubles message holds only f64 fields")
            ft["type"] = "f64"
            fl.append(ft)
        t["fields"] = fl
        if "sync" in t or "checksum" in t:
            raise ProfileError(f"{where}: a doubles message has no sync or checksum (use kind = 'binary')")
        super().__init__(name, t, where, topics_registry)


FAMILIES = {"ascii": AsciiMessage, "binary": BinaryMessage, "doubles": DoublesMessage}


def build_message(name: str, t: dict, where: str, topics_registry=None) -> Message:
    if not isinstance(t, dict):
        raise ProfileError(f"{where}: a message is a table")
    kind = t.get("kind")
    if not isinstance(kind, str) or kind not in FAMILIES:
        raise ProfileError(f"{where}: kind {kind!r} is none of {sorted(FAMILIES)}")
    known = {"kind", "doc", "topic", "fields", "mix", "start", "tag", "separator", "end", "checksum",
             "checksum_prefix", "max_length", "endian", "sync", "checksum_covers"}
    extra = set(t) - known
    if extra:
        raise ProfileError(f"{where}: unknown keys {sorted(extra)}")
    return FAMILIES[kind](name, t, where, topics_registry)


def identify(messages: list[Message], data: bytes) -> Message:
    """The message of ``messages`` that ``data`` is, by its identifying head
    (ASCII start+tag, binary sync+id) or, for doubles, its length."""
    if not data:
        raise WireError("empty", "a datagram of 0 bytes")
    best = None
    short = None
    for m in messages:
        if m.ident:
            if data.startswith(m.ident):
                if best is None or len(m.ident) > len(best.ident):
                    best = m
            elif len(data) < len(m.ident) and m.ident.startswith(bytes(data)):
                short = m
    dbl = [m for m in messages if not m.ident]
    if best is not None:
        if getattr(best, "size", None) not in (None, len(data)):
            # a raw-doubles packet whose first bytes happen to look like a frame head
            for m in dbl:
                if m.size == len(data):
                    return m
        return best
    for m in dbl:
        if len(data) == m.size:
            return m
    framed = [m for m in messages if m.ident]
    if len(dbl) == 1 and not framed:
        return dbl[0]                # its decoder names the length it expected
    if short is not None:
        raise WireError("truncated", f"{len(data)} bytes: only the start of message {short.name!r}", short.name)
    head = bytes(data[:12])
    sizes = "".join(f"; not the {m.size} bytes of {m.name!r}" for m in dbl)
    raise WireError("unknown_message", f"{len(data)} bytes: no message of {[m.name for m in framed]} starts with "
                                       f"{head!r}{sizes}")
