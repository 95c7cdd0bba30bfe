"""Zenoh session configuration for the testbench.

Defaults (see docs/runtime-api.md): peer mode, multicast scouting off, explicit
TCP endpoints on 127.0.0.1, gossip on, fast background connection retry, so a
run never waits on discovery.  A json5 config file or the ``ZENOH_CONFIG`` /
``HIL_ZENOH`` environment variables override it.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import re
import socket
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Iterable

from protocols.topics import ROLES

BASE_PORT = 7447
ENV_OPTIONS = "HIL_ZENOH"       # JSON ZenohOptions, set by a supervisor
ENV_CONFIG = "ZENOH_CONFIG"     # a zenoh json5 config file (zenoh's own convention)


class ZenohConfigError(ValueError):
    """A Zenoh configuration (file, JSON, endpoint) is not usable."""


def role_port(role: str) -> int | None:
    """Well-known local port of a role, or None for a tool."""
    return BASE_PORT + ROLES.index(role) if role in ROLES else None


def _check_endpoint(ep: Any, where: str) -> str:
    if not isinstance(ep, str) or "/" not in ep:
        raise ZenohConfigError(f"{where}: endpoint {ep!r} is not of the form proto/host:port (e.g. tcp/127.0.0.1:7447)")
    proto, rest = ep.split("/", 1)
    if proto not in ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream"):
        raise ZenohConfigError(f"{where}: endpoint {ep!r}: unknown protocol {proto!r}")
    if proto == "unixsock-stream":
        return ep
    addr = re.split(r"[?#]", rest, maxsplit=1)[0]   # (zenoh's ?metadata and #config parts)
    host, sep, port = addr.rpartition(":")
    if not sep:
        raise ZenohConfigError(f"{where}: endpoint {ep!r}: no port (expected {proto}/host:port, "
                               f"e.g. {proto}/127.0.0.1:7447)")
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ZenohConfigError(f"{where}: endpoint {ep!r}: port {port!r} is not a number in 0..65535")
    if host.startswith("[") != host.endswith("]"):
        raise ZenohConfigError(f"{where}: endpoint {ep!r}: unbalanced brackets around the IPv6 address")
    return ep


@dataclass
class ZenohOptions:
    """What a role's Zenoh session needs; JSON-serialisable."""

    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    mode: str = "peer"
    gossip: bool = True
    multicast: bool = False
    lease_ms: int = 2000
    retry_init_ms: int = 50
    retry_max_ms: int = 500
    config_file: str | None = None
    extra: dict = field(default_factory=dict)   # zenoh config key (slash path) -> JSON value

    def __post_init__(self):
        if self.mode not in ("peer", "client", "router"):
            raise ZenohConfigError(f"zenoh options: mode {self.mode!r} is not peer, client or router")
        if not isinstance(self.listen, list) or not isinstance(self.connect, list):
            raise ZenohConfigError("zenoh options: listen and connect must be lists of endpoints")
        self.listen = [_check_endpoint(e, "zenoh options listen") for e in self.listen]
        self.connect = [_check_endpoint(e, "zenoh options connect") for e in self.connect]
        for name in ("lease_ms", "retry_init_ms", "retry_max_ms"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ZenohConfigError(f"zenoh options: {name} = {v!r} must be a positive integer")
        if not isinstance(self.extra, dict):
            raise ZenohConfigError("zenoh options: extra must be a map of config key -> value")

    def to_json(self) -> str:
        return json.dumps(asdict(self), separators=(",", ":"))

    @classmethod
    def from_dict(cls, d: dict, where: str = "zenoh options") -> "ZenohOptions":
        if not isinstance(d, dict):
            raise ZenohConfigError(f"{where}: expected a JSON object, got {type(d).__name__}")
        known = set(cls.__dataclass_fields__)
        bad = sorted(set(d) - known)
        if bad:
            raise ZenohConfigError(f"{where}: unknown option(s) {bad}; known: {sorted(known)}")
        try:
            return cls(**d)
        except TypeError as e:
            raise ZenohConfigError(f"{where}: {e}") from None

    @classmethod
    def from_json(cls, s: str, where: str = "zenoh options") -> "ZenohOptions":
        try:
            d = json.loads(s)
        except json.JSONDecodeError as e:
            raise ZenohConfigError(f"{where}: not valid JSON ({e})") from None
        return cls.from_dict(d, where)


def default_options(role: str) -> ZenohOptions:
    """The well-known local wiring: role r listens on 7447+index(r), connects to all other roles;
    a tool listens on a port of its own (TOOL_LISTEN_LOCAL: the other tools link to it)."""
    mine = role_port(role)
    listen = [f"tcp/127.0.0.1:{mine}"] if mine is not None else [TOOL_LISTEN_LOCAL]
    connect = [f"tcp/127.0.0.1:{role_port(r)}" for r in ROLES if r != role]
    return ZenohOptions(listen=listen, connect=connect)


def resolve_options(zenoh: Any, role: str) -> Any:
    """Turn Node(zenoh=...) into ZenohOptions or a zenoh.Config.

    None -> env HIL_ZENOH, else env ZENOH_CONFIG, else default_options(role).
    """
    import zenoh as z

    if isinstance(zenoh, (ZenohOptions, z.Config)):
        return zenoh
    if isinstance(zenoh, dict):
        return ZenohOptions.from_dict(zenoh)
    if isinstance(zenoh, (str, Path)):
        return options_from_spec(str(zenoh))
    if zenoh is not None:
        raise ZenohConfigError(f"zenoh=: expected ZenohOptions, dict, path or None, got {type(zenoh).__name__}")
    env = os.environ.get(ENV_OPTIONS)
    if env:
        return ZenohOptions.from_json(env, where=f"environment variable {ENV_OPTIONS}")
    path = os.environ.get(ENV_CONFIG)
    if path:
        return ZenohOptions(config_file=path)
    return default_options(role)


def options_from_spec(spec: str) -> ZenohOptions:
    """A JSON ZenohOptions text, or a path to a json5 zenoh config file."""
    s = spec.strip()
    if s.startswith("{"):
        return ZenohOptions.from_json(s, where="--zenoh")
    if not Path(s).is_file():
        raise ZenohConfigError(f"zenoh config file {s!r} does not exist")
    return ZenohOptions(config_file=s)


TX_QUEUE_DATA = 16      # batches in each link's queue for the data priority (see build_config)


def build_config(opts: ZenohOptions | Any):
    """A zenoh.Config from options (a zenoh.Config passes through)."""
    import zenoh as z

    if isinstance(opts, z.Config):
        return opts
    def put(key, value):
        try:
            cfg.insert_json5(key, json.dumps(value))
        except Exception as e:
            raise ZenohConfigError(f"zenoh config {key} = {value!r}: {e}") from None

    if opts.config_file:
        # the file is used as is; only explicit endpoints and extra keys override it
        try:
            cfg = z.Config.from_file(opts.config_file)
        except Exception as e:
            raise ZenohConfigError(f"zenoh config file {opts.config_file}: {e}") from None
        if opts.listen:
            put("listen/endpoints", opts.listen)
        if opts.connect:
            put("connect/endpoints", opts.connect)
        for k, v in opts.extra.items():
            put(k, v)
        return cfg
    cfg = z.Config()

    put("mode", opts.mode)
    put("listen/endpoints", opts.listen)
    put("connect/endpoints", opts.connect)
    put("scouting/multicast/enabled", opts.multicast)
    put("scouting/gossip/enabled", opts.gossip)
    retry = {"period_init_ms": opts.retry_init_ms, "period_max_ms": opts.retry_max_ms,
             "period_increase_factor": 2}
    put("connect/retry", retry)
    put("listen/retry", retry)
    if opts.mode == "peer":
        # never block session open on a peer that is not up yet; retry in the background
        put("connect/timeout_ms", 100)
        put("scouting/delay", 0)
        put("connect/exit_on_failure", False)
    put("listen/exit_on_failure", True)
    put("transport/link/tx/lease", opts.lease_ms)
    put("transport/link/tx/keep_alive", 4)
    # Room for a step's burst of samples while the link's sender thread waits for a CPU.
    # A publisher that drops (realtime) drops once this queue is full for 1 ms; Zenoh's
    # default is 2 batches, and each express sample takes one.  Measured (hil up,
    # realtime 30 s, --record, two CPU-bound processes beside it): with 2, samples were
    # missed in 4 of 5 runs (1 to 355); with 16, in none of 5.  Memory is allocated lazily.
    put("transport/link/tx/queue/size/data", TX_QUEUE_DATA)
    for k, v in opts.extra.items():
        put(k, v)
    return cfg


# TOOL_LISTEN: a tool (hil topic, record, replay, fault) joining a run listens on a port the
# OS picks: the roles' gossip tells the other tools there its address, and they link to it.
# A Zenoh peer does not relay samples between two other peers, so without it a tool never
# sees what another tool puts (a fault sent with hil fault was missing from a hil record
# beside the run, and from hil topic echo).  Beside a local hil up run on loopback; visiting
# a lab, on every interface (the lab's roles and tools are on other machines).
TOOL_LISTEN_LOCAL = "tcp/127.0.0.1:0"
TOOL_LISTEN_ANY = "tcp/0.0.0.0:0"


def tool_listen_towards(host: str | None) -> str:
    """A visiting tool's listen endpoint: a port the OS picks on the address this machine
    reaches `host` from (a UDP socket's connect picks the route; nothing is sent), so that
    it listens on the lab's network only, not on every interface; TOOL_LISTEN_ANY when
    there is no route (or no host)."""
    if host:
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sk:
                sk.connect((host, 9))
                addr = sk.getsockname()[0]
            if addr and addr != "0.0.0.0":
                return f"tcp/{addr}:0"
        except (OSError, UnicodeError):
            pass
    return TOOL_LISTEN_ANY

# errno 99 (EADDRNOTAVAIL) on a listen or bind address: the usual cause, said once for every check
NOT_HERE_HINT = ("that address is not one of this machine's: is this the host a deploy file's [hosts] "
                 "names for this role?")


def open_session(opts: ZenohOptions | Any):
    import zenoh as z

    cfg = build_config(opts)
    try:
        return z.open(cfg)
    except Exception as e:
        where = getattr(opts, "listen", None)
        hint = f" ({NOT_HERE_HINT})" if "Cannot assign requested address" in str(e) else ""
        raise ZenohConfigError(f"cannot open zenoh session (listen {where}): {e}{hint}") from None


# --- local wiring ----------------------------------------------------------
def _ephemeral_low() -> int:
    """The lowest port the kernel hands out for outgoing connections (Linux's
    ip_local_port_range; 32768, its default, elsewhere)."""
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range") as f:
            low = int(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        low = 32768
    return low


PORT_RANGE_LOW = 20000     # local listen ports: from here to below the ephemeral range
_pick = random.Random()    # (seeded from os.urandom: two processes pick differently)


def free_port(kind: int = socket.SOCK_STREAM, exclude: set[int] | None = None) -> int:
    """A port on 127.0.0.1 that was free a moment ago (TCP, or UDP with
    kind=socket.SOCK_DGRAM), not in ``exclude``.

    Picked at random below the ephemeral range: a port the kernel handed out
    with bind(0) is an ephemeral one, which any outgoing connection (each Zenoh
    link opens one) may take between this check and the listener's bind; these
    it never gives to an outgoing connection.  Falls back to bind(0) when that
    range is full or too small."""
    hi = min(_ephemeral_low(), 65536)
    exclude = exclude or set()
    for _ in range(200 if hi - PORT_RANGE_LOW >= 1000 else 0):
        p = _pick.randrange(PORT_RANGE_LOW, hi)
        if p in exclude:
            continue
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("127.0.0.1", p))
            except OSError:
                continue
        return p
    while True:
        with socket.socket(socket.AF_INET, kind) as s:
            s.bind(("127.0.0.1", 0))
            p = s.getsockname()[1]
        if p not in exclude:
            return p


class Mesh:
    """Wires N local processes: member i listens on its own port and connects
    to every earlier member (one TCP link per pair, any start order)."""

    def __init__(self, ports: dict[str, int]):
        self.ports = dict(ports)

    @classmethod
    def local(cls, members: Iterable[str], ports: Iterable[int] | None = None) -> "Mesh":
        members = list(members)
        if len(set(members)) != len(members):
            raise ValueError(f"mesh members must be unique: {members}")
        ports = list(ports) if ports is not None else _distinct_free_ports(len(members))
        return cls(dict(zip(members, ports)))

    @property
    def members(self) -> list[str]:
        return list(self.ports)

    def endpoint(self, member: str) -> str:
        return f"tcp/127.0.0.1:{self.ports[member]}"

    def options(self, member: str) -> ZenohOptions:
        names = self.members
        if member not in self.ports:
            raise KeyError(f"{member!r} is not a mesh member ({names}); use mesh.add()")
        i = names.index(member)
        return ZenohOptions(listen=[self.endpoint(member)],
                            connect=[self.endpoint(m) for m in names[:i]])

    def add(self, member: str) -> ZenohOptions:
        """A late joiner (listens on a new port, connects to all members)."""
        self.ports[member] = _distinct_free_ports(1, exclude=set(self.ports.values()))[0]
        return self.options(member)

    def env(self, member: str) -> dict[str, str]:
        return {ENV_OPTIONS: self.options(member).to_json()}

    def args(self, member: str) -> list[str]:
        return ["--zenoh", self.options(member).to_json()]


def _distinct_free_ports(n: int, exclude: set[int] | None = None) -> list[int]:
    out: list[int] = []
    exclude = set(exclude or ())
    while len(out) < n:
        out.append(free_port(exclude=exclude | set(out)))
    return out


# --- command line -----------------------------------------------------------
def add_zenoh_args(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("zenoh")
    g.add_argument("--zenoh", metavar="JSON_OR_FILE", default=None,
                   help="ZenohOptions as JSON, or a zenoh json5 config file")
    g.add_argument("--listen", metavar="EP", action="append", default=None,
                   help="listen endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--connect", metavar="EP", action="append", default=None,
                   help="connect endpoint, e.g. tcp/192.168.1.10:7447 (repeatable)")
    if not any("--lab" in a.option_strings for a in parser._actions):
        g.add_argument("--lab", metavar="DEPLOY.toml", default=None,
                       help="connect to every role of this deploy file's [hosts] (a lab's manifest, "
                            "e.g. deploy/lab.toml)")


def options_from_args(args: argparse.Namespace, role: str, attach: bool = False,
                      tool: str | None = None) -> Any:
    """The wiring of --zenoh / --listen / --connect, else resolve_options(None, role).
    ``attach`` (the tools: hil topic, record, replay, fault): given no wiring at all,
    join the newest ``hil up`` run on this machine (services/runtime/runs.py);
    ``tool``: the command as typed, for the message when there is none (default: the role)."""
    from .runs import detach

    detach()          # (the run joined, if any, is this call's: tool_vehicle reads it)
    spec = getattr(args, "zenoh", None)
    listen = getattr(args, "listen", None)
    connect = getattr(args, "connect", None)
    lab = getattr(args, "lab", None)
    if lab and spec:
        raise ZenohConfigError("--lab and --zenoh both give the wiring: give one")
    if lab:            # with --listen (in place of its own) and --connect (more to connect to)
        opts = lab_visitor_options(lab, role)
        if listen is not None:
            opts.listen = [_check_endpoint(e, "--listen") for e in listen]
        if connect is not None:
            opts.connect += [_check_endpoint(e, "--connect") for e in connect]
        return opts
    if spec:
        opts = options_from_spec(spec)
    elif listen is None and connect is None:
        if attach and not os.environ.get(ENV_OPTIONS) and not os.environ.get(ENV_CONFIG):
            from .runs import attach_endpoints
            eps = attach_endpoints(role)
            if eps:      # it listens too, on a port of its own: see TOOL_LISTEN
                return ZenohOptions(connect=eps, listen=[TOOL_LISTEN_LOCAL])
            opts = resolve_options(None, role)
            tool = tool or (role.rsplit('-', 1)[0] if role[-1:].isdigit() else role)
            print(f"hil {tool}: no hil up run on this machine: "
                  f"using the well-known ports ({', '.join(opts.connect)})", file=sys.stderr)
            return opts
        return resolve_options(None, role)
    else:
        opts = ZenohOptions()
    if listen is not None:
        opts.listen = [_check_endpoint(e, "--listen") for e in listen]
    if connect is not None:
        opts.connect = [_check_endpoint(e, "--connect") for e in connect]
    return opts


def lab_visitor_options(path: str, role: str) -> ZenohOptions:
    """--lab FILE: the wiring of a tool that visits a lab (connects to every role of
    the file's [hosts]; ZenohConfigError naming the file)."""
    import tomllib

    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as e:
        raise ZenohConfigError(f"--lab {path}: cannot read it ({e.strerror or e})") from None
    except UnicodeDecodeError as e:
        raise ZenohConfigError(f"--lab {path}: not a text file in UTF-8 ({e.reason} at byte {e.start})") from None
    except tomllib.TOMLDecodeError as e:
        raise ZenohConfigError(f"--lab {path}: not valid TOML ({e})") from None
    try:
        opts = host_options(data.get("hosts"), role, visitor=True)
    except ZenohConfigError as e:
        raise ZenohConfigError(f"--lab {path}: {e}") from None
    print(f"hil: {role} connects to the roles of {path}: {', '.join(opts.connect)}", file=sys.stderr)
    return opts


def host_options(hosts: dict, role: str, listen_any: bool = True, visitor: bool = False) -> ZenohOptions:
    """Wiring from a host manifest (``[hosts.NAME]`` tables of deploy/lab.toml:
    ``address``, ``port``, ``roles``).  The i-th role of a host listens on
    ``port + i`` (on every interface when `listen_any`); every role connects
    to all the other roles' endpoints.  ``visitor`` (a tool, the recorder): a
    ``role`` on no host connects to every role and listens on a port the OS picks,
    on this machine's address towards the lab (tool_listen_towards), where the
    lab's other tools link to it."""
    eps: dict[str, tuple[str, int]] = {}
    if not isinstance(hosts, dict) or not hosts:
        raise ZenohConfigError("hosts: expected a table of [hosts.NAME] entries")
    for name, h in hosts.items():
        where = f"hosts.{name}"
        if not isinstance(h, dict):
            raise ZenohConfigError(f"{where}: expected a table with address, port, roles")
        addr, port, roles = h.get("address"), h.get("port", BASE_PORT), h.get("roles", [])
        if not isinstance(addr, str) or not addr:
            raise ZenohConfigError(f"{where}.address: {addr!r} is not a host address")
        if isinstance(port, bool) or not isinstance(port, int) or not 0 < port < 65536:
            raise ZenohConfigError(f"{where}.port: {port!r} is not a TCP port")
        if not isinstance(roles, list) or not all(isinstance(r, str) for r in roles):
            raise ZenohConfigError(f"{where}.roles: expected a list of role names")
        for i, r in enumerate(roles):
            if r in eps:
                raise ZenohConfigError(f"{where}.roles: role {r!r} is on two hosts")
            eps[r] = (addr, port + i)
    if role not in eps:
        if visitor:      # it listens too, on a port of its own: see TOOL_LISTEN
            first = next(iter(eps.values()))[0] if eps else None
            return ZenohOptions(listen=[tool_listen_towards(first)], connect=[f"tcp/{a}:{p}" for a, p in eps.values()])
        raise ZenohConfigError(f"hosts: role {role!r} is on no host (roles: {sorted(eps)})")
    addr, port = eps[role]
    listen = [f"tcp/{'0.0.0.0' if listen_any else addr}:{port}"]
    connect = [f"tcp/{a}:{p}" for r, (a, p) in eps.items() if r != role]
    return ZenohOptions(listen=listen, connect=connect)
