"""Text formats of ASCII message fields.

A format turns one value into one or more text tokens and back:

* printf-like conversions: ``%d %i %u %x %X %f %F %e %E %g %s`` with flags,
  width and precision (``"%.2f"``, ``"%+07.3f"``, ``"%04d"``);
* NMEA 0183 position and time: ``"ddmm.mmmm"`` (latitude, degrees signed,
  two tokens: value and N/S), ``"dddmm.mmmm"`` (longitude, E/W), ``"hhmmss.ss"``
  (UTC seconds of the day), ``"ddmmyy"`` (UTC days since 1970-01-01); the
  number of ``m``/``s`` after the point is the precision;
* ``"enum"``: a table of tokens and the numbers they stand for.

Decoding is strict: a token is accepted only as the format writes it.  A
number is digits, a sign, a point, an exponent - never ``nan``, ``inf`` or hex
floats (``non_numeric`` otherwise) - and, once read, it must be spelled exactly
as the format writes that value (``malformed`` otherwise): no padding spaces
the format does not write, no leading zeros it does not write, the sign of a
``%+d``, the precision of a ``%.2f``, the case of a ``%X``.  The NMEA formats
take exactly their digits (``ddmm.mmmm``: two degree digits, two minute digits,
four decimals).  So whatever the encoder writes decodes, and nothing else.
"""
from __future__ import annotations

import datetime as _dt
import math
import re

from protocols.schema import short_repr

from .errors import ProfileError, WireError

_PRINTF = re.compile(r"^%([-+ 0#]*)(\d*)(?:\.(\d+))?([diuxXfFeEgGs])$")
_INT = re.compile(r"^[+-]?\d+$")
_UINT = re.compile(r"^\+?\d+$")
_HEX = re.compile(r"^(?:0[xX])?[0-9A-Fa-f]+$")       # '0x' as the '#' flag writes it
_FLOAT = re.compile(r"^[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?$")
_EPOCH = _dt.date(1970, 1, 1)


class TextFormat:
    ntokens = 1
    numeric = True
    integer = False

    def encode(self, value) -> list[str]:  # pragma: no cover - interface
        raise NotImplementedError

    def decode(self, tokens: list[str], message: str, field: str):  # pragma: no cover
        raise NotImplementedError

    def min_widths(self) -> list[int]:
        """The fewest characters each of its tokens is written with (a message's
        shortest length is checked against its ``max_length`` when it is loaded)."""
        return [1] * self.ntokens


def _nn(kind, text, message, field):
    return WireError(kind, text, message, field)


class Printf(TextFormat):
    def __init__(self, spec: str):
        m = _PRINTF.match(spec)
        if not m:
            raise ProfileError(f"text format {spec!r} is not a printf conversion like '%.2f' or '%d'")
        self.spec = spec
        self.conv = m.group(4)
        self.numeric = self.conv != "s"
        self.integer = self.conv in "diuxX"
        self.unsigned = self.conv in "uxX"
        self.prec = int(m.group(3)) if m.group(3) else (6 if self.conv in "fFeEgG" else 0)
        flags, width, prec = m.group(1), m.group(2), m.group(3)
        if self.unsigned:
            # as C's printf, which the device runs: '+' and ' ' are for signed conversions only
            flags = flags.replace("+", "").replace(" ", "")
        body = f"{width}{'.' + prec if prec is not None else ''}"
        conv = "d" if self.conv in "diu" else self.conv
        self._ispec = f"%{flags}{body}{conv}"
        # C writes zero without the '#' prefix ("%#x" of 0 is "0"; Python's would be "0x0")
        self._zspec = f"%{flags.replace('#', '')}{body}{conv}" if "#" in flags else self._ispec
        self._flags, self._width = flags, int(width) if width else 0

    def min_widths(self) -> list[int]:
        sign = 1 if self._flags and set(self._flags) & {"+", " "} and self.conv not in "uxXs" else 0
        if self.conv in "fF":
            n = 1 + (1 + self.prec if self.prec else 0)
        elif self.conv in "eE":
            n = 1 + (1 + self.prec if self.prec else 0) + 4          # d[.ddd]e+dd
        elif self.conv == "s":
            n = 0
        else:
            n = 1
        return [max(self._width, n + sign)]

    def encode(self, value) -> list[str]:
        if self.integer:
            v = int(round(value))
            if self.unsigned and v < 0:
                raise WireError("out_of_range", f"{v} is negative, format {self.spec} is unsigned")
            return [(self._zspec if v == 0 else self._ispec) % v]
        if self.conv == "s":
            return [self.spec % str(value)]
        text = self.spec % float(value)
        if abs(value) > 1e307 and not math.isfinite(float(text)):
            # e.g. '%.2e' writes 1.797e308 as '1.80e+308', which reads back as infinity
            raise WireError("out_of_range", f"{value!r} is written {text!r}, beyond the largest number ({self.spec})")
        return [text]

    def decode(self, tokens, message, field):
        raw = tokens[0]
        if self.conv == "s":
            return raw
        t = raw.strip(" ")      # read the number; its spelling is checked below
        if self.conv in "di":
            if not _INT.match(t):
                raise _nn("non_numeric", f"{raw!r} is not an integer ({self.spec})", message, field)
            v = int(t)
        elif self.conv == "u":
            if not _UINT.match(t):
                raise _nn("non_numeric", f"{raw!r} is not an unsigned integer ({self.spec})", message, field)
            v = int(t)
        elif self.conv in "xX":
            if not _HEX.match(t):
                raise _nn("non_numeric", f"{raw!r} is not a hexadecimal integer ({self.spec})", message, field)
            v = int(t, 16)
        else:
            if not _FLOAT.match(t):
                raise _nn("non_numeric", f"{raw!r} is not a number ({self.spec})", message, field)
            v = float(t)
            if not math.isfinite(v):
                raise _nn("non_numeric", f"{raw!r} is not finite", message, field)
        want = ((self._zspec if v == 0 else self._ispec) if self.integer else self.spec) % v
        if want != raw:
            raise _nn("malformed", f"{raw!r} is not written as format {self.spec!r} writes it ({want!r})",
                      message, field)
        return v


class NmeaAngle(TextFormat):
    """Latitude ``ddmm.mmmm,N`` or longitude ``dddmm.mmmm,E`` (NMEA 0183 §6.2)."""

    ntokens = 2

    def __init__(self, spec: str):
        self.spec = spec
        head, _, frac = spec.partition(".")
        if head not in ("ddmm", "dddmm") or set(frac) - {"m"}:
            raise ProfileError(f"NMEA angle format {spec!r}: expected 'ddmm.mmmm' or 'dddmm.mmmm'")
        self.lon = head == "dddmm"
        self.ndeg = 3 if self.lon else 2
        self.prec = len(frac)
        self.limit = 180.0 if self.lon else 90.0
        self.hemi = ("E", "W") if self.lon else ("N", "S")

    def min_widths(self) -> list[int]:
        return [self.ndeg + 2 + (1 + self.prec if self.prec else 0), 1]

    def encode(self, value):
        v = float(value)
        a = abs(v)
        d = int(a)
        m = round((a - d) * 60.0, self.prec)
        if m >= 60.0:
            d, m = d + 1, 0.0
        w = 3 + self.prec if self.prec else 2
        mins = f"{m:0{w}.{self.prec}f}"
        neg = v < 0 and (d > 0 or m > 0.0)      # a value that rounds to zero is N / E
        return [f"{d:0{self.ndeg}d}{mins}", self.hemi[1] if neg else self.hemi[0]]

    def decode(self, tokens, message, field):
        t, h = tokens[0], tokens[1]
        ip, dot, fp = t.partition(".")
        if not ip.isdigit() or len(ip) < 3 or (dot and fp and not fp.isdigit()) or not (ip + fp).isascii():
            raise _nn("non_numeric", f"{t!r} is not an NMEA {self.spec} angle", message, field)
        exact = len(ip) == self.ndeg + 2 and (len(fp) == self.prec and dot if self.prec else not dot)
        if not exact:
            decimals = f", a point and {self.prec} decimals" if self.prec else ", no point"
            raise _nn("malformed", f"{t!r} is not written as {self.spec} writes it "
                      f"({self.ndeg} degree digits, 2 minute digits{decimals})", message, field)
        deg = int(ip[:-2])
        mins = float(ip[-2:] + ("." + fp if fp else ""))
        if mins >= 60.0:
            raise _nn("out_of_range", f"{t!r}: minutes {mins} >= 60", message, field)
        v = deg + mins / 60.0
        if v > self.limit:
            raise _nn("out_of_range", f"{t!r} is beyond {self.limit} degrees", message, field)
        if h == self.hemi[1]:
            if v == 0.0:
                raise _nn("malformed", f"{t!r},{h}: zero is written {self.hemi[0]}", message, field)
            v = -v
        elif h != self.hemi[0]:
            raise _nn("malformed", f"hemisphere {h!r} is not {self.hemi[0]} or {self.hemi[1]}", message, field)
        return v


class NmeaTime(TextFormat):
    """UTC time of day ``hhmmss.ss``; the value is seconds since midnight."""

    def __init__(self, spec: str):
        head, _, frac = spec.partition(".")
        if head != "hhmmss" or set(frac) - {"s"}:
            raise ProfileError(f"time format {spec!r}: expected 'hhmmss' or 'hhmmss.ss'")
        self.spec = spec
        self.prec = len(frac)

    def min_widths(self) -> list[int]:
        return [6 + (1 + self.prec if self.prec else 0)]

    def encode(self, value):
        v = round(float(value) % 86400.0, self.prec)
        if v >= 86400.0:
            v = 0.0
        h = int(v // 3600)
        m = int((v - 3600 * h) // 60)
        s = v - 3600 * h - 60 * m
        w = 3 + self.prec if self.prec else 2
        return [f"{h:02d}{m:02d}{s:0{w}.{self.prec}f}"]

    def decode(self, tokens, message, field):
        t = tokens[0]
        ip, dot, fp = t.partition(".")
        if len(ip) != 6 or not ip.isdigit() or not ip.isascii() or (fp and not (fp.isdigit() and fp.isascii())):
            raise _nn("non_numeric", f"{t!r} is not a time hhmmss.ss", message, field)
        exact = len(fp) == self.prec and dot if self.prec else not dot
        if not exact:
            decimals = f"a point and {self.prec} decimals of a second" if self.prec else "whole seconds, no point"
            raise _nn("malformed", f"{t!r} is not written as {self.spec} writes it ({decimals})", message, field)
        h, m, s = int(ip[:2]), int(ip[2:4]), float(ip[4:] + ("." + fp if fp else ""))
        if h > 23 or m > 59 or s >= 60.0:
            raise _nn("out_of_range", f"{t!r} is not a time of day", message, field)
        return 3600.0 * h + 60.0 * m + s


class NmeaDate(TextFormat):
    """UTC date ``ddmmyy``; the value is whole days since 1970-01-01 (years 1980-2079)."""

    integer = True

    def __init__(self, spec: str):
        self.spec = spec

    def min_widths(self) -> list[int]:
        return [6]

    def encode(self, value):
        try:
            d = _EPOCH + _dt.timedelta(days=int(value))
        except (OverflowError, ValueError):
            raise WireError("out_of_range", f"date {value!r} days from 1970 is outside 1980-2079") from None
        if not 1980 <= d.year <= 2079:
            raise WireError("out_of_range", f"date {d} is outside 1980-2079")
        return [f"{d.day:02d}{d.month:02d}{d.year % 100:02d}"]

    def decode(self, tokens, message, field):
        t = tokens[0]
        if len(t) != 6 or not t.isdigit() or not t.isascii():
            raise _nn("non_numeric", f"{t!r} is not a date ddmmyy", message, field)
        dd, mm, yy = int(t[:2]), int(t[2:4]), int(t[4:])
        try:
            d = _dt.date(2000 + yy if yy < 80 else 1900 + yy, mm, dd)
        except ValueError:
            raise _nn("out_of_range", f"{t!r} is not a date", message, field) from None
        return (d - _EPOCH).days


class Enum(TextFormat):
    """A table of tokens and the numbers they stand for, e.g. ``{A = 1, V = 0}``."""

    def __init__(self, values: dict):
        if not values:
            raise ProfileError("enum format needs a non-empty 'values' table")
        if not isinstance(values, dict):
            raise ProfileError(f"enum values = {short_repr(values)} is not a table of tokens, e.g. {{ A = 1, V = 0 }}")
        self.to_num = {}
        for k, v in values.items():
            if isinstance(v, bool) or not isinstance(v, (int, float, str)):
                raise ProfileError(f"enum value {k!r} = {v!r} is not a number or a string")
            if isinstance(v, float) and not math.isfinite(v):
                raise ProfileError(f"enum value {k!r} = {v!r} is not a finite number")
            if not str(k).isascii():
                raise ProfileError(f"enum token {str(k)!r} is not ASCII text")
            self.to_num[str(k)] = v
        if len({type(v) is str for v in self.to_num.values()}) > 1:
            raise ProfileError("enum values are all numbers or all strings")
        self.text = isinstance(next(iter(self.to_num.values())), str)
        self.to_tok = {}
        for k, v in self.to_num.items():
            self.to_tok.setdefault(v, k)
        self.integer = all(isinstance(v, int) for v in self.to_num.values())
        self.spec = "enum"

    def min_widths(self) -> list[int]:
        return [min(len(t) for t in self.to_tok.values())]

    def encode(self, value):
        v = value
        if isinstance(v, float) and v.is_integer() and not self.text:
            v = int(v)
        if v not in self.to_tok:
            raise WireError("out_of_range", f"{short_repr(value)} is none of {sorted(self.to_tok)}")
        return [self.to_tok[v]]

    def decode(self, tokens, message, field):
        t = tokens[0]
        if t not in self.to_num:
            raise _nn("out_of_range", f"{t!r} is none of {sorted(self.to_num)}", message, field)
        return self.to_num[t]


def make(spec: str, values: dict | None = None) -> TextFormat:
    if spec == "enum":
        return Enum(values or {})
    if spec.startswith("%"):
        return Printf(spec)
    if spec == "ddmmyy":
        return NmeaDate(spec)
    if spec.startswith("ddmm") or spec.startswith("dddmm"):
        return NmeaAngle(spec)
    if spec.startswith("hhmmss"):
        return NmeaTime(spec)
    raise ProfileError(f"unknown text format {spec!r}")
