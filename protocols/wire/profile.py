"""Profiles: a directory of TOML files describing every message a controller
(or a platform) speaks and the endpoints they travel through.

A profile file holds::

    name = "pirajuba"
    include = ["gps.toml", ...]        # further files of [messages.*] in the same directory
    [context]  utc_epoch = "2026-01-01T12:00:00Z"
    [endpoints.NAME]  transport, local, remote, allow, send, receive, baud, rate_hz, ...
    [messages.NAME]   kind = "ascii" | "binary" | "doubles", fields = [...], ...

See docs/wire-protocol.md for every key.
"""
from __future__ import annotations

import datetime as _dt
import ipaddress
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from protocols.schema import short_repr

from .codec import Message, build_message, identify
from .errors import ProfileError, WireError

PROFILES_DIR = Path(__file__).resolve().parent.parent / "profiles"
MAX_DATAGRAM = 65535       # the largest max_size: no UDP datagram is longer


def parse_addr(s: str, where: str) -> tuple[str, int]:
    if not isinstance(s, str) or ":" not in s:
        raise ProfileError(f"{where}: address {s!r} is not 'host:port'")
    host, _, port = s.rpartition(":")
    if not (port.isascii() and port.isdigit()):
        raise ProfileError(f"{where}: port {port!r} is not a number")
    p = int(port)
    if not 0 <= p <= 65535:
        raise ProfileError(f"{where}: port {p} outside 0..65535")
    return host.strip("[]"), p


@dataclass
class Endpoint:
    name: str
    transport: str = "udp"               # "udp" | "pty"
    local: tuple[str, int] = ("127.0.0.1", 0)   # the testbench's socket
    remote: tuple[str, int] | None = None       # the controller's socket (where we send)
    allow: list[str] = field(default_factory=lambda: ["127.0.0.1"])  # senders accepted
    send: list[str] = field(default_factory=list)      # messages the testbench sends
    receive: list[str] = field(default_factory=list)   # messages the testbench accepts
    baud: int = 0                # pty: line rate (bit/s, 8N1 = 10 bits a byte); 0 = unpaced
    rate_hz: float = 0.0         # most messages per second of each kind sent (0 = every sample)
    max_rate: float = 1000.0     # most datagrams per second accepted (flood limit)
    max_size: int = 1024         # largest datagram accepted
    doc: str = ""

    _KEYS = {"transport", "local", "remote", "allow", "send", "receive", "baud", "rate_hz",
             "max_rate", "max_size", "doc"}

    @classmethod
    def from_table(cls, name: str, t: dict, where: str) -> "Endpoint":
        if not isinstance(t, dict):
            raise ProfileError(f"{where}: endpoint {name!r} is not a table")
        extra = set(t) - cls._KEYS
        if extra:
            raise ProfileError(f"{where}: endpoint {name!r}: unknown keys {sorted(extra)}")
        e = cls(name)
        w = f"{where}: endpoint {name!r}"
        e.transport = str(t.get("transport", "udp"))
        if e.transport not in ("udp", "pty"):
            raise ProfileError(f"{w}: transport {e.transport!r} is not 'udp' or 'pty'")
        if "local" in t:
            e.local = parse_addr(t["local"], w + ", local")
        if t.get("remote"):
            e.remote = parse_addr(t["remote"], w + ", remote")
        allow = t.get("allow", e.allow)
        if not isinstance(allow, list) or not all(isinstance(a, str) for a in allow):
            raise ProfileError(f"{w}: allow = {allow!r} is not a list of addresses")
        for a in allow:
            if a in ("*", "any"):
                continue
            try:
                ipaddress.ip_network(a, strict=False)
            except ValueError:
                # not an address or a network: a host name, then (resolved when the endpoint opens)
                if re.fullmatch(r"[0-9./:]+", a) or not re.fullmatch(r"[A-Za-z0-9_]([A-Za-z0-9_.-]*[A-Za-z0-9_])?", a):
                    raise ProfileError(f"{w}: allow entry {a!r} is not an IP address, a network "
                                       "(192.168.0.0/24), a host name or '*'") from None
        e.allow = list(allow)
        for k in ("send", "receive"):
            if k in t and (not isinstance(t[k], list) or not all(isinstance(x, str) for x in t[k])):
                raise ProfileError(f"{w}: {k} = {short_repr(t[k])}: expected a list of message names")
        e.send = [str(a) for a in t.get("send", [])]
        e.receive = [str(a) for a in t.get("receive", [])]
        for k in ("baud", "max_size"):
            if k in t:
                v = t[k]
                if k == "max_size":     # a UDP datagram holds at most 65535 bytes
                    if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= MAX_DATAGRAM:
                        raise ProfileError(f"{w}: max_size = {short_repr(v)} is not a positive integer up to "
                                           f"{MAX_DATAGRAM} (bytes: the largest UDP datagram)")
                elif isinstance(v, bool) or not isinstance(v, int) or v < 0:    # (baud 0: not a serial endpoint)
                    raise ProfileError(f"{w}: {k} = {short_repr(v)} is not a non-negative integer")
                setattr(e, k, v)
        for k in ("rate_hz", "max_rate"):
            if k in t:
                v = t[k]
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < math.inf:
                    raise ProfileError(f"{w}: {k} = {short_repr(v)} is not a non-negative finite number "
                                       f"({'0: every sample' if k == 'rate_hz' else '0: no flood limit'})")
                setattr(e, k, float(v))
        for k in ("transport", "doc"):
            if k in t and not isinstance(t[k], str):
                raise ProfileError(f"{w}: {k} = {short_repr(t[k])}: expected a string")
        e.doc = str(t.get("doc", ""))
        return e


# context values the roles read as numbers
NUMERIC_CONTEXT = {"temperature": "degC", "declination_deg": "degrees, east positive"}


class Profile:
    def __init__(self, name: str, messages: dict, endpoints: dict, context: dict, path: Path | None):
        self.name = name
        self.messages: dict[str, Message] = messages
        self.endpoints: dict[str, Endpoint] = endpoints
        self.context = context
        self.path = path
        ep = context.get("utc_epoch", "2026-01-01T12:00:00Z")
        try:
            self.utc_epoch = _dt.datetime.fromisoformat(str(ep).replace("Z", "+00:00"))
        except ValueError:
            raise ProfileError(f"{path}: context.utc_epoch {ep!r} is not an ISO date-time") from None
        if self.utc_epoch.tzinfo is None:
            self.utc_epoch = self.utc_epoch.replace(tzinfo=_dt.timezone.utc)
        for k, v in context.items():
            if k in NUMERIC_CONTEXT and (isinstance(v, bool) or not isinstance(v, (int, float))):
                raise ProfileError(f"{path}: context.{k} = {short_repr(v)}: expected a number ({NUMERIC_CONTEXT[k]})")
            if isinstance(v, float) and not math.isfinite(v):
                raise ProfileError(f"{path}: context.{k} = {v!r}: expected a finite number")
        for e in endpoints.values():
            for m in e.send + e.receive:
                if m not in messages:
                    raise ProfileError(f"{path}: endpoint {e.name!r} names message {m!r}, which no file defines")
        self._check_sizes(f"{path}: endpoint")

    def _check_sizes(self, where: str, names=None) -> None:
        """Every message an endpoint carries fits in its max_size: else each one is refused."""
        for e in self.endpoints.values():
            if names is not None and e.name not in names:
                continue
            for m in e.send + e.receive:
                need = self.messages[m].min_size
                if e.max_size < need:
                    raise ProfileError(f"{where} {e.name!r}: max_size = {e.max_size}: the shortest "
                                       f"{m!r} is {need} bytes; expected an integer {need}..{MAX_DATAGRAM}")

    def time_context(self, t: float) -> dict:
        """NMEA time and date context values for simulation time t."""
        u = self.utc_epoch + _dt.timedelta(seconds=float(t))
        midnight = u.replace(hour=0, minute=0, second=0, microsecond=0)
        return {
            "t": float(t),
            "utc_tod": (u - midnight).total_seconds(),
            "utc_days": (u.date() - _dt.date(1970, 1, 1)).days,
        }

    def decode(self, endpoint: str, data: bytes, direction: str = "receive") -> tuple[Message, dict]:
        """Identify and decode one message arriving at ``endpoint``.
        ``direction`` is "receive" for the testbench, "send" for the controller side."""
        cache = self.__dict__.setdefault("_decode_msgs", {})
        msgs = cache.get((endpoint, direction))
        if msgs is None:
            e = self.endpoints[endpoint]
            names = e.receive if direction == "receive" else e.send
            msgs = [self.messages[n] for n in names]
            if msgs:
                cache[(endpoint, direction)] = msgs
        if not msgs:
            raise WireError("unknown_message", f"endpoint {endpoint!r} takes no messages this way")
        m = identify(msgs, bytes(data))
        return m, m.decode(data)

    def with_overrides(self, overrides: dict | None) -> "Profile":
        """Change endpoints from config: {endpoint: {local=..., remote=..., transport=...}}."""
        for name, t in (overrides or {}).items():
            if name not in self.endpoints:
                raise ProfileError(f"endpoint override {name!r}: no such endpoint; known {sorted(self.endpoints)}")
            base = self.endpoints[name]
            merged = {k: getattr(base, k) for k in Endpoint._KEYS}
            for k in ("local", "remote"):
                if merged[k] is not None:
                    merged[k] = f"{merged[k][0]}:{merged[k][1]}"
            merged.update(t)
            if merged.get("remote") is None:
                merged.pop("remote")
            elif "remote" in t and "allow" not in t:
                # a remote moved by config (the real computer on the lab's network) is heard
                # from: its host joins the profile's allow-list, which was for the profile's own
                # (an address that is not one is left for the remote's own check to name)
                host = str(t["remote"]).rsplit(":", 1)[0].strip("[]")
                if _is_address(host) and not _allowed(host, merged["allow"]):
                    merged["allow"] = list(merged["allow"]) + [host]
            self.endpoints[name] = Endpoint.from_table(name, merged, "override")
        self._check_sizes("endpoint override", set(overrides or ()))
        self.__dict__.pop("_decode_msgs", None)     # endpoints changed: identify afresh
        return self


def _is_address(host: str) -> bool:
    """An IP address, or a host name that resolves."""
    try:
        ipaddress.ip_address(host)
        return True
    except ValueError:
        pass
    import socket

    try:
        socket.getaddrinfo(host, None)
        return True
    except (OSError, UnicodeError):
        return False


def _allowed(host: str, allow: list[str]) -> bool:
    """Whether an allow-list already takes `host` (an address in one of its networks, the
    same name, or '*')."""
    if any(a in ("*", "any", host) for a in allow):
        return True
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        return False
    for a in allow:
        try:
            if ip in ipaddress.ip_network(a, strict=False):
                return True
        except ValueError:
            continue
    return False


def _read(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except FileNotFoundError:
        raise ProfileError(f"profile file {path} does not exist") from None
    except OSError as e:
        raise ProfileError(f"profile file {path} cannot be read ({e.strerror or e})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ProfileError(f"{path}: not a UTF-8 TOML text ({e.reason} at byte {e.start})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ProfileError(f"{path}: not valid TOML ({e})") from None


def load_profile(profile: str | Path = "pirajuba", file: str = "profile.toml",
                 overrides: dict | None = None) -> Profile:
    """Load ``protocols/profiles/<profile>/<file>`` for a bare name that names a shipped
    profile, else the directory / file path (a bare name is looked up in the current
    directory only when no shipped profile has it)."""
    from protocols.topics import REGISTRY

    p = Path(profile)
    if not p.is_absolute() and "/" not in str(profile) and ((PROFILES_DIR / str(profile)).exists()
                                                            or not p.exists()):
        p = PROFILES_DIR / str(profile)
    if p.is_dir():
        p = p / file
    top = _read(p)
    messages: dict[str, Message] = {}
    endpoints: dict[str, Endpoint] = {}
    inc = top.get("include", [])
    if not isinstance(inc, list) or not all(isinstance(x, str) and x for x in inc):
        raise ProfileError(f"{p}: include = {short_repr(inc)}: expected a list of file names, e.g. [\"gps.toml\"]")
    files = [(p, top)] + [(p.parent / i, _read(p.parent / i)) for i in inc]
    for path, doc in files:
        msgs = doc.get("messages", {})
        if not isinstance(msgs, dict):
            raise ProfileError(f"{path}: 'messages' must be a table of tables")
        for name, t in msgs.items():
            if name in messages:
                raise ProfileError(f"{path}: message {name!r} defined twice")
            messages[name] = build_message(name, t, f"{path}: message {name!r}", REGISTRY)
        eps = doc.get("endpoints", {})
        if not isinstance(eps, dict):
            raise ProfileError(f"{path}: 'endpoints' must be a table of tables")
        for name, t in eps.items():
            if name in endpoints:
                raise ProfileError(f"{path}: endpoint {name!r} defined twice")
            endpoints[name] = Endpoint.from_table(name, t, str(path))
    name = top.get("name", p.parent.name)
    if not isinstance(name, str):
        raise ProfileError(f"{p}: name = {short_repr(name)}: expected a string")
    ctx = top.get("context", {})
    if not isinstance(ctx, dict):
        raise ProfileError(f"{p}: context = {short_repr(ctx)}: expected a table")
    prof = Profile(name, messages, endpoints, dict(ctx), p)
    return prof.with_overrides(overrides)
