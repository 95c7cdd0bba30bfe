"""Deployment configuration: ``deploy/local.toml``, ``deploy/lab.toml``.

One TOML file says which vehicle, which clock, the loop rate, the timeouts,
which roles run and which of them are stand-ins, per-role settings, and (in a
lab) which host runs which role.  Every role reads the same file
(``--config FILE``); an error names the file, the key, the value and what was
expected.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from protocols.topics import ROLES, vehicle_name_problem

REPO = Path(__file__).resolve().parents[2]
DEFAULT_CONFIG = REPO / "deploy" / "local.toml"
HIL_ROLES = ("simulator", "controller_proxy", "platform", "interface", "base")
CLOCKS = ("realtime", "lockstep")


class ConfigError(ValueError):
    """A deployment config is wrong; the message names file, key and value."""


MAX_RATE = 10000.0   # Hz: the highest step rate a run takes (deploy file, hil up, hil run)


def vehicle_name_error(v) -> str | None:
    """What is wrong with a vehicle name, the bus's key prefix hil/{vehicle}/..., or None."""
    why = vehicle_name_problem(v)
    return None if why is None else f"expected a vehicle name, the key prefix hil/NAME/... ({why})"


def rate_error(rate, what: str = "--rate") -> str | None:
    """What is wrong with a step rate given on a command line, or None."""
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not 0 < rate <= MAX_RATE:
        return f"{what} {rate!r}: expected a number of Hz in (0, {MAX_RATE:g}]"
    return None


CLOCK_KEYS = ("mode", "rate", "low_latency", "lockstep_cpu_dma_latency", "lockstep_timeout", "health_interval")


@dataclass
class Deploy:
    path: str
    vehicle: str = "pirajuba"           # key prefix hil/{vehicle}/...
    vehicle_file: str | None = None     # vehicle TOML; None -> Pirajuba
    clock: str = "realtime"
    rate: float = 100.0                 # Hz
    low_latency: bool = False
    lockstep_cpu_dma_latency: bool = True   # lockstep: /dev/cpu_dma_latency held at 0 for the run, where permitted
    lockstep_timeout: float = 2.0       # s without the controller's answer -> error
    command_timeout: float = 0.5        # s without commands (realtime) -> failsafe
    failsafe_fins: str = "neutral"      # neutral | hold
    failsafe_propeller: str = "stop"    # stop | hold
    health_interval: float = 1.0        # s (wall) between health samples
    seed: int = 1
    start: list[str] = field(default_factory=lambda: list(HIL_ROLES))
    alive_timeout: float = 30.0         # s for every role to come up
    stop_grace: float = 3.0             # s between SIGTERM and SIGKILL
    nice_followers: int = 5             # niceness of the roles outside the simulator-controller loop (realtime)
    nice_followers_lockstep: int = 19   # the same in lockstep (no deadline: they take what the loop leaves)
    roles: dict = field(default_factory=dict)   # per-role tables: [simulator], [controller_proxy.gains], ...
    hosts: dict = field(default_factory=dict)   # lab manifest: host -> {address, roles}
    raw: dict = field(default_factory=dict, repr=False)

    @property
    def dt(self) -> float:
        return 1.0 / self.rate

    @property
    def file_rate(self) -> float:
        """The step rate the file gives (``[clock] rate``, else the default), whatever a run's
        --rate has made ``rate``."""
        return float((self.raw.get("clock") or {}).get("rate", type(self).__dataclass_fields__["rate"].default))

    def role(self, name: str) -> dict:
        return self.roles.get(name, {})

    def as_dict(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "raw"}



# the keys of each [ROLE] table (besides args and headless_args, which every role takes),
# where each is read: services/controller_proxy/role.py, services/platform/role.py,
# services/interface/role.py (_DEFAULTS); a key outside these was ignored without a word
ROLE_KEYS = {
    "controller_proxy": ("transport", "gains", "wire"),
    "platform": ("limits", "washout", "rate", "link"),
    "interface": ("rate", "plot_rate", "max_rate", "window"),
}

def _num(v: Any, where: str, lo: float | None = None, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"{where} = {v!r}: expected a finite number")
    if positive and not v > 0:
        raise ConfigError(f"{where} = {v!r}: expected a number > 0")
    if lo is not None and v < lo:
        raise ConfigError(f"{where} = {v!r}: expected a number >= {lo:g}")
    return float(v)


def _choice(v: Any, where: str, choices) -> str:
    if v not in choices:
        raise ConfigError(f"{where} = {v!r}: expected one of {', '.join(choices)}")
    return v


def _roles_list(v: Any, where: str) -> list[str]:
    if not isinstance(v, list) or not all(isinstance(r, str) for r in v):
        raise ConfigError(f"{where} = {v!r}: expected a list of role names")
    for r in v:
        if r not in ROLES:
            raise ConfigError(f"{where}: unknown role {r!r}; expected any of {', '.join(ROLES)}")
    twice = sorted({r for r in v if v.count(r) > 1})
    if twice:
        raise ConfigError(f"{where}: {', '.join(map(repr, twice))} more than once (one process per role)")
    return list(v)


def _table(d: dict, key: str, where: str) -> dict:
    v = d.get(key, {})
    if not isinstance(v, dict):
        raise ConfigError(f"{where}{key} = {v!r}: expected a table")
    return v


def parse_deploy(data: dict, source: str = "<config>") -> Deploy:
    w = f"{source}: "
    top = {"vehicle", "vehicle_file", "seed", "clock", "failsafe", "roles", "supervisor",
           "hosts", "description", *HIL_ROLES, "recorder"}
    for k in data:
        if k not in top:
            raise ConfigError(f"{w}unknown key {k!r}; expected one of {sorted(top)}")
    d = Deploy(path=source, raw=dict(data))
    if "vehicle" in data:
        v = data["vehicle"]
        if vehicle_name_error(v):
            raise ConfigError(f"{w}vehicle = {v!r}: {vehicle_name_error(v)}")
        d.vehicle = v
    if data.get("vehicle_file"):
        vf = data["vehicle_file"]
        if not isinstance(vf, str):
            raise ConfigError(f"{w}vehicle_file = {vf!r}: expected a path to a vehicle TOML")
        p = Path(vf)
        if not p.is_absolute():
            p = (Path(source).parent / p) if Path(source).exists() else p
        if not p.is_file():
            raise ConfigError(f"{w}vehicle_file = {vf!r}: {'is a folder' if p.is_dir() else 'no such file'} ({p})")
        d.vehicle_file = str(p)
    if "seed" in data:
        s = data["seed"]
        if isinstance(s, bool) or not isinstance(s, int) or not 0 <= s < 2**63:
            raise ConfigError(f"{w}seed = {s!r}: expected an integer >= 0 (every random source draws from it)")
        d.seed = s

    c = _table(data, "clock", w)
    for k in c:
        if k not in CLOCK_KEYS:
            raise ConfigError(f"{w}clock.{k}: unknown key; expected {', '.join(CLOCK_KEYS)}")
    if "mode" in c:
        d.clock = _choice(c["mode"], f"{w}clock.mode", CLOCKS)
    if "rate" in c:
        d.rate = _num(c["rate"], f"{w}clock.rate", positive=True)
        if d.rate > MAX_RATE:
            raise ConfigError(f"{w}clock.rate = {d.rate:g}: expected at most {MAX_RATE:g} Hz")
    for k in ("low_latency", "lockstep_cpu_dma_latency"):
        if k in c:
            if not isinstance(c[k], bool):
                raise ConfigError(f"{w}clock.{k} = {c[k]!r}: expected true or false")
            setattr(d, k, c[k])
    if "lockstep_timeout" in c:
        d.lockstep_timeout = _num(c["lockstep_timeout"], f"{w}clock.lockstep_timeout", positive=True)
    if "health_interval" in c:
        d.health_interval = _num(c["health_interval"], f"{w}clock.health_interval", positive=True)

    f = _table(data, "failsafe", w)
    for k in f:
        if k not in ("command_timeout", "fins", "propeller"):
            raise ConfigError(f"{w}failsafe.{k}: unknown key; expected command_timeout, fins, propeller")
    if "command_timeout" in f:
        d.command_timeout = _num(f["command_timeout"], f"{w}failsafe.command_timeout", positive=True)
    if "fins" in f:
        d.failsafe_fins = _choice(f["fins"], f"{w}failsafe.fins", ("neutral", "hold"))
    if "propeller" in f:
        d.failsafe_propeller = _choice(f["propeller"], f"{w}failsafe.propeller", ("stop", "hold"))

    r = _table(data, "roles", w)
    for k in r:
        if k != "start":
            raise ConfigError(f"{w}roles.{k}: unknown key; expected start (stand-ins are chosen where "
                              "they live: [controller_proxy.wire] controller, [platform] link)")
    if "start" in r:
        d.start = _roles_list(r["start"], f"{w}roles.start")

    s = _table(data, "supervisor", w)
    for k in s:
        if k not in ("alive_timeout", "stop_grace", "nice_followers", "nice_followers_lockstep"):
            raise ConfigError(f"{w}supervisor.{k}: unknown key; expected alive_timeout, stop_grace, nice_followers, "
                              "nice_followers_lockstep")
    if "alive_timeout" in s:
        d.alive_timeout = _num(s["alive_timeout"], f"{w}supervisor.alive_timeout", positive=True)
    if "stop_grace" in s:
        d.stop_grace = _num(s["stop_grace"], f"{w}supervisor.stop_grace", positive=True)
    for k in ("nice_followers", "nice_followers_lockstep"):
        if k in s:
            v = s[k]
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 19:
                raise ConfigError(f"{w}supervisor.{k} = {v!r}: expected an integer 0..19")
            setattr(d, k, v)

    for role in (*HIL_ROLES, "recorder"):
        if role in data:
            t = d.roles[role] = _table(data, role, w)
            known = (*ROLE_KEYS.get(role, ()), "args", "headless_args")
            for k in t:
                if k not in known:
                    raise ConfigError(f"{w}{role}.{k}: unknown key; expected one of {', '.join(known)}")
            for k in ("args", "headless_args"):
                v = t.get(k, [])
                if not isinstance(v, list) or not all(isinstance(x, (str, int, float)) and not isinstance(x, bool)
                                                      for x in v):
                    raise ConfigError(f"{w}{role}.{k} = {v!r}: expected a list of arguments, "
                                      'e.g. ["--rate", "50"]')

    _profiles_beside(d, source)

    h = _table(data, "hosts", w)
    for host, entry in h.items():
        hw = f"{w}hosts.{host}"
        if not isinstance(entry, dict):
            raise ConfigError(f"{hw} = {entry!r}: expected a table with address and roles")
        for k in entry:
            if k not in ("address", "roles", "port"):
                raise ConfigError(f"{hw}.{k}: unknown key; expected address, roles, port")
        if not isinstance(entry.get("address"), str):
            raise ConfigError(f"{hw}.address = {entry.get('address')!r}: expected a host address string")
        _roles_list(entry.get("roles"), f"{hw}.roles")
        if "port" in entry and (isinstance(entry["port"], bool) or not isinstance(entry["port"], int)
                                or not 0 < entry["port"] < 65536):
            raise ConfigError(f"{hw}.port = {entry['port']!r}: expected a TCP port 1..65535")
    d.hosts = h
    _check_hosts(d, w)
    return d


def _profiles_beside(d: Deploy, source: str) -> None:
    """A wire profile given as a relative path (or a name no shipped profile has) is
    the deploy file's neighbour, as vehicle_file is: the same wherever hil runs from."""
    from protocols.wire.profile import PROFILES_DIR

    if not Path(source).exists():
        return
    for t in (d.roles.get("controller_proxy", {}).get("wire"), d.roles.get("platform", {}).get("link")):
        prof = t.get("profile") if isinstance(t, dict) else None
        if not isinstance(prof, str) or not prof or Path(prof).is_absolute():
            continue
        if "/" not in prof and (PROFILES_DIR / prof).exists():
            continue                          # a shipped profile's name
        beside = Path(source).parent / prof
        if beside.exists():
            t["profile"] = str(beside)


def _check_hosts(d: Deploy, w: str) -> None:
    """A role on two hosts (the later one silently won), two roles on one address and
    port (the second could not listen: a host's roles listen on port, port + 1, ...)."""
    where: dict[str, str] = {}
    listen: dict[tuple[str, int], tuple[str, str]] = {}
    for host, entry in d.hosts.items():
        base = int(entry.get("port", 7447))
        for i, role in enumerate(entry.get("roles", [])):
            if role in where:
                raise ConfigError(f"{w}hosts.{host}.roles: {role} is on hosts.{where[role]} too; "
                                  "a role runs on one host")
            where[role] = host
            at = (entry["address"], base + i)
            if base + i > 65535:
                raise ConfigError(f"{w}hosts.{host}.port = {base}: its {i + 1}th role, {role}, would listen on "
                                  f"port {base + i}, past 65535 (a host's roles take port, port + 1, ...)")
            if at in listen:
                other, r2 = listen[at]
                raise ConfigError(f"{w}hosts.{host}: {role} would listen on {at[0]}:{at[1]}, where hosts.{other}'s "
                                  f"{r2} listens (a host's roles take port, port + 1, ...); give the hosts "
                                  "ports far enough apart")
            listen[at] = (host, role)


def load_deploy(path: str | Path | None = None) -> Deploy:
    p = Path(path) if path is not None else DEFAULT_CONFIG
    try:
        text = p.read_text()
    except OSError as e:
        raise ConfigError(f"{p}: cannot read config file ({e.strerror or e})") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{p}: not a text file in UTF-8 ({e.reason} at byte {e.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML ({e})") from None
    return parse_deploy(data, str(p))


def host_of(d: Deploy, role: str) -> tuple[str, dict] | None:
    """The lab host entry that runs a role, or None."""
    for host, entry in d.hosts.items():
        if role in entry.get("roles", []):
            return host, entry
    return None


def foreign_address(host: str) -> str | None:
    """Why `host` (a name or an IP address) is not an address of this machine, or None when
    it is: a UDP socket can bind it (port 0: whether the port is free is the role's matter)."""
    import socket

    try:
        infos = socket.getaddrinfo(host or None, None, type=socket.SOCK_DGRAM, flags=socket.AI_PASSIVE)
    except (socket.gaierror, UnicodeError) as e:
        return f"{host!r} does not resolve ({e})"
    err: OSError | None = None
    for fam, typ, proto, _, sa in infos:
        try:
            with socket.socket(fam, typ, proto) as s:
                s.bind((sa[0], 0, *sa[2:]))
            return None
        except OSError as e:
            err = e
    return f"{host} is not an address of this machine ({err.strerror if err and err.strerror else err})"


def host_address(d: Deploy, role: str) -> tuple[str, str, int] | None:
    """(key, address, port) a role listens on under the [hosts] manifest, e.g.
    ("hosts.base-computer.address", "192.168.10.10", 7447); None for a role on no host."""
    hit = host_of(d, role)
    if hit is None:
        return None
    host, entry = hit
    return f"hosts.{host}.address", entry["address"], int(entry.get("port", 7447)) + entry["roles"].index(role)


def vehicle_prefix_note(d: Deploy, name: str, what: str, source: str) -> str:
    """The warning for a run that simulates a vehicle file named otherwise than its bus's key
    prefix: `name` is the file's ``[vehicle] name``, `what` says where the file was chosen (a
    scenario's ``vehicle``, a deploy file's ``vehicle_file``), `source` where the prefix
    ``d.vehicle`` comes from (the deploy file's ``vehicle``, or --vehicle-name).  Not an
    error: a bench may have a prefix of its own; but every role and tool of the run files
    the samples and the recording under the prefix, not under the vehicle's name."""
    return (f"{what} is the vehicle {name!r}, but the bus's key prefix is hil/{d.vehicle}/... ({source}): "
            f"its samples and recording are filed under {d.vehicle!r} (the recording keeps the vehicle file); "
            f"a deploy file saying vehicle = {name!r} files them under its own name")
