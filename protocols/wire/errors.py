"""The one error a wire codec raises."""
from __future__ import annotations

# Every way a datagram or a frame can be rejected.  The robustness counters of
# the receiving endpoint are keyed by these names.
KINDS = (
    "empty",            # a datagram of 0 bytes
    "truncated",        # cut short: shorter than the message needs, or no end marker
    "oversized",        # more bytes than the message (max_length, a binary frame's size) or the
                        # endpoint (max_size) allows, or bytes after the end marker
    "field_count",      # a whole ASCII message with a field too many or too few
    "checksum",         # checksum / CRC mismatch, or the checksum is missing
    "unknown_message",  # start marker, tag or sync bytes of no message this endpoint takes
    "malformed",        # a bad constant or prefix, a value not written as its field's
                        # format writes it (padding, leading zeros, sign)
    "non_numeric",      # a numeric field that does not parse, NaN or infinity
    "out_of_range",     # a value outside the field's limits
    "sender",           # a datagram from an address not on the allow-list
    "duplicate",        # the sequence number was already seen
    "reordered",        # the sequence number is older than the last accepted one
    "rate_limited",     # more datagrams than the endpoint's rate limit allows
    "encoding",         # bytes that are not the text encoding (ASCII)
    "send_only",        # a datagram to an endpoint that only sends (counted, not read; not a rejection)
)


class WireError(ValueError):
    """A message that cannot be encoded or decoded.

    ``kind`` is one of :data:`KINDS`; ``message`` and ``field`` name where the
    problem is (either may be None).  Decoders raise this and nothing else:
    a decode either returns a complete result or raises.
    """

    def __init__(self, kind: str, text: str, message: str | None = None, field: str | None = None):
        if kind not in KINDS:
            raise ValueError(f"unknown WireError kind {kind!r}")
        self.kind = kind
        self.text = text
        self.message = message
        self.field = field
        where = ""
        if message:
            where = f"message {message!r}"
            if field:
                where += f", field {field!r}"
        elif field:
            where = f"field {field!r}"
        super().__init__(f"{kind}: {where + ': ' if where else ''}{text}")

    def at(self, message: str, field: str | None) -> "WireError":
        """This error, naming ``message`` and ``field`` if it named no message yet."""
        if self.message is not None:
            return self
        return WireError(self.kind, self.text, message, field or self.field)


class ProfileError(ValueError):
    """A profile file that cannot be used; names the file and the entry."""
