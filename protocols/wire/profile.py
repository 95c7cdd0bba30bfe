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
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .codec import Message, build_message, identify
from .errors import ProfileError, WireError

PROFILES_DIR = Path(__file__).resolve().parent.parent / "profiles"


def parse_addr(s: str, where: str) -> tuple[str, int]:
    if not isinstance(s, str) or ":" not in s:
        raise ProfileError(f"{where}: address {s!r} is not 'host:port'")
    host, _, port = s.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise ProfileError(f"{where}: port {port!r} is not a number") from None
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
        e.send = [str(a) for a in t.get("send", [])]
        e.receive = [str(a) for a in t.get("receive", [])]
        for k in ("baud", "max_size"):
            if k in t:
                v = t[k]
                lo = 1 if k == "max_size" else 0        # (baud 0: not a serial endpoint)
                if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                    raise ProfileError(f"{w}: {k} = {v!r} is not {'a positive' if lo else 'a non-negative'} integer")
                setattr(e, k, v)
        for k in ("rate_hz", "max_rate"):
            if k in t:
                v = t[k]
                if isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0:
                    raise ProfileError(f"{w}: {k} = {v!r} is not a non-negative number")
                setattr(e, k, float(v))
        e.doc = str(t.get("doc", ""))
        return e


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
        for e in endpoints.values():
            for m in e.send + e.receive:
                if m not in messages:
                    raise ProfileError(f"{path}: endpoint {e.name!r} names message {m!r}, which no file defines")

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
            return tomllib.load(f)
    except FileNotFoundError:
        raise ProfileError(f"profile file {path} does not exist") from None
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
    files = [(p, top)] + [(p.parent / inc, _read(p.parent / inc)) for inc in top.get("include", [])]
    for path, doc in files:
        msgs = doc.get("messages", {})
        if not isinstance(msgs, dict):
            raise ProfileError(f"{path}: 'messages' must be a table of tables")
        for name, t in msgs.items():
            if name in messages:
                raise ProfileError(f"{path}: message {name!r} defined twice")
            messages[name] = build_message(name, t, f"{path.name}: message {name!r}", REGISTRY)
        for name, t in doc.get("endpoints", {}).items():
            if name in endpoints:
                raise ProfileError(f"{path}: endpoint {name!r} defined twice")
            endpoints[name] = Endpoint.from_table(name, t, path.name)
    prof = Profile(str(top.get("name", p.parent.name)), messages, endpoints, dict(top.get("context", {})), p)
    return prof.with_overrides(overrides)
